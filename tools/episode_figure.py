"""The env's figure of the agent's real episodes (its spec's ``episode_figure``; the
penetration mission: the routes over the true maps -> checkpoints/penetration/routes.png).
The first ``--episodes`` of the evaluation's own seeded episodes, one panel each.
    python tools/episode_figure.py --env penetration --episodes 12
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.envs import get_spec
from vmavc.errors import VmavcError


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    env: str = "penetration"
    """environment (its spec must have an episode figure)"""
    episodes: int = 12
    """real episodes drawn (the evaluation's first ones)"""
    out: Path | None = None
    """figure path (default: checkpoints/ENV/<the figure's name>)"""


def main(cfg: Config):
    if get_spec(cfg.env).episode_figure is None:
        raise VmavcError(f"{cfg.env}'s spec has no episode figure")
    return pipeline.episode_figure(cfg, episodes=cfg.episodes, out=cfg.out)


if __name__ == "__main__":
    run_stage(main, Config)
