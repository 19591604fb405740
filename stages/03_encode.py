"""Stage 3: encode every frame of data/<env>/episodes.h5 with the VAE -> data/<env>/latents.h5.

Skipped when the latents already match the episode file and the VAE checkpoint.
    python stages/03_encode.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass

from vmavc.checkpoint import resolve_device
from vmavc.cli import StageConfig, run_stage
from vmavc.data.latents import encode_episodes, latents_valid
from vmavc.models.vae import VAE
from vmavc.train.common import check_same_data, dataset_identity, setup_torch


@dataclass
class Config(StageConfig):
    batch: int = 512
    """frames per encoder batch"""
    device: str = "auto"
    """auto, cpu or cuda"""
    threads: int = 0
    """torch threads (0 = one per core)"""
    fresh: bool = False
    """re-encode even if the latents are up to date"""


def main(cfg: Config) -> dict:
    episodes, vae_path, out = cfg.data_dir / "episodes.h5", cfg.ckpt_dir / "vae.pt", cfg.data_dir / "latents.h5"
    device = setup_torch(cfg.threads, cfg.device, cfg.seed)
    dataset = dataset_identity(episodes)
    if not cfg.fresh and latents_valid(out, episodes, vae_path):
        print(f"encode: {out} is up to date")
        return {"skipped": True, "path": str(out)}
    vae = VAE.load(vae_path, map_location=resolve_device(cfg.device)).to(device)
    check_same_data(vae.checkpoint, dataset, vae_path)
    summary = encode_episodes(episodes, vae, vae_path, out, cfg.batch)
    print(f"encode: {summary['frames']} frames -> {out} (z={summary['z_dim']})")
    return summary


if __name__ == "__main__":
    run_stage(main, Config)
