"""The env registry: one :class:`EnvSpec` per env holds everything env-specific, so code that
runs any env asks the spec, never the name (gymnasium's ``registration.py`` is the model).

>>> from vmavc.envs import get_spec, make_pixel_env
>>> spec = get_spec("cartpole")            # gymnasium id, presets, budgets, config overlay ...
>>> env = make_pixel_env("cartpole")       # the default view: 48x80 frames

A new env is one :func:`register_env` call (see the README, "Adding an env").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from vmavc.envs.pixels import ObsPreset, PixelObservation, StateOf, state_from_obs
from vmavc.errors import VmavcError

_MIN_SIDE, _MAX_SIDE = 8, 512


def _make_rgb(gym_id: str) -> Callable[..., gym.Env]:
    def make(preset: ObsPreset, **kwargs) -> gym.Env:
        return gym.make(gym_id, render_mode="rgb_array", **kwargs)

    return make


@dataclass(frozen=True, kw_only=True)
class EnvSpec:
    """Everything the pipeline needs to know of one env.

    name: the short name used on the command line and in folders (``cartpole``).
    gym_id: gymnasium id of the real env.
    presets: observation presets by name; ``default_obs`` is the default one.
    max_episode_steps: the real env's step limit (env steps, not decisions).
    make: ``make(preset, **kwargs) -> gym.Env``, the bare env (default ``gym.make(gym_id,
        render_mode="rgb_array")``); the preset's action repeat and view are added around it.
    state_of: ``state_of(obs, info)``: the true state kept in ``info["state"]`` and the episode file.
    extras: ``extras(states (T+1, S)) -> {name: (T+1, ...)}``, per-frame extras stored in the
        episode file (MountainCar's distance term ``dis``).
    constant_reward: the reward of every step, for a world model that does not predict reward.
    shaped_rewards: ``{name: shaped(rewards (N,), terminated (N,), next_state (N, S)) -> (N,)}``,
        rewards a world model may learn instead of the env's own (``--mdn.reward NAME``), computed
        from what the episode file stores; real evaluation always reports the env's own return.
    outcomes: ``{report key: outcome}`` rates counted from ``info["outcome"]`` at episode end
        (e.g. ``{"success_rate": "success"}``); empty for envs without outcomes.
    reference: a policy on the true state, ``reference(info) -> action`` (policy specs
        ``scripted`` and ``mix:P``); None if the env has none.
    references: policies evaluated beside the agent on its own episodes (``random``, ``scripted``).
    episode_figure: ``(file name, draw(traces, path))``: a figure of the agent's real episodes
        drawn after evaluation from their per-decision ``info`` traces; None for none.
    decision_hazard: ``hazard(info_before, action, info_after, repeat) -> p``: the true
        probability of a failure ending over one decision (the dream's done calibration); or None.
    danger: ``danger(next_state (N, S)) -> (N,) bool``: the steps that end where a failure is at
        stake (the penetration mission: inside an engagement circle), which ``--mdn.danger-weight``
        weighs more in M's done loss; or None.
    state_features: ``features(states (N, S)) -> {name: (N,)}``, the true state as the state
        probe reads it (angles as cos/sin); default: one feature per state dimension.
    position_like: the features the world model must see (positions, cos/sin of angles).
    solved: ``(report key, bar)``: the figure of a real evaluation (``eval.json``) at or above
        which the env counts as solved (CartPole-v0's mean return 195, the penetration
        mission's success rate 0.9); None where there is none.
    failure: the outcome (of ``outcomes``) that counts as the failure, the ending a world model
        must not under-rate (the penetration mission's ``shot_down``); None where no ending is
        worse than another.
    config: the env's overlay on the default run config, ``{"section": {"field": value}}``: the
        recipe of the paper's budgets (``--preset paper``) and the base of the others.
    recipes: ``{preset: overlay}`` on top of ``config`` for a named run preset
        (:data:`vmavc.config.PRESETS`): ``default``, the env's sample-efficient recipe (few real
        steps); a preset the env has no recipe for is ``config`` alone.
    action_keys: one pygame key name per action, for a person playing in the dream (``make
        play``; default: the digits 1..n).
    description: one line.
    """

    name: str
    gym_id: str
    presets: dict[str, ObsPreset]
    default_obs: str
    max_episode_steps: int
    make: Callable[..., gym.Env] | None = None
    state_of: StateOf = state_from_obs
    extras: Callable[[np.ndarray], dict[str, np.ndarray]] | None = None
    constant_reward: float = 0.0
    shaped_rewards: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = field(default_factory=dict)
    outcomes: dict[str, str] = field(default_factory=dict)
    reference: Callable[[dict], int] | None = None
    references: tuple[str, ...] = ()
    episode_figure: tuple[str, Callable[[list[dict], Any], Any]] | None = None
    decision_hazard: Callable[[dict, int, dict, int], float] | None = None
    danger: Callable[[np.ndarray], np.ndarray] | None = None
    state_features: Callable[[np.ndarray], dict[str, np.ndarray]] | None = None
    position_like: tuple[str, ...] = ()
    solved: tuple[str, float] | None = None
    failure: str | None = None
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    recipes: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    action_keys: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self):
        if self.default_obs not in self.presets:
            raise ValueError(f"env {self.name!r}: default preset {self.default_obs!r} is not one of its presets")
        if self.max_episode_steps < 1:
            raise ValueError(f"env {self.name!r}: max_episode_steps must be positive")
        if self.failure is not None and self.failure not in self.outcomes.values():
            raise ValueError(f"env {self.name!r}: failure {self.failure!r} is not one of its outcomes "
                             f"{sorted(self.outcomes.values())}")

    def is_solved(self, report: dict) -> bool | None:
        """Whether a real evaluation's ``report`` (``eval.json``) reaches :attr:`solved`; None
        where the env has no bar."""
        if self.solved is None:
            return None
        key, bar = self.solved
        return report[key] >= bar

    def preset(self, obs: str | None = None, size: tuple[int, int] | None = None) -> ObsPreset:
        """The observation preset ``obs`` (default: the env's default), optionally at another ``size`` (H, W)."""
        obs = obs or self.default_obs
        if obs not in self.presets:
            raise VmavcError(f"unknown observation preset {obs!r} for {self.name}; choose one of: {', '.join(self.presets)}")
        p = self.presets[obs].with_size(size)
        h, w = p.size
        if not (_MIN_SIDE <= h <= _MAX_SIDE and _MIN_SIDE <= w <= _MAX_SIDE):
            raise VmavcError(f"impossible observation size {h}x{w}: each side must be between {_MIN_SIDE} and {_MAX_SIDE} pixels")
        if not (isinstance(p.action_repeat, int) and p.action_repeat >= 1):
            raise VmavcError(f"preset {p.name!r}: action_repeat must be a positive integer, got {p.action_repeat!r}")
        return p

    def extras_shapes(self, state_dim: int) -> dict[str, tuple]:
        """Per-frame shapes of the env's extras, derived from ``extras`` itself."""
        if self.extras is None:
            return {}
        return {k: v.shape[1:] for k, v in self.extras(np.zeros((1, state_dim), np.float32)).items()}

    def features(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """The state probe's features of ``states`` (N, S)."""
        if self.state_features is not None:
            return self.state_features(states)
        return {f"s{i}": states[:, i] for i in range(states.shape[1])}

    def learnt_reward(self, name: str, rewards: np.ndarray, terminated: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        """The reward ``name`` (``env`` or one of ``shaped_rewards``) of steps with the env's
        ``rewards``, ``terminated`` flags and the state each step led to."""
        if name == "env":
            return rewards
        if name not in self.shaped_rewards:
            raise VmavcError(f"{self.name} has no reward {name!r}; choose one of: {', '.join(['env', *self.shaped_rewards])}")
        out = np.asarray(self.shaped_rewards[name](rewards, terminated, next_state), np.float32)
        if out.shape != rewards.shape or not np.isfinite(out).all():
            raise VmavcError(f"{self.name}'s reward {name!r} gave {out.shape} values (or non-finite ones) for {rewards.shape} steps")
        return out

    def danger_of(self, next_state: np.ndarray) -> np.ndarray:
        """(N,) bool: the steps whose state after them is one of :attr:`danger`."""
        if self.danger is None:
            raise VmavcError(f"{self.name}'s spec marks no steps of danger")
        d = np.asarray(self.danger(next_state))
        if d.shape != (len(next_state),) or d.dtype != bool:
            raise VmavcError(f"{self.name}'s danger gave {d.shape} {d.dtype} values for {len(next_state)} steps, not booleans")
        return d

    def episode_extras(self, states: np.ndarray) -> dict[str, np.ndarray]:
        return {} if self.extras is None else self.extras(states)


_REGISTRY: dict[str, EnvSpec] = {}


def register_env(spec: EnvSpec, *, replace: bool = False) -> EnvSpec:
    """Add ``spec`` to the registry (``replace=True`` to redefine a name)."""
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"env {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    return spec


def unregister_env(name: str) -> None:
    _REGISTRY.pop(name, None)


def env_names() -> list[str]:
    return list(_REGISTRY)


def get_spec(name: str) -> EnvSpec:
    if name not in _REGISTRY:
        raise VmavcError(f"unknown env {name!r}; choose one of: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def make_pixel_env(name: str, obs: str | None = None, size: tuple[int, int] | None = None, **make_kwargs) -> gym.Env:
    """Make env ``name`` with pixel observations by preset ``obs`` (default: the env's).

    >>> e = make_pixel_env("cartpole")           # 48x80 'strip' view of CartPole-v0
    >>> e = make_pixel_env("acrobot", "full64")  # the whole frame at 64x64

    A preset with ``action_repeat`` k > 1 wraps the bare env in gymnasium's ``RepeatAction``:
    one ``step`` plays k env steps (fewer when the episode ends), returns the summed reward and
    the last frame; the time limit still counts env steps. Every ``info`` carries
    ``env_steps``: the env steps since the reset (with action repeat, more than the decisions).
    """
    spec = get_spec(name)
    preset = spec.preset(obs, size)
    base = CountEnvSteps((spec.make or _make_rgb(spec.gym_id))(preset, **make_kwargs))
    if preset.action_repeat > 1:
        base = gym.wrappers.RepeatAction(base, preset.action_repeat)
    return PixelObservation(base, preset, spec.state_of)


class CountEnvSteps(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``info["env_steps"]``: env steps since the last reset (below any action repeat)."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._n = 0

    def reset(self, **kwargs):
        self._n = 0
        obs, info = self.env.reset(**kwargs)
        return obs, dict(info, env_steps=0)

    def step(self, action):
        self._n += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, dict(info, env_steps=self._n)


def agent_steps(env_steps: int, action_repeat: int) -> int:
    """Decisions an agent with ``action_repeat`` gets in an ``env_steps``-step episode limit."""
    return -(-int(env_steps) // int(action_repeat))
