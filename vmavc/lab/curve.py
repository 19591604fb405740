"""Real return against real env steps: every row of the comparison at several real-step budgets,
each point the mean over seeds with its 95% stratified-bootstrap interval, every point flown on
the same held-out episodes of its seeds.

A point comes from a comparison (``comparison.json``: every method it ran, at the real env steps
behind each), from an experiment (``experiment.json``: the pipeline's own agent, VMAV-C, on
each seed) or from a row's cells run apart (``{"method", "cells"}``: DreamerV3 at a budget);
:func:`build` gathers the points of several such files into one curve per env
(``curve.json``), :func:`figure` draws it (log x) and :func:`table` writes it as a table. The
curve's runs (:mod:`tools.curve`) are comparisons at each budget of ``--budgets``; a committed
Table 1 or 2 cell at a budget counts as a point (``--points``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError

FLOORS = ("random", "scripted")
"""rows that spend no real steps learning: drawn as lines, not points"""
SERIES = {"sb3_ppo_10x": "sb3_ppo", "sb3_dqn_10x": "sb3_dqn"}
"""rows that are another row at another budget: points of that row's line"""
ROWS = ("vmavc", "sb3_ppo", "sb3_dqn", "sb3_ddqn", "dreamerv3")
"""the curve's rows: VMAV-C, the model-free rows from pixels and DreamerV3 (the rows in the same
dream are the comparison's)"""


def labels() -> dict[str, str]:
    """The comparison's row labels without their budget (a line's points are at several)."""
    from vmavc.lab.methods import Labels

    return {m: label.replace(", same real steps", "") for m, label in Labels().items()}


def order() -> list[str]:
    """The comparison's rows in their order (a row's colour is the same in every figure)."""
    from vmavc.lab.methods import REGISTRY

    return list(REGISTRY)


def score_key(env: str) -> str:
    """The figure a point reports: the env's solved key (mean return; the penetration mission's success rate)."""
    spec = get_spec(env)
    return spec.solved[0] if spec.solved else "mean_return"


def _point(method: str, scores: list[float], steps: list[int | None], seeds: list[int], source: str,
           interval: dict | None = None) -> dict:
    from vmavc.lab.compare import interval_estimates

    known = [int(s) for s in steps if s]
    if not known:
        raise VmavcError(f"{source}: {method} records no real env steps")
    a = interval or interval_estimates({method: scores})[method]
    return {"method": method, "steps": float(np.mean(known)), "steps_range": [min(known), max(known)],
            "mean": a["mean"], "mean_ci": a["mean_ci"], "per_seed": [float(x) for x in scores], "seeds": list(seeds),
            "source": source}


def points_of_comparison(c: dict, source: str) -> list[dict]:
    """One point per method of a comparison that spent real steps (the floors aside)."""
    key = score_key(c["env"])
    agg, cost = c["aggregate"].get(key, {}), c.get("cost", {})
    out = []
    for m, a in agg.items():
        if m in FLOORS or not any(cost.get(m, {}).get("real_env_steps", [])):
            continue
        out.append(_point(SERIES.get(m, m), a["per_seed"], cost[m]["real_env_steps"], cost[m].get("seeds", []), source, a))
    return out


def points_of_experiment(e: dict, source: str) -> list[dict]:
    """VMAV-C's point of an experiment (``tools/experiment.py``: the pipeline's agent on each seed)."""
    key, rows = score_key(e["env"]), e["rows"]
    missing = [r["seed"] for r in rows if key not in r]
    if missing:
        raise VmavcError(f"{source}: seeds {missing} have no {key}")
    return [_point("vmavc", [r[key] for r in rows], [r["real_env_steps"] for r in rows], [r["seed"] for r in rows],
                   source)]


def points_of_cells(c: dict, source: str) -> list[dict]:
    """The point of a row's cells run outside a comparison (``{"env", "method", "cells": [{"seed",
    "real_env_steps", <score key>}, ...]}``, e.g. DreamerV3's at a budget of its own)."""
    key, cells = score_key(c["env"]), c["cells"]
    missing = [x.get("seed") for x in cells if key not in x]
    if missing:
        raise VmavcError(f"{source}: seeds {missing} have no {key}")
    return [_point(c["method"], [x[key] for x in cells], [x["real_env_steps"] for x in cells], [x["seed"] for x in cells],
                   source)]


