"""The from-pixels experiment: the whole pipeline once per seed, each seed under its own root
(``RUNS/<env>/seed<k>``: its own data, models and eval.json), then a table of every seed's
real mean return over the evaluation episodes (and the env's outcome rates, e.g. the
penetration mission's success, shot-down and fuel-out rates), with the real env steps and the
wall time -> ``RUNS/<env>/experiment.json``. Any run setting applies to every seed.
    python tools/experiment.py --env cartpole --seeds 0 1 2
    python tools/experiment.py --env penetration --seeds 0 1 2
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.envs import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, require_writable
from vmavc.run import Run
from vmavc.seeding import check_seed
from vmavc.version import machine


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    seeds: tuple[int, ...] = (0, 1, 2)
    """one whole pipeline per seed (--seed is not used)"""
    runs: Path = Path("runs")
    """parent folder of the per-seed roots"""
    keep_other_seeds: bool = False
    """keep experiment.json's rows of seeds not run now (one experiment run in several calls)"""


def row(seed: int, root: Path, result: dict, outcome_keys) -> dict:
    ev = result["eval"]
    run = Run.of(root, ev["env"])
    probe = json.loads(run.probe().read_text()) if run.probe().exists() else {}
    return {"seed": seed, "obs_preset": result["obs_preset"], "mean_return": ev["mean_return"],
            "std_return": ev["std_return"], "min_return": min(ev["returns"]), "episodes": ev["episodes"],
            "real_env_steps": ev["real_env_steps"], "dream_mean_return": ev["dream_mean_return"],
            "pipeline_seconds": result["total_seconds"], "stage_seconds": result["times"],
            "eval_json": str(run.eval_json()), "split": ev.get("split"),
            "probe_r2": {k: probe["r2"][k] for k in probe.get("position_like", []) if k in probe.get("r2", {})},
            "probe_r2_mlp": {k: probe["r2_mlp"][k] for k in probe.get("position_like", []) if k in probe.get("r2_mlp", {})},
            **{k: ev[k] for k in (*outcome_keys, *(f"{k}_ci95" for k in outcome_keys), "references", "calibration")
               if k in ev},
            "rounds": [{k: e.get(k) for k in ("mean_return", *outcome_keys, "real_env_steps")} for e in result["rounds"]]}


def merge(old_rows: list[dict], new_rows: list[dict], out: Path) -> list[dict]:
    """``new_rows`` plus the rows of ``old_rows`` whose seed was not run now, by seed; the
    runs must share one observation preset."""
    new_seeds = {r["seed"] for r in new_rows}
    rows = [r for r in old_rows if r["seed"] not in new_seeds] + list(new_rows)
    presets = {r.get("obs_preset") for r in rows}
    if len(presets) > 1:
        raise VmavcError(f"--keep-other-seeds: {out} holds runs of other observation presets ({sorted(map(str, presets))})")
    return sorted(rows, key=lambda r: r["seed"])


def main(cfg: Config) -> dict:
    if not cfg.seeds:
        raise VmavcError("--seeds needs at least one seed")
    for s in cfg.seeds:
        check_seed(s, "--seeds")
    keys = tuple(get_spec(cfg.env).outcomes)
    out = cfg.runs / cfg.env / "experiment.json"
    require_writable(out.parent, "--runs")
    old = json.loads(out.read_text())["rows"] if cfg.keep_other_seeds and out.exists() else []
    rows, report = [], {}
    for seed in cfg.seeds:
        root = Run.of_seed(cfg.runs / cfg.env, seed, cfg.env).root
        run_cfg = dataclasses.replace(cfg, root=root, seed=seed)
        rows.append(row(seed, root, pipeline.main(run_cfg), keys))
        # written after every seed: a killed experiment keeps the seeds it finished
        report = {"env": cfg.env, "preset": cfg.preset,
                  "machine": machine(),
                  "rows": merge(old, rows, out) if old else rows}
        atomic_write_json(out, report)
    rows = report["rows"]
    print(f"\n{'seed':>4} {'real mean':>10} {'std':>6} {'min':>6} {'dream':>7} {'real steps':>10} {'minutes':>8}"
          + "".join(f" {k.removesuffix('_rate'):>9}" for k in keys))
    for r in rows:
        print(f"{r['seed']:>4} {r['mean_return']:>10.2f} {r['std_return']:>6.2f} {r['min_return']:>6.2f} "
              f"{r['dream_mean_return']:>7.2f} {str(r['real_env_steps']):>10} {r['pipeline_seconds'] / 60:>8.1f}"
              + "".join(f" {r[k]:>9.3f}" for k in keys if k in r)
              + "".join(" {} [{:.3f}, {:.3f}]".format(k.removesuffix("_rate"), *r[f"{k}_ci95"]) for k in keys[:1]
                        if f"{k}_ci95" in r))
    print(f"report: {out}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
