"""The comparison table of one env: per seed, the pipeline's world model (run first where the
seed has none, as ``tools/experiment.py`` does, under ``RUNS/<env>/seed<k>``), every method's
controller trained in its dream and evaluated on the same held-out real episodes; then the mean
and IQM over seeds with 95% stratified-bootstrap intervals -> ``RUNS/<env>/comparison.json`` (with
what each method spent and Fig. 7's curves: everything ``tools/report.py`` needs), ``comparison.md``,
Fig. 7's ``critics.png`` (AVF against MLP critic) and the first seed's ``attention.png`` and
``dream_compare.png``.
    python tools/compare.py --env cartpole --seeds 1 2 3 4 5
    python tools/compare.py --env acrobot --seeds 1 2 3 --methods vmavc vmc_cma random
    python tools/compare.py --env cartpole --ray --threads 1   # the seeds as Ray tasks, one core each
    python tools/compare.py --env acrobot --seeds 2 3 --methods sb3_dqn   # a row on seeds it lacks, then:
    python tools/compare.py --env acrobot --seeds 2 3 --into docs/results/acrobot/comparison.json
    python tools/compare.py --env acrobot --into runs/acrobot/comparison.json \
        --carry docs/results/acrobot/comparison.json --methods sb3_ppo sb3_dqn random   # rows of other world models
    python tools/compare.py --env penetration --seeds 3 --into docs/results/penetration/comparison.json \
        --cells vmc_cma pgpe_vob sb3_dream   # rows run later on the same world model, rebuilt by its pipeline
    python tools/compare.py --env penetration --into docs/results/penetration/comparison.json \
        --dreamer-cells docs/results/penetration/dreamerv3_cells.json   # DreamerV3 trained and flown apart
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import eval_base_seed
from vmavc.envs import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, atomic_write_text, require_writable
from vmavc.lab import compare
from vmavc.lab.config import LabConfig
from vmavc.run import Run
from vmavc.seeding import check_seed
from vmavc.version import machine


def figures_of(run: Run) -> tuple[Path, ...]:
    """The pipeline's Fig. 8 and its real-against-dream filmstrip in ``run``, copied beside the results."""
    return run.attention_png, run.dream_video("compare").with_suffix(".png")


@dataclass(frozen=True, kw_only=True)
class Config(LabConfig):
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5)
    """one world model per seed (--seed is not used)"""
    runs: Path = Path("runs")
    """parent folder of the per-seed roots (tools/experiment.py's)"""
    methods: tuple[str, ...] = compare.DEFAULT_METHODS
    """rows of the table (vmavc, vmavc_mlp, vmc_cma, pgpe_vob, pgpe_ob, sb3_ppo, sb3_dqn, sb3_ppo_10x, sb3_dqn_10x,
    sb3_dream, random, scripted)"""
    ray: bool = False
    """run the seeds as Ray tasks (one CPU each; --threads 1 fits one task per core)"""
    ray_address: str = ""
    """a Ray cluster to join (empty: start Ray on this machine with every core)"""
    ray_retries: int = 3
    """times Ray runs a seed again whose worker died (it resumes from its checkpoints)"""
    gradient_variance: bool = True
    """measure PGPE's gradient variance with each baseline on every seed that trains PGPE"""
    curve_episodes: int = 20
    """Fig. 7's real return over training: each PPO run's weight snapshots evaluated on this many of
    the evaluation episodes (0: not measured)"""
    note: str = ""
    """where the results come from, where the table alone would not say (e.g. rows carried over
    from another comparison): kept in comparison.json, printed under the env's table by
    tools/report.py"""
    into: Path | None = None
    """train and evaluate nothing: add the cells of the --seeds' compare.json files under --runs to this
    comparison.json (e.g. a committed one) where it lacks them, its aggregates recomputed; a cell it
    holds with another value, or other evaluation episodes, is refused"""
    cells: tuple[str, ...] = ()
    """with --into: merge only these rows' cells of the seeds' compare.json files (empty: every
    cell); their other cells that the comparison holds must have measured the same there (the
    same world model, e.g. its pipeline run again for rows it lacked)"""
    new_seeds: bool = False
    """with --into: the --seeds that the comparison does not hold join it (each evaluated on the
    episodes its rule gives, e.g. episode_seed(seed + 1000000, i); its world model's real env
    steps read from its real evaluation); without it such a seed is refused"""
    carry: Path | None = None
    """with --into: take the cells from this other comparison.json of the env (e.g. one on the
    world models of an earlier default) instead of the seeds' compare.json files: the --methods
    on --seeds, model-free rows only, as their controllers do not depend on the world models"""
    dreamer_cells: Path | None = None
    """with --into: take the dreamerv3 row's cells from this cells file (python -m vmavc.lab.dreamer cell:
    DreamerV3 trained and flown apart) instead of the seeds' compare.json files; each cell on a seed the
    comparison holds, flown on its episodes, on its world model's real env steps"""
    aggregate_only: bool = False
    """train and evaluate nothing: aggregate what each seed's compare.json already holds (every
    method measured on any of the seeds; --methods is ignored)"""


