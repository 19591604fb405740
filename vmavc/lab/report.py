"""The report: the paper's tables from every env's comparison (``RUNS/<env>/comparison.json``,
written by ``tools/compare.py``) -> ``RUNS/report.md`` and the page ``RUNS/report.html``
(:mod:`vmavc.views.viewer`).

Table 1 (the envs without outcomes: the real return, mean and IQM with 95% stratified-bootstrap
intervals over seeds, per method and env; then again at each env's default budget of real env
steps, from the envs' curves, DreamerV3's cells among them) and Table 2 (each env with outcomes,
e.g. success, shot-down and fuel-out rates), each cell with its seeds; per env what each method spent (real env
steps, dream steps, training time), Fig. 7 (AVF against MLP critic: real and dream return and
value loss over training, drawn beside the report as ``img/critics_<env>.png``), the attention
weights, the real-against-dream filmstrip, real return against real env steps and the temperature
sweep where the env's results have them; DreamerV3's cells one by one (config, replay ratio, real
steps, time and machine); last, both tables again by seed (every seed named, ``-`` where a seed
has no cell). ``tools/report.py`` is its command line::

    python tools/report.py --runs runs
    python tools/report.py --runs docs/results --out docs/report.md   # the committed report (make report)

The report writes only the report, its figures and the page: no other document.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmavc.envs import env_names, get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_text
from vmavc.lab.compare import METHODS


@dataclass(frozen=True)
class Config:
    runs: Path = Path("runs")
    """folder holding <env>/comparison.json"""
    out: Path | None = None
    """the report's markdown file (default RUNS/report.md); its figures go to img/ beside it"""


def _seeds(n: int) -> str:
    return f"{n} seed" + ("s" if n != 1 else "")


def cell(a: dict | None, scale: float = 1.0, digits: int = 1, threshold: float | None = None) -> str:
    """An aggregate's mean [95% CI], IQM and every seed's value; a value under ``threshold`` (the
    env's solved bar, :func:`_threshold`) never printed as reaching it (:func:`_number`)."""
    if a is None:
        return "-"
    f = lambda x: _number(x * scale, threshold, digits)  # noqa: E731
    return (f"{f(a['mean'])} [{f(a['mean_ci'][0])}, {f(a['mean_ci'][1])}]<br>IQM {f(a['iqm'])}; "
            f"{_seeds(a['seeds'])}: " + " / ".join(f(x) for x in a["per_seed"]))


def comparisons(runs: Path) -> dict[str, dict]:
    """Every env's ``comparison.json`` under ``runs``, by env; an error where there is none."""
    found = {e: json.loads((runs / e / "comparison.json").read_text()) for e in env_names()
             if (runs / e / "comparison.json").exists()}
    if not found:
        raise VmavcError(f"no <env>/comparison.json under {runs}: run `make compare ENV=...` first")
    return found


def _mean(xs) -> str:
    xs = [x for x in xs if x is not None]
    return f"{np.mean(xs):,.0f}" if xs else "-"


def note(c: dict) -> list[str]:
    """The comparison's note on where its results come from (``tools/compare.py --note``), if any."""
    return [f"Note: {c['note']}", ""] if c.get("note") else []


def cost_table(c: dict) -> list[str]:
    """What each method spent, mean over its seeds (``comparison.json``'s ``cost``)."""
    if not c.get("cost"):
        return []
    lines = [f"What each method spent, mean per seed ({c.get('machine', 'machine not recorded')}; a model-based row's "
             "real steps are its world model's data; VMAV-C's dream steps and time are its last PPO run's, where the "
             "pipeline ran rounds the earlier rounds' runs come on top; training time as measured, beside other runs "
             "where several ran at once):", "", "| method | real env steps | dream steps | training (s) |", "|---|---|---|---|"]
    for m, v in c["cost"].items():
        lines.append(f"| {METHODS[m]} | {_mean(v['real_env_steps'])} | {_mean(v['dream_steps'])} | {_mean(v['seconds'])} |")
    return lines + [""]


