"""The static HTML page (vmavc.views.viewer): every env with a trained world model under the given
run roots (``<root>/checkpoints/<env>``), frame by frame, and the results tables.
    python tools/viewer.py                                  # ./viewer.html from ./checkpoints/*
    python tools/viewer.py --roots runs/cartpole/seed1 runs/acrobot/seed1 --tables runs/report.md --out runs/report.html
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import run_tool
from vmavc.errors import VmavcError
from vmavc.views.viewer import views_of, write_page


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


def main(cfg: Config) -> Path:
    if cfg.tables is not None and not cfg.tables.exists():
        raise VmavcError(f"--tables {cfg.tables} does not exist")
    views = views_of(cfg.roots, cfg.seed)
    out = write_page(views, cfg.out, cfg.tables.read_text() if cfg.tables else None, title="vmavc: the dream beside the real env")
    print(f"viewer: {out} ({', '.join(v['title'] for v in views)}); open it in a browser, no server needed")
    return out


if __name__ == "__main__":
    run_tool(main, Config)
