"""Dream fidelity check: replay held-out real episodes' actions in the dream and compare the
dream's return with the real one, per collecting policy (vmavc/agents/fidelity.py).
    python stages/dream_fidelity.py --env penetration
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from vmavc.agents.fidelity import dream_fidelity
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    split: str = "test"
    """episodes to replay: 'test' (held out) or 'train'"""
    repeats: int = 8
    """dream replays per episode"""
    max_episodes: int = 200
    """at most this many episodes per policy"""
    temperature: float = 1.0
    """tau of the dream"""


def main(cfg: Config) -> dict:
    r = dream_fidelity(cfg.ckpt_dir, cfg.data_dir, cfg.split, cfg.repeats, cfg.max_episodes, cfg.temperature, cfg.seed)
    print(f"{'policy':<40} {'episodes':>8} {'real return':>12} {'dream return':>13} {'corr':>6} {'ended early':>12}")
    for name, row in r["policies"].items():
        print(f"{name[:40]:<40} {row['episodes']:>8} {row['real_return']:>12.2f} {row['dream_return']:>13.2f} "
              f"{row['correlation']:>6.2f} {row['dream_ended_early']:>12.2f}")
    out = cfg.ckpt_dir / "dream_fidelity.json"
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(r, indent=2))
    tmp.replace(out)
    print(f"report: {out}")
    return r


if __name__ == "__main__":
    run_stage(main, Config)
