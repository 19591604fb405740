"""Where a trained agent really flies on the penetration mission: its routes over the true
map (sites, target), one panel per seeded real episode, with the outcome of each.

The episodes are the evaluation's own (episode ``i`` reset with ``episode_seed(seed, i)``),
so the panels show the first episodes behind ``eval.json``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vmavc.agents.policy import Agent
from vmavc.data.collect import episode_seed
from vmavc.envs.pixels import make_pixel_env
from vmavc.errors import VmavcError


def fly_routes(ckpt_dir: Path, episodes: int = 12, seed: int = 1000) -> list[dict]:
    """Greedy real episodes of the agent in ``ckpt_dir``: per episode the positions after each
    decision (``x``, ``y``, m), the map (``sites``, ``target``), ``outcome`` and ``actions``."""
    if episodes < 1:
        raise VmavcError(f"--episodes must be positive, got {episodes}")
    agent = Agent(ckpt_dir, batch=1)
    env_name = agent.mdn.checkpoint["extra"]["dream"]["env"]
    if env_name != "penetration":
        raise VmavcError(f"routes are drawn for the penetration mission, not {env_name}")
    env = make_pixel_env(env_name, agent.vae.checkpoint["dataset"]["obs_preset"])
    routes = []
    for i in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, i))
        agent.reset()
        xs, ys, actions, done = [info["x"]], [info["y"]], [], False
        while not done:
            a, _ = agent.act(obs[None])
            obs, _, term, trunc, info = env.step(int(a[0]))
            xs.append(info["x"])
            ys.append(info["y"])
            actions.append(int(a[0]))
            done = term or trunc
        routes.append({"x": xs, "y": ys, "actions": actions, "sites": info["sites"], "target": info["target"],
                       "outcome": info["outcome"] or "truncated"})
    env.close()
    return routes


def routes_figure(routes: list[dict], path: Path, cols: int = 4) -> Path:
    """One panel per route: radar (light blue) and engagement (red) circles, the target
    (green), the route with a dot per decision; titled with the outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmavc.envs.penetration import MAP_SIZE, TARGET_RADIUS

    rows = -(-len(routes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows), squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for ax, r in zip(axes.flat, routes):
        ax.set_axis_on()
        for sx, sy, r_radar, r_engage in r["sites"]:
            ax.add_patch(plt.Circle((sx, sy), r_radar, color="lightblue"))
            ax.add_patch(plt.Circle((sx, sy), r_engage, color="salmon"))
        ax.add_patch(plt.Circle(r["target"], TARGET_RADIUS, color="green"))
        ax.plot(r["x"], r["y"], "k.-", ms=3, lw=1)
        ax.set(xlim=(0, MAP_SIZE), ylim=(0, MAP_SIZE), aspect="equal", xticks=[], yticks=[])
        ax.set_title(f"{r['outcome']} ({len(r['actions'])} decisions)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def outcome_counts(routes: list[dict]) -> dict[str, int]:
    names, counts = np.unique([r["outcome"] for r in routes], return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts)}
