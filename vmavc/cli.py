"""What every stage script shares: common options, the default paths, and the error rule
(a :class:`~vmavc.errors.VmavcError` is printed as one line, exit status 2)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, TypeVar

import tyro

from vmavc.errors import VmavcError

REPO_ROOT = Path(__file__).resolve().parents[1]

C = TypeVar("C")


@dataclass
class StageConfig:
    env: str = "cartpole"
    """environment: cartpole, mountaincar, acrobot or penetration"""
    root: Path = REPO_ROOT
    """folder holding this project's data/ and checkpoints/"""
    preset: Literal["default", "smoke"] = "default"
    """'smoke': tiny settings that run in seconds (tests, quick looks)"""
    seed: int = 0
    """random seed"""

    @property
    def data_dir(self) -> Path:
        return Path(self.root) / "data" / self.env

    @property
    def ckpt_dir(self) -> Path:
        return Path(self.root) / "checkpoints" / self.env


def run_stage(main: Callable[[C], object], config_type: type[C], args: list[str] | None = None) -> None:
    """Parse ``config_type`` from the command line (tyro) and run ``main(cfg)``; bad input
    ends the process with one ``error: ...`` line and exit status 2."""
    # Nested settings groups (e.g. the VAE's) appear as plain --name options, without prefix.
    cfg = tyro.cli(config_type, args=args, config=(tyro.conf.OmitArgPrefixes,))
    try:
        main(cfg)
    except VmavcError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted: what was complete is saved; rerun the same command to continue", file=sys.stderr)
        sys.exit(130)
