"""Write the dream visualisation: real frames | VAE reconstructions | open-loop dream (same
start frame, same actions), with the dream's done probability; or a free dream in which a
policy acts inside the dream only. A GIF, and beside it a PNG filmstrip (the rows of frames at
evenly spaced steps over a strip of the dream's p(done): the report's Figs. 13-15).
    python stages/visualize_dream.py --env cartpole   # -> checkpoints/cartpole/dream_compare.gif and .png
    python stages/visualize_dream.py --env cartpole --mode free --policy controller
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    mode: Literal["compare", "free"] = "compare"
    """compare: real vs reconstruction vs dream; free: a policy acting in the dream only"""
    episode: int | None = None
    """compare: which real episode (default: the longest test episode)"""
    policy: Literal["random", "controller"] = "random"
    """free: 'random' or 'controller'"""
    steps: int = 200
    """free: most dream steps"""
    temperature: float = 1.0
    """dream temperature tau"""
    out: Path | None = None
    """output GIF (default: checkpoints/ENV/dream_MODE.gif; the PNG filmstrip goes beside it)"""


def main(cfg: Config):
    pipeline.prepare(cfg, "visualize_dream")
    return pipeline.dream_video(cfg, mode=cfg.mode, episode=cfg.episode, policy=cfg.policy, steps=cfg.steps,
                                temperature=cfg.temperature, out=cfg.out or cfg.run.dream_video(cfg.mode))


if __name__ == "__main__":
    run_stage(main, Config)
