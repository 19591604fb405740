"""Stage 3: encode every frame of data/<env>/episodes.h5 with the VAE -> data/<env>/latents.h5.

Skipped when the latents already match the episode file and the VAE checkpoint.
    python stages/03_encode.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    fresh: bool = False
    """re-encode even if the latents are up to date"""


def main(cfg: Config) -> dict:
    pipeline.prepare(cfg, "03_encode")
    return pipeline.encode(cfg, fresh=cfg.fresh)


if __name__ == "__main__":
    run_stage(main, Config)
