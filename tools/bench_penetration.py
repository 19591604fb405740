"""Benchmark the penetration mission: rendered frames per second and the reference policies.

Prints, as one table, the frames/s of observation drawing alone (64x64), of ``step()`` with
its observation (random actions, resets excluded from the timing), of ``render()``
(400x400 rgb_array), of the agent's egocentric view alone and of one agent decision (the default preset
``ego4zt``: 4 env steps and the view with its bearing tape), and the random and scripted reference results over
seeded real episodes at the agent's decision rate (:func:`vmavc.agents.evaluate.evaluate_policy`,
reset seeds ``episode_seed(seed, i)``)::

    python tools/bench_penetration.py            # 2,000 steps, 100 episodes
    python tools/bench_penetration.py 500 20     # quicker
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import tyro

from vmavc.agents.evaluate import evaluate_policy
from vmavc.cli import run_tool
from vmavc.envs import get_spec, make_pixel_env
from vmavc.envs.penetration import PenetrationEnv
from vmavc.errors import VmavcError
from vmavc.seeding import check_seed


def frames_per_second(steps: int, seed: int = 0) -> dict[str, float]:
    env = PenetrationEnv(render_mode="rgb_array")
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        env._get_obs()
    draw = steps / (time.perf_counter() - t0)

    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 3, size=steps)
    elapsed = 0.0
    for a in actions:
        t0 = time.perf_counter()
        *_, terminated, truncated, _ = env.step(int(a))
        elapsed += time.perf_counter() - t0
        if terminated or truncated:
            env.reset()
    step = steps / elapsed

    n_render = max(1, steps // 4)
    t0 = time.perf_counter()
    for _ in range(n_render):
        env.render()
    render = n_render / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.draw_egocentric((64, 64), view=800.0, tape=4)  # ego4zt's view
    ego = steps / (time.perf_counter() - t0)
    env.close()

    agent_env = make_pixel_env("penetration")  # the agent's view: ego4zt, a decision per 4 env steps
    agent_env.reset(seed=seed)
    elapsed, decisions = 0.0, max(1, steps // 4)
    for a in actions[:decisions]:
        t0 = time.perf_counter()
        *_, terminated, truncated, _ = agent_env.step(int(a))
        elapsed += time.perf_counter() - t0
        if terminated or truncated:
            agent_env.reset()
    agent_env.close()
    return {"obs 64x64 (draw only)": draw, "step + obs 64x64": step, "render() 400x400": render,
            "ego view 64x64 (draw only)": ego, "ego4zt decision (4 steps)": decisions / elapsed}


def main(steps: int = 2000, episodes: int = 100, seed: int = 0) -> None:
    fps = frames_per_second(steps, seed)
    print(f"frames/s over {steps} steps (one CPU process)")
    print(f"  {'what':<24} {'frames/s':>10}")
    for name, value in fps.items():
        print(f"  {name:<24} {value:>10.0f}")
    print()
    spec = get_spec("penetration")
    print(f"reference policies over {episodes} seeded real episodes (episode_seed({seed}, i)), deciding every "
          f"{spec.preset().action_repeat} env steps (the agent's rate)")
    cols = (*spec.outcomes, "mean_return", "mean_length")
    print(f"  {'policy':<9}" + "".join(f" {c:>15}" for c in cols) + f" {'seconds':>8}")
    for policy in spec.references:
        t0 = time.perf_counter()
        res = evaluate_policy("penetration", spec.default_obs, policy, episodes, seed)
        secs = time.perf_counter() - t0
        cells = [f"{res[c]:>15.2f}" if c.startswith("mean") else f"{res[c]:>15.0%}" for c in cols]
        print(f"  {policy:<9}" + "".join(f" {c}" for c in cells) + f" {secs:>8.1f}")


@dataclass(frozen=True)
class Config:
    steps: tyro.conf.Positional[int] = 2000
    """env steps of the frames/s measurements"""
    episodes: tyro.conf.Positional[int] = 100
    """seeded real episodes per reference policy"""
    seed: int = 0
    """the base seed of the episodes (episode_seed(seed, i))"""


def _main(cfg: Config) -> None:
    for name in ("steps", "episodes"):
        if not 1 <= getattr(cfg, name) <= 10**9:
            raise VmavcError(f"{name} must be an integer in [1, 1e9], got {getattr(cfg, name)}")
    main(cfg.steps, cfg.episodes, check_seed(cfg.seed))


if __name__ == "__main__":
    run_tool(_main, Config)
