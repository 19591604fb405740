"""Play inside the dream: a pygame window with the VAE's decoding of the dream, the real env
beside it on TAB, the trained controller on C (vmavc.views.play has every key).
    python stages/play.py --env cartpole
    python stages/play.py --env penetration --record play.gif
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.views.play import DreamPlay, run, use_a_real_window


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    temperature: float = 1.0
    """dream temperature tau at the start (+/- change it)"""
    fps: int = 15
    """frames per second (the controller's steps per second when it drives)"""
    scale: int = 4
    """pixels per frame pixel"""
    record: Path | None = None
    """write every frame shown to this .gif or .mp4 at the end"""


def main(cfg: Config) -> DreamPlay:
    use_a_real_window()
    play = DreamPlay(cfg.run.ckpt, cfg.env, seed=cfg.seed, temperature=cfg.temperature, scale=cfg.scale)
    run(play, fps=cfg.fps, record=cfg.record)
    print(f"play: {len(play.history)} steps in {play.episode + 1} episodes"
          + (f"; recording {cfg.record}" if cfg.record else ""))
    return play


if __name__ == "__main__":
    run_stage(main, Config)
