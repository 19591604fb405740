"""At which temperature do the dream's own rollouts predict the real success rate? The run's final
controller flown in its dream (``eval.json``'s ``calibration.dream_rollouts``: no shield, from the
dream's starts) at each of ``--temperatures``, read with the dream's hazard and pessimism and as
fitted, beside the real rates of the run's evaluation (``eval.json``) -> rollout_temperature.json
(envs whose M has a terminal-reward head). The calibration's temperature is
``--eval.rollout-temperature`` (the penetration mission's spec: 0.2, chosen with this).
    python tools/rollout_temperature.py --env penetration --root runs/penetration/seed15 --seed 15
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import RunConfig, dream_chance
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    env: str = "penetration"
    """environment of the finished run under --root (its M with a terminal-reward head)"""
    temperatures: tuple[float, ...] = (1.0, 0.6, 0.4, 0.3, 0.2, 0.1, 0.05)
    """the dream's temperatures to fly the controller at"""
    episodes: int = 1000
    """dream episodes per temperature and reading"""
    out: Path | None = None
    """report path (default: checkpoints/ENV/rollout_temperature.json)"""


def main(cfg: Config) -> dict:
    from vmavc.agents.agent import Agent
    from vmavc.agents.evaluate import dream_outcomes
    from vmavc.train.common import setup_torch

    run = cfg.run
    if not run.eval_json().exists():
        raise VmavcError(f"{run.eval_json()} is missing: the run's real evaluation comes first (stages/07_evaluate.py)")
    if any(not t > 0 for t in cfg.temperatures) or not cfg.temperatures:
        raise VmavcError(f"--temperatures must be positive numbers, got {cfg.temperatures}")
    setup_torch(cfg.threads, "cpu", cfg.seed)
    real = json.loads(run.eval_json().read_text())
    agent = Agent(run.ckpt, batch=1, env=cfg.env)
    if not agent.mdn.terminal_reward:
        raise VmavcError(f"{run.mdnrnn}: M has no terminal-reward head, so a dream ending is neither a success nor a failure")
    saved = json.loads(run.config.read_text())["config"]  # the run's own dream settings
    chance, seed = dream_chance(saved), real["seed"]
    rows = [{"temperature": t, "the_dream": dream_outcomes(agent, seed, chance, cfg.episodes, temperature=t),
             "done_head": dream_outcomes(agent, seed, None, cfg.episodes, temperature=t)} for t in cfg.temperatures]
    out = {"env": cfg.env, "run": str(run.ckpt), "chance": chance, "real": {
        k: real[k] for k in ("success_rate", "episodes", "split") if k in real}, "shield": "shield" in real, "rows": rows}
    path = atomic_write_json(cfg.out or run.record("rollout_temperature"), out, indent=1)
    print(f"real success {100 * real['success_rate']:.1f}% over {real['episodes']} episodes"
          + (" (with the shield)" if out["shield"] else "") + f"; the dream's reading {chance}")
    for r in rows:
        d, h = r["the_dream"], r["done_head"]
        print(f"  temperature {r['temperature']:g}: the dream {100 * d['success_rate']:.1f}% "
              f"({100 * (d['success_rate'] - real['success_rate']):+.1f}), as fitted {100 * h['success_rate']:.1f}%")
    print(f"report: {path}")
    return out


if __name__ == "__main__":
    run_stage(main, Config)
