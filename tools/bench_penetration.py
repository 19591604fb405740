"""Benchmark the penetration mission: rendered frames per second and the reference policies.

Prints, as one table, the frames/s of observation drawing alone (64x64), of ``step()`` with
its observation (random actions, resets excluded from the timing), of ``render()``
(400x400 rgb_array), of the agent's egocentric view alone and of one agent decision (the default preset
``ego4zt``: 4 env steps and the view with its bearing tape), and the random and scripted reference results over
seeded real episodes, deciding every step and every 4th
(:func:`vmavc.envs.penetration.evaluate_reference`)::

    python stages/bench_penetration.py            # 2,000 steps, 100 episodes
    python stages/bench_penetration.py 500 20     # quicker
"""

from __future__ import annotations

import sys
import time

import numpy as np

from vmavc.envs.penetration import PenetrationEnv, evaluate_reference
from vmavc.envs.pixels import make_pixel_env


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
    print(f"reference policies over {episodes} seeded real episodes (seeds {seed}..{seed + episodes - 1}), deciding "
          "every env step (repeat 1) or every 4th (repeat 4, the agent's rate)")
    cols = ("success", "shot_down", "fuel_empty", "off_map", "truncated", "mean_return", "mean_length", "mean_decisions")
    print(f"  {'policy':<9} {'repeat':>6}" + "".join(f" {c:>11}" for c in cols) + f" {'seconds':>8}")
    for repeat in (1, 4):
        for policy in ("random", "scripted"):
            t0 = time.perf_counter()
            res = evaluate_reference(policy, episodes=episodes, seed=seed, action_repeat=repeat)
            secs = time.perf_counter() - t0
            cells = [f"{res[c]:>11.2f}" if c.startswith("mean") else f"{res[c]:>11.0%}" for c in cols]
            print(f"  {policy:<9} {repeat:>6}" + "".join(f" {c}" for c in cells) + f" {secs:>8.1f}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
