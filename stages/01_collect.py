"""Stage 1: collect real episodes of a pixel env into data/<env>/episodes.h5.

Resumable: rerunning the same command continues to the budget (``--data.episodes`` or
``--data.steps``; default: the paper's budget for the env). Example:
    python stages/01_collect.py --env cartpole --data.workers 2
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    out: Path | None = None
    """output file (default: ROOT/data/ENV/episodes.h5)"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "01_collect", episodes=cfg.out)
    return pipeline.collect(cfg, out=cfg.out)


if __name__ == "__main__":
    run_stage(main, Config)
