"""Benchmark the dream against the real pixel env, in one run on this machine.

Dream steps/s of ``DreamVecEnv`` at batch 1, 256 and 1024 with the controller's forward pass
included (obs -> controller -> actions -> step), as torch tensors; beside it, the real pixel
env's steps/s (render, crop and resize included) measured in the same run.
    python tools/bench_dream.py --env cartpole --threads 1
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vmavc.cli import run_stage
from vmavc.envs import make_pixel_env
from vmavc.envs.dream import DreamVecEnv
from vmavc.models.controller import Controller, ControllerEnsemble, load_controller
from vmavc.models.mdnrnn import MDNRNN


@dataclass(frozen=True, kw_only=True)
class Config:
    env: str = "cartpole"
    """environment (its checkpoints/ENV/mdnrnn.pt and controller.pt are used when present)"""
    checkpoints: Path | None = None
    """folder with mdnrnn.pt (default: ./checkpoints/ENV); an untrained model of the default size otherwise"""
    batches: tuple[int, ...] = (1, 256, 1024)
    """dream batch sizes"""
    seconds: float = 3.0
    """time per measurement"""
    threads: int = 1
    """torch threads"""
    real_steps: int = 1000
    """real pixel env steps"""


def _model(cfg: Config) -> tuple[MDNRNN, Controller | ControllerEnsemble | None, str]:
    d = cfg.checkpoints or Path("checkpoints") / cfg.env
    if (d / "mdnrnn.pt").exists():
        mdn = MDNRNN.load(d / "mdnrnn.pt")
        ctrl = load_controller(d / "controller.pt") if (d / "controller.pt").exists() else None
        return mdn, ctrl, str(d)
    mdn = MDNRNN(32, 2, 256, 5)
    mdn.checkpoint = {"extra": {"dream": {"env": cfg.env, "start_mu": torch.zeros(4, 32), "start_logstd": torch.zeros(4, 32),
                                          "constant_reward": 1.0, "max_episode_steps": 200}}}
    return mdn, None, "untrained model of the default size"


def dream_rate(mdn, ctrl, batch: int, seconds: float) -> float:
    env = DreamVecEnv(model=mdn, num_envs=batch, as_tensors=True, seed=0)
    ctrl = ctrl or Controller(mdn.z_dim, mdn.hidden, mdn.n_actions)
    z_dim = mdn.z_dim
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        for _ in range(5):
            obs, *_ = env.step(ctrl.act(obs[:, :z_dim], obs[:, z_dim:], greedy=False))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            obs, *_ = env.step(ctrl.act(obs[:, :z_dim], obs[:, z_dim:], greedy=False))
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
    real = real_rate(cfg.env, cfg.real_steps)
    print(f"machine: {os.cpu_count()} cores, torch threads {cfg.threads}; model: {what}")
    print(f"{'':<28}{'steps/s':>10}{'x real':>9}")
    print(f"{'real pixel env':<28}{real:>10.0f}{1.0:>9.1f}")
    out = {"real": real}
    for b in cfg.batches:
        r = dream_rate(mdn, ctrl, b, cfg.seconds)
        out[f"dream_{b}"] = r
        print(f"{f'dream, batch {b}':<28}{r:>10.0f}{r / real:>9.1f}")
    return out


if __name__ == "__main__":
    run_stage(main, Config)
