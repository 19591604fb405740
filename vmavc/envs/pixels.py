"""Pixel observations: an env's own rendered frame, cropped and shrunk, as the agent's observation.

An :class:`ObsPreset` names one way of turning an env into frames: its ``view`` draws the
observation ``(H, W, 3)`` uint8 from the (wrapped) env, e.g. :func:`resize_view` renders the
frame (:func:`render_frame`: ``env.render()`` without its copy), crops a fixed window and
shrinks it by area averaging. Env-specific
views (CartPole's cart-following window, the penetration mission's egocentric view) live with
their env's spec. :class:`PixelObservation` applies a preset and keeps the env's true
low-dimensional state in ``info["state"]`` for tests, probes and plots; an agent must never
read it.

Rendering is headless: ``SDL_VIDEODRIVER`` defaults to ``dummy`` when this module loads. And
SDL installs no signal handlers (``SDL_NO_SIGNAL_HANDLERS``): SDL's own turn SIGTERM and SIGINT
into a quit event that nothing here reads, so a process that had rendered a frame could not be
stopped with ``kill``.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, replace
from typing import Any, Callable

DUMMY_SET_BY_VMAVC = "SDL_VIDEODRIVER" not in os.environ  # (a window may undo it: vmavc.views.play)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")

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


def shrink(img: np.ndarray | Image.Image, size: tuple[int, int]) -> np.ndarray:
    """Area-average ``img`` (h, w, 3) uint8, or a PIL RGB image, down (or up) to ``size``
    (H, W); integer factors take PIL's fast ``reduce``."""
    pil = img if isinstance(img, Image.Image) else None
    h, w = (pil.height, pil.width) if pil is not None else img.shape[:2]
    th, tw = size
    if (h, w) == (th, tw):
        return np.asarray(pil) if pil is not None else np.ascontiguousarray(img)
    pil = pil if pil is not None else Image.fromarray(np.ascontiguousarray(img))
    if h % th == 0 and w % tw == 0:
        return np.asarray(pil.reduce((w // tw, h // th)))
    return np.asarray(pil.resize((tw, th), Image.BOX))


_DRAW_ONLY = "vmavc-draw"  # a render mode in which gymnasium's classic-control envs draw and return nothing


class Frame:
    """One rendered frame, read a window at a time: ``window(rows, cols)`` is that part of
    the frame as a PIL RGB image (a copy), ``shape`` the frame's (H, W, 3).

    Over an ``(H, W, 3)`` uint8 array (what ``env.render()`` returns) or over a pygame
    surface's 32-bit pixels in place (:func:`render_frame`), where a window is one row-wise
    copy of its packed pixels and PIL's C decoder unpacks them: about a third of the cost of
    numpy's strided copy of the same window."""

    def __init__(self, array: np.ndarray, rawmode: str | None = None):
        self.array, self.rawmode = array, rawmode  # rawmode: PIL's name of the packed byte order
        self.shape = (*array.shape[:2], 3)

    def window(self, rows: slice = slice(None), cols: slice = slice(None)) -> Image.Image:
        part = np.ascontiguousarray(self.array[rows, cols])
        if self.rawmode is None:
            return Image.fromarray(part)
        return Image.frombuffer("RGB", (part.shape[1], part.shape[0]), part, "raw", self.rawmode, 0, 1)


def _surface_rawmode(surface) -> str | None:
    """PIL's raw mode for a 32-bit pygame surface's bytes (e.g. ``BGRX``), or None."""
    if surface.get_bitsize() != 32 or sys.byteorder != "little":
        return None
    names = ["X"] * 4
    for ch, shift, mask in zip("RGB", surface.get_shifts()[:3], surface.get_masks()[:3]):
        if mask != 0xFF << shift or shift % 8:
            return None
        names[shift // 8] = ch
    mode = "".join(names)
    return mode if mode in ("RGBX", "BGRX", "XRGB", "XBGR") else None


def render_frame(env: gym.Env) -> Frame:
    """The env's rendered frame as a :class:`Frame`: what ``env.render()`` returns, read
    without its copy where the env draws on a pygame surface (``unwrapped.screen``, as
    gymnasium's classic-control envs do: their ``render()`` in any mode but ``"rgb_array"``
    and ``"human"`` draws and returns nothing; gymnasium's own strided copy of the whole
    surface is about two thirds of its ``render()``). The frame reads the surface in place:
    it is valid until the env renders again. Each env's first frame is checked against its
    own ``render()``; an env whose frames differ, or that draws no such surface, is always
    rendered the ordinary way."""
    base = env.unwrapped
    fast = getattr(base, "_vmavc_fast_render", None)
    if fast is False or getattr(base, "render_mode", None) != "rgb_array":
        return Frame(env.render())
    import pygame

    base.render_mode = _DRAW_ONLY
    try:
        drawn, refused = base.render(), False
    except Exception:
        if fast:  # the env's own error, in a mode it has drawn in before
            raise
        drawn, refused = None, True  # an env that refuses modes it does not know
    finally:
        base.render_mode = "rgb_array"
    if refused:
        base._vmavc_fast_render = False
        return Frame(env.render())
    screen = getattr(base, "screen", None)
    rawmode = _surface_rawmode(screen) if isinstance(screen, pygame.Surface) else None
    if drawn is not None or rawmode is None:
        base._vmavc_fast_render = False
        return Frame(env.render())
    if fast is None:  # the first frame: the same pixels as the env's own render()?
        frame = Frame(pygame.surfarray.pixels2d(screen).T.copy(), rawmode)  # copied: the surface is unlocked
        theirs = env.render()
        base._vmavc_fast_render = bool(np.array_equal(np.asarray(frame.window()), theirs))
        return Frame(theirs)
    return Frame(_Pixels(screen), rawmode)


class _Pixels:
    """A pygame surface's 32-bit pixels as an (H, W) array, indexed in place (``[rows, cols]``)."""

    def __init__(self, surface):
        self.surface, self.shape = surface, (surface.get_height(), surface.get_width())

    def __getitem__(self, key):
        import pygame

        return pygame.surfarray.pixels2d(self.surface).T[key]  # the lock ends with the copy's source


def resize_view(rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None) -> View:
    """The rendered frame's fixed window ``rows`` x ``cols`` (None = the whole axis), shrunk to the preset's size."""

    def view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
        frame = render_frame(env)
        r0, r1 = rows or (0, frame.shape[0])
        c0, c1 = cols or (0, frame.shape[1])
        return shrink(frame.window(slice(r0, r1), slice(c0, c1)), preset.size)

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
