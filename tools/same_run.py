"""Are two runs the same? Every model checkpoint both runs hold (``*.pt``: every tensor of its
weights and training state) and every evaluation (``eval*.json``: each episode's return,
length and outcome rates, the dream's return) compared to the bit; times, speeds, paths and
library versions, which differ from one process to the next, are left out. For a change that
must change no number: run the same command before and after it, into two roots, then

    python tools/same_run.py --a ROOT_BEFORE --b ROOT_AFTER --env cartpole

Exit status 0 when every compared file is identical, 1 when one differs (each named).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vmavc.cli import run_tool
from vmavc.errors import VmavcError
from vmavc.run import Run

# what differs between two processes running the same computation
VOLATILE = {"seconds", "steps_per_s", "images_per_s", "sequences_per_s", "frames_per_s", "created", "versions", "path",
            "checkpoints", "dataset", "updated", "command", "root", "mdnrnn_path", "vae_path", "time", "wall_seconds",
            "init_sha256"}  # a hash of a file whose bytes hold its times
# the global Python and numpy generators a resume point records are seeded by nothing (no number is drawn from them)
UNSEEDED = ("python", "numpy")
EVAL_KEYS = ("returns", "lengths", "env_lengths", "mean_return", "std_return", "dream_mean_return", "real_env_steps",
             "real_decisions", "episodes", "reset_seeds")


@dataclass(frozen=True)
class Config:
    a: Path
    """the first run's root"""
    b: Path
    """the second run's root"""
    env: str = "cartpole"
    """the env both runs trained"""


def _same(x, y, where: str, out: list[str]) -> None:
    if isinstance(x, torch.Tensor) or isinstance(y, torch.Tensor):
        if not (isinstance(x, torch.Tensor) and isinstance(y, torch.Tensor) and x.dtype == y.dtype
                and x.shape == y.shape and torch.equal(x, y)):
            out.append(where)
    elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")):
            out.append(where)
    elif isinstance(x, dict) and isinstance(y, dict):
        for k in sorted(set(x) | set(y), key=str):
            if k in VOLATILE or (where.endswith(".rng") and k in UNSEEDED):
                continue
            if k not in x or k not in y:
                out.append(f"{where}.{k} (in one only)")
            else:
                _same(x[k], y[k], f"{where}.{k}", out)
    elif isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        if len(x) != len(y):
            out.append(f"{where} (lengths {len(x)} and {len(y)})")
        for i, (u, v) in enumerate(zip(x, y)):
            _same(u, v, f"{where}[{i}]", out)
    elif isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return
    elif x != y:
        out.append(where)


def compare_runs(a: Run, b: Run) -> dict[str, list[str]]:
    """Per file both runs hold: the places where they differ (empty: identical)."""
    names = sorted({p.name for p in a.ckpt.iterdir()} & {p.name for p in b.ckpt.iterdir()})
    out: dict[str, list[str]] = {}
    for name in names:
        pa, pb = a.ckpt / name, b.ckpt / name
        diffs: list[str] = []
        if name.endswith(".pt"):
            _same(torch.load(pa, map_location="cpu", weights_only=False), torch.load(pb, map_location="cpu", weights_only=False),
                  name, diffs)
        elif name.startswith("eval") and name.endswith(".json"):
            ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
            keys = [k for k in ja if k in EVAL_KEYS or k.endswith("_rate") or k in ("references", "shield", "members")]
            _same({k: ja.get(k) for k in keys}, {k: jb.get(k) for k in keys}, name, diffs)
        else:
            continue
        out[name] = diffs
    return out


def main(cfg: Config) -> int:
    a, b = Run.of(cfg.a, cfg.env), Run.of(cfg.b, cfg.env)
    for r in (a, b):
        if not r.ckpt.is_dir():
            raise VmavcError(f"no run of {cfg.env} under {r.root} (no {r.ckpt})")
    result = compare_runs(a, b)
    if not result:
        raise VmavcError(f"{a.ckpt} and {b.ckpt} hold no checkpoint or evaluation in common")
    for name, diffs in result.items():
        print(f"{name}: {'identical' if not diffs else 'DIFFERS at ' + ', '.join(diffs[:5])}")
    bad = [n for n, d in result.items() if d]
    print(f"{len(result) - len(bad)} of {len(result)} files identical" + (f"; differ: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    run_tool(lambda cfg: sys.exit(main(cfg)), Config)
