"""The comparison (the paper's Tables 1-2 and Fig. 7): controllers trained in different ways in
the same dream, evaluated on the same held-out real episodes, aggregated over seeds.

Per seed, the run's world model (``<root>/checkpoints/<env>``: V, M and the pipeline's own
controller) is shared by every model-based method, so the rows differ only in how the
controller is trained. Each method is a class of the registry :mod:`vmavc.lab.methods` (its
label, its file asked of the run, how it trains and is evaluated, whether it is model-free,
its real-steps rule for the cost table), in this order:

===============  ==============================================================  ======================
method           controller                                                      file
===============  ==============================================================  ======================
``vmavc``        PPO in the dream with the AVF critic (the pipeline's stage 6)  ``controller.pt``
``vmavc_mlp``    PPO in the dream with a plain MLP critic (the paper's ablation) ``controller_mlp.pt``
``vmc_cma``      World Models' VM-C: CMA-ES on the same controller's parameters  ``controller_cma.pt``
``pgpe_vob``     PGPE with the optimal vector baseline                           ``controller_pgpe.pt``
``pgpe_ob``      PGPE with the optimal scalar baseline                           ``controller_pgpe_ob.pt``
``sb3_ppo``      model-free SB3 PPO from the same pixels, as many env steps      ``sb3_ppo.zip``
``sb3_dqn``      model-free SB3 DQN, likewise                                    ``sb3_dqn.zip``
``sb3_ppo_10x``  model-free SB3 PPO from the same pixels, 10x as many env steps ``sb3_ppo_10x.zip``
``sb3_dqn_10x``  model-free SB3 DQN, likewise                                    ``sb3_dqn_10x.zip``
``sb3_dream``    SB3 PPO (``MlpPolicy`` on [z, h]) in the same dream, as many     ``sb3_dream_ppo.zip``
                 dream steps as ours (:func:`vmavc.envs.dream_sb3`)
``random``       uniform random actions at the agent's decision rate (floor)     -
``scripted``     the env's scripted reference, where it has one (ceiling)        -
``sb3_ddqn``     model-free SB3 Double DQN (the online net picks, the target      ``sb3_ddqn.zip``
                 net values), the DQN row's pixels, steps and settings
``dreamerv3``    sheeprl's DreamerV3-XS from the same pixels and real env steps   ``dreamerv3.zip``
                 (its own venv: ``make venv-dreamer``)
===============  ==============================================================  ======================

Every method is evaluated on the run's ``eval.split`` range (the held-out ``test`` range by
default), the same reset seeds for every method -> ``<ckpt>/compare.json``. Across seeds,
:func:`aggregate` gives the mean and the interquartile mean (IQM) of each method's per-seed
score with 95% stratified-bootstrap intervals (``rliable``, the field's convention).
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
import zlib
from pathlib import Path

import numpy as np

from vmavc.agents.agent import Agent
from vmavc.agents.evaluate import evaluate_real
from vmavc.agents.ppo import run_record, snapshot_controllers
from vmavc.checkpoint import load_checkpoint
from vmavc.config import eval_base_seed
from vmavc.data.store import read_header
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, file_sha256
from vmavc.lab.config import LabConfig
from vmavc.lab.es import gradient_variance
from vmavc.lab.methods import REGISTRY, Labels, exact_budget, get, is_model_free, train_sb3_in_dream, world_data  # noqa: F401 - names of this module
from vmavc.run import Run, held_locks, release_locks

METHODS = Labels()
"""every method's label by name, in the table's order (a view of :data:`vmavc.lab.methods.REGISTRY`)"""
DEFAULT_METHODS = tuple(name for name, m in REGISTRY.items() if m.default)
"""the comparison's rows by default"""
MODEL_FREE = tuple(name for name, m in REGISTRY.items() if m.model_free)
"""rows that read the real data's budget, no model"""
VARIANCE_ROW = "pgpe_vob"  # the row whose search distributions PGPE's gradient variance is measured at


def check_methods(methods, env: str) -> tuple[str, ...]:
    methods = tuple(methods)
    if not methods:
        raise VmavcError("--methods needs at least one method")
    for m in methods:
        get(m)
    for m in methods:
        get(m).check(env)
    return methods


def train_method(cfg: LabConfig, method: str, *, progress: bool = True) -> dict:
    """Train ``method``'s controller in the run's dream (``vmavc``: the pipeline's, already
    trained). Returns its training metrics (skipped when complete)."""
    return get(method).train(cfg, progress=progress)


