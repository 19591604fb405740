"""Real return against real env steps for one env (:mod:`vmavc.lab.curve`): per budget of
``--budgets``, the comparison (``tools/compare.py``) of ``--methods`` on ``--seeds`` with the
run's real-step budget set to that many env steps (``--data.steps B``, every other setting the
preset's and the command line's) under ``RUNS/b<B>``; then every point of those comparisons and
of the ``--points`` files (a committed Table 1 or 2 cell, the default's experiment) ->
``RUNS/<env>/curve.json``, ``curve.png`` and ``curve.md``. Each budget's comparison resumes as
``tools/compare.py`` does, so the same command run again goes on where it stopped.
    python tools/curve.py --env cartpole --budgets 5000 10000 30000 --seeds 1 2 3 --methods vmavc sb3_dqn sb3_ppo
    python tools/curve.py --env cartpole --budgets --points docs/results/cartpole/comparison.json \\
        runs/cartpole/experiment.json     # no runs: the curve of results files alone
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import validate
from vmavc.envs import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, atomic_write_text, require_writable
from vmavc.lab import curve


def _compare_tool():
    """``tools/compare.py`` as a module (its Config and main: a curve is comparisons at several budgets)."""
    name = "vmavc_tool_compare"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("compare.py"))
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


_compare = _compare_tool()


@dataclass(frozen=True, kw_only=True)
class Config(_compare.Config):
    budgets: tuple[int, ...] = (5_000, 10_000, 30_000)
    """real env steps per seed of each point (the run's --data.steps); none: only --points"""
    points: tuple[Path, ...] = ()
    """results files whose points join the curve: comparison.json (every row it ran) or
    experiment.json (VMAV-C's own agent)"""
    methods: tuple[str, ...] = ("vmavc", "sb3_ppo", "sb3_dqn", "random")
    """the curve's rows (any of tools/compare.py's; dreamerv3 where installed)"""
    curve_episodes: int = 0
    """Fig. 7's snapshots are the comparison's, not the curve's: off"""
    gradient_variance: bool = False
    """PGPE's gradient variance is the comparison's, not the curve's: off"""


def budget_config(cfg: Config, budget: int) -> Config:
    """The comparison of one budget: ``--data.steps budget`` under ``RUNS/b<budget>``, validated."""
    if budget < 1:
        raise VmavcError(f"--budgets must be positive, got {budget}")
    out = dataclasses.replace(cfg, runs=cfg.runs / f"b{budget}",
                              data=dataclasses.replace(cfg.data, steps=int(budget), episodes=None))
    validate(out)
    return out


def main(cfg: Config) -> dict:
    if cfg.into is not None or cfg.carry is not None:
        raise VmavcError("tools/curve.py runs comparisons: --into and --carry are tools/compare.py's merges")
    if not cfg.budgets and not cfg.points:
        raise VmavcError("give --budgets to run, or --points files to draw")
    folder = cfg.runs / cfg.env
    require_writable(folder, "--runs")
    configs = [budget_config(cfg, b) for b in cfg.budgets]  # every budget checked before the first runs
    sources = []
    for b, c in zip(cfg.budgets, configs):
        print(f"curve: {cfg.env} at {b:,} real env steps per seed, seeds {list(cfg.seeds)}: {c.runs}", flush=True)
        _compare.main(c)
        sources.append(c.runs / cfg.env / "comparison.json")
    result = curve.build([*sources, *cfg.points], cfg.env)
    gym_id = get_spec(cfg.env).gym_id
    atomic_write_json(folder / "curve.json", result)
    curve.figure(result, folder / "curve.png", f"{gym_id}: real return against real env steps", curve.labels(),
                 curve.order())
    atomic_write_text(folder / "curve.md", "\n".join(curve.table(result, curve.labels())) + "\n")
    print("\n".join(curve.table(result, curve.labels())))
    print(f"curve: {folder / 'curve.json'}, {folder / 'curve.png'}")
    return result


if __name__ == "__main__":
    run_stage(main, Config)
