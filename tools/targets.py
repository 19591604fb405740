"""The targets of a preset's experiment, each figure printed beside its target: per env the
real-step budget of every seed, the result per seed and over seeds (95% stratified-bootstrap
interval), an outcome's rate where one is bounded, and, given the paper preset's experiment on
the same machine, the default's wall time against it. Where the rows carry the dream's
calibration along the agent's routes (an env with a failure outcome), its predicted success
beside the real one and its summed p(failure) against the failures, per seed, with the done
head's own reading beside it. Reads ``tools/experiment.py``'s ``experiment.json`` files
(several: their seeds together, one preset).
    python tools/targets.py --env cartpole --experiments runs/default/cartpole/experiment.json \\
        --baseline runs/paper/cartpole/experiment.json
    python tools/targets.py --env penetration --experiments runs/paper/penetration/experiment.json
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.envs import get_spec
from vmavc.errors import VmavcError


@dataclass(frozen=True)
class Target:
    budget: int | None = None
    """real env steps per seed at most"""
    mean: float | None = None
    """the mean result over seeds at least"""
    each: float | None = None
    """every seed's result at least"""
    rates_at_most: dict[str, float] = field(default_factory=dict)
    """outcome rates whose mean over seeds is at most this"""
    wall_time: float = 0.5
    """the mean pipeline time at most this multiple of the baseline's (``--baseline``, the same machine)"""
    baseline: str = "the paper preset's"
    """what the baseline experiment is"""
    baseline_name: str = "paper"
    """its short name, in the line of where the time goes"""


TARGETS = {
    # the default budgets and results (the penetration mission: success rate), by the experiment's preset
    ("cartpole", "default"): Target(10_000, None, 195.0),
    ("acrobot", "default"): Target(15_000, -90.0, -100.0),
    ("mountaincar", "default"): Target(20_000, -110.0, -115.0),
    ("penetration", "default"): Target(33_000, 0.934, None),
    # the paper's budget on the penetration mission, with the dream's pessimism where members disagree
    ("penetration", "paper"): Target(None, 0.95, 0.92, {"shot_down_rate": 0.03}, 1.3,
                                     "the same preset's without the pessimism", "without"),
}
PREDICTED_WITHIN = 0.03
"""the dream's predicted success within this of the real success rate, on every seed"""
FAILURES_SEEN = 0.9
"""the dream's summed p(failure) along the agent's routes at least this share of the failures, on every seed"""


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    experiments: tuple[Path, ...] = ()
    """the default preset's experiment.json files (their seeds taken together)"""
    baseline: Path | None = None
    """the paper preset's experiment.json on the same machine (for the wall time)"""


def _rows(paths, env: str) -> tuple[str, list[dict]]:
    """The experiments' preset and their rows by seed; each file an experiment of ``env``."""
    rows, presets = {}, set()
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise VmavcError(f"no such experiment file: {p}")
        report = json.loads(p.read_text())
        if report.get("env") != env:
            raise VmavcError(f"{p} is an experiment of {report.get('env')!r}, not of --env {env}")
        presets.add(report.get("preset", "default"))  # an experiment from before the presets: the default
        for r in report["rows"]:
            if r["seed"] in rows:
                raise VmavcError(f"seed {r['seed']} is in two experiment files")
            rows[r["seed"]] = r
    if len(presets) > 1:
        raise VmavcError(f"the experiment files are of several presets ({', '.join(sorted(presets))}): give one preset's")
    return presets.pop(), [rows[s] for s in sorted(rows)]


def _gaps(cal: list[dict]) -> list[float]:
    return [c["predicted_success_rate"] - c["success_rate"] for c in cal]


def _ratios_text(cal: list[dict]) -> str:
    return ", ".join("-" if c["p_failure_over_failures"] is None else f"{c['p_failure_over_failures']:.2f}" for c in cal)


