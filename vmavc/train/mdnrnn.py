"""Train M on 32-step windows of the encoded episodes (z re-sampled from the VAE's mu/std
every time, as in the paper); validate on the test split: mixture NLL against the "next z =
this z" baseline, done-prediction AUC and F1, reward error and, where the env's spec marks steps
of danger, the done head on those steps (its BCE, mean p(done) and the done rate)."""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.config import MDNConfig
from vmavc.data.latents import LatentEpisodes
from vmavc.envs.registry import agent_steps, get_spec
from vmavc.errors import VmavcError
from vmavc.models.mdnrnn import MDNRNN, bootstrap_weights, gmm_log_prob, learnt_reward, mdn_loss
from vmavc.run import Run
from vmavc.train.common import (
    EpochCheckpointer,
    TBLogger,
    autocast,
    check_finite,
    check_lstm_precision,
    dataset_identity,
    resolve_precision,
    setup_torch,
)


def _to(batch: dict, device) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v).to(device) for k, v in batch.items()}


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U, ties averaged); nan with one class only."""
    labels = labels.astype(bool)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores), np.float64)
    sorted_scores = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


@torch.no_grad()
def evaluate(model: MDNRNN, data: LatentEpisodes, split: str, seq_len: int, device, baseline_sigma: np.ndarray,
             reward_scale: bool) -> dict[str, float]:
    """Held-out metrics on whole windows of ``split``, z sampled from the VAE's N(mu, std) as
    in training (a fixed seed, so every epoch sees the same targets)."""
    model.eval()
    rng = np.random.default_rng(12345)
    w = data.windows(split, seq_len)
    nll, base, n, scores, labels, danger, r_err, spread = 0.0, 0.0, 0, [], [], [], 0.0, []
    sig = torch.as_tensor(baseline_sigma, device=device)
    for i in range(0, len(w), 256):
        b = _to(data.batch(w[i : i + 256], seq_len, rng), device)
        z_next = b["z"][:, 1:]
        out, _ = model(b["z"][:, :-1], b["actions"], z_next=z_next)
        m = b["mask"]
        lp = gmm_log_prob(z_next, out.logpi, out.mu, out.logsigma)
        nll -= lp[m].sum().item()
        # baseline: next z ~ N(this z, sigma^2), sigma fitted per dimension on the train split
        zb = b["z"][:, :-1]
        base_lp = (-0.5 * ((z_next - zb) / sig).pow(2) - sig.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        base -= base_lp[m].sum().item()
        n += int(m.sum())
        scores.append(torch.sigmoid(out.done_logit)[m].cpu().numpy())
        spread.append(out.disagreement()[m].cpu().numpy())
        labels.append(b["done"][m].cpu().numpy())
        if "danger" in b:
            danger.append(b["danger"][m].cpu().numpy())
        if out.reward is not None and reward_scale:
            r_err += (out.reward_given(b["done"]) - b["rewards"]).pow(2)[m].sum().item()
    s, y = np.concatenate(scores), np.concatenate(labels) > 0.5
    pred = s > 0.5
    tp, fp, fn = (pred & y).sum(), (pred & ~y).sum(), (~pred & y).sum()
    model.train()
    out = {
        "nll": nll / n, "baseline_nll": base / n, "done_auc": roc_auc(s, y),
        "done_f1": float(2 * tp / max(2 * tp + fp + fn, 1)), "steps": n,
    }
    if reward_scale:
        out["reward_mse"] = r_err / n
    if model.members:  # the done heads' disagreement on the held-out steps (0 for one head)
        out["done_disagreement"] = float(np.concatenate(spread).mean())
    if danger:
        out.update(danger_metrics(s, y, np.concatenate(danger)))
    return out


def danger_metrics(p: np.ndarray, done: np.ndarray, danger: np.ndarray) -> dict[str, float]:
    """The done head on the steps of danger: their number, the held-out BCE of its p(done), its
    mean p(done) and the steps' done rate (a calibrated head has the two alike); nan without any."""
    k = int(danger.sum())
    if k == 0:
        return {"danger_steps": 0, "danger_done_bce": float("nan"), "danger_done_p": float("nan"),
                "danger_done_rate": float("nan")}
    q, d = np.clip(p[danger].astype(np.float64), 1e-7, 1 - 1e-7), done[danger].astype(np.float64)
    return {"danger_steps": k, "danger_done_bce": float(-(d * np.log(q) + (1 - d) * np.log(1 - q)).mean()),
            "danger_done_p": float(q.mean()), "danger_done_rate": float(d.mean())}