def run_seeds(cfg: Config, methods: tuple[str, ...]) -> tuple[list[dict], dict[int, str]]:
    """Every seed's :func:`vmavc.lab.compare.one_seed`, one after another or as Ray tasks: the
    reports of the seeds that finished and, by seed, why the others failed (a failing seed does
    not stop the others; run again to resume it from its checkpoints)."""
    folder = cfg.runs / cfg.env
    cfgs = compare.seed_configs(cfg, folder, cfg.seeds)
    reports, failed = [], {}

    def failure(seed: int, e: BaseException) -> None:
        e = getattr(e, "cause", None) or e  # a Ray task's error: the one its code raised
        text = str(e).strip()
        failed[seed] = f"{type(e).__name__}: {text.splitlines()[-1] if text else ''}"
        print(f"compare: seed {seed} failed: {failed[seed]}", flush=True)

    if not cfg.ray:
        for c in cfgs:
            try:
                reports.append(compare.one_seed(c, methods, variance=cfg.gradient_variance,
                                                curve_episodes=cfg.curve_episodes))
            except Exception as e:  # noqa: BLE001 - reported with the seed, the others go on
                failure(c.seed, e)
        return reports, failed
    import ray
    import torch

    gpus = 1 if cfg.device != "cpu" and torch.cuda.is_available() else 0
    ray.init(address=cfg.ray_address or None, include_dashboard=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=max(1, cfg.threads), num_gpus=gpus, max_retries=cfg.ray_retries)(compare.one_seed)
        refs = [(c.seed, task.remote(c, methods, False, cfg.gradient_variance, cfg.curve_episodes)) for c in cfgs]
        for seed, ref in refs:
            try:
                reports.append(ray.get(ref))
            except Exception as e:  # noqa: BLE001 - a task's error or its worker's death
                failure(seed, e)
    finally:
        ray.shutdown()
    return reports, failed


def seed_reports(cfg: Config, folder: Path) -> list[dict]:
    """Every --seeds' ``compare.json`` under ``folder``; a seed without one is an error."""
    reports = []
    for seed in cfg.seeds:
        f = Run.of_seed(folder, seed, cfg.env).compare_json
        if not f.exists():
            raise VmavcError(f"seed {seed} has no {f}; run the comparison for it first")
        reports.append(json.loads(f.read_text()))
    return reports


def world_steps(run: Run) -> int | None:
    """The real env steps of the world model of ``run`` (its real evaluation), None without one."""
    path = run.eval_json()
    return json.loads(path.read_text()).get("real_env_steps") if path.exists() else None


def read_comparison(path: Path, flag: str, env: str) -> dict:
    """The ``comparison.json`` that ``flag`` names, refused unless it is ``env``'s."""
    if not path.is_file():
        raise VmavcError(f"{flag} {path}: no such comparison.json")
    comparison = json.loads(path.read_text())
    if comparison.get("env") != env:
        raise VmavcError(f"{flag} {path} is the comparison of {comparison.get('env')!r}, not --env {env!r}")
    return comparison


def merge_into(cfg: Config, folder: Path) -> dict:
    """--into: the seeds' cells added to an existing comparison.json, written back in place."""
    if cfg.aggregate_only:
        raise VmavcError("--into and --aggregate-only are two ways to aggregate: give one")
    comparison = read_comparison(cfg.into, "--into", cfg.env)
    if cfg.carry is not None and cfg.dreamer_cells is not None:
        raise VmavcError("--carry and --dreamer-cells are two sources of cells: give one")
    if cfg.dreamer_cells is not None:
        from vmavc.lab import dreamer

        if not cfg.dreamer_cells.is_file():
            raise VmavcError(f"--dreamer-cells {cfg.dreamer_cells}: no such cells file")
        reports = dreamer.comparison_reports(json.loads(cfg.dreamer_cells.read_text()), comparison,
                                             f"--dreamer-cells {cfg.dreamer_cells}")
        only: tuple[str, ...] = ("dreamerv3",)  # a merge needs no sheeprl: the row's check is not asked for
    else:
        reports = seed_reports(cfg, folder) if cfg.carry is None else compare.carried_reports(
            read_comparison(cfg.carry, "--carry", cfg.env), cfg.methods, cfg.seeds)
        only = compare.check_methods(cfg.cells, cfg.env) if cfg.cells else ()
    new = {}
    if cfg.new_seeds:
        if cfg.carry is not None or cfg.dreamer_cells is not None:
            raise VmavcError("--new-seeds adds seeds from their own runs under --runs, not from --carry or --dreamer-cells")
        new = {s: world_steps(Run.of_seed(folder, s, cfg.env)) for s in cfg.seeds if s not in comparison["seeds"]}
    merged = compare.merge_cells(comparison, reports, only, new)
    if new:  # Fig. 7's curves of the new seeds' two PPO runs join the comparison's, in its order of seeds
        curves = compare.critic_curves([Run.of_seed(folder, s, cfg.env) for s in merged["seeds"] if s in new])
        old = comparison.get("critic_curves") or {"avf": [], "mlp": [], "real": {"avf": [], "mlp": []}}
        merged["critic_curves"] = {"avf": old["avf"] + curves["avf"], "mlp": old["mlp"] + curves["mlp"],
                                   "real": {k: old["real"].get(k, []) + curves["real"][k] for k in ("avf", "mlp")}}
    if cfg.note:
        merged["note"] = cfg.note
    atomic_write_json(cfg.into, merged)
    print(f"report: {cfg.into}")
    return merged


