"""Collect real episodes from a pixel env into the HDF5 store, with worker processes.

Episode ``i`` of a collection with seed ``s`` is fully determined by ``(s, i)``: the env is
reset with ``episode_seed(s, i)`` and the policy is reseeded with it, so the same settings
give the same frames, actions and rewards whatever the number of workers. Episodes are
written in index order, so a file always holds episodes ``0..k-1`` of the collection and a
rerun resumes at ``k``.

Policies are named by a spec string, built inside each worker by :func:`make_policy`:
``random`` (uniform actions), ``scripted`` and ``mix:P`` (the penetration mission's
reference, or per episode the reference with probability P and random otherwise), or
``controller:<checkpoint dir>[:<epsilon>]`` (a trained VMAV-C controller acting on its own
view, with probability ``epsilon`` of a random action), for iterative collection.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from vmavc.config import env_settings
from vmavc.data.store import Episode, EpisodeWriter
from vmavc.envs.pixels import ENV_IDS, get_obs_preset, make_pixel_env
from vmavc.errors import VmavcError


class Policy(Protocol):
    """What the collector needs of a policy: reseed per episode, then act on what the agent
    sees (``obs``); ``info`` is passed for scripted references only."""

    def reset(self, seed: int) -> None: ...

    def act(self, obs: np.ndarray, info: dict) -> int: ...


class RandomPolicy:
    def __init__(self, n_actions: int):
        self.n_actions = n_actions
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info) -> int:
        return int(self.rng.integers(self.n_actions))


class ScriptedPolicy:
    """The penetration mission's scripted reference: it reads the true state in ``info``."""

    def reset(self, seed: int) -> None:
        pass

    def act(self, obs, info) -> int:
        from vmavc.envs.penetration import scripted_policy

        return scripted_policy(info)


class MixPolicy:
    """Per episode, the scripted reference with probability ``p``, else uniform random; the
    choice is seeded by the episode's seed."""

    def __init__(self, p: float, n_actions: int):
        self.p, self.scripted, self.random = p, ScriptedPolicy(), RandomPolicy(n_actions)
        self.current: Policy = self.random

    def reset(self, seed: int) -> None:
        self.current = self.scripted if np.random.default_rng([seed, 1]).random() < self.p else self.random
        self.current.reset(seed)

    def act(self, obs, info) -> int:
        return self.current.act(obs, info)


def make_policy(spec: str, env_name: str, n_actions: int) -> Policy:
    """Build a policy from its spec string (see the module docstring)."""
    if spec == "random":
        return RandomPolicy(n_actions)
    if spec.startswith("mix:"):
        if env_name != "penetration":
            raise VmavcError("the mix policy (scripted/random) exists for the penetration env only")
        try:
            p = float(spec.split(":", 1)[1])
        except ValueError:
            raise VmavcError(f"bad policy {spec!r}: use mix:P with P in [0, 1]") from None
        if not 0 <= p <= 1:
            raise VmavcError(f"bad policy {spec!r}: use mix:P with P in [0, 1]")
        return MixPolicy(p, n_actions)
    if spec == "scripted":
        if env_name != "penetration":
            raise VmavcError("the scripted policy exists for the penetration env only")
        return ScriptedPolicy()
    if spec.startswith("controller:"):
        from vmavc.agents.policy import ControllerPolicy

        parts = spec.split(":")
        eps = float(parts[2]) if len(parts) > 2 else 0.0
        return ControllerPolicy(parts[1], epsilon=eps, n_actions=n_actions)
    raise VmavcError(f"unknown policy {spec!r}: use 'random', 'scripted', 'mix:P' or 'controller:DIR[:EPS]'")


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode ``index`` of a collection seeded with ``seed``."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _state_of(info: dict) -> np.ndarray:
    if "state" in info:
        return np.asarray(info["state"], np.float32)
    # The penetration env reports its true state as named fields.
    return np.array([info["x"], info["y"], info["heading"], info["fuel"]], np.float32)


def _extras_of(env_name: str, state: np.ndarray) -> dict[str, np.ndarray]:
    if env_name == "mountaincar":
        # The paper stores a distance term `dis` for its shaped reward abs(position + 0.5) * 0.1.
        return {"dis": np.abs(state[..., :1] + 0.5)}
    return {}


def extras_shapes(env_name: str, state_dim: int) -> dict[str, tuple]:
    """Per-frame shapes of the env's extras, derived from :func:`_extras_of` itself."""
    return {k: v.shape[1:] for k, v in _extras_of(env_name, np.zeros((1, state_dim), np.float32)).items()}


def run_episode(env, policy: Policy, seed: int, env_name: str) -> Episode:
    """Play one real episode to its end (termination or truncation)."""
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    frames, states, actions, rewards, terms, truncs = [obs], [_state_of(info)], [], [], [], []
    while True:
        a = policy.act(obs, info)
        obs, r, term, trunc, info = env.step(a)
        frames.append(obs)
        states.append(_state_of(info))
        actions.append(a)
        rewards.append(r)
        terms.append(term)
        truncs.append(trunc)
        if term or trunc:
            break
    state = np.stack(states)
    return Episode(
        frames=np.stack(frames), state=state, actions=np.array(actions, np.int64),
        rewards=np.array(rewards, np.float32), terminated=np.array(terms, bool),
        truncated=np.array(truncs, bool), seed=seed, extras=_extras_of(env_name, state),
    )


