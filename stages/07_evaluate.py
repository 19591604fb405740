"""Stage 7: evaluate the controller in the real environment (Algorithm 4) and in the dream
-> checkpoints/<env>/eval.json and eval_real.gif.
    python stages/07_evaluate.py --env cartpole --episodes 100
"""

from __future__ import annotations

from dataclasses import dataclass

from vmavc.agents.evaluate import evaluate
from vmavc.agents.visualize import attention_figure
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    episodes: int = 100
    """real episodes (seeded: episode i uses episode_seed(seed, i))"""
    video_episodes: int = 3
    """real episodes recorded to eval_real.gif (real frame | the VAE's view)"""
    dream_episodes: int = 256
    """dream episodes for dream_mean_return"""


def main(cfg: Config) -> dict:
    episodes, dream = cfg.episodes, cfg.dream_episodes
    if cfg.preset == "smoke":
        episodes, dream = min(episodes, 3), min(dream, 16)
    r = evaluate(cfg.ckpt_dir, cfg.data_dir / "episodes.h5", episodes, seed=cfg.seed + 1000,
                 video_episodes=min(cfg.video_episodes, episodes), dream_episodes=dream)
    if (cfg.ckpt_dir / "critic_avf.pt").exists() or (cfg.ckpt_dir / "avf.pt").exists():
        attention_figure(cfg.ckpt_dir, cfg.data_dir / "episodes.h5", cfg.ckpt_dir / "attention.png")
    extra = "".join(f", {k} {r[k]:.2f}" for k in ("success_rate", "shot_down_rate", "fuel_out_rate") if k in r)
    print(f"evaluate: {r['env_id']} real return {r['mean_return']:.1f} +- {r['std_return']:.1f} over {r['episodes']} "
          f"episodes (dream {r['dream_mean_return']:.1f}; {r['real_env_steps']} real steps behind the model{extra})")
    if "members" in r:  # an ensemble controller: each member alone on the same episodes
        key = "success_rate" if "success_rate" in r else "mean_return"
        print(f"evaluate: the ensemble's {len(r['members'])} members alone, {key}: "
              + ", ".join(f"{m[key]:.2f}" for m in r["members"]) + f" (the ensemble {r[key]:.2f})")
    return r


if __name__ == "__main__":
    run_stage(main, Config)