def evaluate_method(cfg: LabConfig, method: str, *, progress: bool = True) -> dict:
    """``method`` on the run's evaluation episodes (``eval.split``): its real return (and the
    env's outcome rates) per episode."""
    from vmavc.train.common import set_threads

    set_threads(cfg.threads)
    obs = world_data(cfg)[1] if is_model_free(method) else str(read_header(cfg.run.episodes)["obs_preset"])
    return get(method).evaluate(cfg, obs, progress=progress)


def real_curve(cfg: LabConfig, method: str, episodes: int, *, progress: bool = True) -> list[dict]:
    """Fig. 7's real return over training: each weight snapshot a PPO method's run kept
    (:func:`vmavc.agents.ppo.snapshot_controllers`) evaluated on the first ``episodes`` episodes
    of the run's evaluation range. Empty when its checkpoint has no snapshots."""
    seed, out = eval_base_seed(cfg), []
    snaps = snapshot_controllers(get(method).artefact(cfg.run))
    for step, controller in snaps:
        agent = Agent(cfg.run.ckpt, batch=10, env=cfg.env, controller=controller)
        real = evaluate_real(agent, episodes, seed=seed, progress=False, workers=cfg.eval.workers)
        out.append({"step": step, "mean_return": float(np.mean(real["returns"])), "episodes": episodes})
        if progress:
            print(f"compare: seed {cfg.seed} {method} after {step} dream steps: real return {out[-1]['mean_return']:.2f} "
                  f"over {episodes} episodes")
    return out


def run_seed(cfg: LabConfig, methods, *, progress: bool = True, variance: bool = True, curve_episodes: int = 0) -> dict:
    """Train (or find trained) and evaluate every method on one seed's world model ->
    ``<ckpt>/compare.json``; a method whose controller and evaluation range are unchanged is
    not evaluated again. ``curve_episodes`` > 0: the PPO methods' real return over training
    (:func:`real_curve`) as well, on that many of the evaluation episodes."""
    methods = check_methods(methods, cfg.env)
    out = cfg.run.compare_json
    old = json.loads(out.read_text()) if out.exists() else {}
    base = eval_base_seed(cfg)
    where = {"split": cfg.eval.split, "base_seed": base, "episodes": cfg.eval.episodes,
             "reset_seeds": f"episode_seed({base}, i) for i in 0..{cfg.eval.episodes - 1}"}
    results = dict(old.get("methods", {})) if old.get("evaluation") == where else {}
    kept = {"gradient_variance": old["gradient_variance"]} if "gradient_variance" in old else {}

    def save() -> None:
        atomic_write_json(out, {"env": cfg.env, "seed": cfg.seed, "evaluation": where, "methods": results, **kept})

    for m in methods:
        t0, artefact = time.perf_counter(), get(m).artefact(cfg.run)
        train = train_method(cfg, m, progress=progress) if artefact is not None else {}
        sha = file_sha256(artefact) if artefact is not None else None
        if not (m in results and results[m].get("controller_sha256") == sha):
            train = {k: v for k, v in train.items() if k != "curve"}
            ev = evaluate_method(cfg, m, progress=progress)
            results[m] = {**ev, "controller_sha256": sha, "train": train, "seconds": time.perf_counter() - t0}
            if m == VARIANCE_ROW:  # the variance was measured at the old controller's last search distribution
                kept.clear()
            print(f"compare: seed {cfg.seed} {m}: real return {ev['mean_return']:.2f} over {ev['episodes']} "
                  f"{cfg.eval.split} episodes" + (f" (dream {train['dream_return']:.1f} after {train.get('dream_steps')} "
                                                 "dream steps)" if train.get("dream_return") is not None else ""))
            save()
        have = results[m].get("real_curve")
        if get(m).critic is not None and curve_episodes > 0 and not (have and have[0]["episodes"] == curve_episodes):
            if curve := real_curve(cfg, m, curve_episodes, progress=progress):
                results[m]["real_curve"] = curve
                save()
    report = json.loads(out.read_text())
    if variance and any(get(m).pgpe for m in methods) and "gradient_variance" not in report:
        report["gradient_variance"] = pgpe_variance(cfg)
        atomic_write_json(out, report)
    return report


