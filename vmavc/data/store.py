"""The HDF5 store of real episodes: schema, crash-safe writer, bounded-memory reader.

Schema (``format = "vmavc-episodes"``, ``schema_version = 1``)
===============================================================
One file per dataset (e.g. ``data/cartpole/episodes.h5``). An episode of ``T`` steps has
``T + 1`` frames (the reset frame, then one per step) and ``T`` actions, rewards and flags.
Episodes are stored back to back; ``E`` episodes, ``N`` steps and ``F = N + E`` frames in all.

==========================  =====================  =========================================
dataset                     shape, dtype           meaning
==========================  =====================  =========================================
``frames``                  (F, H, W, 3) uint8     observations, chunked along F, gzip
``state``                   (F, S) float32         the env's true low-dimensional state per
                                                   frame (analysis only; never for the agent)
``actions``                 (N,) int64             action taken after frame t
``rewards``                 (N,) float32           reward of that step
``terminated``              (N,) bool              the step ended the episode (a real "done")
``truncated``               (N,) bool              the step hit the time limit (not a "done")
``episodes/frame_start``    (E,) int64             index of the episode's first frame
``episodes/step_start``     (E,) int64             index of the episode's first step
``episodes/length``         (E,) int64             number of steps T (frames: T + 1)
``episodes/seed``           (E,) int64             seed of ``env.reset`` for that episode
``episodes/return``         (E,) float64           sum of rewards
``episodes/policy``         (E,) int16             index into the ``policies`` attribute
``episodes/split``          (E,) uint8             0 = train, 1 = test (seeded, by episode)
``episodes/env_steps``      (E,) int64             env steps the episode took: its length
                                                   times the action repeat, less where it
                                                   ended inside a repeat (optional: files
                                                   written before it have none)
``extras/<name>``           (F, ...) float32       env-specific per-frame extras (MountainCar:
                                                   ``dis``, the car's distance to the goal)
==========================  =====================  =========================================

File attributes: ``format``, ``schema_version``, ``env`` (short name), ``env_id``,
``obs_preset``, ``obs_shape``, ``n_actions``, ``policies`` (JSON list of the collecting
policies' specs), ``seed`` (the first collection's seed), ``test_fraction``, ``split_seed``,
``vmavc_version``, ``created``, ``updated`` (ISO 8601 UTC).

Reading without vmavc::

    import h5py
    with h5py.File("data/cartpole/episodes.h5") as f:
        e = 7
        s, n = f["episodes/frame_start"][e], f["episodes/length"][e]
        frames = f["frames"][s : s + n + 1]           # (T+1, H, W, 3)
        a = f["episodes/step_start"][e]
        actions = f["actions"][a : a + n]             # (T,)

Crash safety
============
The file on disk is only ever replaced whole, by ``os.replace`` of a finished temporary
file, so it always holds a prefix of complete episodes, whatever kills the writer (kill -9
included). A commit copies the file and appends to the copy; commits are spaced so that
copying costs a bounded share of collection time (see :class:`EpisodeWriter`).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from vmavc.errors import VmavcError
from vmavc.io import atomic_path, is_no_space, no_space_point, require_space, require_writable

FORMAT = "vmavc-episodes"
SCHEMA_VERSION = 1
TRAIN, TEST = 0, 1
_STEP_KEYS = ("actions", "rewards", "terminated", "truncated")
_STEP_DTYPES = {"actions": np.int64, "rewards": np.float32, "terminated": bool, "truncated": bool}
_EPISODE_KEYS = ("frame_start", "step_start", "length", "seed", "return", "policy", "split")
_EPISODE_DTYPES = {
    "frame_start": np.int64, "step_start": np.int64, "length": np.int64, "seed": np.int64,
    "return": np.float64, "policy": np.int16, "split": np.uint8,
}


def _now() -> str:
    # microseconds: the rounds compare files by this stamp, and a fast machine grows a file twice in one second
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


@dataclass
class Episode:
    """One complete episode in memory. frames (T+1, H, W, 3) uint8; state (T+1, S);
    actions, rewards, terminated, truncated (T,); extras: name -> (T+1, ...)."""

    frames: np.ndarray
    state: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    seed: int
    extras: dict[str, np.ndarray]
    env_steps: int | None = None
    """env steps the episode took (None: its length, for an env without action repeat)"""

    def __post_init__(self):
        t = len(self.actions)
        if len(self.frames) != t + 1 or len(self.state) != t + 1:
            raise ValueError(f"an episode of {t} steps needs {t + 1} frames, got {len(self.frames)}")
        for k in ("rewards", "terminated", "truncated"):
            if len(getattr(self, k)) != t:
                raise ValueError(f"{k} has {len(getattr(self, k))} entries for {t} steps")

    @property
    def env_length(self) -> int:
        """Env steps the episode took: ``env_steps``, or its length where that is None."""
        return self.length if self.env_steps is None else self.env_steps

    @property
    def length(self) -> int:
        return len(self.actions)

    def cut(self, env_steps: int, repeat: int = 1) -> "Episode":
        """The episode's first decisions that fit in ``env_steps`` env steps (``repeat`` env steps
        each), ended as truncated (a budget's end, as a time limit: not a terminal step); the
        episode itself where it fits whole. The frames are those the env showed: an episode is
        fully determined by its seed, so its cut is the episode a run stopped at the budget plays."""
        if self.env_length <= env_steps:
            return self
        n = env_steps // repeat
        if n < 1:
            raise ValueError(f"{env_steps} env steps hold no decision of {repeat} env steps")
        terminated, truncated = self.terminated[:n].copy(), self.truncated[:n].copy()
        terminated[-1], truncated[-1] = False, True
        return Episode(frames=self.frames[: n + 1], state=self.state[: n + 1], actions=self.actions[:n],
                       rewards=self.rewards[:n], terminated=terminated, truncated=truncated, seed=self.seed,
                       extras={k: v[: n + 1] for k, v in self.extras.items()},
                       env_steps=None if self.env_steps is None else n * repeat)


def split_assignment(n_episodes: int, test_fraction: float, seed: int) -> np.ndarray:
    """Seeded train/test split by episode: exactly round(test_fraction * n) test episodes,
    chosen by a permutation seeded with ``seed`` -> (n,) uint8 (0 train, 1 test)."""
    split = np.zeros(n_episodes, np.uint8)
    n_test = int(round(test_fraction * n_episodes))
    perm = np.random.default_rng(seed).permutation(n_episodes)
    split[perm[:n_test]] = TEST
    return split


def read_header(path: str | Path) -> dict:
    """The file's attributes as a dict; a clear error for a missing, non-HDF5 or foreign file."""
    path = Path(path)
    if not path.exists():
        raise VmavcError(f"no dataset at {path}: run stages/01_collect.py first (or pass the right path)")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: _attr(v) for k, v in f.attrs.items()}
    except OSError as e:
        raise VmavcError(f"{path} is not a readable HDF5 file ({e}); move it away or choose another path") from e
    if attrs.get("format") != FORMAT:
        raise VmavcError(f"{path} is not a vmavc episode file (format={attrs.get('format')!r}); choose another path")
    if attrs.get("schema_version") != SCHEMA_VERSION:
        raise VmavcError(
            f"{path} has schema version {attrs.get('schema_version')}, this vmavc reads {SCHEMA_VERSION}; "
            "recollect it or use a matching vmavc version"
        )
    return attrs