def baseline_sigma(data: LatentEpisodes, seed: int = 0) -> np.ndarray:
    """Per-dimension std of z_{t+1} - z_t (z sampled from N(mu, std)) over the train split:
    the "next z = this z" baseline's only fitted parameter."""
    rng, diffs = np.random.default_rng(seed), []
    for e in data.episode_ids("train"):
        fs, t = int(data.frame_start[e]), int(data.lengths[e])
        mu, ls = data.mu[fs : fs + t + 1], data.logstd[fs : fs + t + 1]
        diffs.append(np.diff(mu + np.exp(ls) * rng.standard_normal(mu.shape, np.float32), axis=0))
    return np.concatenate(diffs).std(0).clip(1e-4).astype(np.float32)


def train_mdnrnn(
    episodes_path: Path, latents_path: Path, ckpt_dir: Path, cfg: MDNConfig, *, epochs: int | None = None, seed: int = 0,
    fresh: bool = False, progress: bool = True, tensorboard: bool = True, init_from: Path | None = None,
    threads: int = 0, device: str = "auto",
) -> dict:
    """Train (or resume) M for ``epochs`` (default ``cfg.epochs``). ``init_from``: a fresh run
    starts from that checkpoint's weights instead of random ones (an iterative round fine-tunes
    the previous round's model for ``cfg.round_epochs``). The checkpoint carries the dream's
    start latents, step limit and constant reward (``extra["dream"]``). ``cfg.precision``: ``bf16``
    runs the LSTM in bfloat16 under autocast (the heads, the loss and validation in float32),
    ``auto`` picks it where the device is fast at it (:func:`~vmavc.train.common.resolve_precision`)."""
    epochs = cfg.epochs if epochs is None else epochs
    device = setup_torch(threads, device, seed)
    precision = check_lstm_precision(resolve_precision(cfg.precision, device), device)
    dataset = dataset_identity(episodes_path)
    data = LatentEpisodes(latents_path, episodes_path, cfg.reward, cfg.danger_weight)
    data.check_vae(Run(ckpt_dir).vae, latents_path)  # M learns the latents of the run's own V
    dataset["vae_sha256"] = data.vae_sha256  # M belongs to the VAE whose latents it learnt
    spec = get_spec(data.env)
    predict_reward = cfg.predict_reward
    terminal = predict_reward and cfg.terminal_reward
    model = MDNRNN(data.z_dim, data.n_actions, cfg.hidden, cfg.n_gaussians, predict_reward, terminal,
                   cfg.head_hidden, cfg.heads_see_next, cfg.done_members).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start_mu, start_logstd = data.start_latents("train")
    # the dream's step is the agent's: a preset with action repeat k caps it at limit / k decisions
    repeat = spec.preset(dataset["obs_preset"]).action_repeat
    dream = {"env": data.env, "start_mu": torch.from_numpy(start_mu), "start_logstd": torch.from_numpy(start_logstd),
             "constant_reward": spec.constant_reward, "reward": cfg.reward,
             "max_episode_steps": agent_steps(spec.max_episode_steps, repeat), "action_repeat": repeat,
             "real_env_steps": int(data.lengths.sum())}
    ck = EpochCheckpointer(ckpt_dir, "mdnrnn", "mdnrnn", dataset, fresh, extra={"dream": dream})
    if ck.resumed is not None and ck.resumed["dataset"].get("updated") != dataset["updated"]:
        # the dynamics must be learnt from all the data (e.g. after an iterative collection round)
        raise VmavcError(
            f"{ck.last} was trained on {episodes_path} as it was at {ck.resumed['dataset'].get('updated')}; the file "
            f"has changed since ({dataset['updated']}): use --fresh to retrain on the current data"
        )
    if ck.resumed is not None and learnt_reward(ck.resumed) != cfg.reward:
        raise VmavcError(f"{ck.last} learnt the reward {learnt_reward(ck.resumed)!r}, not "
                         f"{cfg.reward!r}: pass that --mdn.reward or use --fresh to start over")
    ck.restore(model, opt, model.config)
    if ck.start_epoch >= epochs:
        return {"skipped": True, "epochs": ck.start_epoch, **(ck.history[-1] if ck.history else {})}
    ck.start_from(init_from, model)
    sigma0 = baseline_sigma(data)
    val_split = "test" if len(data.episode_ids("test")) else "train"
    scales = {"gmm": cfg.beta_gmm, "done": cfg.beta_done, **({"reward": cfg.beta_reward} if predict_reward else {}),
              **({"members": cfg.beta_done} if cfg.done_members > 1 else {})}
    tb = TBLogger(Run(ckpt_dir).tb("mdnrnn"), tensorboard)
    t0, seqs, metrics = time.perf_counter(), 0, {}
    step = 0
    for epoch in range(ck.start_epoch, epochs):
        rng = np.random.default_rng([seed, epoch])
        w = data.windows("train", cfg.seq_len, rng)
        w = w[rng.permutation(len(w))]
        n_batches = -(-len(w) // cfg.batch_size)
        if cfg.max_batches_per_epoch:
            n_batches = min(n_batches, cfg.max_batches_per_epoch)
        step = epoch * n_batches
        bar = tqdm(range(n_batches), desc=f"mdnrnn epoch {epoch + 1}/{epochs}", unit="batch",
                   disable=not progress, dynamic_ncols=True, leave=False)
        for j in bar:
            b = _to(data.batch(w[j * cfg.batch_size : (j + 1) * cfg.batch_size], cfg.seq_len, rng), device)
            with autocast(device, precision):
                out, _ = model(b["z"][:, :-1], b["actions"], z_next=b["z"][:, 1:])
            boot = (bootstrap_weights(len(b["z"]), cfg.done_members - 1, [seed, epoch, j]).to(device)
                    if cfg.done_members > 1 else None)
            parts = mdn_loss(out, b["z"][:, 1:], b["done"], b["mask"], b["rewards"] if predict_reward else None,
                             scales, cfg.done_pos_weight, b.get("done_weight"), boot)
            loss = parts["loss"].item()
            check_finite(loss, f"MDN-RNN loss at epoch {epoch + 1}, step {step}", ck.best)
            opt.zero_grad(set_to_none=True)
            parts["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            seqs += len(b["z"])
            step += 1
            if step % 10 == 0:
                tb.scalars(step, **{f"train/{k}": v.item() for k, v in parts.items()})
            bar.set_postfix(loss=f"{loss:.2f}", seq_s=f"{seqs / (time.perf_counter() - t0):.0f}")
        metrics = evaluate(model, data, val_split, cfg.seq_len, device, sigma0, predict_reward)
        metrics["sequences_per_s"] = seqs / (time.perf_counter() - t0)
        tb.scalars(step, **{f"val/{k}": v for k, v in metrics.items()})
        metrics["precision"] = precision
        ck.end_epoch(epoch, model, opt, model.config, metrics["nll"], metrics)
        if progress:
            danger = (f"; in danger: p(done) {metrics['danger_done_p']:.3f} against {metrics['danger_done_rate']:.3f} done, "
                      f"bce {metrics['danger_done_bce']:.3f}") if metrics.get("danger_steps") else ""
            tqdm.write(f"mdnrnn epoch {epoch + 1}: val nll {metrics['nll']:.2f} (baseline {metrics['baseline_nll']:.2f}), "
                       f"done auc {metrics['done_auc']:.3f} f1 {metrics['done_f1']:.3f}{danger}")
    tb.close()
    return {"skipped": False, "epochs": epochs, **metrics, "seconds": time.perf_counter() - t0,
            "config": asdict(cfg)}