def figures(runs: Path, env: str, c: dict, out_dir: Path) -> list[str]:
    """Fig. 7 of ``env`` drawn from its comparison's curves, and the first seed's attention
    weights (Fig. 8) and real-against-dream filmstrip (Figs. 13-15) where ``RUNS/<env>/`` has
    them, into ``out_dir/img``, as report lines."""
    from vmavc.lab.compare import critic_figure

    img, lines, gym_id = out_dir / "img", [], get_spec(env).gym_id
    img.mkdir(parents=True, exist_ok=True)
    curves, rerun = c.get("critic_curves", {}), ""
    if (runs / env / "fig7.json").exists():  # a comparison of the two PPO rows alone, rerun for Fig. 7
        other = json.loads((runs / env / "fig7.json").read_text())
        curves, agg = other.get("critic_curves", {}), other["aggregate"]["mean_return"]
        rerun = (" from a rerun of the two PPO rows on the same world models (`fig7.json`; their final real returns "
                 + ", ".join(f"{METHODS[m]} {agg[m]['mean']:.1f} [{agg[m]['mean_ci'][0]:.1f}, {agg[m]['mean_ci'][1]:.1f}]: "
                             + " / ".join(f"{x:.1f}" for x in agg[m]["per_seed"]) for m in ("vmavc", "vmavc_mlp") if m in agg)
                 + ")")
    if curves.get("avf") and curves.get("mlp"):
        critic_figure(curves, img / f"critics_{env}.png", f"{gym_id}: PPO in the dream, AVF vs MLP critic")
        n = {k: len(v) for k, v in curves.get("real", {}).items()}
        lines += [f"Fig. 7: AVF against MLP critic over PPO training ({len(curves['avf'])} and {len(curves['mlp'])} seeds"
                  + (f"; the real return on the first {_curve_episodes(curves)} episodes of each seed's range, "
                     f"{n.get('avf', 0)} and {n.get('mlp', 0)} seeds" if any(n.values())
                     else "; the real return over training not measured") + ")" + rerun + ":", "",
                  f"![Fig. 7, {gym_id}](img/critics_{env}.png)", ""]
    for name, caption in (("attention.png", "Fig. 8: the AVF's attention weights along a real episode"),
                          ("dream_compare.png", "Figs. 13-15: real frames beside the dream's")):
        if (runs / env / name).exists():
            dst = img / f"{env}_{name}"
            if (runs / env / name).resolve() != dst.resolve():
                shutil.copyfile(runs / env / name, dst)
            lines += [f"{caption} ({gym_id}, seed {c.get('figures', {}).get(name, '?')}):", "", f"![{caption}](img/{dst.name})", ""]
    if (runs / env / "curve.json").exists():  # the curve of every row at several budgets (tools/curve.py)
        from vmavc.lab import curve

        cv = json.loads((runs / env / "curve.json").read_text())
        curve.figure(cv, img / f"{env}_curve.png", f"{gym_id}: real return against real env steps", curve.labels(),
                     curve.order())
        lines += ["Real return against real env steps (`curve.json`, `tools/curve.py`): each row's mean over seeds with "
                  "its 95% stratified-bootstrap interval at each budget measured, every point on its seeds' held-out "
                  "episodes; the random floor as a line:", "", f"![the curve, {gym_id}](img/{env}_curve.png)", "",
                  *curve.table(cv, curve.labels()), ""]
    elif efficiency_figure(c, img / f"{env}_efficiency.png", f"{gym_id}: real return against real env steps"):
        lines += ["Sample efficiency: each method's real return (mean over seeds, 95% CI) against the real env steps "
                  "behind it (a model-based row: its world model's data; a model-free row: its own, with the returns of "
                  "its training episodes as it learnt, exploration included, where recorded); the random floor and the "
                  "scripted ceiling as lines:", "", f"![real return against real env steps, {gym_id}](img/{env}_efficiency.png)", ""]
    return lines + sweep(runs, env, out_dir)


