"""The CartPole-from-pixels experiment: the whole pipeline once per seed, each seed under its
own root (``runs/<env>/seed<k>``: its own data, models and eval.json), then a table of every
seed's real mean return over 100 episodes, with the real env steps and the wall time.
    python stages/experiment.py --env cartpole --seeds 0 1 2
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path

import run_pipeline  # noqa: E402  (stages/ is on sys.path when this script runs)

from vmavc.cli import REPO_ROOT, run_stage


@dataclass
class Config:
    env: str = "cartpole"
    """environment"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """one whole pipeline per seed"""
    runs: Path = REPO_ROOT / "runs"
    """parent folder of the per-seed roots"""
    workers: int = 2
    """collector worker processes"""
    preset: str = "default"
    """'smoke' for a quick check of the script itself"""


def main(cfg: Config) -> dict:
    rows = []
    for seed in cfg.seeds:
        root = cfg.runs / cfg.env / f"seed{seed}"
        r = run_pipeline.main(run_pipeline.Config(env=cfg.env, root=root, seed=seed, preset=cfg.preset,
                                                  workers=cfg.workers))
        ev = r["eval"]
        rows.append({"seed": seed, "mean_return": ev["mean_return"], "std_return": ev["std_return"],
                     "min_return": min(ev["returns"]), "episodes": ev["episodes"],
                     "real_env_steps": ev["real_env_steps"], "dream_mean_return": ev["dream_mean_return"],
                     "pipeline_seconds": r["total_seconds"], "stage_seconds": r["times"],
                     "eval_json": str(root / "checkpoints" / cfg.env / "eval.json")})
    report = {"env": cfg.env, "machine": f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}",
              "rows": rows}
    out = cfg.runs / cfg.env / "experiment.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"\n{'seed':>4} {'real mean':>10} {'std':>6} {'min':>6} {'dream':>7} {'real steps':>10} {'minutes':>8}")
    for r in rows:
        print(f"{r['seed']:>4} {r['mean_return']:>10.1f} {r['std_return']:>6.1f} {r['min_return']:>6.0f} "
              f"{r['dream_mean_return']:>7.1f} {r['real_env_steps']:>10} {r['pipeline_seconds'] / 60:>8.1f}")
    print(f"report: {out}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
