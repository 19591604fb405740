"""gymnasium's classic-control envs from pixels: CartPole-v0, MountainCar-v0, Acrobot-v1.

Observation presets (``OBS``):

CartPole-v0
    ``paper``  the paper's view: a 160x320 window that follows the cart, shrunk 4x to 40x80;
               it keeps the pole angle but hides the cart's position (controllers trained on
               it drive off the track).
    ``strip``  (default) the paper's window on top of a full-width strip of the track, 8 rows
               high, so that both the pole angle and the cart position are visible: 48x80.
    ``band``   a full-width band (rows 140:340) at 40x120: position visible, angle coarse.
    ``full64`` the whole frame at 64x64.
MountainCar-v0, Acrobot-v1
    ``paper``  (default) the whole frame at 80x120; ``full64`` the whole frame at 64x64.

Per-env facts (Table 3's data budgets and splits, Table 4's discounts, the reward) are each
spec's ``config`` overlay; MountainCar stores the paper's distance term ``dis`` per frame.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
from PIL import Image

from vmavc.envs.pixels import ObsPreset, resize_view, shrink
from vmavc.envs.registry import EnvSpec, register_env

# ---- CartPole's cart-following views ---------------------------------------------------------
_ROWS, _WINDOW = (160, 320), 320  # the paper's window: rows 160:320, 320 columns centred on the cart


def _cart_col(env: gym.Env, frame_width: int) -> int:
    base = env.unwrapped
    scale = frame_width / (2 * base.x_threshold)
    return int(round(base.state[0] * scale + frame_width / 2.0))


def _follow_window(env: gym.Env, frame: np.ndarray) -> np.ndarray:
    top, bottom = _ROWS
    half = _WINDOW // 2
    c = _cart_col(env, frame.shape[1])
    left, right = c - half, c + half
    if left >= 0 and right <= frame.shape[1]:
        return frame[top:bottom, left:right]
    window = np.full((bottom - top, _WINDOW, 3), 255, np.uint8)  # white background
    lo, hi = max(left, 0), min(right, frame.shape[1])
    if hi > lo:
        window[:, lo - left : hi - left] = frame[top:bottom, lo:hi]
    return window


def follow_view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
    """The paper's 160x320 window centred on the cart, shrunk to the preset's size."""
    return shrink(_follow_window(env, env.render()), preset.size)


def follow_strip_view(strip_rows: int):
    """:func:`follow_view` for the top ``H - strip_rows`` rows, over a full-width strip of the
    track ``strip_rows`` high (rows 285:315 of the 400-row frame, one pixel row every f rows,
    each shrunk f-fold across: an exact area average along the track, where the position lives)."""

    def view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
        frame = env.render()
        h, w = preset.size
        top = shrink(_follow_window(env, frame), (h - strip_rows, w))
        f = math.ceil(frame.shape[1] / w)
        centre = frame.shape[0] - 100  # gymnasium draws the cart's top at y=100 from the bottom
        r0 = max(centre - strip_rows * f // 2, 0) + f // 2
        rows = frame[r0 : r0 + strip_rows * f : f, : (frame.shape[1] // f) * f]
        small = np.asarray(Image.fromarray(np.ascontiguousarray(rows)).reduce((f, 1)))
        strip = np.full((strip_rows, w, 3), 255, np.uint8)
        pad = (w - small.shape[1]) // 2
        strip[:, pad : pad + small.shape[1]] = small
        return np.concatenate([top, strip], axis=0)

    return view


def _make_cartpole(preset: ObsPreset, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        # The paper's CartPole-v0 (200-step limit) is what we reproduce; gymnasium nags about v1.
        warnings.filterwarnings("ignore", message=".*CartPole-v0 is out of date.*")
        return gym.make("CartPole-v0", render_mode="rgb_array", **kwargs)


def _whole_frame() -> dict[str, ObsPreset]:
    return {
        "paper": ObsPreset("paper", (80, 120), resize_view(), description="whole frame at 80x120 (paper)"),
        "full64": ObsPreset("full64", (64, 64), resize_view(), description="whole frame at 64x64"),
    }


def _mountaincar_dis(states: np.ndarray) -> dict[str, np.ndarray]:
    # The paper stores a distance term `dis` for its shaped reward abs(position + 0.5) * 0.1.
    return {"dis": np.abs(states[..., :1] + 0.5)}


def _cartpole_features(s: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": s[:, 0], "x_dot": s[:, 1], "cos_theta": np.cos(s[:, 2]), "sin_theta": np.sin(s[:, 2]),
            "theta_dot": s[:, 3]}


def _acrobot_features(s: np.ndarray) -> dict[str, np.ndarray]:  # its observation is already cos/sin
    return {"cos_1": s[:, 0], "sin_1": s[:, 1], "cos_2": s[:, 2], "sin_2": s[:, 3], "omega_1": s[:, 4], "omega_2": s[:, 5]}


def _mountaincar_features(s: np.ndarray) -> dict[str, np.ndarray]:
    return {"position": s[:, 0], "velocity": s[:, 1]}


CARTPOLE = EnvSpec(
    name="cartpole", gym_id="CartPole-v0", max_episode_steps=200, make=_make_cartpole,
    presets={
        "strip": ObsPreset("strip", (48, 80), follow_strip_view(8),
                           description="cart-following 160x320 window at 40x80 over a full-width track strip (8 rows)"),
        "paper": ObsPreset("paper", (40, 80), follow_view,
                           description="the paper's cart-following 160x320 window at 40x80 (hides the cart position)"),
        "band": ObsPreset("band", (40, 120), resize_view(rows=(140, 340)), description="full-width band, rows 140:340, at 40x120"),
        "full64": ObsPreset("full64", (64, 64), resize_view(), description="whole frame at 64x64"),
    },
    default_obs="strip", constant_reward=1.0,
    state_features=_cartpole_features, position_like=("x", "cos_theta", "sin_theta"),
    config={"data": {"episodes": 2000, "steps": None, "test_fraction": 0.25}, "ppo": {"gamma": 0.95},
            "mdn": {"predict_reward": False}},
    description="CartPole-v0: balance the pole (+1 per step, 200 steps)",
)

MOUNTAINCAR = EnvSpec(
    name="mountaincar", gym_id="MountainCar-v0", max_episode_steps=200, presets=_whole_frame(), default_obs="paper",
    extras=_mountaincar_dis, state_features=_mountaincar_features, position_like=("position",),
    config={"data": {"episodes": None, "steps": 20_000, "test_fraction": 0.2}, "ppo": {"gamma": 0.99},
            "mdn": {"predict_reward": True}},
    description="MountainCar-v0: drive up to the flag (-1 per step, 200 steps)",
)

ACROBOT = EnvSpec(
    name="acrobot", gym_id="Acrobot-v1", max_episode_steps=500, presets=_whole_frame(), default_obs="paper",
    constant_reward=-1.0, state_features=_acrobot_features, position_like=("cos_1", "sin_1", "cos_2", "sin_2"),
    config={"data": {"episodes": None, "steps": 30_000, "test_fraction": 1 / 6}, "ppo": {"gamma": 0.99},
            "mdn": {"predict_reward": False}},
    description="Acrobot-v1: swing the tip above the line (-1 per step, 500 steps)",
)

for _spec in (CARTPOLE, MOUNTAINCAR, ACROBOT):
    register_env(_spec, replace=True)