def seed_configs(cfg: LabConfig, folder: Path, seeds) -> list[LabConfig]:
    """One lab run config per seed, its root ``folder/seed<k>`` (``tools/experiment.py``'s
    layout); the rest of ``cfg``'s settings shared. Plain ``LabConfig``s: a tool's subclass is
    not importable where Ray runs a task."""
    base = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(LabConfig)}
    return [LabConfig(**{**base, "root": Run.of_seed(folder, seed, cfg.env).root, "seed": seed}) for seed in seeds]


def world_model(cfg: LabConfig, methods=None) -> None:
    """Run the whole pipeline where ``cfg.root`` has no finished run (its real evaluation). Where
    every one of ``methods`` is model-free and the run has no rounds (whose episodes the
    controller collects), the real data alone fix their budget: only the collection runs; where
    its rounds use exactly a budget in steps (:func:`vmavc.lab.methods.exact_budget`), the budget
    alone does: nothing runs but the config's save."""
    if cfg.run.eval_json().exists():
        return
    from vmavc import pipeline

    model_free = methods is not None and all(is_model_free(m) for m in methods)
    if model_free and exact_budget(cfg):
        print(f"seed {cfg.seed}: model-free rows only, on the budget's {cfg.data.steps} real env steps (its rounds use "
              f"exactly that many): no world model runs under {cfg.root}")
        pipeline.prepare(cfg, "compare: model-free rows")
        return
    if model_free and cfg.rounds.rounds == 0:
        print(f"seed {cfg.seed}: model-free rows only, collecting the world model's real data under {cfg.root}")
        pipeline.prepare(cfg, "compare: collect")
        pipeline.collect(cfg)  # the whole data budget: without rounds it is the first collection's
        return
    print(f"seed {cfg.seed} has no finished pipeline under {cfg.root}: running it")
    pipeline.main(cfg)


def one_seed(cfg: LabConfig, methods, progress: bool = True, variance: bool = True, curve_episodes: int = 0) -> dict:
    """One seed's world model (the whole pipeline first, where ``cfg.root`` has no finished
    run; its real data alone for model-free rows, :func:`world_model`) and every method on it:
    :func:`run_seed`'s report. A Ray task of the comparison: it holds the seed's run lock while
    it writes there and gives it back at its end (a Ray worker lives on to run other tasks)."""
    held = held_locks()
    try:
        cfg.run.lock("compare")
        world_model(cfg, methods)
        return run_seed(cfg, methods, progress=progress, variance=variance, curve_episodes=curve_episodes)
    finally:
        release_locks(keep=held)


def pgpe_variance(cfg: LabConfig) -> dict:
    """The vector-baseline paper's claim on this dream (:func:`vmavc.lab.es.gradient_variance`)
    at PGPE's first search distribution (mu = 0, sigma = sigma0) and at its last one."""
    import torch

    path = get(VARIANCE_ROW).artefact(cfg.run)
    ck = load_checkpoint(path) if path.exists() else None
    out = {}
    if ck is None:
        return out
    search = ck["train_state"]["search"]
    d = len(search["mu"])
    for name, (mu, sigma) in {"start": (torch.zeros(d), torch.full((d,), cfg.es.sigma0)),
                              "end": (search["mu"], search["sigma"])}.items():
        out[name] = gradient_variance(cfg.run.ckpt, mu, sigma, cfg.dream, width=cfg.ppo.controller_width,
                                      samples=cfg.es.popsize, rollouts=cfg.es.rollouts, repeats=16, seed=cfg.seed)
        v = out[name]["variance_total"]
        print(f"compare: seed {cfg.seed} PGPE gradient variance at the {name} (sum over {out[name]['dimensions']} dims): "
              + ", ".join(f"{k} {x:.4g}" for k, x in v.items()))
    return out


def mean_and_iqm(x: np.ndarray) -> np.ndarray:
    """rliable's ``aggregate_mean`` and ``aggregate_iqm`` of one (runs x 1) score matrix, computed
    as they compute them (the IQM as scipy's ``trim_mean(x, 0.25, axis=None)``: a partition, then
    the mean of the middle half), so the same numbers to the bit, without scipy's per-call argument
    handling, which took most of the time of a 20,000-resample bootstrap."""
    a = x.ravel()
    lo = int(0.25 * a.shape[0])
    hi = a.shape[0] - lo
    return np.array([np.mean(np.mean(x, axis=0), axis=0), np.mean(np.partition(a, (lo, hi - 1))[lo:hi])])


