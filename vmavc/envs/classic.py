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

from vmavc.envs.pixels import Frame, ObsPreset, render_frame, resize_view, shrink
from vmavc.envs.registry import EnvSpec, register_env

# ---- CartPole's cart-following views ---------------------------------------------------------
_ROWS, _WINDOW = (160, 320), 320  # the paper's window: rows 160:320, 320 columns centred on the cart


def _cart_col(env: gym.Env, frame_width: int) -> int:
    base = env.unwrapped
    scale = frame_width / (2 * base.x_threshold)
    return int(round(base.state[0] * scale + frame_width / 2.0))


def _follow_window(env: gym.Env, frame: Frame) -> Image.Image:
    top, bottom = _ROWS
    half = _WINDOW // 2
    c = _cart_col(env, frame.shape[1])
    left, right = c - half, c + half
    rows = slice(top, bottom)
    if left >= 0 and right <= frame.shape[1]:
        return frame.window(rows, slice(left, right))
    window = Image.new("RGB", (_WINDOW, bottom - top), (255, 255, 255))  # white background
    lo, hi = max(left, 0), min(right, frame.shape[1])
    if hi > lo:
        window.paste(frame.window(rows, slice(lo, hi)), (lo - left, 0))
    return window


def follow_view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
    """The paper's 160x320 window centred on the cart, shrunk to the preset's size."""
    return shrink(_follow_window(env, render_frame(env)), preset.size)


