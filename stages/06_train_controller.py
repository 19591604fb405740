"""Stage 6: train the controller with PPO inside the dream (the AVF as critic by default)
-> checkpoints/<env>/controller.pt. Skipped when it is complete for the current MDN-RNN.
    python stages/06_train_controller.py --env cartpole [--critic mlp]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from vmavc.agents.ppo import PPOConfig, train_controller
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    ppo: PPOConfig = field(default_factory=PPOConfig)
    fresh: bool = False
    """retrain even if the controller is complete"""
    init_from: Path | None = None
    """start from this controller checkpoint's weights (iterative rounds)"""


def main(cfg: Config) -> dict:
    p = cfg.ppo
    if cfg.preset == "smoke":
        p.num_envs, p.num_steps, p.total_steps = 32, 16, 32 * 16 * 2
    m = train_controller(cfg.ckpt_dir, p, seed=cfg.seed, fresh=cfg.fresh, init_from=cfg.init_from)
    if m["skipped"]:
        print(f"controller: complete in {cfg.ckpt_dir} (use --fresh to retrain)")
    else:
        print(f"controller: dream return {m['dream_return']:.1f} after {m['dream_steps']} dream steps "
              f"({m['steps_per_s']:.0f} steps/s, critic {m['critic']}); {m['seconds']:.0f} s")
    return m


if __name__ == "__main__":
    run_stage(main, Config)
