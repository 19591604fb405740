"""Pixel observations for gymnasium's classic-control environments.

:class:`PixelObservation` replaces an environment's observation with its own rendered
``rgb_array`` frame, cropped and shrunk according to an :class:`ObsPreset`, as ``uint8``
``(H, W, 3)``. The original (low-dimensional) observation is kept in ``info["state"]`` for
tests, probes and plots; an agent must never read it.

Short env names map to gymnasium ids (``cartpole`` -> ``CartPole-v0`` ...) and each name has
named observation presets (``OBS_PRESETS``). CartPole's presets:

``paper``  the paper's view: a 160x320 window that follows the cart, shrunk 4x to 40x80.
           Measured here (shared/reference/feasibility-notes.md) it keeps the pole angle but
           hides the cart's position, and controllers trained on it drove off the track.
``strip``  (default) the paper's window on top of a full-width strip of the track, 8 rows
           high, so that both the pole angle and the cart position are visible: 48x80.
``band``   a full-width band (rows 140:340) at 40x120: position visible, angle coarse.
``full64`` the whole frame at 64x64.

Rendering is headless: ``SDL_VIDEODRIVER`` defaults to ``dummy`` when this module loads.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, replace

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from vmavc.errors import VmavcError  # noqa: E402

ENV_IDS: dict[str, str] = {
    "cartpole": "CartPole-v0",
    "mountaincar": "MountainCar-v0",
    "acrobot": "Acrobot-v1",
    "penetration": "vmavc/Penetration-v0",
}


@dataclass(frozen=True)
class ObsPreset:
    """How a rendered frame becomes the agent's observation.

    kind:
        ``"resize"``: crop the fixed window ``rows`` x ``cols`` (None = whole axis), shrink to
        ``size``. ``"follow"``: a window of ``window`` (h, w) pixels centred on the cart
        (CartPole only), rows ``rows``, shrunk to ``size``. ``"follow_strip"``: ``follow`` for
        the top ``size[0] - strip_rows`` rows, plus a full-width strip of the track
        ``strip_rows`` high below it. ``"native"``: the env's own observation is already
        the frame (the penetration mission); shrink only if ``size`` differs. ``"ego"``
        (the penetration mission): the aircraft's own view, heading up, drawn at ``size`` by
        ``PenetrationEnv.draw_egocentric`` instead of the top-down frame.
    size: (H, W) of the observation.
    view: ``"ego"`` only: metres across the aircraft's view (None = ``EGO_VIEW``, 1200 m).
    tape: ``"ego"`` only: rows of the bearing tape under the fuel gauge (0 = none).
    action_repeat: the agent acts every ``action_repeat`` env steps; its action is repeated
        that many times and the rewards summed (gymnasium's ``RepeatAction``; the episode may
        end on any inner step). 1 = every step.
    """

    name: str
    kind: str
    size: tuple[int, int]
    rows: tuple[int, int] | None = None
    cols: tuple[int, int] | None = None
    window_width: int = 320
    strip_rows: int = 0
    action_repeat: int = 1
    view: float | None = None
    tape: int = 0
    description: str = ""

    def with_size(self, size: tuple[int, int] | None) -> ObsPreset:
        return self if size is None else replace(self, size=tuple(size))


_CART = dict(rows=(160, 320), window_width=320)

OBS_PRESETS: dict[str, dict[str, ObsPreset]] = {
    "cartpole": {
        "strip": ObsPreset(
            "strip", "follow_strip", (48, 80), strip_rows=8, **_CART,
            description="cart-following 160x320 window at 40x80 over a full-width track strip (8 rows)",
        ),
        "paper": ObsPreset(
            "paper", "follow", (40, 80), **_CART,
            description="the paper's cart-following 160x320 window at 40x80 (hides the cart position)",
        ),
        "band": ObsPreset(
            "band", "resize", (40, 120), rows=(140, 340),
            description="full-width band, rows 140:340, at 40x120",
        ),
        "full64": ObsPreset("full64", "resize", (64, 64), description="whole frame at 64x64"),
    },
    "mountaincar": {
        "paper": ObsPreset("paper", "resize", (80, 120), description="whole frame at 80x120 (paper)"),
        "full64": ObsPreset("full64", "resize", (64, 64), description="whole frame at 64x64"),
    },
    "acrobot": {
        "paper": ObsPreset("paper", "resize", (80, 120), description="whole frame at 80x120 (paper)"),
        "full64": ObsPreset("full64", "resize", (64, 64), description="whole frame at 64x64"),
    },
    "penetration": {
        "ego4": ObsPreset(
            "ego4", "ego", (64, 64), action_repeat=4,
            description="the aircraft's own heading-up 1200 m view at 64x64, one decision every 4 env steps",
        ),
        "ego4z": ObsPreset(
            "ego4z", "ego", (64, 64), action_repeat=4, view=800.0,
            description="ego4 zoomed in: an 800 m view (12.5 m/px at 64x64), one decision every 4 env steps",
        ),
        "ego4zt": ObsPreset(
            "ego4zt", "ego", (64, 64), action_repeat=4, view=800.0, tape=4,
            description="ego4z with a 4-row bearing tape under the fuel gauge (the target's bearing, always shown)",
        ),
        "act4": ObsPreset(
            "act4", "native", (64, 64), action_repeat=4,
            description="the env's own 64x64 frame, one decision every 4 env steps (action repeated)",
        ),
        "native": ObsPreset("native", "native", (64, 64), description="the env's own 64x64 frame, every step"),
    },
}

DEFAULT_OBS: dict[str, str] = {
    "cartpole": "strip",
    "mountaincar": "paper",
    "acrobot": "paper",
    "penetration": "ego4zt",
}

_MIN_SIDE, _MAX_SIDE = 8, 512


def check_env_name(name: str) -> str:
    if name not in ENV_IDS:
        raise VmavcError(f"unknown env {name!r}; choose one of: {', '.join(ENV_IDS)}")
    return name


def get_obs_preset(env: str, obs: str | None = None, size: tuple[int, int] | None = None) -> ObsPreset:
    """The observation preset ``obs`` (default: the env's default) of env ``env``, optionally
    with another output ``size`` (H, W)."""
    check_env_name(env)
    obs = obs or DEFAULT_OBS[env]
    presets = OBS_PRESETS[env]
    if obs not in presets:
        raise VmavcError(f"unknown observation preset {obs!r} for {env}; choose one of: {', '.join(presets)}")
    preset = presets[obs].with_size(size)
    h, w = preset.size
    if not (_MIN_SIDE <= h <= _MAX_SIDE and _MIN_SIDE <= w <= _MAX_SIDE):
        raise VmavcError(
            f"impossible observation size {h}x{w}: each side must be between {_MIN_SIDE} and {_MAX_SIDE} pixels"
        )
    if not (isinstance(preset.action_repeat, int) and preset.action_repeat >= 1):
        raise VmavcError(f"preset {preset.name!r}: action_repeat must be a positive integer, got {preset.action_repeat!r}")
    if preset.kind == "follow_strip" and h - preset.strip_rows < _MIN_SIDE:
        raise VmavcError(f"observation height {h} leaves no room above the {preset.strip_rows}-row track strip")
    return preset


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


class PixelObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observation = the env's rendered frame, cropped and shrunk per ``preset``.

    The wrapped env must have ``render_mode="rgb_array"``. ``info["state"]`` holds the
    original observation (float32), for analysis only.
    """

    def __init__(self, env: gym.Env, preset: ObsPreset):
        gym.utils.RecordConstructorArgs.__init__(self, preset=preset)
        gym.ObservationWrapper.__init__(self, env)
        if env.render_mode != "rgb_array":
            raise VmavcError("PixelObservation needs an env made with render_mode='rgb_array'")
        self.preset = preset
        h, w = preset.size
        self.observation_space = gym.spaces.Box(0, 255, (h, w, 3), np.uint8)
        self._state = None

    # The original observation goes to info; the frame becomes the observation.
    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info = dict(info, state=np.asarray(obs, dtype=np.float32))
        return self.observation(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info, state=np.asarray(obs, dtype=np.float32))
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, observation):
        frame = self.env.render()
        return self.transform(frame)

    def _cart_col(self, frame_width: int) -> int:
        base = self.env.unwrapped
        scale = frame_width / (2 * base.x_threshold)
        return int(round(base.state[0] * scale + frame_width / 2.0))

    def _follow_window(self, frame: np.ndarray) -> np.ndarray:
        p = self.preset
        top, bottom = p.rows
        half = p.window_width // 2
        c = self._cart_col(frame.shape[1])
        left, right = c - half, c + half
        if left >= 0 and right <= frame.shape[1]:
            return frame[top:bottom, left:right]
        window = np.full((bottom - top, p.window_width, 3), 255, np.uint8)  # white background
        lo, hi = max(left, 0), min(right, frame.shape[1])
        if hi > lo:
            window[:, lo - left : hi - left] = frame[top:bottom, lo:hi]
        return window

    def transform(self, frame: np.ndarray) -> np.ndarray:
        """Rendered frame (h, w, 3) uint8 -> observation (H, W, 3) uint8."""
        p = self.preset
        if p.kind == "resize":
            r0, r1 = p.rows or (0, frame.shape[0])
            c0, c1 = p.cols or (0, frame.shape[1])
            return shrink(frame[r0:r1, c0:c1], p.size)
        if p.kind == "native":
            return shrink(frame, p.size)
        if p.kind == "follow":
            return shrink(self._follow_window(frame), p.size)
        if p.kind == "follow_strip":
            h, w = p.size
            top = shrink(self._follow_window(frame), (h - p.strip_rows, w))
            # Full-width strip around the cart (rows 285:315 of the 400-row frame): one pixel
            # row every f rows, each shrunk f-fold across (exact area average along the track,
            # where the position lives; cheap), then padded to width w with white.
            f = math.ceil(frame.shape[1] / w)
            centre = frame.shape[0] - 100  # gymnasium draws the cart's top at y=100 from the bottom
            r0 = max(centre - p.strip_rows * f // 2, 0) + f // 2
            rows = frame[r0 : r0 + p.strip_rows * f : f, : (frame.shape[1] // f) * f]
            small = np.asarray(Image.fromarray(np.ascontiguousarray(rows)).reduce((f, 1)))
            strip = np.full((p.strip_rows, w, 3), 255, np.uint8)
            pad = (w - small.shape[1]) // 2
            strip[:, pad : pad + small.shape[1]] = small
            return np.concatenate([top, strip], axis=0)
        raise VmavcError(f"unknown preset kind {p.kind!r}")


class EgocentricObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observation = the penetration mission aircraft's own heading-up view
    (``PenetrationEnv.draw_egocentric`` at ``preset.size``) instead of the top-down frame."""

    def __init__(self, env: gym.Env, preset: ObsPreset):
        gym.utils.RecordConstructorArgs.__init__(self, preset=preset)
        gym.ObservationWrapper.__init__(self, env)
        self.preset = preset
        self.observation_space = gym.spaces.Box(0, 255, (*preset.size, 3), np.uint8)

    def observation(self, observation):
        p = self.preset
        kwargs = ({} if p.view is None else {"view": p.view}) | ({"tape": p.tape} if p.tape else {})
        return self.env.unwrapped.draw_egocentric(p.size, **kwargs)


def make_pixel_env(
    env: str,
    obs: str | None = None,
    size: tuple[int, int] | None = None,
    **make_kwargs,
) -> gym.Env:
    """Make env ``env`` (a short name) with pixel observations.

    >>> e = make_pixel_env("cartpole")          # 48x80 'strip' view of CartPole-v0
    >>> e = make_pixel_env("acrobot", "full64")  # the whole frame at 64x64
    >>> e = make_pixel_env("penetration")       # 64x64 frames, a decision every 4 env steps

    A preset with ``action_repeat`` k > 1 wraps the env in gymnasium's ``RepeatAction``: one
    ``step`` plays k env steps (fewer when the episode ends), returns the summed reward and
    the last frame; the time limit still counts env steps.
    """
    preset = get_obs_preset(env, obs, size)

    def repeated(e: gym.Env) -> gym.Env:  # inside the view: the frame is drawn once per decision
        return gym.wrappers.RepeatAction(e, preset.action_repeat) if preset.action_repeat > 1 else e

    if env == "penetration":
        import vmavc.envs  # noqa: F401  (registers the env)

        ego = preset.kind == "ego"  # then the top-down frame is not shown: draw it at the smallest size
        base = gym.make(ENV_IDS[env], obs_size=(16, 16) if ego else preset.size, **make_kwargs)
        base.unwrapped.obs_preset = preset
        return EgocentricObservation(repeated(base), preset) if ego else repeated(base)
    with warnings.catch_warnings():
        # The paper's CartPole-v0 (200-step limit) is what we reproduce; gymnasium nags about v1.
        warnings.filterwarnings("ignore", message=".*CartPole-v0 is out of date.*")
        base = gym.make(ENV_IDS[env], render_mode="rgb_array", **make_kwargs)
    return PixelObservation(repeated(base), preset)


def agent_steps(env_steps: int, action_repeat: int) -> int:
    """Decisions an agent with ``action_repeat`` gets in an ``env_steps``-step episode limit."""
    return -(-int(env_steps) // int(action_repeat))
