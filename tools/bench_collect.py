"""Benchmark the collector against a plain gymnasium loop of step() + render().

Measures, in one run on this machine: frames/s of the raw loop (random actions, one process),
then of the collect stage with 1 and with 2 workers (crop, resize, HDF5 writes included,
worker start-up included), and prints each collector rate as a multiple of the raw rate.

    python tools/bench_collect.py --env cartpole --episodes 400
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from vmavc.agents.policies import make_policy  # noqa: E402
from vmavc.cli import run_tool  # noqa: E402
from vmavc.data.collect import collect  # noqa: E402
from vmavc.envs import get_spec  # noqa: E402


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    env: str = "cartpole"
    """environment short name"""
    episodes: int = 600
    """episodes per collector run"""
    raw_frames: int = 6000
    """frames of the raw step()+render() loop"""
    workers: tuple[int, ...] = (1, 2)
    """worker counts to measure"""
    seed: int = 0
    """seed of every run"""
    repeats: int = 3
    """rounds of (raw, collectors) interleaved; the medians are reported (this machine's speed drifts)"""


def raw_rate(env_name: str, frames: int, seed: int) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(get_spec(env_name).gym_id, render_mode="rgb_array")
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.render()
    t0, n = time.perf_counter(), 0
    while n < frames:
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        env.render()
        n += 1
        if term or trunc:
            env.reset()
            env.render()
            n += 1
    return n / (time.perf_counter() - t0)


def main(cfg: BenchConfig) -> dict:
    spec = get_spec(cfg.env)
    raws, rates = [], {w: [] for w in cfg.workers}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(cfg.repeats):
            raws.append(raw_rate(cfg.env, cfg.raw_frames, cfg.seed))
            for w in cfg.workers:
                path = Path(tmp) / f"r{r}w{w}.h5"
                s = collect(cfg.env, path, make_policy=make_policy, episodes=cfg.episodes, workers=w, seed=cfg.seed,
                            progress=False)
                rates[w].append(s["frames_per_s"])
                path.unlink()
    raw = float(np.median(raws))
    print(f"machine: {os.cpu_count()} cores; env {spec.gym_id}; seed {cfg.seed}; "
          f"{cfg.episodes} episodes per collector run; medians of {cfg.repeats} interleaved rounds")
    print(f"{'run':<28}{'frames/s':>10}{'x raw':>8}   all rounds")
    print(f"{'raw step()+render()':<28}{raw:>10.0f}{1.0:>8.2f}   {', '.join(f'{x:.0f}' for x in raws)}")
    out = {"raw": raw, "raw_all": raws}
    for w in cfg.workers:
        med = float(np.median(rates[w]))
        out[f"workers_{w}"], out[f"workers_{w}_all"] = med, rates[w]
        ratios = ", ".join(f"{x / y:.2f}" for x, y in zip(rates[w], raws))
        print(f"{f'collect, {w} worker(s)':<28}{med:>10.0f}{med / raw:>8.2f}   x raw per round: {ratios}")
    return out


if __name__ == "__main__":
    run_tool(main, BenchConfig)