def interval_estimates(scores: dict[str, list[float]], reps: int = 20000, seed: int = 0) -> dict:
    """Per method: the mean and IQM of the per-seed scores, each with a 95% stratified-bootstrap
    confidence interval (``rliable.library.get_interval_estimates``, percentile method; each
    method resampled with its own random stream, seeded from ``seed`` and its name, so that its
    interval is the same whichever other methods are tabled beside it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # arch's notice about its random_state argument
        from rliable import library as rly

        data = {k: np.asarray(v, np.float64).reshape(-1, 1) for k, v in scores.items() if len(v)}
        fn = mean_and_iqm
        point, ci, state = {}, {}, np.random.get_state()
        try:
            for k, x in data.items():  # each method its own stream: a row's interval does not move with the others
                s = (seed + zlib.crc32(k.encode())) % 2**32
                # rliable's StratifiedBootstrap draws its resamples from numpy's global generator, whatever
                # random_state says (rliable 1.2, arch 7): seed that one too, and give it back as it was
                np.random.seed(s)
                p, c = rly.get_interval_estimates({k: x}, fn, reps=reps, random_state=np.random.RandomState(s))
                point[k], ci[k] = p[k], c[k]
        finally:
            np.random.set_state(state)
    return {k: {"mean": float(point[k][0]), "iqm": float(point[k][1]), "mean_ci": [float(ci[k][0, 0]), float(ci[k][1, 0])],
                "iqm_ci": [float(ci[k][0, 1]), float(ci[k][1, 1])], "per_seed": [float(x) for x in scores[k]],
                "seeds": len(scores[k])} for k in data}


def aggregate(reports: list[dict], methods, keys: tuple[str, ...] = ("mean_return",)) -> dict:
    """The per-seed ``compare.json`` reports of one env -> per key and method, the interval estimates."""
    out = {}
    for key in keys:
        scores = {m: [r["methods"][m][key] for r in reports if m in r["methods"] and key in r["methods"][m]]
                  for m in methods}
        out[key] = interval_estimates({m: v for m, v in scores.items() if v})
    return out


def costs(reports: list[dict], methods, world_steps: dict[int, int | None]) -> dict:
    """What each method spent per seed: the real env steps behind it (a model-based row: its
    world model's data, ``world_steps`` by seed; a model-free row: its own; the floor and the
    ceiling: none), its dream steps and its training time in seconds (None where not recorded)."""
    out = {}
    for m in methods:
        rows = [(r["seed"], r["methods"][m].get("train", {})) for r in reports if m in r["methods"]]
        real = [get(m).real_env_steps(t, world_steps.get(seed)) for seed, t in rows]
        out[m] = {"seeds": [seed for seed, _ in rows], "real_env_steps": real,
                  "dream_steps": [t.get("dream_steps") for _, t in rows], "seconds": [t.get("seconds") for _, t in rows]}
    return out


def world_steps_of(comparison: dict) -> dict[int, int | None]:
    """A comparison's world-model data per seed (the real env steps of its model-based rows)."""
    out: dict[int, int | None] = {}
    for m, c in comparison.get("cost", {}).items():
        if not is_model_free(m):
            out.update(zip(c["seeds"], c["real_env_steps"]))
    return out


def carried_reports(comparison: dict, methods, seeds) -> list[dict]:
    """The cells of ``methods`` on ``seeds`` in another ``comparison.json``, as the per-seed
    reports :func:`merge_cells` takes: a comparison on new world models keeps the rows that do not
    depend on them. Only model-free rows carry over (a model-based row's controller was trained
    in that comparison's dream); the source must give its own stored aggregates."""
    methods = tuple(methods)
    bad = [m for m in methods if not is_model_free(m)]
    if bad:
        free = sorted(n for n in REGISTRY if is_model_free(n))
        raise VmavcError(f"only the model-free rows {free} carry over from another comparison "
                         f"(their controllers do not depend on its world models), not {bad}")
    check_aggregates(comparison)
    by_seed = {p["seed"]: p for p in comparison["per_seed"]}
    out = []
    for seed in seeds:
        if seed not in by_seed:
            raise VmavcError(f"seed {seed} is not one of the source comparison's seeds {comparison['seeds']}")
        cells = {m: by_seed[seed][m] for m in methods if m in by_seed[seed]}
        out.append({"env": comparison["env"], "seed": seed, "methods": cells, "evaluation": episodes_of(comparison, seed)})
    return out


def episodes_of(comparison: dict, seed: int) -> dict:
    """The evaluation episodes of ``seed`` in a ``comparison.json``, as a seed's report records them."""
    ev = comparison["evaluation"]
    return {"split": ev["name"], "base_seed": ev["base_seeds"].get(str(seed)), "episodes": ev["episodes"]}


