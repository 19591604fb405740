"""Is the dream's shot-down hazard where the real one is? -> checkpoints/penetration/hazard_calibration.json

Per decision of the evaluation's own seeded episodes: the true shot-down probability (from
the true state) beside the MDN-RNN's p(done), teacher-forced and as the dream draws it,
binned by the true hazard.
    python stages/penetration_hazard.py --env penetration --episodes 100
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from vmavc.agents.hazard import hazard_calibration
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    env: str = "penetration"
    """environment (the hazard calibration exists for the penetration mission only)"""
    episodes: int = 100
    """real episodes (the evaluation's first ones)"""
    draws: int = 16
    """draws of z_{t+1} from the mixture per decision for the dream's p(done)"""
    temperature: float = 1.0
    """mixture temperature of those draws"""
    out: Path | None = None
    """report path (default: checkpoints/penetration/hazard_calibration.json)"""


def main(cfg: Config) -> dict:
    if cfg.preset == "smoke":
        cfg.episodes, cfg.draws = min(cfg.episodes, 2), min(cfg.draws, 4)
    r = hazard_calibration(cfg.ckpt_dir, cfg.episodes, seed=cfg.seed + 1000, draws=cfg.draws,
                           temperature=cfg.temperature)  # the evaluation's seeds
    path = Path(cfg.out or cfg.ckpt_dir / "hazard_calibration.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(r, indent=1))
    os.replace(tmp, path)
    print(f"{r['decisions']} decisions in {r['episodes']} episodes ({', '.join(f'{k} {v}' for k, v in r['outcomes'].items())}); "
          f"shot down {r['observed_shot_downs']}, expected under the true hazard {r['expected_shot_downs']:.1f}")
    print(f"  {'true hazard':<14} {'decisions':>9} {'mean true':>9} {'p teacher':>9} {'p dream':>9} {'shot':>5}")
    for b in r["bins"]:
        left, right = "(" if b["low"] == 0.0 else "[", "]" if b["high"] == 1.0 else ")"
        name = "0" if b["high"] == 0.0 else f"{left}{b['low']:g}, {b['high']:g}{right}"
        cells = "".join(f" {b[k]:>9.3f}" if b[k] is not None else f" {'-':>9}"
                        for k in ("mean_true", "mean_p_teacher", "mean_p_dream"))
        print(f"  {name:<14} {b['decisions']:>9}{cells} {b['shot_down']:>5}")
    print(f"report: {path}")
    return r


if __name__ == "__main__":
    run_stage(main, Config)