def follow_strip_view(strip_rows: int):
    """:func:`follow_view` for the top ``H - strip_rows`` rows, over a full-width strip of the
    track ``strip_rows`` high (rows 285:315 of the 400-row frame, one pixel row every f rows,
    each shrunk f-fold across: an exact area average along the track, where the position lives)."""

    def view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
        frame = render_frame(env)
        h, w = preset.size
        top = shrink(_follow_window(env, frame), (h - strip_rows, w))
        f = math.ceil(frame.shape[1] / w)
        centre = frame.shape[0] - 100  # gymnasium draws the cart's top at y=100 from the bottom
        r0 = max(centre - strip_rows * f // 2, 0) + f // 2
        rows = frame.window(slice(r0, r0 + strip_rows * f, f), slice(0, (frame.shape[1] // f) * f))
        small = np.asarray(rows.reduce((f, 1)))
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


MOUNTAINCAR_GOAL_BONUS = 10.0
MOUNTAINCAR_DIS_SCALE = 0.1


def _mountaincar_shaped(rewards: np.ndarray, terminated: np.ndarray, next_state: np.ndarray) -> np.ndarray:
    """The paper's shaped reward, from what the episode file stores: each step (each decision,
    where actions repeat) pays ``0.1 * dis`` of the state it led to (``dis = |position + 0.5|``,
    the distance from the valley floor: swinging higher pays more), and the step that reaches
    the flag (terminated) pays a bonus of 10. The env's own -1 per step is not part of it."""
    dis = np.abs(next_state[:, 0] + 0.5)
    return MOUNTAINCAR_DIS_SCALE * dis + MOUNTAINCAR_GOAL_BONUS * terminated.astype(np.float32)


def _mountaincar_shaped_timed(rewards: np.ndarray, terminated: np.ndarray, next_state: np.ndarray) -> np.ndarray:
    """The paper's shaped reward plus the env's own reward (-1 per step). The paper's form pays
    every step spent high on the slopes, so an episode that swings longer before it reaches the
    flag earns more; the -1 per step puts back the env's pressure to arrive soon."""
    return rewards + _mountaincar_shaped(rewards, terminated, next_state)


def _cartpole_features(s: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": s[:, 0], "x_dot": s[:, 1], "cos_theta": np.cos(s[:, 2]), "sin_theta": np.sin(s[:, 2]),
            "theta_dot": s[:, 3]}


def _acrobot_features(s: np.ndarray) -> dict[str, np.ndarray]:
    """Its observation is already cos/sin of theta_1 (link 1 from hanging down) and of theta_2
    (link 2 *relative to link 1*). The frame draws each link's own orientation, so the probe also
    reads link 2's absolute angle theta_1 + theta_2 (cos_12, sin_12: a product of the drawn
    angles' cos/sin, which a linear read-out of z cannot be expected to form for the relative
    one) and the tip's height above the pivot (the task: above 1.0 ends the episode)."""
    c1, s1, c2, s2 = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    return {"cos_1": c1, "sin_1": s1, "cos_12": c12, "sin_12": s12, "cos_2": c2, "sin_2": s2,
            "tip_height": -c1 - c12, "omega_1": s[:, 4], "omega_2": s[:, 5]}


def _mountaincar_features(s: np.ndarray) -> dict[str, np.ndarray]:
    return {"position": s[:, 0], "velocity": s[:, 1]}


CARTPOLE = EnvSpec(
    name="cartpole", gym_id="CartPole-v0", max_episode_steps=200, make=_make_cartpole, action_keys=("left", "right"),
    presets={
        "strip": ObsPreset("strip", (48, 80), follow_strip_view(8),
                           description="cart-following 160x320 window at 40x80 over a full-width track strip (8 rows)"),
        "paper": ObsPreset("paper", (40, 80), follow_view,
                           description="the paper's cart-following 160x320 window at 40x80 (hides the cart position)"),
        "band": ObsPreset("band", (40, 120), resize_view(rows=(140, 340)), description="full-width band, rows 140:340, at 40x120"),
        "full64": ObsPreset("full64", (64, 64), resize_view(), description="whole frame at 64x64"),
    },
    default_obs="strip", constant_reward=1.0, solved=("mean_return", 195.0),
    state_features=_cartpole_features, position_like=("x", "cos_theta", "sin_theta"),
    # M for 25 epochs, PPO for 1,000,000 dream steps (how these were chosen: docs/experiments.md)
    config={"data": {"episodes": 2000, "steps": None, "test_fraction": 0.25}, "ppo": {"gamma": 0.95},
            "mdn": {"predict_reward": False, "epochs": 25}},
    # the default: at most 10,000 real env steps, random episodes up to 5,800 of them and two
    # rounds of 10 episodes by the latest controller; V for 30 epochs with the colour-rarity
    # weighting (the frames are few), the last round's controller an ensemble of 5 (chosen on
    # seeds 6-9's validation episodes: docs/experiments.md)
    recipes={"default": {"data": {"episodes": None, "steps": 10_000},
                         "rounds": {"rounds": 2, "episodes": 10},
                         "vae": {"epochs": 30, "colour_weight": 0.5},
                         "ppo": {"final_controllers": 5, "round_steps": 600_000}}},
    description="CartPole-v0: balance the pole (+1 per step, 200 steps)",
)

MOUNTAINCAR = EnvSpec(
    name="mountaincar", gym_id="MountainCar-v0", max_episode_steps=200, default_obs="paper4",
    presets={**_whole_frame(),
             "paper4": ObsPreset("paper4", (80, 120), resize_view(), action_repeat=4,
                                 description="whole frame at 80x120, a decision every 4 env steps")},
    action_keys=("left", "down", "right"),  # accelerate left, don't, accelerate right
    solved=("mean_return", -110.0),
    extras=_mountaincar_dis, state_features=_mountaincar_features, position_like=("position",),
    shaped_rewards={"shaped": _mountaincar_shaped, "shaped_timed": _mountaincar_shaped_timed},
    # A decision every 4 env steps (the car moves far enough between two frames for M to see its
    # velocity); sticky random actions (held for 2 decisions on average: the car reaches both
    # slopes and now and then the flag); V with the colour-rarity weighting; M learns the paper's
    # shaped reward with the env's -1 per step added (`shaped_timed`) and the flag's bonus in its
    # terminal head; 2 rounds of 50 episodes by the controller, the last round's controller
    # trained from scratch; PPO with Monte Carlo advantages (GAE lambda 1), since the AVF is
    # linear in [z, c] and MountainCar's value is not. The measurements behind each choice, all
    # on validation episodes: docs/experiments.md.
    config={"data": {"episodes": 200, "steps": None, "test_fraction": 0.2, "policy": "sticky:2"},
            "vae": {"colour_weight": 0.5, "epochs": 30},
            "ppo": {"gamma": 0.99, "gae_lambda": 1.0, "total_steps": 2_000_000, "round_steps": 500_000},
            "mdn": {"predict_reward": True, "reward": "shaped_timed", "terminal_reward": True, "epochs": 160,
                    "round_epochs": 80},
            "rounds": {"rounds": 2, "episodes": 50, "final_from_scratch": True}},
    # the default: at most 20,000 real env steps, 12,000 of them sticky random, then two rounds of
    # 4,000 by the controller; V for 80 epochs over its fewer frames (about the gradient steps of
    # the paper preset's 30). Chosen on seed 0's validation episodes: -113.4, -105.8, -101.2
    # after rounds 0-2 (docs/experiments.md). The env's overlay above is `--preset paper`.
    recipes={"default": {"data": {"episodes": None, "steps": 20_000},
                         "rounds": {"rounds": 2, "episodes": 0, "steps": 4_000},
                         "vae": {"epochs": 80}}},
    description="MountainCar-v0: drive up to the flag (-1 per step, 200 steps)",
)

ACROBOT = EnvSpec(
    name="acrobot", gym_id="Acrobot-v1", max_episode_steps=500, presets=_whole_frame(), default_obs="paper",
    action_keys=("left", "down", "right"),  # torque -1, 0, +1
    solved=("mean_return", -100.0),
    constant_reward=-1.0, state_features=_acrobot_features, position_like=("cos_1", "sin_1", "cos_12", "sin_12"),
    # Sticky random actions swing the links up (independent draws seldom reach the line), the
    # colour-rarity weighting makes V draw the thin links, a 128-dim latent places both links on
    # straight lines for the linear state probe; the budget stops before 30,000 steps with the
    # last episode (at most 500 steps) included. The measurements: docs/experiments.md.
    config={"data": {"episodes": None, "steps": 29_500, "test_fraction": 1 / 6, "policy": "sticky:8"},
            "vae": {"colour_weight": 0.5, "z_dim": 128}, "ppo": {"gamma": 0.99}, "mdn": {"predict_reward": False}},
    # the default: at most 15,000 real env steps, sticky random episodes up to 10,000 of them and
    # two rounds of 2,500 env steps by the latest controller (epsilon 0.2; the last round ends at
    # the budget), V for 12 epochs over the fewer frames (chosen on seed 6's validation episodes:
    # docs/experiments.md)
    recipes={"default": {"data": {"steps": 15_000},
                         "rounds": {"rounds": 2, "steps": 2_500},
                         "vae": {"epochs": 12}}},
    description="Acrobot-v1: swing the tip above the line (-1 per step, 500 steps)",
)

for _spec in (CARTPOLE, MOUNTAINCAR, ACROBOT):
    register_env(_spec, replace=True)
