"""Does the world model see the state that decides the task? A linear probe from V's latent
mean to the env's true state, and V's reconstruction error against a trivial one.

- :func:`linear_probe`: least squares (with a bias) from latents to each state feature on the
  training frames; R^2 per feature on the held-out frames (1: the feature is a linear read-out
  of z; 0: no better than its mean).
- :func:`mlp_probe`: the same question asked of a small MLP (two hidden ReLU layers): where
  it reads a feature that the linear probe cannot, the latent holds the feature but not as a
  straight line (e.g. an angle wrapped onto a curve), which a linear controller on z alone
  cannot use directly.
- :func:`in_range_probe`: the linear probe's R^2 on the held-out frames whose feature lies
  inside the range the training frames cover, and the share that lies outside. A low R^2
  with a share outside says that V never saw those states (e.g. CartPole's cart far from the
  centre, which random episodes reach rarely), not that it draws them poorly.
- :func:`state_probe`: the probe on an encoded episode file: features from the env's spec
  (``state_features``: angles as cos/sin), the held-out reconstruction MSE per pixel of V
  beside that of the mean training frame, and which position-like features (the spec's
  ``position_like``) reach a target R^2 (on every held-out frame: the in-range figures
  explain a miss, they do not replace the target).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vmavc.data.latents import LatentEpisodes
from vmavc.data.store import EpisodeStore
from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_path
from vmavc.models.vae import VAE


def _linear_predict(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray) -> np.ndarray:
    """The test rows' predictions of a least-squares fit ``y ~ [x, 1] W`` on the training rows."""
    a = np.concatenate([x_train, np.ones((len(x_train), 1))], axis=1).astype(np.float64)
    w, *_ = np.linalg.lstsq(a, y_train.astype(np.float64), rcond=None)
    return np.concatenate([x_test, np.ones((len(x_test), 1))], axis=1) @ w


def linear_probe(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, y_test: np.ndarray) -> np.ndarray:
    """R^2 per column of ``y`` (N, F) on the test rows of a least-squares fit ``y ~ [x, 1] W`` on
    the training rows: ``1 - sum (y - y_hat)^2 / sum (y - mean_train(y))^2`` (the test set's
    errors against the training mean, so a fit no better than the mean scores <= 0)."""
    return _r2(y_test, _linear_predict(x_train, y_train, x_test), y_train)


def in_range_probe(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, y_test: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(R^2, share outside) per column of ``y``: :func:`linear_probe`'s fit, scored only on the
    test rows whose value of that column lies in [min, max] of the training rows' (NaN where
    none does), and the share of test rows outside that range."""
    return _in_range(y_train, y_test, _linear_predict(x_train, y_train, x_test))


def _in_range(y_train: np.ndarray, y_test: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`in_range_probe` from the test rows' predictions."""
    lo, hi = y_train.min(0), y_train.max(0)
    r2, outside = np.full(y_test.shape[1], np.nan), np.zeros(y_test.shape[1])
    for k in range(y_test.shape[1]):
        inside = (y_test[:, k] >= lo[k]) & (y_test[:, k] <= hi[k])
        outside[k] = 1.0 - inside.mean()
        if inside.any():
            r2[k] = _r2(y_test[inside, k : k + 1], pred[inside, k : k + 1], y_train[:, k : k + 1])[0]
    return r2, outside


def _r2(y_test: np.ndarray, pred: np.ndarray, y_train: np.ndarray) -> np.ndarray:
    """R^2 per column of the test rows' predictions, against the training mean."""
    sse = ((y_test - pred) ** 2).sum(0)
    sst = ((y_test - y_train.mean(0)) ** 2).sum(0)
    return 1.0 - sse / np.maximum(sst, 1e-12)


