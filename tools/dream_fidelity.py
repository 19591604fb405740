"""Dream fidelity check: replay held-out real episodes' actions in the dream and compare the
dream's return with the real one, per collecting policy (vmavc/lab/fidelity.py)
-> checkpoints/<env>/dream_fidelity.json.
    python tools/dream_fidelity.py --env penetration
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.io import atomic_write_json
from vmavc.lab.fidelity import dream_fidelity


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    split: Literal["test", "train"] = "test"
    """episodes to replay: 'test' (held out) or 'train'"""
    repeats: int = 8
    """dream replays per episode"""
    max_episodes: int = 200
    """at most this many episodes per policy"""


def main(cfg: Config) -> dict:
    r = dream_fidelity(cfg.run, cfg.split, cfg.repeats, cfg.max_episodes, cfg.dream.temperature,
                       cfg.seed, env=cfg.env)
    print(f"{'policy':<40} {'episodes':>8} {'real return':>12} {'dream return':>13} {'corr':>6} {'ended early':>12}")
    for name, row in r["policies"].items():
        print(f"{name[:40]:<40} {row['episodes']:>8} {row['real_return']:>12.2f} {row['dream_return']:>13.2f} "
              f"{row['correlation']:>6.2f} {row['dream_ended_early']:>12.2f}")
    out = atomic_write_json(cfg.run.record("dream_fidelity"), r)
    print(f"report: {out}")
    return r


if __name__ == "__main__":
    run_stage(main, Config)
