"""Pixel observations: an env's own rendered frame, cropped and shrunk, as the agent's observation.

An :class:`ObsPreset` names one way of turning an env into frames: its ``view`` draws the
observation ``(H, W, 3)`` uint8 from the (wrapped) env, e.g. :func:`resize_view` renders the
frame (``env.render()``), crops a fixed window and shrinks it by area averaging. Env-specific
views (CartPole's cart-following window, the penetration mission's egocentric view) live with
their env's spec. :class:`PixelObservation` applies a preset and keeps the env's true
low-dimensional state in ``info["state"]`` for tests, probes and plots; an agent must never
read it.

Rendering is headless: ``SDL_VIDEODRIVER`` defaults to ``dummy`` when this module loads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Any, Callable

DUMMY_SET_BY_VMAVC = "SDL_VIDEODRIVER" not in os.environ  # (a window may undo it: vmavc.agents.play)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

View = Callable[[gym.Env, "ObsPreset"], np.ndarray]
StateOf = Callable[[Any, dict], np.ndarray]


@dataclass(frozen=True)
class ObsPreset:
    """How an env becomes the agent's observation.

    name: the preset's name (recorded in the episode file).
    size: (H, W) of the observation.
    view: ``view(env, preset) -> (H, W, 3) uint8``, called after every reset and step.
    action_repeat: the agent acts every ``action_repeat`` env steps; its action is repeated
        that many times and the rewards summed (gymnasium's ``RepeatAction``, inside the view,
        so a decision draws one frame; the episode may end on any inner step). 1 = every step.
    description: one line for the README and ``--help``.
    """

    name: str
    size: tuple[int, int]
    view: View
    action_repeat: int = 1
    description: str = ""

    def with_size(self, size: tuple[int, int] | None) -> ObsPreset:
        return self if size is None else replace(self, size=tuple(int(s) for s in size))


def shrink(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average ``img`` (h, w, 3) uint8 down (or up) to ``size`` (H, W); integer factors
    take PIL's fast ``reduce``."""
    h, w = img.shape[:2]
    th, tw = size
    if (h, w) == (th, tw):
        return np.ascontiguousarray(img)
    pil = Image.fromarray(np.ascontiguousarray(img))
    if h % th == 0 and w % tw == 0:
        return np.asarray(pil.reduce((w // tw, h // th)))
    return np.asarray(pil.resize((tw, th), Image.BOX))


def resize_view(rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None) -> View:
    """The rendered frame's fixed window ``rows`` x ``cols`` (None = the whole axis), shrunk to the preset's size."""

    def view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
        frame = env.render()
        r0, r1 = rows or (0, frame.shape[0])
        c0, c1 = cols or (0, frame.shape[1])
        return shrink(frame[r0:r1, c0:c1], preset.size)

    return view


def state_from_obs(obs: Any, info: dict) -> np.ndarray:
    """The default true state: the env's own (low-dimensional) observation."""
    return np.atleast_1d(np.asarray(obs, dtype=np.float32))


class PixelObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observation = ``preset.view(env)``; ``info["state"]`` = ``state_of(original obs, info)``
    (float32, for analysis only)."""

    def __init__(self, env: gym.Env, preset: ObsPreset, state_of: StateOf = state_from_obs):
        gym.utils.RecordConstructorArgs.__init__(self, preset=preset)
        gym.ObservationWrapper.__init__(self, env)
        self.preset, self.state_of = preset, state_of
        h, w = preset.size
        self.observation_space = gym.spaces.Box(0, 255, (h, w, 3), np.uint8)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info = dict(info, state=self.state_of(obs, info))
        return self.observation(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info, state=self.state_of(obs, info))
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, observation):
        return self.preset.view(self.env, self.preset)
