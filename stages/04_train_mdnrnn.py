"""Stage 4: train the MDN-RNN on data/<env>/latents.h5 -> checkpoints/<env>/mdnrnn.pt.

Resumes from checkpoints/<env>/mdnrnn_last.pt unless --fresh; a finished run is skipped.
    python stages/04_train_mdnrnn.py --env cartpole
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from vmavc.cli import StageConfig, run_stage
from vmavc.train.mdnrnn import MDNTrainConfig, train_mdnrnn


@dataclass
class Config(StageConfig):
    train: MDNTrainConfig = field(default_factory=MDNTrainConfig)
    fresh: bool = False
    """start over instead of resuming from the last checkpoint"""
    init_from: Path | None = None
    """start a fresh run from this checkpoint's weights (an iterative round: the previous model)"""


def main(cfg: Config) -> dict:
    t, max_batches = cfg.train, None
    if cfg.preset == "smoke":
        t.epochs, t.hidden, max_batches = min(t.epochs or 2, 2), 32, 4
    m = train_mdnrnn(cfg.data_dir / "episodes.h5", cfg.data_dir / "latents.h5", cfg.ckpt_dir, t, seed=cfg.seed,
                     fresh=cfg.fresh, max_batches_per_epoch=max_batches, init_from=cfg.init_from)
    if m["skipped"]:
        print(f"mdnrnn: already trained for {m['epochs']} epochs in {cfg.ckpt_dir} (use --fresh to retrain)")
    else:
        print(f"mdnrnn: val nll {m['nll']:.2f} vs baseline 'next z = z' {m['baseline_nll']:.2f}; "
              f"done auc {m['done_auc']:.4f}, f1 {m['done_f1']:.3f}; {m['sequences_per_s']:.0f} seq/s; {m['seconds']:.0f} s")
    return m


if __name__ == "__main__":
    run_stage(main, Config)
