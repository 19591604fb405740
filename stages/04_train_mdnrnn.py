"""Stage 4: train the MDN-RNN on data/<env>/latents.h5 -> checkpoints/<env>/mdnrnn.pt.

Resumes from checkpoints/<env>/mdnrnn_last.pt unless --fresh; a finished run is skipped.
    python stages/04_train_mdnrnn.py --env cartpole [--mdn.epochs 40]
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
    """start over instead of resuming from the last checkpoint"""
    init_from: Path | None = None
    """start a fresh run from this checkpoint's weights (an iterative round: the previous model)"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "04_train_mdnrnn")
    return pipeline.train_m(cfg, fresh=cfg.fresh, init_from=cfg.init_from)


if __name__ == "__main__":
    run_stage(main, Config)
