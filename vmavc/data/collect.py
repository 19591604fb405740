"""Collect real episodes from a pixel env into the HDF5 store, with worker processes.

Episode ``i`` of a collection with seed ``s`` is fully determined by ``(s, i)``: the env is
reset with ``episode_seed(s, i)`` and the policy is reseeded with it, so the same settings
give the same frames, actions and rewards whatever the number of workers. Episodes are
written in index order, so a file always holds episodes ``0..k-1`` of the collection and a
rerun resumes at ``k``.

The policy is given as a spec string (recorded in the file) and a picklable factory
``make_policy(spec, env, n_actions) -> BatchPolicy`` that each worker calls (the package's is
:func:`vmavc.agents.policies.make_policy`). Workers die with the collector: they ask the
kernel for SIGKILL when their parent dies, so a killed collector leaves no process behind.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
from tqdm import tqdm

from vmavc.config import CONTROLLER_POLICIES
from vmavc.data.store import Episode, EpisodeStore, EpisodeWriter, damaged
from vmavc.envs.episodes import BatchPolicy, EpisodeRecord, run_episodes
from vmavc.envs.registry import get_spec, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.seeding import episode_seed
from vmavc.workers import context, start_worker

PolicyFactory = Callable[[str, str, int], BatchPolicy]


def to_episode(rec: EpisodeRecord, extras: Callable[[np.ndarray], dict]) -> Episode:
    """A recorded real episode as the store's :class:`Episode` (true states from ``info["state"]``)."""
    state = np.stack([np.asarray(i["state"], np.float32) for i in rec.infos])
    return Episode(
        frames=np.stack(rec.obs), state=state, actions=np.array(rec.actions, np.int64),
        rewards=np.array(rec.rewards, np.float32), terminated=np.array(rec.terminated, bool),
        truncated=np.array(rec.truncated, bool), seed=rec.seed, extras=extras(state),
        env_steps=rec.infos[-1].get("env_steps"),
    )