def efficiency_figure(c: dict, path: Path, title: str) -> Path | None:
    """Real return against real env steps per method, from a comparison's aggregate and cost
    (and the model-free rows' learning curves, mean over the seeds that recorded one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmavc.lab.curve import save_with_legend

    agg, cost = c["aggregate"]["mean_return"], c.get("cost", {})
    points = {m: a for m, a in agg.items() if m not in ("random", "scripted") and any(cost.get(m, {}).get("real_env_steps", []))}
    if not points:
        return None
    fig, ax = plt.subplots(figsize=(10, 4.2))
    xs = []
    for i, (m, a) in enumerate(points.items()):
        colour = f"C{list(METHODS).index(m)}"  # a method's colour the same in every env
        x = float(np.mean([v for v in cost[m]["real_env_steps"] if v]))
        xs.append(x)
        ax.errorbar([x], [a["mean"]], yerr=[[a["mean"] - a["mean_ci"][0]], [a["mean_ci"][1] - a["mean"]]],
                    fmt="osD^vP*X"[i % 8], ms=8 - 0.5 * i, color=colour, capsize=4, alpha=0.85,
                    label=f"{METHODS[m]} ({_seeds(a['seeds'])})")
        curves = [r[m]["train"]["learning_curve"] for r in c.get("per_seed", [])
                  if m in r and r[m].get("train", {}).get("learning_curve")]
        if curves:
            steps = curves[0]["env_steps"]
            y = np.array([[np.nan if v is None else v for v in k["mean_return"]] for k in curves], np.float64)
            keep = ~np.isnan(y).all(0)
            ax.plot(np.asarray(steps)[keep], np.nanmean(y[:, keep], 0), "--", color=colour, alpha=0.7,
                    label=f"  its training episodes ({_seeds(len(curves))})")
    for m, style in (("random", ":"), ("scripted", "-.")):
        if m in agg:
            ax.axhline(agg[m]["mean"], color="grey", ls=style, label=METHODS[m])
    ax.set_xscale("log")
    ax.set_xlim(min(xs) / 10, max(xs) * 10)
    ax.set_xlabel("real env steps")
    ax.set_ylabel("real return")
    ax.grid(alpha=0.3)
    return save_with_legend(fig, ax, path, title)


def sweep(runs: Path, env: str, out_dir: Path) -> list[str]:
    """The temperature sweep of ``env`` (``RUNS/<env>/temperature.json``, :mod:`tools.temperature`)
    as a table and a figure drawn from it, where there is one."""
    from vmavc.lab import temperature

    f = runs / env / "temperature.json"
    if not f.exists():
        return []
    t, gym_id = json.loads(f.read_text()), get_spec(env).gym_id
    temperature.figure(t["aggregate"], out_dir / "img" / f"{env}_temperature.png",
                       f"{gym_id}: controllers trained at several dream temperatures")
    ev = t["evaluation"]
    return [f"The dream's temperature (World Models' table for Doom; {gym_id}, {len(t['seeds'])} seeds): one PPO "
            f"controller (AVF critic, {t['ppo_total_steps']:,} dream steps) trained per tau in each seed's dream, scored "
            f"over {ev['dream_episodes']} dream episodes at its tau and over {ev['episodes']} {ev['name']} episodes "
            f"({ev[ev['name']]}) in the real env; mean over seeds [95% stratified-bootstrap CI]:", "",
            temperature.table(t["aggregate"], 2 if get_spec(env).outcomes else 1), "",
            f"![the dream's temperature, {gym_id}](img/{env}_temperature.png)", ""]


def _curve_episodes(curves: dict) -> str:
    n = {r.get("episodes") for runs in curves.get("real", {}).values() for r in runs}
    return "/".join(str(x) for x in sorted(x for x in n if x is not None)) or "?"


def best(agg: dict, key: str, higher: bool) -> str | None:
    """The method with the best mean of ``key`` (ties: none marked)."""
    means = {m: a["mean"] for m, a in agg.get(key, {}).items() if m not in ("random", "scripted")}
    if not means:
        return None
    top = max(means.values()) if higher else min(means.values())
    winners = [m for m, v in means.items() if abs(v - top) < 1e-9]
    return winners[0] if len(winners) == 1 else None


def marked(text: str, is_best: bool) -> str:
    return f"**{text}**" if is_best else text


def default_budget(env: str) -> int | None:
    """The real env steps of ``env``'s default preset (its resolved config's ``data.steps``), or
    None where the default's budget is not in steps."""
    from vmavc.config import resolve

    return resolve(env).data.steps