def build(sources: list[Path], env: str, *, rows: tuple[str, ...] = ROWS, relative_to: Path | None = None) -> dict:
    """The curve of ``env`` from comparison and experiment files: per method of ``rows`` its
    points by real steps; the floors (random, scripted) from the comparisons that ran them."""
    points: dict[str, list[dict]] = {}
    floors: dict[str, dict] = {}
    if not sources:
        raise VmavcError("a curve needs at least one comparison.json or experiment.json")
    for path in sources:
        path = Path(path)
        if not path.exists():
            raise VmavcError(f"no such results file: {path}")
        data = json.loads(path.read_text())
        if data.get("env") != env:
            raise VmavcError(f"{path} is of env {data.get('env')!r}, not {env!r}")
        name = str(path.relative_to(relative_to)) if relative_to and path.is_relative_to(relative_to) else str(path)
        if "aggregate" in data:
            new = points_of_comparison(data, name)
            for m in FLOORS:
                a = data["aggregate"].get(score_key(env), {}).get(m)
                if a and m not in floors:
                    floors[m] = {"mean": a["mean"], "mean_ci": a["mean_ci"], "source": name}
        elif "rows" in data:
            new = points_of_experiment(data, name)
        elif "cells" in data:
            new = points_of_cells(data, name)
        else:
            raise VmavcError(f"{path} is neither a comparison, an experiment nor a row's cells")
        for p in new:
            if p["method"] in rows:
                points.setdefault(p["method"], []).append(p)
    for m in points:
        points[m].sort(key=lambda p: p["steps"])
    return {"env": env, "key": score_key(env), "points": points, "floors": floors}


def figure(curve: dict, path: Path, title: str, labels: dict[str, str] | None = None,
           order: list[str] | None = None) -> Path:
    """Each method's points joined by a line, x the real env steps (log), y the score with its
    95% interval; the floors as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, order = labels or {}, order or sorted(curve["points"])
    scale = 100.0 if curve["key"].endswith("_rate") else 1.0
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for m, pts in curve["points"].items():
        colour = f"C{order.index(m) % 10}" if m in order else None  # a method's colour the same in every env
        x = [p["steps"] for p in pts]
        y = np.array([p["mean"] for p in pts]) * scale
        lo = y - np.array([p["mean_ci"][0] for p in pts]) * scale
        hi = np.array([p["mean_ci"][1] for p in pts]) * scale - y
        seeds = "/".join(str(len(p["per_seed"])) for p in pts)
        ax.errorbar(x, y, yerr=[lo, hi], fmt="o-", color=colour, capsize=4, alpha=0.85,
                    label=f"{labels.get(m, m)} ({seeds} seeds)")
    for m, style in (("random", ":"), ("scripted", "-.")):
        if m in curve["floors"]:
            ax.axhline(curve["floors"][m]["mean"] * scale, color="grey", ls=style, label=labels.get(m, m))
    ax.set_xscale("log")
    ax.set_xlabel("real env steps (mean over seeds)")
    ax.set_ylabel(curve["key"].replace("_", " ") + (" (%)" if scale != 1 else ""))
    ax.grid(alpha=0.3, which="both")
    return save_with_legend(fig, ax, path, title)


def save_with_legend(fig, ax, path: Path, title: str) -> Path:
    """A figure of real return against real env steps finished and written atomically: its title,
    the legend to the right of the axes, PNG at 110 dpi."""
    import matplotlib.pyplot as plt

    from vmavc.io import atomic_path

    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def steps_text(point: dict) -> str:
    """A point's real env steps per seed as printed: ``7,352-8,027``, or ``15,000`` where every seed's are one."""
    lo, hi = point["steps_range"]
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


def table(curve: dict, labels: dict[str, str] | None = None) -> list[str]:
    """The curve as markdown lines: one row per method and point."""
    labels = labels or {}
    scale = 100.0 if curve["key"].endswith("_rate") else 1.0
    unit = "%" if scale != 1 else ""
    lines = [f"| method | real env steps (per seed) | {curve['key'].replace('_', ' ')} [95% interval] | per seed | from |",
             "|---|---|---|---|---|"]
    for m, pts in curve["points"].items():
        for p in pts:
            steps = steps_text(p)
            per = ", ".join(f"{x * scale:.1f}" for x in p["per_seed"])
            lines.append(f"| {labels.get(m, m)} | {steps} | {p['mean'] * scale:.1f}{unit} "
                         f"[{p['mean_ci'][0] * scale:.1f}, {p['mean_ci'][1] * scale:.1f}] | {per} | `{p['source']}` |")
    return lines
