"""Figures of the penetration mission: :func:`routes_figure` draws flown routes over their
true maps (sites, target), one panel per episode (matplotlib, imported only when drawing).
"""

from __future__ import annotations

from pathlib import Path

from vmavc.envs.penetration.dynamics import MAP_SIZE, TARGET_RADIUS
from vmavc.io import atomic_path


def routes_figure(episodes: list[dict], path: Path, cols: int = 4) -> Path:
    """One panel per real episode: radar (light blue) and engagement (red) circles, the target
    (green), the route with a dot per decision; titled with the outcome. ``episodes``: each
    ``{"infos": [info after reset, after each decision, ...], "actions": [...], "outcome": ...}``."""
    routes = [{"x": [i["x"] for i in e["infos"]], "y": [i["y"] for i in e["infos"]], "sites": e["infos"][-1]["sites"],
               "target": e["infos"][-1]["target"], "actions": e["actions"], "outcome": e["outcome"]} for e in episodes]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
    return Path(path)
