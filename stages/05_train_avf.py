"""Stage 5: pre-train the attention value function on the real encoded sequences (n-step
returns, Algorithm 1 step 5) -> checkpoints/<env>/avf.pt. PPO (stage 6) starts its critic here.
    python stages/05_train_avf.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass, field

from vmavc.checkpoint import load_checkpoint
from vmavc.cli import StageConfig, run_stage
from vmavc.data.latents import file_sha256
from vmavc.train.avf import AVFTrainConfig, pretrain_avf


@dataclass
class Config(StageConfig):
    train: AVFTrainConfig = field(default_factory=AVFTrainConfig)
    fresh: bool = False
    """retrain even if avf.pt matches the current MDN-RNN"""


def main(cfg: Config) -> dict:
    out, mdn_path = cfg.ckpt_dir / "avf.pt", cfg.ckpt_dir / "mdnrnn.pt"
    if not cfg.fresh and out.exists() and mdn_path.exists():
        done = load_checkpoint(out, "avf")
        if done["dataset"].get("mdnrnn_sha256") == file_sha256(mdn_path) and done["config"]["window"] == cfg.train.window:
            print(f"avf: {out} is up to date (use --fresh to retrain)")
            return {"skipped": True}
    t, max_batches = cfg.train, None
    if cfg.preset == "smoke":
        t.epochs, max_batches = 1, 3
    m = pretrain_avf(cfg.data_dir / "episodes.h5", cfg.data_dir / "latents.h5", cfg.ckpt_dir, t, seed=cfg.seed,
                     max_batches_per_epoch=max_batches)
    print(f"avf: n-step TD loss {m['losses'][0]:.3f} -> {m['loss']:.3f} over {len(m['losses'])} epochs; {m['seconds']:.0f} s")
    return m


if __name__ == "__main__":
    run_stage(main, Config)