def _reports_of(comparison: dict) -> list[dict]:
    """A ``comparison.json``'s per-seed cells in the shape of the per-seed reports."""
    return [{"seed": p["seed"], "methods": {m: v for m, v in p.items() if m != "seed"}} for p in comparison["per_seed"]]


def check_aggregates(comparison: dict) -> None:
    """Refuses a ``comparison.json`` whose stored intervals and costs its own per-seed values no
    longer give (an edited file). The bootstrap of every row: the dear part of a merge."""
    old, methods = _reports_of(comparison), tuple(comparison["methods"])
    if (costs(old, methods, world_steps_of(comparison)) != comparison["cost"]
            or aggregate(old, methods, tuple(comparison["aggregate"])) != comparison["aggregate"]):
        raise VmavcError("the comparison's aggregates are not those of its own per-seed values: not merging it")


def merge_cells(comparison: dict, reports: list[dict], only: tuple[str, ...] = (),
                new_seeds: dict[int, int | None] | None = None) -> dict:
    """``comparison`` (a ``comparison.json``) with the cells of ``reports`` (per-seed
    ``compare.json`` reports of the same env and evaluation episodes, e.g. a row run later on its
    own) that it lacks, its aggregates and costs recomputed, and a merged PGPE cell's gradient
    variance. ``only``: merge these rows' cells alone; a report's other cells that the comparison
    also holds must have measured the same (its aggregated keys: the same world model, run
    again). ``new_seeds``: seeds the comparison does not hold that join it, by seed the real env
    steps of their world model's data (None: no world model), each evaluated on the episodes the
    comparison's rule gives it (the same offset from the seed). Refused: a cell it already holds
    with another value, a report of another env or on other episodes, a seed it lacks that
    ``new_seeds`` does not name, and a comparison whose stored aggregates its own per-seed
    values no longer give (nothing is silently rewritten)."""
    keys = tuple(comparison["aggregate"])
    world = world_steps_of(comparison)
    by_seed = {r["seed"]: r for r in _reports_of(comparison)}
    variance = dict(comparison.get("gradient_variance", {}))
    ev, new_seeds = comparison["evaluation"], dict(new_seeds or {})
    base_seeds = dict(ev["base_seeds"])
    offsets = {b - int(s) for s, b in ev["base_seeds"].items()}  # a new seed's episodes: the same offset
    added = []
    for rep in reports:
        seed = rep["seed"]
        where = rep["evaluation"]
        if rep["env"] != comparison["env"]:
            raise VmavcError(f"seed {seed}'s report is of {rep['env']!r}, not {comparison['env']!r}")
        if seed not in by_seed:
            if seed not in new_seeds:
                raise VmavcError(f"seed {seed} is not one of the comparison's seeds {comparison['seeds']} "
                                 "(--new-seeds adds it)")
            if len(offsets) != 1:
                raise VmavcError(f"the comparison's evaluation episodes follow no one rule ({ev['base_seeds']}): "
                                 "a new seed's cannot be checked")
            base_seeds[str(seed)] = seed + next(iter(offsets))
            by_seed[seed] = {"seed": seed, "methods": {}}
            world[seed] = new_seeds[seed]
        want = {**episodes_of(comparison, seed), "base_seed": base_seeds.get(str(seed))}
        if {k: where.get(k) for k in want} != want:
            raise VmavcError(f"seed {seed} was evaluated on {where}, not the comparison's episodes {want}")
        row = by_seed[seed]
        for m, cell in rep["methods"].items():
            cell = {k: v for k, v in cell.items() if k != "returns"}
            if only and m not in only:
                held = row["methods"].get(m)
                if held is not None and any(held.get(k) != cell.get(k) for k in keys):
                    raise VmavcError(f"seed {seed} {m} measured {cell.get('mean_return')} in its report and "
                                     f"{held.get('mean_return')} in the comparison: not the comparison's world model")
                continue
            if m in row["methods"]:
                if row["methods"][m] != cell:
                    raise VmavcError(f"seed {seed} {m}: the comparison already holds another result for this cell")
                continue
            row["methods"][m] = cell
            added.append((seed, m))
            if m == VARIANCE_ROW and rep.get("gradient_variance") and str(seed) not in variance:
                variance[str(seed)] = rep["gradient_variance"]
    check_aggregates(comparison)  # last, as it is the dear part
    merged = list(by_seed.values())  # the comparison's order of seeds: its rows' intervals move only where cells join
    methods = tuple(m for m in METHODS if any(m in r["methods"] for r in merged))
    out = {**comparison, "seeds": [r["seed"] for r in merged], "evaluation": {**ev, "base_seeds": base_seeds},
           "methods": {m: METHODS[m] for m in methods}, "aggregate": aggregate(merged, methods, keys),
           "cost": costs(merged, methods, world), **({"gradient_variance": variance} if variance else {}),
           "per_seed": [{"seed": r["seed"], **{m: r["methods"][m] for m in methods if m in r["methods"]}} for r in merged]}
    print("merged: " + (", ".join(f"seed {s} {m}" for s, m in added) or "nothing new")
          + "".join(f"; seed {s} is new" for s in by_seed if str(s) not in ev["base_seeds"]))
    return out


