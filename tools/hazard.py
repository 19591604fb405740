"""Is the dream's failure hazard where the real one is? -> checkpoints/<env>/hazard_calibration.json
(envs whose spec gives the true hazard of a decision and the outcome that counts as the failure)

Per decision of the evaluation's own seeded episodes: the true failure probability (from the
true state) beside the MDN-RNN's p(done), teacher-forced and as the dream draws it, binned by
the true hazard.
    python tools/hazard.py --env penetration --episodes 100
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_stage
from vmavc.config import RunConfig, eval_base_seed
from vmavc.io import atomic_write_json
from vmavc.lab.hazard import hazard_calibration


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    env: str = "penetration"
    """environment (its spec must give decision_hazard and failure)"""
    episodes: int = 100
    """real episodes (the evaluation's first ones)"""
    draws: int = 16
    """draws of z_{t+1} from the mixture per decision for the dream's p(done)"""
    out: Path | None = None
    """report path (default: checkpoints/ENV/hazard_calibration.json)"""


def main(cfg: Config) -> dict:
    r = hazard_calibration(cfg.run.ckpt, cfg.env, cfg.episodes, seed=eval_base_seed(cfg), draws=cfg.draws,
                           temperature=cfg.dream.temperature)  # the evaluation's seeds
    path = atomic_write_json(cfg.out or cfg.run.record("hazard_calibration"), r, indent=1)
    print(f"{r['decisions']} decisions in {r['episodes']} episodes ({', '.join(f'{k} {v}' for k, v in r['outcomes'].items())}); "
          f"failures ({r['failure']}) {r['observed_failures']}, expected under the true hazard {r['expected_failures']:.1f}")
    print(f"  {'true hazard':<14} {'decisions':>9} {'mean true':>9} {'p teacher':>9} {'p dream':>9} {'fail':>5}")
    for b in r["bins"]:
        left, right = "(" if b["low"] == 0.0 else "[", "]" if b["high"] == 1.0 else ")"
        name = "0" if b["high"] == 0.0 else f"{left}{b['low']:g}, {b['high']:g}{right}"
        cells = "".join(f" {b[k]:>9.3f}" if b[k] is not None else f" {'-':>9}"
                        for k in ("mean_true", "mean_p_teacher", "mean_p_dream"))
        print(f"  {name:<14} {b['decisions']:>9}{cells} {b['failures']:>5}")
    print(f"report: {path}")
    return r


if __name__ == "__main__":
    run_stage(main, Config)
