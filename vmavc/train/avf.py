"""Pre-train the AVF on the real encoded sequences (the paper's Algorithm 1, step 5).

The MDN-RNN runs over each window of real latents to give the hidden states h_t (h_0 = 0 at
the window start); the AVF regresses n-step returns

    y_t = sum_{k<m} gamma^k r_{t+k} + gamma^m AVF(z_{t+m}, H_{t+m})   (episode goes on)
    y_t = sum_{k<m} gamma^k r_{t+k}                                    (it ends inside)

with m = min(n, steps left in the window) and the bootstrap value detached (a TD target).
Real rewards come from the episode file; terminations end the sum, truncations bootstrap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.checkpoint import save_checkpoint
from vmavc.config import env_settings
from vmavc.data.latents import LatentEpisodes, file_sha256
from vmavc.models.avf import AVF
from vmavc.models.mdnrnn import MDNRNN
from vmavc.train.common import TBLogger, check_finite, require_positive, setup_torch


@dataclass
class AVFTrainConfig:
    window: int = 16
    """hidden states the AVF attends over"""
    n_step: int = 5
    """n of the n-step returns"""
    epochs: int = 10
    """passes over the training windows"""
    batch_size: int = 64
    """windows per gradient step"""
    lr: float = 1e-3
    """Adam learning rate"""
    gamma: float | None = None
    """discount (default: the env's)"""
    threads: int = 0
    """torch threads (0 = one per core)"""
    device: str = "auto"
    """auto, cpu or cuda"""

    def validate(self) -> None:
        require_positive(self, "window", "n_step", "epochs", "batch_size", "lr")


def hidden_windows(h_seq: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """h_seq (B, L+1, H): h_0..h_L of a window (h_0 = 0). -> per-position history windows
    (B, L+1, n, H), oldest first, and masks (B, L+1, n): position t sees h_{t-n+1..t}."""
    b, l1, hdim = h_seq.shape
    pad = torch.cat([h_seq.new_zeros(b, window - 1, hdim), h_seq], dim=1)
    wins = pad.unfold(1, window, 1).permute(0, 1, 3, 2)  # (B, L+1, n, H)
    pos = torch.arange(l1, device=h_seq.device)
    offs = torch.arange(window, device=h_seq.device)
    mask = (pos[:, None] - (window - 1) + offs[None, :]) >= 0  # (L+1, n)
    return wins, mask.unsqueeze(0).expand(b, -1, -1)


def nstep_targets(rewards, done, mask, values, gamma: float, n: int) -> torch.Tensor:
    """rewards, done, mask (B, L); values (B, L+1), detached -> y (B, L) (see the module doc).

    Summing stops at a termination (no bootstrap), after n steps or at the window's last
    real step (bootstrap from the value at the next position, which exists: a window of L
    steps has L + 1 latents, so truncated episodes bootstrap from their final frame)."""
    b, L = rewards.shape
    y = torch.zeros_like(rewards)
    maskf, donef = mask.float(), done.float()
    for t in range(L):
        acc = torch.zeros(b, device=rewards.device)
        disc = torch.ones(b, device=rewards.device)
        alive = maskf[:, t].clone()
        m = torch.zeros(b, dtype=torch.long, device=rewards.device)
        for j in range(t, min(t + n, L)):
            valid = maskf[:, j] * (alive > 0).float()
            acc = acc + valid * disc * rewards[:, j]
            disc = torch.where(valid > 0, disc * gamma, disc)
            m = m + valid.long()
            alive = torch.where(valid > 0, alive * (1.0 - donef[:, j]), alive)
        boot = values.gather(1, (t + m).clamp(max=L)[:, None]).squeeze(1)
        y[:, t] = acc + alive * disc * boot
    return y


def pretrain_avf(episodes_path: Path, latents_path: Path, ckpt_dir: Path, cfg: AVFTrainConfig, *, seed: int = 0,
                 progress: bool = True, tensorboard: bool = True, max_batches_per_epoch: int | None = None) -> dict:
    cfg.validate()
    device = setup_torch(cfg.threads, cfg.device, seed)
    mdn = MDNRNN.load(ckpt_dir / "mdnrnn.pt", map_location=device).to(device)
    data = LatentEpisodes(latents_path, episodes_path)
    gamma = cfg.gamma if cfg.gamma is not None else env_settings(data.env).gamma
    avf = AVF(mdn.z_dim, mdn.hidden, cfg.window).to(device)
    opt = torch.optim.Adam(avf.parameters(), lr=cfg.lr)
    tb = TBLogger(ckpt_dir / "tb" / "avf_pretrain", tensorboard)
    seq_len, t0, losses = 32, time.perf_counter(), []
    step = 0
    for epoch in range(cfg.epochs):
        rng = np.random.default_rng([seed, epoch])
        w = data.windows("train", seq_len, rng)
        w = w[rng.permutation(len(w))]
        nb = -(-len(w) // cfg.batch_size)
        if max_batches_per_epoch:
            nb = min(nb, max_batches_per_epoch)
        ep_losses = []
        for j in tqdm(range(nb), desc=f"avf pre-train {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False):
            b = {k: torch.from_numpy(v).to(device) for k, v in
                 data.batch(w[j * cfg.batch_size : (j + 1) * cfg.batch_size], seq_len, rng).items()}
            with torch.no_grad():
                out, _ = mdn(b["z"][:, :-1], b["actions"])
                h_seq = torch.cat([torch.zeros_like(out.h[:, :1]), out.h], dim=1)  # h_0..h_L
            wins, wmask = hidden_windows(h_seq, cfg.window)
            B, L1 = h_seq.shape[:2]
            flat_v, _ = avf(b["z"].reshape(B * L1, -1), wins.reshape(B * L1, cfg.window, -1),
                            wmask.reshape(B * L1, cfg.window))
            values = flat_v.view(B, L1)
            rewards = b["rewards"]
            y = nstep_targets(rewards, b["done"], b["mask"], values.detach(), gamma, cfg.n_step)
            loss = ((values[:, :-1] - y).pow(2) * b["mask"]).sum() / b["mask"].sum().clamp_min(1)
            check_finite(loss.item(), f"AVF loss at epoch {epoch + 1}", ckpt_dir / "avf.pt")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            ep_losses.append(loss.item())
            step += 1
            tb.scalars(step, **{"avf_pretrain/loss": loss.item()})
        losses.append(float(np.mean(ep_losses)))
    tb.close()
    metrics = {"loss": losses[-1], "losses": losses, "gamma": gamma, "seconds": time.perf_counter() - t0}
    save_checkpoint(ckpt_dir / "avf.pt", "avf", avf.config, avf.state_dict(),
                    dataset={**mdn.checkpoint["dataset"], "mdnrnn_sha256": file_sha256(ckpt_dir / "mdnrnn.pt")},
                    metrics=metrics)
    return metrics
