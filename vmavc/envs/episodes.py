"""The one real-env episode loop: collection, evaluation, reference policies, routes and the
hazard check all play their real episodes through :func:`run_episodes`.

``B = len(envs)`` episodes run in lockstep: each iteration the policy is asked for the
actions of all B slots at once (one batched forward pass for a neural agent; a finished slot
that has no episode left keeps its last observation), then every live slot steps. Episode
``i`` is reset with ``seeds[i]`` in the first slot that is free, and ``policy.begin(slot,
seed)`` is called so the policy can reset its memory and reseed itself for that episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Protocol, Sequence

import gymnasium as gym
import numpy as np


class BatchPolicy(Protocol):
    """What the loop needs of a policy."""

    def begin(self, slot: int, seed: int) -> None:
        """A new episode with reset seed ``seed`` starts in ``slot``."""

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        """Observations (B, ...) and the envs' latest infos -> actions (B,) ints."""


@dataclass
class EpisodeRecord:
    """One finished real episode: index in ``seeds``, its reset seed, return and length
    (steps of the wrapped env: decisions where actions repeat), the last step's info; with
    ``record=True`` also every observation (T+1), info (T+1), action, reward and flag (T)."""

    index: int
    seed: int
    ret: float
    length: int
    final_info: dict
    obs: list = field(default_factory=list)
    infos: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminated: list = field(default_factory=list)
    truncated: list = field(default_factory=list)


StepHook = Callable[[int, int, np.ndarray, int, float, bool, bool, dict, dict], None]


def run_episodes(envs: Sequence[gym.Env], policy: BatchPolicy, seeds: Sequence[int], *, record: bool = False,
                 on_step: StepHook | None = None, on_end: Callable[[EpisodeRecord], None] | None = None
                 ) -> Iterator[EpisodeRecord]:
    """Play one episode per seed; yields each :class:`EpisodeRecord` as it finishes (in index
    order when B = 1). ``on_step(slot, index, next_obs, action, reward, terminated, truncated,
    info_before, info_after)`` is called after every step of a live slot."""
    b = len(envs)
    if b < 1:
        raise ValueError("run_episodes needs at least one env")
    slot_ep = [-1] * b
    obs: list = [None] * b
    infos: list[dict] = [{}] * b
    recs: list[EpisodeRecord | None] = [None] * b
    next_ep = 0

    def start(s: int) -> None:
        nonlocal next_ep
        if next_ep >= len(seeds):
            slot_ep[s] = -1
            if callable(idle := getattr(policy, "idle", None)):  # a policy may skip work for idle slots
                idle(s)
            return
        seed = int(seeds[next_ep])
        slot_ep[s] = next_ep
        obs[s], infos[s] = envs[s].reset(seed=seed)
        policy.begin(s, seed)
        recs[s] = EpisodeRecord(next_ep, seed, 0.0, 0, {})
        if record:
            recs[s].obs.append(obs[s])
            recs[s].infos.append(infos[s])
        next_ep += 1

    for s in range(b):
        start(s)
    while any(e >= 0 for e in slot_ep):
        live = next(o for o in obs if o is not None)
        batch = np.stack([o if o is not None else np.zeros_like(live) for o in obs])
        actions = policy.act(batch, infos)
        for s in range(b):
            if slot_ep[s] < 0:
                continue
            a = int(actions[s])
            before = infos[s]
            obs[s], r, term, trunc, infos[s] = envs[s].step(a)
            rec = recs[s]
            rec.ret += float(r)
            rec.length += 1
            if record:
                rec.obs.append(obs[s])
                rec.infos.append(infos[s])
                rec.actions.append(a)
                rec.rewards.append(r)
                rec.terminated.append(bool(term))
                rec.truncated.append(bool(trunc))
            if on_step is not None:
                on_step(s, rec.index, obs[s], a, r, bool(term), bool(trunc), before, infos[s])
            if term or trunc:
                rec.final_info = infos[s]
                if on_end is not None:
                    on_end(rec)
                yield rec
                start(s)


class RandomPolicy:
    """Uniform random actions, reseeded with each episode's reset seed. ``hold`` K > 1: sticky
    random actions, each kept for a geometric number of steps with mean K (a new uniform action
    with probability 1/K per step): the same action distribution, but it travels, where
    independent draws jitter in place (MountainCar's car reaches the upper slopes, Acrobot's links
    swing up)."""

    def __init__(self, n_actions: int, batch: int = 1, hold: float = 1.0):
        if not hold >= 1:
            raise ValueError(f"hold must be >= 1, got {hold}")
        self.n_actions, self.hold = n_actions, float(hold)
        self.rngs = [np.random.default_rng(0) for _ in range(batch)]
        self.last = [-1] * batch

    def begin(self, slot: int, seed: int) -> None:
        self.rngs[slot] = np.random.default_rng(seed)
        self.last[slot] = -1

    def _one(self, slot: int) -> int:
        rng = self.rngs[slot]
        if self.hold == 1.0:
            return int(rng.integers(self.n_actions))
        if self.last[slot] < 0 or rng.random() < 1.0 / self.hold:
            self.last[slot] = int(rng.integers(self.n_actions))
        return self.last[slot]

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        return np.array([self._one(i) for i in range(len(obs))])


class ReferencePolicy:
    """An env's reference policy on the true state (``reference(info) -> action``)."""

    def __init__(self, reference: Callable[[dict], int]):
        self.reference = reference

    def begin(self, slot: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        return np.array([self.reference(i) for i in infos])


class MixPolicy:
    """Per episode, ``first`` with probability ``p``, else ``second``; the choice is seeded by
    the episode's reset seed (one slot)."""

    def __init__(self, p: float, first: BatchPolicy, second: BatchPolicy):
        self.p, self.first, self.second = p, first, second
        self.current: BatchPolicy = second

    def begin(self, slot: int, seed: int) -> None:
        self.current = self.first if np.random.default_rng([seed, 1]).random() < self.p else self.second
        self.current.begin(slot, seed)

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        return self.current.act(obs, infos)