def main(cfg: Config) -> dict:
    if not cfg.seeds:
        raise VmavcError("--seeds needs at least one seed")
    for s in cfg.seeds:
        check_seed(s, "--seeds")
    folder = cfg.runs / cfg.env
    if cfg.carry is not None and cfg.into is None:
        raise VmavcError("--carry gives the cells of a merge: it needs --into")
    if cfg.dreamer_cells is not None and cfg.into is None:
        raise VmavcError("--dreamer-cells gives the cells of a merge: it needs --into")
    if cfg.into is not None:  # reads the seeds' reports, writes only --into
        return merge_into(cfg, folder)
    methods = compare.check_methods(cfg.methods, cfg.env)
    spec = get_spec(cfg.env)
    require_writable(folder, "--runs")
    if cfg.curve_episodes < 0:
        raise VmavcError(f"--curve-episodes must be >= 0, got {cfg.curve_episodes}")
    if cfg.ray_retries < 0:
        raise VmavcError(f"--ray-retries must be >= 0, got {cfg.ray_retries}")
    failed: dict[int, str] = {}
    if cfg.aggregate_only:
        reports = seed_reports(cfg, folder)
        methods = tuple(m for m in compare.METHODS if any(m in r["methods"] for r in reports))
    else:
        reports, failed = run_seeds(cfg, methods)
        if not reports:
            raise VmavcError("every seed failed: " + "; ".join(f"seed {s}: {m}" for s, m in failed.items()))
    seeds = [r["seed"] for r in reports]
    runs = [Run.of_seed(folder, seed, cfg.env) for seed in seeds]
    keys = ("mean_return", *spec.outcomes)
    agg = compare.aggregate(reports, methods, keys)
    split = {"name": cfg.eval.split, "episodes": cfg.eval.episodes,
             "validation": "episode_seed(seed + %d, i)" % cfg.eval.seed_offset,
             "test": "episode_seed(seed + %d, i)" % cfg.eval.test_seed_offset,
             "base_seeds": {s: eval_base_seed(dataclasses.replace(cfg, seed=s)) for s in seeds}}
    variance = {r["seed"]: r["gradient_variance"] for r in reports if r.get("gradient_variance")}
    world = {seed: world_steps(run) for seed, run in zip(seeds, runs)}
    curves = compare.critic_curves(runs)
    # the first seed's figures of the real and the dream episode (Figs. 8, 13-15), beside the results
    figures = {}
    for path in figures_of(runs[0]):
        if path.exists():
            shutil.copyfile(path, folder / path.name)
            figures[path.name] = seeds[0]
    report = {"env": cfg.env, "machine": machine(),
              "seeds": seeds, "failed": failed, "methods": {m: compare.METHODS[m] for m in methods}, "evaluation": split,
              "aggregate": agg, "gradient_variance": variance, "cost": compare.costs(reports, methods, world),
              "critic_curves": curves, "figures": figures, **({"note": cfg.note} if cfg.note else {}),
              "per_seed": [{"seed": r["seed"], **{m: {k: v for k, v in r["methods"][m].items() if k != "returns"}
                                                  for m in methods if m in r["methods"]}} for r in reports]}
    atomic_write_json(folder / "comparison.json", report)
    md = [f"# {spec.gym_id}: {len(seeds)} seeds ({', '.join(map(str, seeds))}), "
          f"{cfg.eval.episodes} {cfg.eval.split} episodes each", ""]
    for key in keys:  # the outcome rates in %; the return with 2 digits where it is a few units (outcome envs)
        rate = key in spec.outcomes
        md += [f"## {key}" + (" (%)" if rate else ""), "",
               compare.table(agg, key, 100.0 if rate else 1.0, 1 if rate or not spec.outcomes else 2), ""]
    atomic_write_text(folder / "comparison.md", "\n".join(md))
    if curves["avf"] and curves["mlp"]:
        compare.critic_figure(curves, folder / "critics.png", f"{spec.gym_id}: PPO in the dream, AVF vs MLP critic")
    print("\n" + "\n".join(md))
    if variance:
        print("PGPE gradient variance (sum over dimensions) per seed, at the end of training: "
              + "; ".join(f"seed {s}: " + ", ".join(f"{k} {x:.4g}" for k, x in v["end"]["variance_total"].items())
                          for s, v in variance.items() if "end" in v))
    print(f"report: {folder / 'comparison.json'}")
    if failed:
        raise VmavcError(f"{len(failed)} of {len(cfg.seeds)} seeds failed (" + "; ".join(
            f"seed {s}: {m}" for s, m in failed.items()) + f"); {folder / 'comparison.json'} has the others; "
            "run the same command again to resume them")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
