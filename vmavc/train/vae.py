"""Train V: stream random frames from the episode store, RMSProp, validate on the test split
each epoch, keep the best checkpoint, save a reconstruction grid."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.config import VAEConfig
from vmavc.data.store import EpisodeStore
from vmavc.errors import VmavcError
from vmavc.io import atomic_path
from vmavc.models.vae import VAE, colour_bins, colour_weights, vae_loss
from vmavc.run import Run
from vmavc.train.common import EpochCheckpointer, TBLogger, autocast, check_finite, dataset_identity, resolve_precision, setup_torch


def _val_frames(store: EpisodeStore, n: int, seed: int) -> np.ndarray:
    split = "test" if len(store.episode_ids("test")) else "train"
    idx = np.flatnonzero(store.frame_mask(split))
    idx = np.sort(np.random.default_rng(seed).choice(idx, size=min(n, len(idx)), replace=False))
    return store.read("frames", idx)


@torch.no_grad()
def evaluate(model: VAE, frames: np.ndarray, device, batch: int = 256, weights: torch.Tensor | None = None) -> dict[str, float]:
    """Validation loss (weighted like training when ``weights`` is given) and plain MSE per pixel."""
    model.eval()
    tot = {"loss": 0.0, "recon": 0.0, "kl": 0.0, "mse_per_pixel": 0.0}
    for i in range(0, len(frames), batch):
        b = torch.as_tensor(frames[i : i + batch]).to(device)
        x = VAE.to_input(b)
        mu, logstd = model._encode(x)
        recon = model._decode(mu)
        parts = vae_loss(recon, x, mu, logstd, pixel_weight=None if weights is None else weights[colour_bins(b)])
        for k in ("loss", "recon", "kl"):
            tot[k] += parts[k].item() * len(x)
        tot["mse_per_pixel"] += (recon - x).pow(2).mean().item() * len(x)
    model.train()
    return {k: v / len(frames) for k, v in tot.items()}


def save_recon_grid(model: VAE, frames: np.ndarray, path: Path, device, n: int = 8, scale: int = 3) -> None:
    """Real frames (top row) above their reconstructions (bottom row), upscaled for the eye."""
    from PIL import Image

    frames = frames[:n]
    with torch.no_grad():
        mu, _ = model.encode(frames)
        recon = (model.decode(mu).cpu().numpy() * 255).round().astype(np.uint8)
    top, bottom = np.concatenate(list(frames), axis=1), np.concatenate(list(recon), axis=1)
    grid = np.concatenate([top, np.full((2, top.shape[1], 3), 128, np.uint8), bottom], axis=0)
    img = Image.fromarray(grid).resize((grid.shape[1] * scale, grid.shape[0] * scale), Image.NEAREST)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")


def train_vae(
    episodes_path: Path, ckpt_dir: Path, cfg: VAEConfig, *, seed: int = 0, fresh: bool = False,
    progress: bool = True, tensorboard: bool = True, threads: int = 0, device: str = "auto",
    epochs: int | None = None, init_from: Path | None = None,
) -> dict:
    """Train (or resume training) the VAE for ``epochs`` (default ``cfg.epochs``); returns the
    final metrics. Writes ``vae.pt`` (best), ``vae_last.pt`` (resume point, after every epoch),
    ``vae_recon.png`` and TensorBoard logs under ``ckpt_dir``. ``init_from``: a fresh run starts
    from that checkpoint's weights, and from its optimizer state where it holds one (a
    ``vae_last.pt``: an iterative round fine-tunes the previous round's V on the grown file for
    ``cfg.round_epochs``; RMSProp's running averages are kept because a fresh one's first
    steps are about ten times the learning rate). ``cfg.precision``: ``fp32``, ``bf16`` (mixed)
    or ``auto`` (:func:`~vmavc.train.common.resolve_precision`); validation always runs in float32."""
    epochs = cfg.epochs if epochs is None else epochs
    device = setup_torch(threads, device, seed)
    precision = resolve_precision(cfg.precision, device)
    dataset = dataset_identity(episodes_path)
    store = EpisodeStore(episodes_path)
    if store.n_episodes == 0:
        store.close()
        raise VmavcError(f"{episodes_path} holds no episodes; run stages/01_collect.py")
    # channels-last convolutions: about 1.25x faster in float32 on the CPU, no worse in bf16
    model = VAE(store.obs_shape, cfg.z_dim, cfg.channels).to(device, memory_format=torch.channels_last)
    opt = torch.optim.RMSprop(model.parameters(), lr=cfg.lr)
    ck = EpochCheckpointer(ckpt_dir, "vae", "vae", dataset, fresh, extra={"colour_weight": cfg.colour_weight})
    if ck.resumed is not None and ck.resumed["extra"].get("colour_weight", 0.0) != cfg.colour_weight:
        raise VmavcError(f"{ck.last} was trained with --vae.colour-weight {ck.resumed['extra'].get('colour_weight', 0.0)}, "
                         f"not {cfg.colour_weight}; pass that or use --fresh to start over")
    ck.restore(model, opt, model.config)
    if ck.start_epoch >= epochs:
        store.close()
        return {"skipped": True, "epochs": ck.start_epoch, **(ck.history[-1] if ck.history else {})}
    try:
        ck.start_from(init_from, model, opt)
    except VmavcError:
        store.close()
        raise
    weights = None
    if cfg.colour_weight > 0:  # colour frequencies of a fixed sample of training frames
        idx = np.flatnonzero(store.frame_mask("train"))
        idx = np.sort(np.random.default_rng([seed, 7]).choice(idx, size=min(4096, len(idx)), replace=False))
        weights = colour_weights(store.read("frames", idx), cfg.colour_weight).to(device)
    ck.extra["colour_weights"] = None if weights is None else weights.cpu()
    val = _val_frames(store, cfg.val_frames, seed)
    tb = TBLogger(Run(ckpt_dir).tb("vae"), tensorboard)
    n_train = int(store.frame_mask("train").sum())
    per_epoch = min(n_train, cfg.max_frames_per_epoch or n_train)
    step = ck.start_epoch * (-(-per_epoch // cfg.batch_size))
    metrics: dict = {}
    t_start, images = time.perf_counter(), 0
    for epoch in range(ck.start_epoch, epochs):
        rng = np.random.default_rng([seed, epoch])
        bar = tqdm(total=per_epoch, desc=f"vae epoch {epoch + 1}/{epochs}", unit="img", disable=not progress,
                   dynamic_ncols=True)
        seen = 0
        model.train()
        for frames in store.iter_frames(cfg.batch_size, "train", rng, cfg.buffer_frames):
            if seen >= per_epoch:
                break
            b = torch.from_numpy(frames).to(device)
            x = VAE.to_input(b).contiguous(memory_format=torch.channels_last)
            with autocast(device, precision):
                recon, mu, logstd = model(x)
            parts = vae_loss(recon, x, mu, logstd, cfg.kl_tolerance, None if weights is None else weights[colour_bins(b)])
            loss = parts["loss"].item()
            check_finite(loss, f"VAE loss at epoch {epoch + 1}, step {step}", ck.best)
            opt.zero_grad(set_to_none=True)
            parts["loss"].backward()
            opt.step()
            seen += len(frames)
            images += len(frames)
            step += 1
            if step % 20 == 0:
                tb.scalars(step, **{f"train/{k}": v.item() for k, v in parts.items()})
            bar.update(len(frames))
            bar.set_postfix(loss=f"{loss:.1f}", img_s=f"{images / (time.perf_counter() - t_start):.0f}")
        bar.close()
        metrics = evaluate(model, val, device, weights=weights)
        metrics["images_per_s"] = images / (time.perf_counter() - t_start)
        tb.scalars(step, **{f"val/{k}": v for k, v in metrics.items()})
        metrics["precision"] = precision
        ck.end_epoch(epoch, model, opt, model.config, metrics["loss"], metrics,
                     on_best=lambda: save_recon_grid(model, val, Run(ckpt_dir).recon_png, device))
    tb.close()
    store.close()
    return {"skipped": False, "epochs": epochs, **metrics, "seconds": time.perf_counter() - t_start,
            "config": asdict(cfg)}
