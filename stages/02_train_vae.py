"""Stage 2: train the VAE on frames of data/<env>/episodes.h5 -> checkpoints/<env>/vae.pt.

Resumes from checkpoints/<env>/vae_last.pt unless --fresh; a finished run is skipped.
    python stages/02_train_vae.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass, field

from vmavc.cli import StageConfig, run_stage
from vmavc.train.vae import VAETrainConfig, train_vae


@dataclass
class Config(StageConfig):
    train: VAETrainConfig = field(default_factory=VAETrainConfig)
    fresh: bool = False
    """start over instead of resuming from the last checkpoint"""


def main(cfg: Config) -> dict:
    t = cfg.train
    if cfg.preset == "smoke":
        t.epochs, t.max_frames_per_epoch, t.val_frames, t.channels = 1, 256, 64, (8, 16, 32)
    m = train_vae(cfg.data_dir / "episodes.h5", cfg.ckpt_dir, t, seed=cfg.seed, fresh=cfg.fresh)
    if m["skipped"]:
        print(f"vae: already trained for {m['epochs']} epochs in {cfg.ckpt_dir} (use --fresh to retrain)")
    else:
        print(f"vae: val loss {m['loss']:.2f} (recon {m['recon']:.2f}, kl {m['kl']:.2f}, "
              f"mse/pixel {m['mse_per_pixel']:.5f}); {m['images_per_s']:.0f} img/s; {m['seconds']:.0f} s")
    return m


if __name__ == "__main__":
    run_stage(main, Config)
