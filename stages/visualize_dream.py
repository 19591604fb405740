"""Write the dream visualisation: real frames | VAE reconstructions | open-loop dream (same
start frame, same actions), with the dream's done probability; or a free dream in which a
policy acts inside the dream only.
    python stages/visualize_dream.py --env cartpole                    # -> checkpoints/cartpole/dream_compare.gif
    python stages/visualize_dream.py --env cartpole --mode free --policy controller
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from vmavc.agents.visualize import compare, free, write_outputs
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    mode: Literal["compare", "free"] = "compare"
    """compare: real vs reconstruction vs dream; free: a policy acting in the dream only"""
    episode: int | None = None
    """compare: which real episode (default: the longest test episode)"""
    policy: str = "random"
    """free: 'random' or 'controller'"""
    steps: int = 200
    """free: most dream steps"""
    temperature: float = 1.0
    """dream temperature tau"""
    out: Path | None = None
    """output GIF (default: checkpoints/ENV/dream_MODE.gif; a PNG plot goes beside it)"""


def main(cfg: Config):
    episodes = cfg.data_dir / "episodes.h5"
    if cfg.mode == "compare":
        r = compare(cfg.ckpt_dir, episodes, cfg.episode, cfg.temperature, cfg.seed)
    else:
        r = free(cfg.ckpt_dir, episodes, cfg.policy, 20 if cfg.preset == "smoke" else cfg.steps, cfg.temperature, cfg.seed)
    gif, png = write_outputs(r, cfg.out or cfg.ckpt_dir / f"dream_{cfg.mode}.gif")
    print(f"dream: {gif} and {png}")
    return gif, png


if __name__ == "__main__":
    run_stage(main, Config)
