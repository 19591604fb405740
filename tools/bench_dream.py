"""Benchmark the dream against its own limit and against the real pixel env, in one run.

On one thread (``--threads``) and at batch 1024 (``--batch``), in interleaved rounds (the
machine's speed drifts by 15-20% within minutes, so one long run of each would compare two
machines), medians over the rounds:

- the **bare LSTM cell** of the MDN-RNN's size (``nn.LSTMCell(Z + A, H)`` on a ready input):
  the limit the issue sets, a dream can do no better without a faster cell;
- the dream's own cell (:meth:`MDNRNN._dream_cell`) alone;
- the **full dream step**: ``DreamVecEnv.step`` on the controller's actions, the controller's
  forward pass included (obs -> controller -> actions -> step), as torch tensors.

Target: the full step at >= 90% of the bare cell's rate. Then the dream at batch 1 and 256
and the real pixel env (render, crop and resize included), as before.
    python tools/bench_dream.py --env cartpole --threads 1
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vmavc.cli import run_tool
from vmavc.envs import make_pixel_env
from vmavc.envs.dream import DreamVecEnv
from vmavc.errors import VmavcError
from vmavc.models.controller import Controller, ControllerEnsemble, load_controller
from vmavc.models.mdnrnn import MDNRNN
from vmavc.run import Run

TARGET = 0.90


@dataclass(frozen=True, kw_only=True)
class Config:
    env: str = "cartpole"
    """environment (its checkpoints/ENV/mdnrnn.pt and controller.pt are used when present)"""
    checkpoints: Path | None = None
    """folder with a trained mdnrnn.pt (an error if it has none; default: ./checkpoints/ENV, or an untrained
    model of the default size where that has none)"""
    batch: int = 1024
    """the batch of the comparison against the bare cell"""
    rounds: int = 15
    """interleaved rounds (medians over them)"""
    steps: int = 40
    """steps per measurement in a round"""
    batches: tuple[int, ...] = (1, 256)
    """other dream batch sizes, measured after the comparison"""
    seconds: float = 2.0
    """time per measurement of the other batch sizes"""
    threads: int = 1
    """torch threads"""
    real_steps: int = 1000
    """real pixel env steps"""


def _model(cfg: Config) -> tuple[MDNRNN, Controller | ControllerEnsemble, str]:
    run = Run(cfg.checkpoints) if cfg.checkpoints is not None else Run.of(".", cfg.env)
    if run.mdnrnn.exists():
        mdn = MDNRNN.load(run.mdnrnn)
        ctrl = load_controller(run.controller()) if run.controller().exists() else None
        what = str(run.ckpt)
    elif cfg.checkpoints is not None:  # a folder was named: benchmark its M or nothing
        raise VmavcError(f"--checkpoints {cfg.checkpoints} holds no trained M ({run.mdnrnn.name}): "
                         "give a run's checkpoint folder, or leave --checkpoints out for an untrained model")
    else:
        mdn, ctrl = MDNRNN(32, 2, 256, 5), None
        what = f"untrained model of the default size (no {run.mdnrnn} and no --checkpoints given)"
        mdn.checkpoint = {"extra": {"dream": {"env": cfg.env, "start_mu": torch.zeros(4, 32), "start_logstd": torch.zeros(4, 32),
                                              "constant_reward": 1.0, "max_episode_steps": 200}}}
    return mdn, ctrl or Controller(mdn.z_dim, mdn.hidden, mdn.n_actions), what


class _Dream:
    """A dream with its controller, one step per call."""

    def __init__(self, mdn, ctrl, batch: int):
        self.env, self.ctrl, self.z_dim = DreamVecEnv(model=mdn, num_envs=batch, as_tensors=True, seed=0), ctrl, mdn.z_dim
        self.obs, _ = self.env.reset(seed=0)

    def __call__(self):
        o = self.obs
        self.obs, *_ = self.env.step(self.ctrl.act(o[:, : self.z_dim], o[:, self.z_dim :], greedy=False))


def interleaved(fns: dict, rounds: int, steps: int) -> dict[str, float]:
    """Median seconds per call of each function over ``rounds`` round-robin rounds."""
    per = {k: [] for k in fns}
    for f in fns.values():
        for _ in range(3):
            f()
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                f()
            per[k].append((time.perf_counter() - t0) / steps)
    return {k: statistics.median(v) for k, v in per.items()}


def against_cell(mdn: MDNRNN, ctrl, batch: int, rounds: int, steps: int) -> dict[str, float]:
    """Steps/s of the bare LSTM cell, the dream's cell and the full dream step at ``batch``."""
    g = torch.Generator().manual_seed(0)
    cell = torch.nn.LSTMCell(mdn.z_dim + mdn.n_actions, mdn.hidden)
    x = torch.randn(batch, mdn.z_dim + mdn.n_actions, generator=g)
    hc = (torch.randn(batch, mdn.hidden, generator=g), torch.randn(batch, mdn.hidden, generator=g))
    fns = {"bare LSTM cell": lambda: cell(x, hc), "the dream's cell": lambda: mdn._dream_cell(x, hc),
           "full dream step": _Dream(mdn, ctrl, batch)}
    with torch.no_grad():
        sec = interleaved(fns, rounds, steps)
    return {k: batch / s for k, s in sec.items()}


def dream_rate(mdn, ctrl, batch: int, seconds: float) -> float:
    step = _Dream(mdn, ctrl, batch)
    with torch.no_grad():
        for _ in range(5):
            step()
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            step()
            n += 1
    return n * batch / (time.perf_counter() - t0)


def real_rate(env_name: str, steps: int) -> float:
    env = make_pixel_env(env_name)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main(cfg: Config) -> dict:
    torch.set_num_threads(cfg.threads)
    mdn, ctrl, what = _model(cfg)
    mdn.eval()
    print(f"machine: {os.cpu_count()} cores, torch threads {cfg.threads}; model: {what}")
    print(f"batch {cfg.batch}, medians of {cfg.rounds} interleaved rounds of {cfg.steps} steps")
    rates = against_cell(mdn, ctrl, cfg.batch, cfg.rounds, cfg.steps)
    bare = rates["bare LSTM cell"]
    for k, r in rates.items():
        print(f"  {k:<22}{r:>10.0f} steps/s {r / bare:>6.2f}x the bare cell")
    ratio = rates["full dream step"] / bare
    print(f"full dream step / bare LSTM cell: {ratio:.2f} (target >= {TARGET:.2f}: {'met' if ratio >= TARGET else 'missed'})")
    out = {"batch": cfg.batch, **{k.replace(' ', '_').replace("'", ''): v for k, v in rates.items()}, "ratio": ratio}
    real = real_rate(cfg.env, cfg.real_steps)
    out["real"] = real
    print(f"{'':<28}{'steps/s':>10}{'x real':>9}")
    print(f"{'real pixel env':<28}{real:>10.0f}{1.0:>9.1f}")
    for b in cfg.batches:
        r = dream_rate(mdn, ctrl, b, cfg.seconds)
        out[f"dream_{b}"] = r
        print(f"{f'dream, batch {b}':<28}{r:>10.0f}{r / real:>9.1f}")
    return out


if __name__ == "__main__":
    run_tool(main, Config)
