"""The temperature sweep of one env (World Models' table for Doom): per seed, the pipeline's
world model (run first where the seed has none, under ``RUNS/<env>/seed<k>``), one PPO controller
trained in its dream per temperature tau, each scored in the dream at its tau and on the same
held-out real episodes; the mean over seeds with 95% stratified-bootstrap intervals ->
``RUNS/<env>/temperature.json`` (read by ``tools/report.py``), ``temperature.md`` and
``temperature.png``.
    python tools/temperature.py --env cartpole --seeds 1 2 3 4 5
    python tools/temperature.py --env cartpole --seeds 1 --taus 0.5 1.0 2.0
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import eval_base_seed
from vmavc.envs import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, atomic_write_text, require_writable
from vmavc.lab import temperature
from vmavc.lab.compare import seed_configs, world_model
from vmavc.lab.config import LabConfig
from vmavc.seeding import check_seed
from vmavc.version import machine


@dataclass(frozen=True, kw_only=True)
class Config(LabConfig):
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5)
    """one world model per seed (--seed is not used)"""
    runs: Path = Path("runs")
    """parent folder of the per-seed roots (tools/experiment.py's)"""
    taus: tuple[float, ...] = temperature.TAUS
    """dream temperatures to train a controller at (World Models' Doom table: 0.1 0.5 1.0 1.15 1.3)"""


def main(cfg: Config) -> dict:
    if not cfg.seeds:
        raise VmavcError("--seeds needs at least one seed")
    for s in cfg.seeds:
        check_seed(s, "--seeds")
    taus = temperature.check_taus(cfg.taus)
    spec, folder = get_spec(cfg.env), cfg.runs / cfg.env
    require_writable(folder, "--runs")
    reports = []
    for c in seed_configs(cfg, folder, cfg.seeds):
        world_model(c)
        reports.append(temperature.run_seed(c, taus))
    agg = temperature.aggregate(reports, taus)
    report = {"env": cfg.env, "machine": machine(),
              "seeds": [r["seed"] for r in reports], "taus": list(taus), "ppo_total_steps": cfg.ppo.total_steps,
              "evaluation": {"name": cfg.eval.split, "episodes": cfg.eval.episodes,
                             "test": "episode_seed(seed + %d, i)" % cfg.eval.test_seed_offset,
                             "validation": "episode_seed(seed + %d, i)" % cfg.eval.seed_offset,
                             "base_seeds": {s: eval_base_seed(dataclasses.replace(cfg, seed=s)) for s in cfg.seeds},
                             "dream_episodes": temperature.DREAM_EPISODES},
              "aggregate": agg,
              "per_seed": [{"seed": r["seed"], **{k: {x: v[x] for x in ("dream_return", "real_return", "train")}
                                                  for k, v in r["taus"].items()}} for r in reports]}
    atomic_write_json(folder / "temperature.json", report)
    md = "\n".join([f"# {spec.gym_id}: the dream's temperature, {len(reports)} seeds "
                    f"({', '.join(str(r['seed']) for r in reports)}), {cfg.eval.episodes} {cfg.eval.split} episodes each",
                    "", temperature.table(agg, 2 if spec.outcomes else 1), ""])
    atomic_write_text(folder / "temperature.md", md)
    temperature.figure(agg, folder / "temperature.png", f"{spec.gym_id}: controllers trained at several dream temperatures")
    print("\n" + md)
    print(f"report: {folder / 'temperature.json'}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
