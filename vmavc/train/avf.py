"""Pre-train the AVF on the real encoded sequences (the paper's Algorithm 1, step 5).

The MDN-RNN runs over each window of real latents to give the hidden states h_t (h_0 = 0 at
the window start); the AVF regresses n-step returns

    y_t = sum_{k<m} gamma^k r_{t+k} + gamma^m AVF(z_{t+m}, H_{t+m})   (episode goes on)
    y_t = sum_{k<m} gamma^k r_{t+k}                                    (it ends inside)

with m = min(n, steps left in the window) and the bootstrap value detached (a TD target).
Real rewards come from the episode file; terminations end the sum, truncations bootstrap.

The loss is an error against targets that bootstrap from the AVF itself: they start near the
untrained AVF's values (about 0) and grow towards the true values' scale as the values
propagate back from the episodes' ends (-1 a step and gamma 0.99 on Acrobot: towards -100), so
the loss may rise while the fit gets better. Each epoch therefore also logs the share of the
targets' variance the AVF explains (``explained``, 1 - loss / Var(y)) and the targets' mean
(``target_mean``): a critic that gets worse at what it is trained for has a falling ``explained``.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from vmavc.config import AVFConfig
from vmavc.data.latents import LatentEpisodes
from vmavc.errors import VmavcError
from vmavc.io import fault_point, file_sha256
from vmavc.models.avf import AVF
from vmavc.models.mdnrnn import MDNRNN, learnt_reward
from vmavc.run import Run
from vmavc.train.common import TBLogger, check_finite, setup_torch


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
    steps has L + 1 latents, so truncated episodes bootstrap from their final frame).
    Every start t at once: its k-th term is step t + k, the steps past the window masked out
    (a masked step adds an exact 0 and moves nothing, as if the sum had stopped there)."""
    b, L = rewards.shape
    r, d, mk = (torch.cat([x, x.new_zeros(b, n)], dim=1) for x in (rewards, done.float(), mask.float()))
    acc = torch.zeros(b, L, device=rewards.device)
    disc = torch.ones(b, L, device=rewards.device)
    alive = mk[:, :L].clone()
    m = torch.zeros(b, L, dtype=torch.long, device=rewards.device)
    for k in range(n):
        valid = mk[:, k : k + L] * (alive > 0).float()
        acc = acc + valid * disc * r[:, k : k + L]
        disc = torch.where(valid > 0, disc * gamma, disc)
        m = m + valid.long()
        alive = torch.where(valid > 0, alive * (1.0 - d[:, k : k + L]), alive)
    t = torch.arange(L, device=rewards.device)
    boot = values.gather(1, (t + m).clamp(max=L))
    return acc + alive * disc * boot


def target_moments(y: torch.Tensor, mask: torch.Tensor) -> tuple[float, float]:
    """The mean and variance of the targets ``y`` (B, L) over the real steps of ``mask``: the
    scale the TD loss is measured against (1 - loss / variance: the share of the targets'
    variance the AVF explains)."""
    with torch.no_grad():
        m = mask.float()
        n = m.sum().clamp_min(1)
        mean = (y * m).sum() / n
        return float(mean), float(((y - mean).pow(2) * m).sum() / n)


def avf_identity(cfg: AVFConfig, gamma: float) -> dict:
    """What makes two pre-trainings the same: the config and gamma (a ``min_steps`` of 0 is left
    out, so a run made before the floor existed stays complete)."""
    d = {**asdict(cfg), "gamma": gamma}
    if not d.get("min_steps"):
        d.pop("min_steps", None)
    return d


