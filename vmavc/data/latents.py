"""Encoded episodes: each frame's latent mean and log-std, beside the episode file.

Schema (``format = "vmavc-latents"``, ``schema_version = 1``), e.g. ``data/cartpole/latents.h5``:

=============  ===================  ===========================================================
dataset        shape, dtype         meaning
=============  ===================  ===========================================================
``mu``         (F, Z) float32       the VAE's latent mean of frame f (same frame order as the
                                    episode file's ``frames``)
``logstd``     (F, Z) float32       its log standard deviation
=============  ===================  ===========================================================

Attributes: ``format``, ``schema_version``, ``z_dim``, ``n_frames``, ``episodes_path``,
``episodes_updated`` (the episode file's ``updated`` attribute when encoded), ``vae_path``,
``vae_sha256`` (of the VAE checkpoint file), ``created``. Episode boundaries, actions, rewards
and flags are read from the episode file. The file is written to a temporary name and
renamed, so it is complete or absent; :func:`latents_valid` says whether it still matches
its episode file and VAE (so the encode stage can skip work).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm

from vmavc.data.store import EpisodeStore, read_header
from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_path, file_sha256, require_space

__all__ = ["FORMAT", "SCHEMA_VERSION", "LatentEpisodes", "encode_episodes", "file_sha256", "latents_valid"]

FORMAT = "vmavc-latents"
SCHEMA_VERSION = 1


def latents_valid(latents_path: Path, episodes_path: Path, vae_path: Path) -> bool:
    if not latents_path.exists():
        return False
    try:
        with h5py.File(latents_path, "r") as f:
            a = dict(f.attrs)
    except OSError:
        return False
    return (
        a.get("format") == FORMAT and a.get("schema_version") == SCHEMA_VERSION
        and a.get("episodes_updated") == read_header(episodes_path)["updated"]
        and a.get("vae_sha256") == file_sha256(vae_path)
    )


@torch.no_grad()
def encode_episodes(episodes_path: Path, vae, vae_path: Path, out: Path, batch: int = 512, progress: bool = True) -> dict:
    """Encode every frame of ``episodes_path`` with ``vae``; write ``out`` atomically."""
    from datetime import datetime, timezone

    header = read_header(episodes_path)
    if tuple(header["obs_shape"]) != tuple(vae.obs_shape):
        raise VmavcError(
            f"the VAE at {vae_path} takes frames of {tuple(vae.obs_shape)}, {episodes_path} holds "
            f"{tuple(header['obs_shape'])}: train the VAE on this dataset (stages/02_train_vae.py)"
        )
    with EpisodeStore(episodes_path) as store:
        # mu and logstd in float32, with the checksums' and the index's room: HDF5 must not meet a full disk
        require_space(Path(out).parent, store.n_frames * vae.z_dim * 8 * 5 // 4, writing=out)
    with EpisodeStore(episodes_path) as store, atomic_path(out) as tmp, h5py.File(tmp, "w") as f:
        n, z = store.n_frames, vae.z_dim
        mu_ds = f.create_dataset("mu", (n, z), np.float32, chunks=(min(max(n, 1), 4096), z), fletcher32=True)
        ls_ds = f.create_dataset("logstd", (n, z), np.float32, chunks=(min(max(n, 1), 4096), z), fletcher32=True)
        chunk = store.frames.chunks[0]
        step = max(chunk, (batch // chunk) * chunk)
        for i in tqdm(range(0, n, step), desc="encode", unit="batch", disable=not progress, dynamic_ncols=True):
            mu, logstd = vae.encode(store.read("frames", slice(i, i + step)))
            mu_ds[i : i + len(mu)] = mu.cpu().numpy()
            ls_ds[i : i + len(mu)] = logstd.cpu().numpy()
        f.attrs.update(
            format=FORMAT, schema_version=SCHEMA_VERSION, z_dim=z, n_frames=n,
            episodes_path=str(Path(episodes_path).resolve()), episodes_updated=header["updated"],
            vae_path=str(Path(vae_path).resolve()), vae_sha256=file_sha256(vae_path),
            created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        )
    return {"path": str(out), "frames": n, "z_dim": z}


class LatentEpisodes:
    """Encoded episodes in memory (latents are ~100x smaller than frames): per episode, the
    latent mean/log-std of its T+1 frames and its T actions, rewards, terminated flags.
    ``reward``: the reward to learn, the env's own (``env``) or one of its spec's shaped rewards,
    computed from each step's env reward, terminated flag and the state it led to.
    Where the env's spec marks steps of ``danger`` (the state a step led to), batches carry them
    as ``danger``; ``danger_weight`` w != 1: each step's weight in M's done loss, w on those
    steps and 1 elsewhere (batches carry it as ``done_weight``)."""

    def __init__(self, latents_path: Path, episodes_path: Path, reward: str = "env", danger_weight: float = 1.0):
        if not Path(latents_path).exists():
            raise VmavcError(f"no latents at {latents_path}: run stages/03_encode.py first")
        try:
            with h5py.File(latents_path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise VmavcError(f"{latents_path} is not a vmavc latents file")
                if f.attrs["episodes_updated"] != read_header(episodes_path)["updated"]:
                    raise VmavcError(f"{latents_path} is stale (the episode file changed): rerun stages/03_encode.py")
                self.mu, self.logstd = f["mu"][:], f["logstd"][:]
                self.vae_sha256 = str(f.attrs.get("vae_sha256", ""))
        except (OSError, KeyError) as e:
            raise VmavcError(f"{latents_path} is damaged ({e}); rerun stages/03_encode.py --fresh") from e
        with EpisodeStore(episodes_path) as s:
            self.frame_start, self.step_start, self.lengths = s.frame_start, s.step_start, s.lengths
            self.split, self.n_actions, self.env = s.split, s.n_actions, s.env
            self.actions = s.read("actions")
            self.rewards = s.read("rewards")
            self.terminated = s.read("terminated")
            n_frames = s.n_frames
            self.reward, self.danger, self.danger_weight = reward, None, float(danger_weight)
            spec = get_spec(self.env)
            if danger_weight != 1 and spec.danger is None:
                raise VmavcError(f"{self.env}'s spec marks no steps of danger: the danger weight must stay 1, got {danger_weight}")
            if reward != "env" or spec.danger is not None:  # the state after step t of episode e is frame frame_start[e] + t + 1
                step_ep = np.repeat(np.arange(len(self.lengths)), self.lengths)
                next_frame = self.frame_start[step_ep] + (np.arange(len(step_ep)) - self.step_start[step_ep]) + 1
                next_state = s.read("state")[next_frame]
                self.rewards = spec.learnt_reward(reward, self.rewards, self.terminated, next_state)
                if spec.danger is not None:
                    self.danger = spec.danger_of(next_state)
        if self.mu.shape != self.logstd.shape or len(self.mu) != n_frames or not np.isfinite(self.mu).all() \
                or not np.isfinite(self.logstd).all():
            raise VmavcError(f"{latents_path} does not match {episodes_path} ({len(self.mu)} latents for {n_frames} frames, "
                             "or non-finite values); rerun stages/03_encode.py --fresh")
        self.z_dim = self.mu.shape[1]

    def check_vae(self, vae_path: Path, latents_path: Path) -> None:
        """A clear error where these latents were encoded by another VAE than the checkpoint
        ``vae_path`` (by its SHA-256, recorded when encoded); nothing to compare where that file
        is absent (a folder of models without V) or the latents record no VAE."""
        vae_path = Path(vae_path)
        if not vae_path.exists() or not self.vae_sha256 or self.vae_sha256 == file_sha256(vae_path):
            return
        raise VmavcError(f"{latents_path} holds the latents of another VAE than {vae_path} (z={self.z_dim}): "
                         "rerun stage 3 (stages/03_encode.py) to encode the episodes with this run's V")

    def episode_ids(self, split: str | None) -> np.ndarray:
        if split is None:
            return np.arange(len(self.lengths))
        return np.flatnonzero(self.split == (0 if split == "train" else 1))

    def windows(self, split: str | None, seq_len: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, 2) [episode, start step] tiling each episode of ``split`` with ``seq_len``-step
        windows (a random offset per episode when ``rng`` is given; the first window always
        starts at step 0, where the MDN-RNN's state is reset, as in the dream)."""
        out = []
        for e in self.episode_ids(split):
            t = int(self.lengths[e])
            starts = [0]
            if t > seq_len:
                off = int(rng.integers(0, seq_len)) if rng is not None else 0
                starts += list(range(off if off > 0 else seq_len, t, seq_len))
            out += [(e, s) for s in starts]
        return np.array(out, np.int64).reshape(-1, 2)

    def batch(self, windows: np.ndarray, seq_len: int, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """Arrays for windows: z (B, L+1, Z) sampled from N(mu, std) when ``rng`` is given (the
        mean otherwise), actions, rewards, done (= terminated), mask (B, L); danger (B, L) where the
        spec marks it, done_weight (B, L) with a ``danger_weight``. Padding is masked."""
        b, z = len(windows), self.z_dim
        out = {
            "z": np.zeros((b, seq_len + 1, z), np.float32), "actions": np.zeros((b, seq_len), np.int64),
            "rewards": np.zeros((b, seq_len), np.float32), "done": np.zeros((b, seq_len), np.float32),
            "mask": np.zeros((b, seq_len), bool),
        }
        if self.danger is not None:
            out["danger"] = np.zeros((b, seq_len), bool)
        for i, (e, s) in enumerate(windows):
            t = int(self.lengths[e])
            m = min(seq_len, t - s)
            fs, ss = int(self.frame_start[e]) + s, int(self.step_start[e]) + s
            mu, ls = self.mu[fs : fs + m + 1], self.logstd[fs : fs + m + 1]
            out["z"][i, : m + 1] = mu if rng is None else mu + np.exp(ls) * rng.standard_normal(mu.shape, np.float32)
            out["actions"][i, :m] = self.actions[ss : ss + m]
            out["rewards"][i, :m] = self.rewards[ss : ss + m]
            out["done"][i, :m] = self.terminated[ss : ss + m]
            out["mask"][i, :m] = True
            if self.danger is not None:
                out["danger"][i, :m] = self.danger[ss : ss + m]
        if self.danger_weight != 1:
            out["done_weight"] = np.where(out["danger"], np.float32(self.danger_weight), np.float32(1.0))
        return out

    def start_latents(self, split: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """mu, logstd (E, Z) of each episode's first frame: where dream episodes begin."""
        fs = self.frame_start[self.episode_ids(split)]
        return self.mu[fs], self.logstd[fs]
