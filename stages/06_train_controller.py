"""Stage 6: train the controller with PPO inside the dream (the AVF as critic by default)
-> checkpoints/<env>/controller.pt. Skipped when it is complete for the current MDN-RNN;
resumed from controller_last.pt when a run was interrupted.
    python stages/06_train_controller.py --env cartpole [--ppo.critic mlp]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    fresh: bool = False
    """retrain even if the controller is complete"""
    init_from: Path | None = None
    """start from this controller checkpoint's weights (iterative rounds)"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "06_train_controller")
    return pipeline.train_c(cfg, fresh=cfg.fresh, init_from=cfg.init_from)


if __name__ == "__main__":
    run_stage(main, Config)