def table(agg: dict, key: str = "mean_return", scale: float = 1.0, digits: int = 1) -> str:
    """A markdown table of one aggregated key: method, mean [CI], IQM [CI], per seed (each
    value times ``scale``, e.g. 100 for a rate in %)."""
    f = lambda x: f"{x * scale:.{digits}f}"  # noqa: E731
    lines = ["| method | mean [95% CI] | IQM [95% CI] | per seed |", "|---|---|---|---|"]
    for m, a in agg[key].items():
        lines.append(f"| {METHODS[m]} | {f(a['mean'])} [{f(a['mean_ci'][0])}, {f(a['mean_ci'][1])}] | "
                     f"{f(a['iqm'])} [{f(a['iqm_ci'][0])}, {f(a['iqm_ci'][1])}] | "
                     + " / ".join(f(x) for x in a["per_seed"]) + " |")
    return "\n".join(lines)


def critic_curves(runs: list[Run | Path]) -> dict:
    """Fig. 7's data from the PPO runs of each seed (its run, or its checkpoint folder): per
    critic, the dream return and the critic's value loss at each update (from the controllers'
    training records) and, where the seed's ``compare.json`` has it, the real return over
    training (:func:`real_curve`)."""
    rows = [(m.critic, name) for name, m in REGISTRY.items() if m.critic is not None]  # avf, mlp
    out: dict[str, list] = {critic: [] for critic, _ in rows}
    real: dict[str, list] = {critic: [] for critic, _ in rows}
    for run in runs:
        run = run if isinstance(run, Run) else Run(run)
        path = run.compare_json
        compared = json.loads(path.read_text()).get("methods", {}) if path.exists() else {}
        for critic, method in rows:
            p = get(method).artefact(run)
            if not p.exists():
                continue
            record = run_record(p)
            curve = record.get("train_state", {}).get("curve") if record is not None else None
            if curve:
                out[critic].append({"step": [c["step"] for c in curve], "value": [c["value"] for c in curve],
                                    "dream_return": [c["dream_return"] for c in curve]})
            if rc := compared.get(method, {}).get("real_curve"):
                real[critic].append({"step": [c["step"] for c in rc], "real_return": [c["mean_return"] for c in rc],
                                     "episodes": rc[0]["episodes"]})
    return {**out, "real": real}


def critic_figure(curves: dict, path: Path, title: str) -> Path:
    """Fig. 7: the real return (where measured), the dream return and the value loss over PPO
    training, AVF against MLP, mean and the range over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmavc.io import atomic_path

    real = curves.get("real", {})
    panels = [("real", "real_return", "real return (greedy, evaluation episodes)")] if any(real.values()) else []
    panels += [("train", "dream_return", "dream return (last 500 episodes)"), ("train", "value", "critic value loss")]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6))
    for ax, (source, key, label) in zip(axes, panels):
        for critic, colour in (("avf", "C0"), ("mlp", "C3")):
            runs = (real if source == "real" else curves).get(critic, [])
            if not runs:
                continue
            n = min(len(r["step"]) for r in runs)
            step = np.asarray(runs[0]["step"][:n]) / 1e6
            y = np.array([r[key][:n] for r in runs], np.float64)
            ax.plot(step, np.nanmean(y, 0), color=colour, marker="o" if source == "real" else None, ms=3,
                    label=f"{critic.upper()} ({len(runs)} seeds)")
            ax.fill_between(step, np.nanmin(y, 0), np.nanmax(y, 0), color=colour, alpha=0.2)
        ax.set_ylabel(label)
        ax.set_xlabel("dream steps (millions)")
        ax.legend()
        if key == "value":
            ax.set_yscale("log")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
