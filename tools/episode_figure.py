"""The penetration mission agent's real routes over the true maps -> checkpoints/penetration/routes.png.

The first ``--episodes`` of the evaluation's own seeded episodes, one panel each.
    python stages/penetration_routes.py --env penetration --episodes 12
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc.agents.routes import fly_routes, outcome_counts, routes_figure
from vmavc.cli import StageConfig, run_stage


@dataclass
class Config(StageConfig):
    env: str = "penetration"
    """environment (routes exist for the penetration mission only)"""
    episodes: int = 12
    """real episodes drawn (the evaluation's first ones)"""
    out: Path | None = None
    """figure path (default: checkpoints/penetration/routes.png)"""


def main(cfg: Config) -> dict:
    if cfg.preset == "smoke":
        cfg.episodes = min(cfg.episodes, 2)
    routes = fly_routes(cfg.ckpt_dir, cfg.episodes, seed=cfg.seed + 1000)  # the evaluation's seeds
    path = routes_figure(routes, cfg.out or cfg.ckpt_dir / "routes.png")
    print(f"routes: {path} ({', '.join(f'{k} {v}' for k, v in outcome_counts(routes).items())})")
    return {"path": path, "routes": routes}


if __name__ == "__main__":
    run_stage(main, Config)