def damaged(path: Path, why) -> VmavcError:
    return VmavcError(f"{path} is damaged ({why}); move it away and collect again (stages/01_collect.py)")


def _attr(v):
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.ndarray):
        return tuple(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


class EpisodeWriter:
    """Appends complete episodes to an episode file, crash-safely.

    ``add(episode)`` buffers an episode; the buffer is committed (copy the file, append,
    ``fsync``, atomic rename) when ``commit_interval`` seconds have passed since the last
    commit and at least ``cost_factor`` times the last commit's duration, so that copying
    stays a small share of the time even for big files; ``close()`` commits the rest. A
    kill loses at most the buffered (uncommitted) episodes; the file always holds complete
    episodes only.

    Opening an existing file checks that it was made for the same env, observation preset,
    frame shape and schema, and refuses otherwise.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        env: str,
        env_id: str,
        obs_preset: str,
        obs_shape: tuple[int, int, int],
        state_dim: int,
        n_actions: int,
        policy: str,
        seed: int,
        test_fraction: float,
        extras: dict[str, tuple] | None = None,
        chunk_frames: int = 32,
        compression_level: int = 1,
        commit_interval: float = 1.0,
        cost_factor: float = 20.0,
    ):
        from vmavc.version import __version__

        if not 0.0 <= test_fraction < 1.0:
            raise VmavcError(f"test fraction must be in [0, 1), got {test_fraction}")
        self.path = Path(path)
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.state_dim = state_dim
        self.extras_shapes = {k: tuple(v) for k, v in (extras or {}).items()}
        self.commit_interval = commit_interval
        self.cost_factor = cost_factor
        self.chunk_frames = chunk_frames
        self.compression_level = compression_level
        self._pending: list[tuple[Episode, int]] = []
        self._last_commit = time.monotonic()
        self._last_cost = 0.0
        self._full = False
        identity = dict(env=env, env_id=env_id, obs_preset=obs_preset, obs_shape=self.obs_shape)
        if self.path.exists():
            attrs = read_header(self.path)
            for k, v in identity.items():
                if attrs.get(k) != v:
                    raise VmavcError(
                        f"{self.path} holds {k}={attrs.get(k)!r}, not {v!r}: refusing to mix datasets; "
                        "choose another --out or move the file away"
                    )
            require_writable(self.path.parent)
            self.policies = json.loads(attrs["policies"])
            self.test_fraction = float(attrs["test_fraction"])
            self.split_seed = int(attrs["split_seed"])
            with h5py.File(self.path, "r") as f:
                self.n_episodes = len(f["episodes/length"])
                self.n_steps = len(f["actions"])
                # env steps (below any action repeat); a file written before they were counted: its decisions
                self.n_env_steps = (int(f["episodes/env_steps"][:].sum()) if "episodes/env_steps" in f
                                    and len(f["episodes/env_steps"]) == self.n_episodes else self.n_steps)
        else:
            require_writable(self.path.parent)
            self.policies = []
            self.test_fraction = test_fraction
            self.split_seed = seed
            self.n_episodes = 0
            self.n_steps = 0
            self.n_env_steps = 0
            self._create(dict(identity, n_actions=n_actions, seed=seed, vmavc_version=__version__))
        if policy not in self.policies:
            self.policies.append(policy)
        self._policy_index = self.policies.index(policy)

    # ----------------------------------------------------------------- writing
    def _create(self, attrs: dict) -> None:
        h, w, c = self.obs_shape
        # fletcher32: every chunk carries a checksum, so a damaged file fails loudly wherever it is damaged
        with atomic_path(self.path) as tmp, h5py.File(tmp, "w") as f:
            f.create_dataset(
                "frames", (0, h, w, c), np.uint8, maxshape=(None, h, w, c),
                chunks=(self.chunk_frames, h, w, c), compression="gzip",
                compression_opts=self.compression_level, shuffle=False, fletcher32=True,
            )
            f.create_dataset("state", (0, self.state_dim), np.float32, maxshape=(None, self.state_dim),
                             chunks=(1024, self.state_dim), fletcher32=True)
            for k in _STEP_KEYS:
                f.create_dataset(k, (0,), _STEP_DTYPES[k], maxshape=(None,), chunks=(4096,), fletcher32=True)
            for k in (*_EPISODE_KEYS, "env_steps"):
                f.create_dataset(f"episodes/{k}", (0,), _EPISODE_DTYPES.get(k, np.int64), maxshape=(None,), chunks=(1024,),
                                 fletcher32=True)
            for k, shape in self.extras_shapes.items():
                f.create_dataset(f"extras/{k}", (0, *shape), np.float32, maxshape=(None, *shape), chunks=(1024, *shape),
                                 fletcher32=True)
            f.attrs.update(
                format=FORMAT, schema_version=SCHEMA_VERSION, policies=json.dumps([]),
                test_fraction=self.test_fraction, split_seed=self.split_seed, created=_now(), updated=_now(),
                **{k: (np.array(v) if isinstance(v, tuple) else v) for k, v in attrs.items()},
            )

    def add(self, episode: Episode) -> None:
        if episode.frames.shape[1:] != self.obs_shape:
            raise ValueError(f"frames of shape {episode.frames.shape[1:]} in a {self.obs_shape} store")
        self._pending.append((episode, self._policy_index))
        now = time.monotonic()
        if now - self._last_commit >= max(self.commit_interval, self.cost_factor * self._last_cost):
            self.commit()

    @property
    def pending_steps(self) -> int:
        return sum(e.length for e, _ in self._pending)

    @property
    def pending_env_steps(self) -> int:
        return sum(e.env_length for e, _ in self._pending)

    def commit(self) -> None:
        """Write the buffered episodes: copy, append, fsync, atomic rename."""
        if not self._pending:
            return
        t0 = time.monotonic()
        eps = [e for e, _ in self._pending]
        # HDF5 must not run out of space half way through an append (it cannot recover): the copy
        # and the episodes' bytes must fit first, else the same error a full disk gives
        try:
            require_space(self.path.parent, self.path.stat().st_size + _append_bytes(eps), writing=self.path)
            with atomic_path(self.path) as tmp:
                no_space_point("episodes", self.path)
                shutil.copyfile(self.path, tmp)
                self._append_episodes(tmp, eps)
        except OSError as e:
            self._full = is_no_space(e)  # close() then leaves the buffer: it would only fail again
            raise
        lengths = np.array([e.length for e in eps], np.int64)
        self.n_episodes += len(eps)
        self.n_steps += int(lengths.sum())
        self.n_env_steps += sum(e.env_length for e in eps)
        self._pending.clear()
        self._last_commit = time.monotonic()
        self._last_cost = self._last_commit - t0

    def _append_episodes(self, tmp: Path, eps: list[Episode]) -> None:
        with h5py.File(tmp, "r+") as f:
            n_f, n_s, n_e = len(f["frames"]), len(f["actions"]), len(f["episodes/length"])
            lengths = np.array([e.length for e in eps], np.int64)
            _append(f["frames"], np.concatenate([e.frames for e in eps]))
            _append(f["state"], np.concatenate([e.state for e in eps]).astype(np.float32))
            for k in _STEP_KEYS:
                _append(f[k], np.concatenate([getattr(e, k) for e in eps]).astype(_STEP_DTYPES[k]))
            for k in self.extras_shapes:
                _append(f[f"extras/{k}"], np.concatenate([e.extras[k] for e in eps]).astype(np.float32))
            ep = {
                "frame_start": n_f + np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]),
                "step_start": n_s + np.concatenate([[0], np.cumsum(lengths)[:-1]]),
                "length": lengths,
                "seed": np.array([e.seed for e in eps]),
                "return": np.array([float(np.sum(e.rewards, dtype=np.float64)) for e in eps]),
                "policy": np.array([p for _, p in self._pending]),
            }
            for k, v in ep.items():
                _append(f[f"episodes/{k}"], v.astype(_EPISODE_DTYPES[k]))
            if "episodes/env_steps" in f:  # (files written before it have none: their count stays unknown)
                _append(f["episodes/env_steps"], np.array([e.env_length for e in eps],
                                                          np.int64))
            total = n_e + len(eps)
            f["episodes/split"].resize((total,))
            f["episodes/split"][:] = split_assignment(total, self.test_fraction, self.split_seed)
            f.attrs["policies"] = json.dumps(self.policies)
            f.attrs["updated"] = _now()
            f.flush()

    def close(self) -> None:
        """Commit the rest; not after a commit that found the disk full (it would only fail again)."""
        if not self._full:
            self.commit()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        # Commit what is complete even on KeyboardInterrupt: those episodes are finished.
        self.close()


def _append_bytes(eps: list[Episode]) -> int:
    """About what appending ``eps`` adds to the file, with room to spare: the frames at their
    gzip size (level 1, as stored; measured on a sample of them, times 1.5), everything else raw,
    and the chunks' and the index's overhead."""
    import zlib

    frames = sum(e.frames.nbytes for e in eps)
    sample = np.ascontiguousarray(eps[0].frames[:32])
    ratio = min(1.0, 1.5 * len(zlib.compress(sample.tobytes(), 1)) / max(1, sample.nbytes))
    other = sum(e.state.nbytes + e.actions.size * 8 + e.rewards.size * 4 + 2 * e.terminated.size
                + sum(x.size * 4 for x in e.extras.values()) for e in eps)
    return int(frames * ratio) + 2 * other + 128 * len(eps) + 64 * 1024


def _append(ds: h5py.Dataset, data: np.ndarray) -> None:
    n = len(ds)
    ds.resize(n + len(data), axis=0)
    ds[n:] = data


# ------------------------------------------------------------------------ reading
class EpisodeStore:
    """Read-only access to an episode file, in bounded memory.

    >>> store = EpisodeStore("data/cartpole/episodes.h5")
    >>> ep = store.episode(0)                      # dict of arrays
    >>> for x in store.iter_frames(64, split="train", rng=np.random.default_rng(0)): ...
    >>> batch = store.sample_sequences(32, 16, split="train", rng=rng)
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.attrs = read_header(self.path)
        self._f = h5py.File(self.path, "r")
        self._epoch_frames: dict = {}  # iter_frames: a split's frames when they fit in one buffer
        f = self._f
        try:
            self.frames = f["frames"]
            self.obs_shape = tuple(self.frames.shape[1:])
            self.frame_start = f["episodes/frame_start"][:]
            self.step_start = f["episodes/step_start"][:]
            self.lengths = f["episodes/length"][:]
            self.split = f["episodes/split"][:]
            self.returns = f["episodes/return"][:]
            self.seeds = f["episodes/seed"][:]
            self.policy = f["episodes/policy"][:]  # index into self.policies
            self.env_steps = f["episodes/env_steps"][:] if "episodes/env_steps" in f else None
            n_actions_ds = len(f["actions"])
        except (OSError, KeyError) as e:
            self._f.close()
            raise damaged(self.path, e) from e
        self.policies: list[str] = json.loads(self.attrs["policies"])
        self.env = self.attrs["env"]
        self.n_actions = int(self.attrs["n_actions"])
        lengths = self.lengths.astype(np.int64)
        consistent = (
            len({len(self.frame_start), len(self.step_start), len(self.split), len(self.returns)}) == 1
            and len(self.lengths) == len(self.frame_start)
            and n_actions_ds == int(lengths.sum()) and len(self.frames) == int(lengths.sum()) + len(lengths)
            and np.array_equal(self.frame_start, np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)[: len(lengths)])
        )
        if not consistent:
            self._f.close()
            raise damaged(self.path, "its episode index does not match its frames and steps")

    def read(self, name: str, sel=slice(None)) -> np.ndarray:
        """``dataset[sel]``; a damaged chunk is a clear error, not a traceback. ``sel`` may be
        an array of row indices in any order (repeats allowed): each compressed chunk holding
        some of them is then read once, as a whole (h5py's own point selection decompresses a
        chunk again for every run of rows: 4,096 scattered frames took 5 s, a full read's time)."""
        try:
            if isinstance(sel, (np.ndarray, list)) and np.ndim(sel) == 1:
                return self._rows(self._f[name], np.asarray(sel))
            return self._f[name][sel]
        except OSError as e:
            raise damaged(self.path, e) from e

    @staticmethod
    def _rows(ds, idx: np.ndarray) -> np.ndarray:
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        if len(idx) and (idx.min() < -len(ds) or idx.max() >= len(ds)):
            raise IndexError(f"row index out of range for {ds.name} of {len(ds)} rows")
        idx = np.where(idx < 0, idx + len(ds), idx).astype(np.int64)
        out = np.empty((len(idx), *ds.shape[1:]), ds.dtype)
        if not len(idx):
            return out
        chunk = ds.chunks[0] if ds.chunks else len(ds)
        order = np.argsort(idx, kind="stable")
        rows = idx[order]
        block = rows // chunk
        starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
        for a, b in zip(starts, np.r_[starts[1:], len(rows)]):
            lo = int(block[a]) * chunk
            out[order[a:b]] = ds[lo : min(lo + chunk, len(ds))][rows[a:b] - lo]
        return out

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

    @property
    def n_episodes(self) -> int:
        return len(self.lengths)

    @property
    def n_steps(self) -> int:
        return int(self.lengths.sum())

    @property
    def n_env_steps(self) -> int | None:
        """Env steps of all episodes (``n_steps`` counts the agent's decisions, fewer where
        actions repeat); None for a file written before the store counted them."""
        if self.env_steps is None or len(self.env_steps) != len(self.lengths):
            return None
        return int(self.env_steps.sum())

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def episode_ids(self, split: str | None = None) -> np.ndarray:
        """Episode indices of ``split`` ('train', 'test' or None for all)."""
        if split is None:
            return np.arange(self.n_episodes)
        if split not in ("train", "test"):
            raise VmavcError(f"split must be 'train' or 'test', got {split!r}")
        return np.flatnonzero(self.split == (TRAIN if split == "train" else TEST))

    def episode(self, e: int) -> dict[str, np.ndarray]:
        """Episode ``e``: frames (T+1, H, W, 3), state (T+1, S), actions/rewards/terminated/
        truncated (T,), plus extras."""
        if not 0 <= e < self.n_episodes:
            raise IndexError(f"episode {e} out of range ({self.n_episodes} episodes)")
        fs, ss, t = int(self.frame_start[e]), int(self.step_start[e]), int(self.lengths[e])
        out = {"frames": self.read("frames", slice(fs, fs + t + 1)), "state": self.read("state", slice(fs, fs + t + 1))}
        for k in _STEP_KEYS:
            out[k] = self.read(k, slice(ss, ss + t))
        for k in self._f.get("extras", {}):
            out[k] = self.read(f"extras/{k}", slice(fs, fs + t + 1))
        return out


    def frame_mask(self, split: str | None) -> np.ndarray:
        """(F,) bool: frames belonging to ``split``."""
        mask = np.zeros(self.n_frames, bool)
        for e in self.episode_ids(split):
            mask[self.frame_start[e] : self.frame_start[e] + self.lengths[e] + 1] = True
        return mask

    def iter_frames(
        self,
        batch_size: int,
        split: str | None = "train",
        rng: np.random.Generator | None = None,
        buffer_frames: int = 65536,
    ) -> Iterator[np.ndarray]:
        """One epoch of shuffled frame batches (B, H, W, 3) uint8 of ``split``.

        Streams whole HDF5 chunks in random order into a shuffle buffer of at most
        ``buffer_frames`` frames (memory stays bounded for files larger than RAM); each
        frame of the split appears exactly once per epoch. When the whole split fits in one
        buffer, its frames are read (and decompressed) once and kept for the next epochs, which
        draw the same batches as reading them again would.
        """
        rng = rng or np.random.default_rng()
        mask = self.frame_mask(split)
        chunk = self.frames.chunks[0]
        n_chunks = -(-self.n_frames // chunk)
        order = rng.permutation(n_chunks)
        per_load = max(1, buffer_frames // chunk)
        carry = np.empty((0, *self.obs_shape), np.uint8)
        for i in range(0, n_chunks, per_load):
            if per_load >= n_chunks:  # one load holds every chunk: read once, kept for the next epochs
                if split not in self._epoch_frames:
                    self._epoch_frames[split] = self._masked_frames(mask)
                parts = [self._epoch_frames[split]] if len(self._epoch_frames[split]) else []
            else:
                ids = np.sort(order[i : i + per_load])
                parts = []
                # runs of consecutive chunks (at most 64) read as one slice each: one h5py call per run
                breaks = np.flatnonzero(np.diff(ids) != 1) + 1
                for run in np.split(ids, breaks):
                    for j in range(0, len(run), 64):
                        lo, hi = int(run[j]) * chunk, min((int(run[min(j + 64, len(run)) - 1]) + 1) * chunk, self.n_frames)
                        m = mask[lo:hi]
                        if m.any():
                            parts.append(self.read("frames", slice(lo, hi))[m])
            if not parts:
                continue
            buf = parts[0] if len(parts) == 1 and not len(carry) else np.concatenate([carry, *parts])
            # batches gathered through the permutation: the same batches as permuting the buffer,
            # without a second copy of it (fresh pages of a 400 MB copy cost seconds here)
            perm = rng.permutation(len(buf))
            n_full = (len(buf) // batch_size) * batch_size
            for j in range(0, n_full, batch_size):
                yield buf[perm[j : j + batch_size]]
            carry = buf[perm[n_full:]]
        if len(carry):
            yield carry

    def _masked_frames(self, mask: np.ndarray, rows: int = 2048) -> np.ndarray:
        """The frames where ``mask`` is True, in file order, read ``rows`` at a time into one array."""
        out = np.empty((int(mask.sum()), *self.obs_shape), np.uint8)
        k = 0
        for lo in range(0, self.n_frames, rows):
            m = mask[lo : lo + rows]
            n = int(m.sum())
            if n:
                out[k : k + n] = self.read("frames", slice(lo, lo + rows))[m]
                k += n
        return out

    def sample_sequences(
        self, n: int, seq_len: int, split: str | None = "train", rng: np.random.Generator | None = None
    ) -> dict[str, np.ndarray]:
        """``n`` random windows of ``seq_len`` steps (each with its ``seq_len + 1`` frames) from
        episodes of ``split``. Episodes shorter than ``seq_len`` are right-padded: ``mask``
        (n, L) marks real steps. Returns frames (n, L+1, H, W, 3), actions, rewards,
        terminated, truncated, mask (n, L)."""
        rng = rng or np.random.default_rng()
        ids = self.episode_ids(split)
        if len(ids) == 0:
            raise VmavcError(f"no {split} episodes in {self.path}")
        # Weight episodes by their number of windows so every step is equally likely.
        weights = np.maximum(self.lengths[ids] - seq_len + 1, 1).astype(np.float64)
        chosen = rng.choice(ids, size=n, p=weights / weights.sum())
        out = {
            "frames": np.zeros((n, seq_len + 1, *self.obs_shape), np.uint8),
            "mask": np.zeros((n, seq_len), bool),
            **{k: np.zeros((n, seq_len), _STEP_DTYPES[k]) for k in _STEP_KEYS},
        }
        for i, e in enumerate(chosen):
            t = int(self.lengths[e])
            start = int(rng.integers(0, max(t - seq_len, 0) + 1))
            m = min(seq_len, t - start)
            fs, ss = int(self.frame_start[e]) + start, int(self.step_start[e]) + start
            out["frames"][i, : m + 1] = self.read("frames", slice(fs, fs + m + 1))
            out["mask"][i, :m] = True
            for k in _STEP_KEYS:
                out[k][i, :m] = self.read(k, slice(ss, ss + m))
        return out
