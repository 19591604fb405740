"""The static HTML page (vmavc.viewer): every env with a trained world model under the given
run roots (``<root>/checkpoints/<env>``), frame by frame, and the results tables.
    python tools/viewer.py                                  # ./viewer.html from ./checkpoints/*
    python tools/viewer.py --roots runs/cartpole/seed1 runs/acrobot/seed1 --tables runs/report.md --out runs/report.html
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from vmavc.envs import env_names
from vmavc.errors import VmavcError
from vmavc.viewer import episode_view, write_page


@dataclass(frozen=True)
class Config:
    roots: tuple[Path, ...] = (Path("."),)
    """run roots, each holding checkpoints/<env>/ and data/<env>/"""
    tables: Path | None = None
    """a markdown file of results tables to show under the episodes (e.g. runs/report.md)"""
    out: Path = Path("viewer.html")
    """the page"""
    seed: int = 0
    """the dream's sampling seed"""


def runs_of(roots) -> list[tuple[Path, Path, str]]:
    """(checkpoint folder, episode file, env) of every env with a trained world model under ``roots``."""
    found = []
    for root in roots:
        for env in env_names():
            ck, ep = Path(root) / "checkpoints" / env, Path(root) / "data" / env / "episodes.h5"
            if (ck / "vae.pt").exists() and (ck / "mdnrnn.pt").exists() and ep.exists():
                found.append((ck, ep, env))
    return found


def main(cfg: Config) -> Path:
    found = runs_of(cfg.roots)
    if not found:
        raise VmavcError(f"no trained world model under {', '.join(map(str, cfg.roots))} (checkpoints/<env>/vae.pt and "
                         "mdnrnn.pt): run `make pipeline` first")
    if cfg.tables is not None and not cfg.tables.exists():
        raise VmavcError(f"--tables {cfg.tables} does not exist")
    views = [episode_view(ck, ep, env, seed=cfg.seed) for ck, ep, env in found]
    out = write_page(views, cfg.out, cfg.tables.read_text() if cfg.tables else None, title="vmavc: the dream beside the real env")
    print(f"viewer: {out} ({', '.join(v['title'] for v in views)}); open it in a browser, no server needed")
    return out


if __name__ == "__main__":
    try:
        main(tyro.cli(Config))
    except VmavcError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