def check_readable(path: Path, block_bytes: int = 64 * 2**20) -> None:
    """Read every dataset of the episode file at ``path`` through the store's reader, a block of
    whole chunks at a time (bounded memory): each chunk's fletcher32 checksum is checked, so a
    damaged file raises the store's ``damaged`` error here, wherever it is damaged."""
    with EpisodeStore(path) as store:
        names: list[tuple[str, int, int]] = []
        try:
            with h5py.File(path, "r") as f:
                def visit(name, obj):
                    if isinstance(obj, h5py.Dataset):
                        rows = obj.shape[0] if obj.shape else -1
                        row_bytes = obj.dtype.itemsize * int(np.prod(obj.shape[1:], dtype=np.int64))
                        chunk = obj.chunks[0] if obj.chunks else max(rows, 1)
                        names.append((name, rows, max(chunk, (block_bytes // max(row_bytes * chunk, 1)) * chunk)))
                f.visititems(visit)
        except (OSError, RuntimeError, KeyError, ValueError) as e:
            raise damaged(path, e) from e
        for name, rows, block in names:
            if rows < 0:  # a scalar
                store.read(name, ())
            for lo in range(0, rows, block):
                store.read(name, slice(lo, lo + block))


@dataclass(frozen=True)
class _Job:
    env: str
    obs: str
    size: tuple[int, int] | None
    policy: str
    make_policy: PolicyFactory
    seed: int


def _make(job: _Job):
    env = make_pixel_env(job.env, job.obs, job.size)
    return env, job.make_policy(job.policy, job.env, int(env.action_space.n))


def _play(env, policy, job: _Job, i: int) -> Episode:
    rec = next(run_episodes([env], policy, [episode_seed(job.seed, i)], record=True))
    return to_episode(rec, get_spec(job.env).episode_extras)


def _worker(job: _Job, tasks: mp.Queue, results: mp.Queue, parent: int) -> None:
    start_worker(parent, torch_threads=job.policy.partition(":")[0] in CONTROLLER_POLICIES)
    env, policy = _make(job)
    while True:
        i = tasks.get()
        if i is None:
            return
        results.put((i, _play(env, policy, job, i)))


def collect(
    env: str,
    out: str | Path,
    *,
    make_policy: PolicyFactory,
    policy: str = "random",
    episodes: int | None = None,
    steps: int | None = None,
    obs: str | None = None,
    size: tuple[int, int] | None = None,
    workers: int = 1,
    seed: int = 0,
    test_fraction: float = 0.2,
    progress: bool = True,
    commit_interval: float = 1.0,
    cap: int | None = None,
) -> dict:
    """Collect until the file at ``out`` holds ``episodes`` episodes or ``steps`` env steps
    (the real env's steps: where actions repeat, more than the agent's decisions), resuming
    whatever is already there. ``cap``: a hard budget of env steps the file never passes, the
    episode that would pass it cut there (:meth:`Episode.cut`, ended as truncated) and the
    collection ended. Returns a summary: episodes, steps (decisions), env steps, new episodes,
    frames/s of this run, path."""
    spec = get_spec(env)
    if (episodes is None) == (steps is None):
        raise VmavcError("give the budget as episodes or steps, exactly one of them")
    for name, v in (("--data.episodes", episodes), ("--data.steps", steps), ("the step cap", cap)):
        if v is not None and v <= 0:
            raise VmavcError(f"{name} must be positive, got {v}")
    if workers < 1:
        raise VmavcError(f"--data.workers must be at least 1, got {workers}")
    preset = spec.preset(obs, size)
    out = Path(out)
    if out.exists() and out.is_dir():
        raise VmavcError(f"{out} is a directory; give a file path such as {out / 'episodes.h5'}")
    if out.exists():  # already complete: nothing to collect, so the policy is never built
        with EpisodeStore(out) as have:
            env_steps = have.n_env_steps if have.n_env_steps is not None else have.n_steps
            full = have.n_episodes >= episodes if episodes is not None else env_steps >= steps
            full = full or (cap is not None and cap - env_steps < preset.action_repeat)
            if have.env == env and have.attrs["obs_preset"] == preset.name and full:
                return {"path": str(out), "episodes": have.n_episodes, "steps": have.n_steps, "env_steps": env_steps,
                        "new_episodes": 0, "new_frames": 0, "seconds": 0.0, "frames_per_s": 0.0}
    if out.exists():  # appended to: it must read whole first (a damaged file is never grown)
        check_readable(out)
    probe = make_pixel_env(env, preset.name, preset.size)
    probe_obs, probe_info = probe.reset(seed=0)
    n_actions = int(probe.action_space.n)
    state_dim = len(probe_info["state"])
    probe.close()
    make_policy(policy, env, n_actions)  # validate the spec (and load a controller) before any file is made

    writer = EpisodeWriter(
        out, env=env, env_id=spec.gym_id, obs_preset=preset.name, obs_shape=probe_obs.shape,
        state_dim=state_dim, n_actions=n_actions, policy=policy, seed=seed,
        test_fraction=test_fraction, extras=spec.extras_shapes(state_dim), commit_interval=commit_interval,
    )
    job = _Job(env, preset.name, preset.size, policy, make_policy, seed)

    def held() -> int:
        return writer.n_env_steps + writer.pending_env_steps

    def done() -> bool:
        if cap is not None and cap - held() < preset.action_repeat:  # not one more decision fits
            return True
        if episodes is not None:
            return writer.n_episodes + len(writer._pending) >= episodes
        return held() >= steps

    start_index = writer.n_episodes
    total = episodes if episodes is not None else steps
    have = writer.n_episodes if episodes is not None else writer.n_env_steps
    bar = tqdm(total=total, initial=min(have, total), unit="ep" if episodes else "env step",
               desc=f"collect {env}", disable=not progress, dynamic_ncols=True)
    frames_new, t0 = 0, time.perf_counter()

    def take(ep: Episode) -> None:
        nonlocal frames_new
        if cap is not None:
            ep = ep.cut(cap - held(), preset.action_repeat)
        writer.add(ep)
        frames_new += len(ep.frames)
        bar.update(1 if episodes is not None else ep.env_length)
        bar.set_postfix(fps=f"{frames_new / max(time.perf_counter() - t0, 1e-9):.0f}")

    try:
        if done():
            pass
        elif workers == 1:
            e, pol = _make(job)
            i = start_index
            while not done():
                take(_play(e, pol, job, i))
                i += 1
        else:
            _collect_parallel(job, workers, start_index, take, done)
    finally:
        try:
            writer.close()  # its last commit may fail (a full disk): the bar is closed all the same, before the error's line
        finally:
            bar.close()
    elapsed = time.perf_counter() - t0
    return {
        "path": str(out), "episodes": writer.n_episodes, "steps": writer.n_steps, "env_steps": writer.n_env_steps,
        "new_episodes": writer.n_episodes - start_index, "new_frames": frames_new,
        "seconds": elapsed, "frames_per_s": frames_new / max(elapsed, 1e-9),
    }


def _collect_parallel(job: _Job, workers: int, start: int, take, done) -> None:
    ctx = context()  # fork where safe (see vmavc.workers)
    tasks, results = ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(job, tasks, results, os.getpid()), daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    next_index, next_write, ready = start, start, {}
    in_flight = 0
    try:
        while not done():
            while in_flight < 2 * workers:
                tasks.put(next_index)
                next_index += 1
                in_flight += 1
            try:
                i, ep = results.get(timeout=5.0)
            except queue.Empty:
                dead = [p for p in procs if not p.is_alive()]
                if dead:
                    raise VmavcError(f"a collector worker died (exit code {dead[0].exitcode}); see its error above") from None
                continue
            in_flight -= 1
            ready[i] = ep
            while next_write in ready and not done():
                take(ready.pop(next_write))
                next_write += 1
    finally:
        # SIGKILL: SDL (inside the workers' pygame) turns SIGTERM into a quit event and carries on.
        for p in procs:
            p.kill()
        for p in procs:
            p.join(timeout=5)
        for q in (tasks, results):  # never block exit on items nobody will read
            q.cancel_join_thread()
            q.close()