@dataclass(frozen=True)
class _EnvSpec:
    env: str
    obs: str
    size: tuple[int, int] | None
    policy: str
    seed: int


def _make(spec: _EnvSpec):
    env = make_pixel_env(spec.env, spec.obs, spec.size)
    return env, make_policy(spec.policy, spec.env, int(env.action_space.n))


def _worker(spec: _EnvSpec, tasks: mp.Queue, results: mp.Queue) -> None:
    if spec.policy.startswith("controller:"):
        import torch

        torch.set_num_threads(1)  # one thread per worker process: the workers share the cores
    env, policy = _make(spec)
    while True:
        i = tasks.get()
        if i is None:
            return
        results.put((i, run_episode(env, policy, episode_seed(spec.seed, i), spec.env)))


def collect(
    env: str,
    out: str | Path,
    *,
    episodes: int | None = None,
    steps: int | None = None,
    obs: str | None = None,
    size: tuple[int, int] | None = None,
    workers: int = 1,
    seed: int = 0,
    policy: str | None = None,
    progress: bool = True,
    commit_interval: float = 1.0,
) -> dict:
    """Collect until the file at ``out`` holds ``episodes`` episodes or ``steps`` steps
    (default: the env's paper budget), resuming whatever is already there.

    Returns a summary: episodes, steps, new episodes, frames/s of this run, path.
    """
    settings = env_settings(env)
    if episodes is not None and steps is not None:
        raise VmavcError("give --episodes or --steps, not both")
    if episodes is None and steps is None:
        episodes, steps = settings.collect_episodes, settings.collect_steps
    for name, v in (("episodes", episodes), ("steps", steps)):
        if v is not None and v <= 0:
            raise VmavcError(f"--{name} must be positive, got {v}")
    if workers < 1:
        raise VmavcError(f"--workers must be at least 1, got {workers}")
    preset = get_obs_preset(env, obs, size)
    out = Path(out)
    if out.exists() and out.is_dir():
        raise VmavcError(f"--out {out} is a directory; give a file path such as {out / 'episodes.h5'}")
    policy = policy or settings.collect_policy
    probe = make_pixel_env(env, preset.name, preset.size)
    probe_obs, probe_info = probe.reset(seed=0)
    n_actions = int(probe.action_space.n)
    state_dim = len(_state_of(probe_info))
    probe.close()
    make_policy(policy, env, n_actions)  # validate the spec (and load a controller) before any file is made

    writer = EpisodeWriter(
        out, env=env, env_id=ENV_IDS[env], obs_preset=preset.name, obs_shape=probe_obs.shape,
        state_dim=state_dim, n_actions=n_actions, policy=policy, seed=seed,
        test_fraction=settings.test_fraction, extras=extras_shapes(env, state_dim), commit_interval=commit_interval,
    )
    spec = _EnvSpec(env, preset.name, preset.size, policy, seed)

    def done() -> bool:
        if episodes is not None:
            return writer.n_episodes + len(writer._pending) >= episodes
        return writer.n_steps + writer.pending_steps >= steps

    start_index = writer.n_episodes
    total = episodes if episodes is not None else steps
    have = writer.n_episodes if episodes is not None else writer.n_steps
    bar = tqdm(total=total, initial=min(have, total), unit="ep" if episodes else "step",
               desc=f"collect {env}", disable=not progress, dynamic_ncols=True)
    frames_new, t0 = 0, time.perf_counter()

    def take(ep: Episode) -> None:
        nonlocal frames_new
        writer.add(ep)
        frames_new += len(ep.frames)
        bar.update(1 if episodes is not None else ep.length)
        bar.set_postfix(fps=f"{frames_new / max(time.perf_counter() - t0, 1e-9):.0f}")

    try:
        if done():
            pass
        elif workers == 1:
            e, pol = _make(spec)
            i = start_index
            while not done():
                take(run_episode(e, pol, episode_seed(seed, i), env))
                i += 1
        else:
            _collect_parallel(spec, workers, start_index, take, done)
    finally:
        writer.close()
        bar.close()
    elapsed = time.perf_counter() - t0
    return {
        "path": str(out), "episodes": writer.n_episodes, "steps": writer.n_steps,
        "new_episodes": writer.n_episodes - start_index, "new_frames": frames_new,
        "seconds": elapsed, "frames_per_s": frames_new / max(elapsed, 1e-9),
    }


def _collect_parallel(spec: _EnvSpec, workers: int, start: int, take, done) -> None:
    # fork starts workers in milliseconds (spawn re-imports everything: about a second); but
    # forking a process whose torch already started its thread pools is unsafe, so spawn then.
    fork_ok = "fork" in mp.get_all_start_methods() and "torch" not in sys.modules
    ctx = mp.get_context("fork" if fork_ok else "spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(spec, tasks, results), daemon=True) for _ in range(workers)]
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