def _calibration_lines(rows: list[dict]) -> list[str]:
    """Per seed, the dream's predicted success beside the real one and its summed p(failure)
    against the failures, each against its target; the done head's own reading beside them."""
    cal = [r["calibration"] for r in rows]
    gaps, seen = _gaps(cal), [c["p_failure_over_failures"] for c in cal]
    lines = [_line(f"every seed's predicted success within {PREDICTED_WITHIN:.2f} of the real",
                   ", ".join(f"{g:+.3f}" for g in gaps), max(abs(g) for g in gaps) <= PREDICTED_WITHIN),
             _line(f"every seed's summed p(failure) >= {FAILURES_SEEN} x failures", _ratios_text(cal),
                   all(x is None or x >= FAILURES_SEEN for x in seen))]
    if all("dream_rollouts" in c for c in cal):  # the controller flown in the dream itself, without the shield
        gaps = [c["dream_rollouts"]["success_rate"] - c["success_rate"] for c in cal]
        temps = sorted({c["dream_rollouts"].get("temperature", 1.0) for c in cal})
        lines.append(_line(f"  or the dream's own rollouts (temperature {', '.join(f'{t:g}' for t in temps)}) within "
                           f"{PREDICTED_WITHIN:.2f}", ", ".join(f"{g:+.3f}" for g in gaps),
                           max(abs(g) for g in gaps) <= PREDICTED_WITHIN))
    if all("done_head" in c for c in cal):  # M's own chances, without the dream's hazard or pessimism
        heads = [c["done_head"] for c in cal]
        lines += [_line("  the done head alone: predicted - real success", ", ".join(f"{g:+.3f}" for g in _gaps(heads)), None),
                  _line("  the done head alone: summed p(failure) / failures", _ratios_text(heads), None)]
    return lines


def _line(what: str, figure: str, ok: bool | None) -> str:
    return f"{what:<58} {figure:<34} {'met' if ok else 'MISSED' if ok is not None else ''}"


def main(cfg: Config) -> list[str]:
    from vmavc.lab.compare import interval_estimates

    if not cfg.experiments:
        raise VmavcError("give the experiment.json files: --experiments FILE ...")
    preset, rows = _rows(cfg.experiments, cfg.env)
    if (cfg.env, preset) not in TARGETS:
        raise VmavcError(f"no targets for env {cfg.env!r} with preset {preset!r}; known: "
                         + ", ".join(f"{e} {p}" for e, p in TARGETS))
    spec, t = get_spec(cfg.env), TARGETS[cfg.env, preset]
    key = spec.solved[0] if spec.solved else "mean_return"
    fmt = "{:.1f}" if key == "mean_return" else "{:.3f}"  # a return, or an outcome's rate
    steps = [r["real_env_steps"] for r in rows]
    scores = [r[key] for r in rows]
    a = interval_estimates({preset: scores})[preset]
    lines = [f"{spec.gym_id}, the {preset} preset, seeds {[r['seed'] for r in rows]} ({key}, held out):"]
    lines.append(_line(f"real env steps per seed <= {t.budget:,}" if t.budget else "real env steps per seed",
                       f"{min(steps):,}-{max(steps):,}", max(steps) <= t.budget if t.budget else None))
    if t.mean is not None:
        lines.append(_line(f"mean {key} >= {t.mean}", f"{a['mean']:.3f} [{a['mean_ci'][0]:.3f}, {a['mean_ci'][1]:.3f}]",
                           a["mean"] >= t.mean))
    if t.each is not None:
        lines.append(_line(f"every seed's {key} >= {t.each}", ", ".join(fmt.format(s) for s in scores), min(scores) >= t.each))
    for rate, bar in t.rates_at_most.items():
        m = float(np.mean([r[rate] for r in rows]))
        lines.append(_line(f"mean {rate} <= {bar}", f"{m:.3f} (" + ", ".join(f"{r[rate]:.3f}" for r in rows) + ")",
                           m <= bar))
    if all("calibration" in r for r in rows):
        lines += _calibration_lines(rows)
    if len(rows) < 5:
        lines.append(_line("seeds >= 5", str(len(rows)), False))
    if cfg.baseline is not None:
        base = _rows([cfg.baseline], cfg.env)[1]
        s_now, s_base = (float(np.mean([r["pipeline_seconds"] for r in rs])) for rs in (rows, base))
        lines.append(_line(f"wall time <= {t.wall_time} x {t.baseline} (same machine)",
                           f"{s_now:.0f} s / {s_base:.0f} s = {s_now / s_base:.2f}x", s_now / s_base <= t.wall_time))
        stages = {k: float(np.mean([r["stage_seconds"].get(k, 0.0) for r in rows])) for k in rows[0]["stage_seconds"]}
        base_stages = {k: float(np.mean([r["stage_seconds"].get(k, 0.0) for r in base])) for k in base[0]["stage_seconds"]}
        lines.append(f"where the time goes (mean s, {preset} / {t.baseline_name}): " + ", ".join(
            f"{k} {stages.get(k, 0):.0f}/{base_stages.get(k, 0):.0f}" for k in dict.fromkeys([*stages, *base_stages])))
    print("\n".join(lines))
    return lines


if __name__ == "__main__":
    run_stage(main, Config)
