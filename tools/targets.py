"""The default preset's targets, each figure printed beside its target: per env the real-step
budget of every seed, the result per seed and over seeds (95% stratified-bootstrap interval),
and, given the paper preset's experiment on the same machine, the wall time against it.
Reads ``tools/experiment.py``'s ``experiment.json`` files (several: their seeds together).
    python tools/targets.py --env cartpole --experiments runs/default/cartpole/experiment.json \\
        --baseline runs/paper/cartpole/experiment.json
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.envs import get_spec
from vmavc.errors import VmavcError

TARGETS = {
    # env: (real env steps per seed at most, the mean at least, every seed at least)
    "cartpole": (10_000, None, 195.0),
    "acrobot": (15_000, -90.0, -100.0),
    "mountaincar": (20_000, -110.0, -115.0),
    "penetration": (33_000, 0.934, None),
}
"""the sample-efficiency issue's default budgets and results (the penetration mission: success rate)"""
WALL_TIME = 0.5
"""the default's wall time at most this share of the paper preset's, on the same machine"""


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    experiments: tuple[Path, ...] = ()
    """the default preset's experiment.json files (their seeds taken together)"""
    baseline: Path | None = None
    """the paper preset's experiment.json on the same machine (for the wall time)"""


def _rows(paths) -> list[dict]:
    rows = {}
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise VmavcError(f"no such experiment file: {p}")
        for r in json.loads(p.read_text())["rows"]:
            if r["seed"] in rows:
                raise VmavcError(f"seed {r['seed']} is in two experiment files")
            rows[r["seed"]] = r
    return [rows[s] for s in sorted(rows)]


def _line(what: str, figure: str, ok: bool | None) -> str:
    return f"{what:<58} {figure:<34} {'met' if ok else 'MISSED' if ok is not None else ''}"


def main(cfg: Config) -> list[str]:
    from vmavc.lab.compare import interval_estimates

    if cfg.env not in TARGETS:
        raise VmavcError(f"no targets for env {cfg.env!r}; known: {', '.join(TARGETS)}")
    if not cfg.experiments:
        raise VmavcError("give the default's experiment.json files: --experiments FILE ...")
    spec, (budget, mean_bar, each_bar) = get_spec(cfg.env), TARGETS[cfg.env]
    key = spec.solved[0] if spec.solved else "mean_return"
    rows = _rows(cfg.experiments)
    steps = [r["real_env_steps"] for r in rows]
    scores = [r[key] for r in rows]
    a = interval_estimates({"default": scores})["default"]
    lines = [f"{spec.gym_id}, the default preset, seeds {[r['seed'] for r in rows]} ({key}, held out):",
             _line(f"real env steps per seed <= {budget:,}", f"{min(steps):,}-{max(steps):,}", max(steps) <= budget)]
    if mean_bar is not None:
        lines.append(_line(f"mean {key} >= {mean_bar}", f"{a['mean']:.3f} [{a['mean_ci'][0]:.3f}, {a['mean_ci'][1]:.3f}]",
                           a["mean"] >= mean_bar))
    if each_bar is not None:
        lines.append(_line(f"every seed's {key} >= {each_bar}", ", ".join(f"{s:.1f}" for s in scores),
                           min(scores) >= each_bar))
    if len(rows) < 5:
        lines.append(_line("seeds >= 5", str(len(rows)), False))
    if cfg.baseline is not None:
        base = _rows([cfg.baseline])
        t, tb = float(np.mean([r["pipeline_seconds"] for r in rows])), float(np.mean([r["pipeline_seconds"] for r in base]))
        lines.append(_line(f"wall time <= {WALL_TIME} x the paper preset's (same machine)",
                           f"{t:.0f} s / {tb:.0f} s = {t / tb:.2f}x", t / tb <= WALL_TIME))
        stages = {k: float(np.mean([r["stage_seconds"].get(k, 0.0) for r in rows])) for k in rows[0]["stage_seconds"]}
        base_stages = {k: float(np.mean([r["stage_seconds"].get(k, 0.0) for r in base])) for k in base[0]["stage_seconds"]}
        lines.append("where the time goes (mean s, default / paper): " + ", ".join(
            f"{k} {stages.get(k, 0):.0f}/{base_stages.get(k, 0):.0f}" for k in dict.fromkeys([*stages, *base_stages])))
    print("\n".join(lines))
    return lines


if __name__ == "__main__":
    run_stage(main, Config)
