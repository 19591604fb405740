"""Stage 5: pre-train the attention value function on the real encoded sequences (n-step
returns, Algorithm 1 step 5) -> checkpoints/<env>/avf.pt. PPO (stage 6) starts its critic here.
    python stages/05_train_avf.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    fresh: bool = False
    """retrain even if avf.pt matches the current MDN-RNN"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "05_train_avf")
    return pipeline.train_avf(cfg, fresh=cfg.fresh)


if __name__ == "__main__":
    run_stage(main, Config)