def mlp_probe(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, y_test: np.ndarray, *, hidden: int = 256,
              epochs: int = 30, steps: int = 1400, batch: int = 256, lr: float = 1e-3, seed: int = 0) -> np.ndarray:
    """R^2 per column of ``y`` on the test rows of an MLP regression (inputs and targets
    standardised on the training rows; Adam, MSE), defined as in :func:`linear_probe`. It
    trains for the epochs that make about ``steps`` gradient steps, at most ``epochs`` (on
    CartPole's 35,000 frames: 11 epochs, the held-out R^2 of 30 epochs' within 0.001)."""
    epochs = max(1, min(epochs, -(-steps // -(-len(x_train) // batch))))
    g = torch.Generator().manual_seed(seed)
    xm, xs = x_train.mean(0), x_train.std(0) + 1e-6
    ym, ys = y_train.mean(0), y_train.std(0) + 1e-12
    xtr = torch.as_tensor((x_train - xm) / xs, dtype=torch.float32)
    ytr = torch.as_tensor((y_train - ym) / ys, dtype=torch.float32)
    d_in, d_out = xtr.shape[1], ytr.shape[1]
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = torch.nn.Sequential(torch.nn.Linear(d_in, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                                  torch.nn.ReLU(), torch.nn.Linear(hidden, d_out))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    for _ in range(epochs):
        perm = torch.randperm(len(xtr), generator=g)
        for i in range(0, len(xtr), batch):
            b = perm[i : i + batch]
            loss = (net(xtr[b]) - ytr[b]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        pred = net(torch.as_tensor((x_test - xm) / xs, dtype=torch.float32)).numpy().astype(np.float64) * ys + ym
    return _r2(y_test, pred, y_train)


@torch.no_grad()
def state_probe(episodes_path: Path, latents_path: Path, vae_path: Path, target: float = 0.95,
                recon_frames: int = 2048, seed: int = 0) -> dict:
    """The probe and the reconstruction check on the held-out split of ``episodes_path``."""
    data = LatentEpisodes(latents_path, episodes_path)
    spec = get_spec(data.env)
    with EpisodeStore(episodes_path) as store:
        state = store.read("state")
        train, test = store.frame_mask("train"), store.frame_mask("test")
        if not test.any():
            raise VmavcError(f"{episodes_path} holds no held-out episodes: the probe needs a test split")
        idx = np.sort(np.random.default_rng(seed).choice(np.flatnonzero(test), min(recon_frames, int(test.sum())),
                                                         replace=False))
        test_frames = store.read("frames", idx)
        tidx = np.sort(np.random.default_rng(seed + 1).choice(np.flatnonzero(train), min(4096, int(train.sum())),
                                                              replace=False))
        mean_frame = store.read("frames", tidx).mean(0, dtype=np.float64).astype(np.float32) / 255.0
    feats = spec.features(state)
    names = list(feats)
    y = np.stack([feats[k] for k in names], axis=1)
    pred = _linear_predict(data.mu[train], y[train], data.mu[test])  # one fit for both read-outs
    r2 = _r2(y[test], pred, y[train])
    r2_in, outside = _in_range(y[train], y[test], pred)
    with torch.enable_grad():
        r2_mlp = mlp_probe(data.mu[train], y[train], data.mu[test], y[test], seed=seed)
    vae = VAE.load(vae_path)
    mu, _ = vae.encode(test_frames)
    recon = vae.decode(mu).numpy()
    x = test_frames.astype(np.float32) / 255.0
    out = {
        "env": data.env, "z_dim": int(data.z_dim), "train_frames": int(train.sum()), "test_frames": int(test.sum()),
        "r2": {k: float(v) for k, v in zip(names, r2)}, "r2_mlp": {k: float(v) for k, v in zip(names, r2_mlp)},
        # the linear probe on the held-out frames inside the training frames' range, and the share outside
        "r2_in_train_range": {k: None if np.isnan(v) else float(v) for k, v in zip(names, r2_in)},
        "test_outside_train_range": {k: float(v) for k, v in zip(names, outside)},
        "position_like": list(spec.position_like), "target_r2": target,
        "recon_mse_per_pixel": float(np.square(recon - x).mean(dtype=np.float64)),
        "mean_frame_mse_per_pixel": float(np.square(mean_frame[None] - x).mean(dtype=np.float64)),
    }
    out["position_like_met"] = {k: out["r2"][k] >= target for k in spec.position_like if k in out["r2"]}
    return out


def probe_figure(report: dict, path: Path) -> Path:
    """Bars of the held-out R^2 per state feature, position-like ones dark, the target dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["r2"])
    vals = [max(report["r2"][k], -0.2) for k in names]
    fig, ax = plt.subplots(figsize=(max(1.1 * len(names) + 2, 5.5), 3.2))
    x = np.arange(len(names))
    ax.bar(x - 0.2, vals, 0.4, color=["tab:blue" if k in report["position_like"] else "tab:gray" for k in names],
           label="linear")
    if "r2_mlp" in report:
        ax.bar(x + 0.2, [max(report["r2_mlp"][k], -0.2) for k in names], 0.4, color="white", edgecolor="k", hatch="//",
               label="MLP")
        ax.legend(fontsize=7, loc="lower right")
    ax.set_xticks(x, names)
    ax.axhline(report["target_r2"], ls="--", color="k", lw=1)
    ax.set_ylim(-0.2, 1.05)
    ax.set_ylabel("held-out R^2")
    ax.set_title(f"{report['env']}: linear probe z -> state (held-out frames)\nV recon MSE/pixel "
                 f"{report['recon_mse_per_pixel']:.5f}, mean frame's {report['mean_frame_mse_per_pixel']:.5f}", fontsize=9)
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return Path(path)
