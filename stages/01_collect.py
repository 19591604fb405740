"""Stage 1: collect real episodes of a pixel env into data/<env>/episodes.h5.

Resumable: rerunning the same command continues to the target. Example:
    python stages/01_collect.py --env cartpole --episodes 2000 --workers 2
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import StageConfig, run_stage
from vmavc.data.collect import collect


@dataclass
class Config(StageConfig):
    episodes: int | None = None
    """episodes to hold in the file (default: the paper's budget for the env)"""
    steps: int | None = None
    """or: steps to hold in the file (MountainCar and Acrobot budgets are in steps)"""
    workers: int = 1
    """worker processes that run the env (one per core is the sweet spot)"""
    policy: str | None = None
    """'random', 'scripted' or 'mix:P' (penetration only) or 'controller:CHECKPOINT_DIR[:EPSILON]'
    (default: random; penetration mix:0.5)"""
    obs: str | None = None
    """observation preset (default: the env's default; see vmavc.envs.pixels)"""
    size: tuple[int, int] | None = None
    """override the preset's observation size, H W"""
    out: Path | None = None
    """output file (default: ROOT/data/ENV/episodes.h5)"""


SMOKE = {"episodes": 24}


def main(cfg: Config) -> dict:
    episodes, steps = cfg.episodes, cfg.steps
    if cfg.preset == "smoke" and episodes is None and steps is None:
        episodes = SMOKE["episodes"]
    summary = collect(
        cfg.env, cfg.out or cfg.data_dir / "episodes.h5", episodes=episodes, steps=steps, obs=cfg.obs,
        size=cfg.size, workers=cfg.workers, seed=cfg.seed, policy=cfg.policy,
    )
    print(
        f"{summary['path']}: {summary['episodes']} episodes, {summary['steps']} steps "
        f"({summary['new_episodes']} new, {summary['frames_per_s']:.0f} frames/s)"
    )
    return summary


if __name__ == "__main__":
    run_stage(main, Config)