def batches_per_pass(cfg: AVFConfig, n_windows: int) -> int:
    """Gradient steps of one pass over ``n_windows`` windows (capped by ``max_batches_per_epoch``)."""
    nb = -(-n_windows // cfg.batch_size)
    return min(nb, cfg.max_batches_per_epoch) if cfg.max_batches_per_epoch else nb


def planned_epochs(cfg: AVFConfig, n_windows: int) -> tuple[int, int]:
    """-> (passes, batches per pass) of a pre-training over ``n_windows`` training windows: the
    config's ``epochs``, or more where they would give fewer than ``min_steps`` gradient steps."""
    nb = batches_per_pass(cfg, n_windows)
    if nb < 1:
        raise VmavcError("the AVF has no training windows: the episode file's training split is empty")
    return max(cfg.epochs, -(-cfg.min_steps // nb)), nb


def avf_complete(ckpt_dir: Path, cfg: AVFConfig, gamma: float) -> bool:
    """Is ``avf.pt`` a finished pre-training of this config on the current ``mdnrnn.pt``?"""
    run = Run(ckpt_dir)
    out, mdn_path = run.avf, run.mdnrnn
    if not (out.exists() and mdn_path.exists()):
        return False
    done = load_checkpoint(out, "avf")
    return (done["dataset"].get("mdnrnn_sha256") == file_sha256(mdn_path)
            and done["train_state"].get("avf_config") == avf_identity(cfg, gamma))


def pretrain_avf(episodes_path: Path, latents_path: Path, ckpt_dir: Path, cfg: AVFConfig, *, gamma: float, seed: int = 0,
                 progress: bool = True, tensorboard: bool = True, threads: int = 0, device: str = "auto") -> dict:
    """Pre-train the AVF on the MDN-RNN in ``ckpt_dir`` -> ``avf.pt``. ``avf_last.pt`` after every
    epoch is the resume point (a killed run goes on from its last epoch, as if uninterrupted)."""
    device = setup_torch(threads, device, seed)
    run = Run(ckpt_dir)
    mdn_path = run.mdnrnn
    mdn = MDNRNN.load(mdn_path, map_location=device).to(device)
    mdn_sha = file_sha256(mdn_path)
    data = LatentEpisodes(latents_path, episodes_path, learnt_reward(mdn.checkpoint))
    data.check_vae(run.vae, latents_path)
    want = mdn.checkpoint["dataset"].get("vae_sha256")
    if want and data.vae_sha256 and want != data.vae_sha256:  # M learnt the latents of another VAE
        raise VmavcError(f"{mdn_path} was trained on the latents of another VAE than those in {latents_path}: "
                         "rerun stage 4 (stages/04_train_mdnrnn.py --fresh) on them")
    avf = AVF(mdn.z_dim, mdn.hidden, cfg.window).to(device)
    opt = torch.optim.Adam(avf.parameters(), lr=cfg.lr)
    identity = avf_identity(cfg, gamma)
    dataset = {**mdn.checkpoint["dataset"], "mdnrnn_sha256": mdn_sha}
    last = run.last("avf")
    start, losses, explained, target_mean, batches = 0, [], [], [], []
    if last.exists():
        ck = load_checkpoint(last, "avf")
        if ck["dataset"].get("mdnrnn_sha256") == mdn_sha and ck["train_state"].get("avf_config") == identity:
            avf.load_state_dict(ck["state_dict"])
            opt.load_state_dict(ck["train_state"]["optimizer"])
            set_rng_state(ck["train_state"]["rng"])
            start, losses = ck["train_state"]["epoch"] + 1, list(ck["train_state"]["losses"])
            explained = list(ck["train_state"].get("explained", []))
            target_mean = list(ck["train_state"].get("target_mean", []))
            batches = list(ck["train_state"].get("batches", []))
    tb = TBLogger(run.tb("avf_pretrain"), tensorboard)
    seq_len, t0 = 32, time.perf_counter()
    epochs, _ = planned_epochs(cfg, len(data.windows("train", seq_len)))
    step = 0
    for epoch in range(start, epochs):
        rng = np.random.default_rng([seed, epoch])
        w = data.windows("train", seq_len, rng)
        w = w[rng.permutation(len(w))]
        nb = batches_per_pass(cfg, len(w))
        step = epoch * nb
        ep_losses, ep_var, ep_mean = [], [], []
        for j in tqdm(range(nb), desc=f"avf pre-train {epoch + 1}/{epochs}", disable=not progress, leave=False):
            b = {k: torch.from_numpy(v).to(device) for k, v in
                 data.batch(w[j * cfg.batch_size : (j + 1) * cfg.batch_size], seq_len, rng).items()}
            with torch.no_grad():
                h = mdn.hidden_states(b["z"][:, :-1], b["actions"])
                h_seq = torch.cat([torch.zeros_like(h[:, :1]), h], dim=1)  # h_0..h_L
            wins, wmask = hidden_windows(h_seq, cfg.window)
            B, L1 = h_seq.shape[:2]
            flat_v, _ = avf(b["z"].reshape(B * L1, -1), wins.reshape(B * L1, cfg.window, -1),
                            wmask.reshape(B * L1, cfg.window))
            values = flat_v.view(B, L1)
            rewards = b["rewards"]
            y = nstep_targets(rewards, b["done"], b["mask"], values.detach(), gamma, cfg.n_step)
            loss = ((values[:, :-1] - y).pow(2) * b["mask"]).sum() / b["mask"].sum().clamp_min(1)
            check_finite(loss.item(), f"AVF loss at epoch {epoch + 1}", last)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            ep_losses.append(loss.item())
            mean_y, var_y = target_moments(y, b["mask"])  # the loss is an error against targets that move with the AVF
            ep_var.append(var_y)
            ep_mean.append(mean_y)
            step += 1
            tb.scalars(step, **{"avf_pretrain/loss": loss.item()})
        losses.append(float(np.mean(ep_losses)))
        explained.append(float(1.0 - losses[-1] / max(float(np.mean(ep_var)), 1e-12)))
        target_mean.append(float(np.mean(ep_mean)))
        batches.append(nb)
        tb.scalars(step, **{"avf_pretrain/explained": explained[-1], "avf_pretrain/target_mean": target_mean[-1]})
        save_checkpoint(last, "avf", avf.config, avf.state_dict(), dataset=dataset, metrics={"loss": losses[-1]},
                        train_state={"epoch": epoch, "optimizer": opt.state_dict(), "rng": rng_state(), "losses": losses,
                                     "explained": explained, "target_mean": target_mean, "batches": batches,
                                     "avf_config": identity})
        fault_point("avf_last")
    tb.close()
    metrics = {"loss": losses[-1], "losses": losses, "explained": explained, "target_mean": target_mean, "gamma": gamma,
               "steps": int(sum(batches)), "seconds": time.perf_counter() - t0}
    save_checkpoint(run.avf, "avf", avf.config, avf.state_dict(), dataset=dataset, metrics=metrics,
                    train_state={"complete": True, "avf_config": identity})
    last.unlink(missing_ok=True)
    return metrics