def at_budget(curve: dict, budget: int) -> dict[str, dict]:
    """Each row's point of ``curve`` with the most real env steps within ``budget`` (every seed's
    steps at most the budget), by method; a row with no such point is left out."""
    out = {}
    for m, pts in curve["points"].items():
        within = [p for p in pts if p["steps_range"][1] <= budget]
        if within:
            out[m] = max(within, key=lambda p: p["steps"])
    return out


def default_budget_table(runs: Path, envs: list[str]) -> list[str]:
    """Table 1 at each env's default budget: every row of the env's curve (``RUNS/<env>/curve.json``,
    :mod:`tools.curve`) at its point with the most real env steps within the default preset's
    budget, DreamerV3's cells among them, with its seeds and steps; the random floor last. Envs
    without a curve or a default budget in steps are left out, and the table where none is left."""
    from vmavc.lab import curve as curves

    cols = [(e, b, json.loads((runs / e / "curve.json").read_text())) for e in envs
            if (b := default_budget(e)) and (runs / e / "curve.json").exists()]
    if not cols:
        return []
    points = {e: at_budget(cv, b) for e, b, cv in cols}
    labels = curves.labels()
    methods = [m for m in curves.order() if any(m in points[e] for e, _, _ in cols)]
    top = {e: best({"score": {m: {"mean": p["mean"]} for m, p in points[e].items()}}, "score", True) for e, _, _ in cols}
    lines = ["## Table 1 at the default budget", "",
             "Each row at the default preset's budget of real env steps (`make pipeline`'s): its point of the env's "
             "curve (`curve.json`) with the most real env steps within the budget, every seed on its own held-out "
             "episodes; mean [95% stratified-bootstrap CI], then the seeds and the real env steps per seed "
             "(`-`: not measured within the budget).", "",
             "| method | " + " | ".join(f"{get_spec(e).gym_id} (<= {b:,} steps)" for e, b, _ in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for m in methods:
        row = []
        for e, _, _ in cols:
            p, t = points[e].get(m), _threshold(e)
            if p is None:
                row.append("-")
                continue
            f = lambda x, t=t: _number(x, t)  # noqa: E731
            row.append(marked(f"{f(p['mean'])} [{f(p['mean_ci'][0])}, {f(p['mean_ci'][1])}]", top[e] == m)
                       + f"; {_seeds(len(p['per_seed']))}, {curves.steps_text(p)} steps")
        lines.append(f"| {labels.get(m, m)} | " + " | ".join(row) + " |")
    floor = [cv["floors"].get("random") for _, _, cv in cols]
    if any(floor):
        lines.append(f"| {METHODS['random']} | " + " | ".join(
            f"{a['mean']:.1f} [{a['mean_ci'][0]:.1f}, {a['mean_ci'][1]:.1f}]" if a else "-" for a in floor) + " |")
    return lines + ["", "The best trained row's mean per column in bold (none where tied).", ""]


DREAMER_CELLS = "dreamerv3_cells.json"
"""an env's DreamerV3 cells under the runs (``python -m vmavc.lab.dreamer cell``)"""


def dreamer_cells(runs: Path) -> list[str]:
    """Every DreamerV3 cell under ``runs`` (``RUNS/<env>/dreamerv3_cells.json``): its config (sheeprl's
    published one and the settings changed from it), then per cell the real env steps, the replay
    ratio, the gradient steps, the training time and the machine that measured it, and the result
    on the seed's held-out episodes; nothing where there is no cell."""
    from vmavc.lab import curve as curves

    files = [(e, json.loads(f.read_text())) for e in env_names() if (f := runs / e / DREAMER_CELLS).exists()]
    files = [(e, d) for e, d in files if d["cells"]]
    if not files:
        return []
    first = files[0][1]["cells"][0]
    lines = ["## DreamerV3's cells", "",
             f"sheeprl {first['identity']['sheeprl']}'s `exp=dreamer_v3 algo=dreamer_v3_{first['identity']['size']}`, "
             "every published setting kept but these (each cell's `changes` in its cells file gives the reason): "
             + ", ".join(f"`{k}`" for k in first["changes"]) + ". A cell: trained at one thread (`python -m vmavc.lab.dreamer "
             "train`, resumed from sheeprl's checkpoints after a kill), flown greedy on its seed's held-out episodes "
             "through vmavc's real-env loop (`evaluate`), gathered by `cell`; its training time holds on its machine "
             "only.", "",
             "| env | seed | real env steps | replay ratio | gradient steps | training (s) | resumes | machine | result |",
             "|---|---|---|---|---|---|---|---|---|"]
    for e, d in files:
        spec, key = get_spec(e), curves.score_key(e)
        for c in d["cells"]:
            value = c.get(key)
            shown = "-" if value is None else (f"{100 * value:.1f}% {key.removesuffix('_rate')}" if key != "mean_return"
                                               else f"{_number(value, _threshold(e))} return")
            lines.append(f"| {spec.gym_id} | {c['seed']} | {c['real_env_steps']:,} | {c['identity']['replay_ratio']:g} | "
                         f"{c['gradient_steps']:,} | {c['train_seconds']:,.0f} | {c['resumes']} | {c['machine']} | "
                         f"{shown} ({c['episodes']} episodes) |")
    return lines + [""]


def build(runs: Path, found: dict[str, dict] | None = None, out_dir: Path | None = None) -> str:
    found = found or comparisons(runs)
    lines = ["# Results: VMAV-C against the comparison methods", "",
             "Real return over the held-out evaluation episodes of each seed (each seed's world model shared by the "
             "model-based rows); mean over seeds [95% stratified-bootstrap CI], the interquartile mean (IQM) and every "
             "seed's value. Written by `tools/report.py` from `tools/compare.py`'s output.", ""]
    classic = [e for e in found if not get_spec(e).outcomes]
    if classic:
        methods = [m for m in METHODS if any(m in found[e]["aggregate"]["mean_return"] for e in classic)]
        lines += ["## Table 1: classic control", "",
                  "| method | " + " | ".join(get_spec(e).gym_id for e in classic) + " |",
                  "|---|" + "---|" * len(classic)]
        top = {e: best(found[e]["aggregate"], "mean_return", True) for e in classic}
        bar = {e: _threshold(e) for e in classic}
        for m in methods:
            cells = (cell(found[e]["aggregate"]["mean_return"].get(m), threshold=bar[e]) for e in classic)
            lines.append(f"| {METHODS[m]} | " + " | ".join(marked(c, top[e] == m) for c, e in zip(cells, classic)) + " |")
        lines += ["", "Evaluation episodes: " + "; ".join(
            f"{get_spec(e).gym_id} {found[e]['evaluation']['episodes']} per seed, {found[e]['evaluation']['name']} range "
            f"({found[e]['evaluation'][found[e]['evaluation']['name']]})" for e in classic), ""]
        lines += ["The best trained row's mean per column in bold (none where tied).", ""]
        lines += default_budget_table(runs, classic)
        for e in classic:
            lines += [f"### {get_spec(e).gym_id}", "", *note(found[e]), *cost_table(found[e]),
                      *figures(runs, e, found[e], out_dir or runs)]
    for e in (e for e in found if get_spec(e).outcomes):
        spec, agg = get_spec(e), found[e]["aggregate"]
        keys = [k for k in ("mean_return", *spec.outcomes) if k in agg]
        methods = [m for m in METHODS if m in agg["mean_return"]]
        lines += [f"## Table 2: {spec.gym_id}", "", "| method | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
        aimed = next(iter(spec.outcomes))  # the first outcome is the one aimed at, the others are failures
        top = {k: best(agg, k, k in ("mean_return", aimed)) for k in keys}
        for m in methods:
            lines.append(f"| {METHODS[m]} | " + " | ".join(marked(
                cell(agg[k].get(m), 100.0 if k != "mean_return" else 1.0, 1 if k != "mean_return" else 2), top[k] == m)
                for k in keys) + " |")
        ev = found[e]["evaluation"]
        lines += ["", f"Rates in %; the best trained row per column in bold ({aimed} and the return: highest; the "
                  f"failures: lowest). Evaluation episodes: {ev['episodes']} per seed, {ev['name']} range ({ev[ev['name']]}).",
                  "", *note(found[e]), *cost_table(found[e]), *figures(runs, e, found[e], out_dir or runs)]
    return "\n".join(lines + dreamer_cells(runs) + by_seed(found))


# The tables by seed: one line per method, its seeds in one cell (Table 1) or a column (Table 2)


def _seed_list(seeds: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``"1-3, 5"``."""
    runs, out = [], []
    for s in sorted(seeds):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    for a, b in runs:
        out.append(str(a) if a == b else f"{a}, {b}" if b == a + 1 else f"{a}-{b}")
    return ", ".join(out)


def _number(x: float, threshold: float | None, digits: int = 1) -> str:
    """``x`` to ``digits`` decimals, with more where fewer would print a value under the env's
    ``threshold`` (the env's solved bar) as reaching it (194.98, not 195.0)."""
    d = digits
    while threshold is not None and x < threshold and round(x, d) >= threshold and d < 6:
        d += 1
    return f"{x:.{d}f}"


def _per_seed(c: dict, m: str, key: str) -> dict[int, float]:
    """Method ``m``'s value of ``key`` on each seed that measured it, from ``c``'s per-seed rows."""
    return {r["seed"]: r[m][key] for r in c["per_seed"] if m in r and r[m].get(key) is not None}


def _every_seed(values: list[str]) -> str:
    """A row's printed values by seed: ``"200.0 on every seed"`` where two or more are one value."""
    return f"{values[0]} on every seed" if len(values) > 1 and len(set(values)) == 1 else " / ".join(values)


def _threshold(env: str) -> float | None:
    """The env's solved bar on the mean return (its spec's ``solved``; gymnasium's
    ``reward_threshold`` for the classic envs), or None where its bar is on another figure."""
    solved = get_spec(env).solved
    return solved[1] if solved is not None and solved[0] == "mean_return" else None


def seed_table1(found: dict[str, dict], classic: list[str]) -> str:
    """The ``classic`` envs' returns: mean [95% CI], IQM and every seed, a method per line."""
    lines = ["| method | " + " | ".join(f"{get_spec(e).gym_id} (seeds {_seed_list(found[e]['seeds'])})" for e in classic) + " |",
             "|---|" + "---|" * len(classic)]
    top = {e: best(found[e]["aggregate"], "mean_return", True) for e in classic}
    bar = {e: _threshold(e) for e in classic}
    for m in (m for m in METHODS if any(m in found[e]["aggregate"]["mean_return"] for e in classic)):
        cells = []
        for e in classic:
            a, t = found[e]["aggregate"]["mean_return"].get(m), bar[e]
            if a is None:
                cells.append("not run")
                continue
            f = lambda x, t=t: _number(x, t)  # noqa: E731
            per = _per_seed(found[e], m, "mean_return")
            values = [f(v) for v in per.values()]
            seeds = _every_seed(values) if len(per) == len(found[e]["seeds"]) else " / ".join(values) + (
                f" (seed {next(iter(per))} only)" if len(per) == 1 else f" ({_seeds(len(per))})")
            cells.append(marked(f"{f(a['mean'])} [{f(a['mean_ci'][0])}, {f(a['mean_ci'][1])}], IQM {f(a['iqm'])}; {seeds}",
                                top[e] == m))
        lines.append(f"| {METHODS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def seed_table2(env: str, c: dict) -> str:
    """An env with outcomes: each rate's mean [95% CI] and its value on every seed (- where a
    seed has no cell), in %, a method per line."""
    spec, agg = get_spec(env), c["aggregate"]
    keys = [k for k in spec.outcomes if k in agg]
    if not keys:
        raise VmavcError(f"{env}'s comparison holds none of its rates {tuple(spec.outcomes)}")
    seeds = [r["seed"] for r in c["per_seed"]]
    aimed = next(iter(spec.outcomes))
    lines = ["| method | " + " | ".join(f"{k.removesuffix('_rate').replace('_', ' ')} [95% CI] | per seed ("
                                        + ", ".join(map(str, seeds)) + ")" for k in keys) + " |",
             "|---|" + "---|---|" * len(keys)]
    top = {k: best(agg, k, k == aimed) for k in keys}
    for m in (m for m in METHODS if m in agg[keys[0]]):
        cells = []
        for k in keys:
            a, per = agg[k][m], _per_seed(c, m, k)
            f = lambda x: f"{100 * x:.1f}"  # noqa: E731
            mean = f"{f(a['mean'])} [{f(a['mean_ci'][0])}, {f(a['mean_ci'][1])}]"
            if len(per) < len(seeds):
                mean += f" (seed{'s' if len(per) > 1 else ''} {', '.join(map(str, per))})"
            values = [f(per[s]) if s in per else "-" for s in seeds]
            cells += [marked(mean, top[k] == m), _every_seed(values)]
        lines.append(f"| {METHODS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_seed(found: dict[str, dict]) -> list[str]:
    """The report's last section: Table 1 (the envs without outcomes) and Table 2 (each env with
    outcomes that holds its rates) again, one line per method, every seed named, as report lines."""
    classic = [e for e in found if not get_spec(e).outcomes]
    rated = [e for e in found if get_spec(e).outcomes and any(k in found[e]["aggregate"] for k in get_spec(e).outcomes)]
    if not classic and not rated:
        return []
    lines = ["## Every seed, by seed", ""]
    if classic:
        lines += ["Table 1 again: mean return [95% CI], IQM; every seed (the seeds of each column in its head; the best "
                  "trained row per column in bold, none where tied):", "", seed_table1(found, classic), ""]
    for e in rated:
        lines += [f"Table 2 again ({get_spec(e).gym_id}): each rate's mean [95% CI] in %, then its value on each seed "
                  "(- where a seed has no cell; the best trained row per column in bold, none where tied):", "",
                  seed_table2(e, found[e]), ""]
    return lines


def main(cfg: Config) -> Path:
    """Write the report (``cfg.out``, default ``RUNS/report.md``) and its figures, print it, and
    write the page ``RUNS/report.html`` where the compared envs' first seeds are trained there."""
    found = comparisons(cfg.runs)
    path = cfg.out or cfg.runs / "report.md"
    out = atomic_write_text(path, build(cfg.runs, found, path.parent))
    print(out.read_text())
    print(f"report: {out}")
    # the page: each compared env's first seed, frame by frame, and these tables (where the runs are here)
    from vmavc.views.viewer import trained_runs, views_of, write_page

    roots = [cfg.runs / env / f"seed{c['seeds'][0]}" for env, c in found.items()]
    if trained_runs(roots):
        page = write_page(views_of(roots), cfg.runs / "report.html", out.read_text(), title="vmavc: results and the dream")
        print(f"report: {page} (open it in a browser)")
    else:
        print(f"report: no trained seed under {cfg.runs} (results only): the page is not written")
    return out
