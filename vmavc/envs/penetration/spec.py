"""The penetration mission's entry in the env registry: the agent's view, the data budget,
the outcomes counted in reports, the scripted reference, the routes figure, the true hazard
of a decision, and the settings measured for this env (``config``; docs/experiments.md has
the measurements behind each)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from vmavc.envs.penetration.dynamics import decision_hazard
from vmavc.envs.penetration.env import ENV_ID, MAX_EPISODE_STEPS, register_envs
from vmavc.envs.penetration.plots import routes_figure
from vmavc.envs.penetration.reference import scripted_policy
from vmavc.envs.pixels import ObsPreset
from vmavc.envs.registry import EnvSpec, register_env

EGO_VIEW_M, TAPE_ROWS = 800.0, 4


def ego_view(env: gym.Env, preset: ObsPreset) -> np.ndarray:
    """The aircraft's own heading-up view, 800 m across, with the bearing tape (``draw_egocentric``)."""
    return env.unwrapped.draw_egocentric(preset.size, view=EGO_VIEW_M, tape=TAPE_ROWS)


def _make(preset: ObsPreset, **kwargs) -> gym.Env:
    register_envs()
    # the top-down frame is not shown to the agent: draw it at the smallest size
    return gym.make(ENV_ID, obs_size=(16, 16), **kwargs)


def _state(obs, info: dict) -> np.ndarray:
    return np.array([info["x"], info["y"], info["heading"], info["fuel"]], np.float32)


def _features(s: np.ndarray) -> dict[str, np.ndarray]:
    h = np.radians(s[:, 2])
    return {"x": s[:, 0], "y": s[:, 1], "cos_heading": np.cos(h), "sin_heading": np.sin(h), "fuel": s[:, 3]}


PENETRATION = EnvSpec(
    name="penetration", gym_id=ENV_ID, max_episode_steps=MAX_EPISODE_STEPS, make=_make,
    action_keys=("left", "up", "right"),  # turn left, keep the heading, turn right
    presets={"ego4zt": ObsPreset(
        "ego4zt", (64, 64), ego_view, action_repeat=4,
        description="the aircraft's own heading-up view, 800 m across (640 m ahead, 12.5 m per pixel), with a 4-row "
                    "bearing tape under the fuel gauge; one decision every 4 env steps")},
    default_obs="ego4zt", state_of=_state, constant_reward=0.0,
    state_features=_features, position_like=("x", "y", "cos_heading", "sin_heading"),
    outcomes={"success_rate": "success", "shot_down_rate": "shot_down", "fuel_out_rate": "fuel_empty"},
    reference=scripted_policy, references=("random", "scripted"),
    episode_figure=("routes.png", routes_figure), decision_hazard=decision_hazard,
    config={
        # half scripted, half random episodes, so that the data shows successes as well as failures
        "data": {"episodes": 1000, "steps": None, "test_fraction": 0.2, "policy": "mix:0.5"},
        # the colour-rarity weighting draws the small sites, target and tape
        "vae": {"epochs": 20, "colour_weight": 0.5},
        "mdn": {"epochs": 200, "round_epochs": 60, "batch_size": 128, "beta_done": 2.5, "done_pos_weight": 1.0,
                "predict_reward": True, "terminal_reward": True, "head_hidden": 128, "heads_see_next": True},
        # 5 rounds of 100 controller episodes show M each controller's own mistakes
        "rounds": {"rounds": 5, "episodes": 100},
        # the last controller is an ensemble of 5 (one PPO draw moves the success rate by up to 5 points)
        "ppo": {"controller_width": 64, "total_steps": 2_000_000, "round_steps": 1_000_000, "final_controllers": 5},
        # the done head under-rates the rare shot-downs inside engagement circles
        "dream": {"failure_hazard": 4.0},
    },
    description="the penetration mission: fly through an air-defence area to a target (success, shot down, fuel out)",
)

register_env(PENETRATION, replace=True)
