"""The from-pixels experiment: the whole pipeline once per seed, each seed under its own root
(``runs/<env>/seed<k>``: its own data, models and eval.json), then a table of every seed's
real mean return over 100 episodes (and, for the penetration mission, success, shot-down and
fuel-out rates), with the real env steps and the wall time.
    python stages/experiment.py --env cartpole --seeds 0 1 2
    python stages/experiment.py --env penetration --seeds 0 1 2
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path

import run_pipeline  # noqa: E402  (stages/ is on sys.path when this script runs)

from vmavc.cli import REPO_ROOT, run_stage
from vmavc.errors import VmavcError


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
    obs: str | None = None
    """observation preset (default: the env's)"""
    keep_other_seeds: bool = False
    """keep experiment.json's rows of seeds not run now (one experiment run in several calls)"""


def main(cfg: Config) -> dict:
    rows = []
    for seed in cfg.seeds:
        root = cfg.runs / cfg.env / f"seed{seed}"
        r = run_pipeline.main(run_pipeline.Config(env=cfg.env, root=root, seed=seed, preset=cfg.preset,
                                                  workers=cfg.workers, obs=cfg.obs))
        ev = r["eval"]
        rows.append({"seed": seed, "obs_preset": r["obs_preset"], "mean_return": ev["mean_return"], "std_return": ev["std_return"],
                     "min_return": min(ev["returns"]), "episodes": ev["episodes"],
                     "real_env_steps": ev["real_env_steps"], "dream_mean_return": ev["dream_mean_return"],
                     "pipeline_seconds": r["total_seconds"], "stage_seconds": r["times"],
                     "eval_json": str(root / "checkpoints" / cfg.env / "eval.json"),
                     **{k: ev[k] for k in ("success_rate", "shot_down_rate", "fuel_out_rate", "references") if k in ev},
                     "rounds": [{k: e.get(k) for k in ("mean_return", "success_rate", "real_env_steps")} for e in r["rounds"]]})
    out = cfg.runs / cfg.env / "experiment.json"
    if cfg.keep_other_seeds and out.exists():
        old = [r for r in json.loads(out.read_text())["rows"] if r["seed"] not in cfg.seeds]
        presets = {r.get("obs_preset") for r in old + rows}
        if len(presets) > 1:
            raise VmavcError(f"--keep-other-seeds: {out} holds runs of other observation presets ({sorted(map(str, presets))})")
        rows = sorted(old + rows, key=lambda r: r["seed"])
    report = {"env": cfg.env, "machine": f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}",
              "rows": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    rates = "success_rate" in rows[0] if rows else False
    print(f"\n{'seed':>4} {'real mean':>10} {'std':>6} {'min':>6} {'dream':>7} {'real steps':>10} {'minutes':>8}"
          + (f" {'success':>8} {'shot':>6} {'fuel':>6}" if rates else ""))
    for r in rows:
        print(f"{r['seed']:>4} {r['mean_return']:>10.2f} {r['std_return']:>6.2f} {r['min_return']:>6.2f} "
              f"{r['dream_mean_return']:>7.2f} {r['real_env_steps']:>10} {r['pipeline_seconds'] / 60:>8.1f}"
              + (f" {r['success_rate']:>8.2f} {r['shot_down_rate']:>6.2f} {r['fuel_out_rate']:>6.2f}" if rates else ""))
    print(f"report: {out}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
