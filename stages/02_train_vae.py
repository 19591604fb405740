"""Stage 2: train the VAE on frames of data/<env>/episodes.h5 -> checkpoints/<env>/vae.pt.

Resumes from checkpoints/<env>/vae_last.pt unless --fresh; a finished run is skipped.
    python stages/02_train_vae.py --env cartpole [--vae.epochs 5]
"""

from __future__ import annotations

from dataclasses import dataclass

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    fresh: bool = False
    """start over instead of resuming from the last checkpoint"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "02_train_vae")
    return pipeline.train_v(cfg, fresh=cfg.fresh)


if __name__ == "__main__":
    run_stage(main, Config)
