"""The penetration mission's entry in the env registry: the agent's view, the data budget,
the outcomes counted in reports, the scripted reference, the routes figure, the true hazard
of a decision, and the settings measured for this env (``config``; docs/experiments.md has
the measurements behind each)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from vmavc.envs.penetration.dynamics import decision_hazard, ego_offset, relative_bearing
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


# what the agent's view can show of the quantities that decide an ending (the state probe's
# features): the view reaches 640 m ahead, 160 m behind and 400 m to either side
VIEW_AHEAD, VIEW_BEHIND, VIEW_SIDE = 0.8 * EGO_VIEW_M, 0.2 * EGO_VIEW_M, 0.5 * EGO_VIEW_M
MARGIN_RANGE = (-150.0, 320.0)  # metres from the nearest engagement circle's edge (negative: inside)
NO_SITE_MARGIN = 1e4
STATE_KEYS = ("x", "y", "heading", "fuel", "target_bearing", "target_distance", "engage_margin", "site_ahead", "site_left")


def ego_quantities(info: dict) -> tuple[float, float, float, float, float]:
    """The quantities that decide a shot-down or an arrival, in the aircraft's own frame: the
    target's bearing relative to the heading (degrees, (-180, 180], positive to the left) and
    distance (m); the distance from the nearest engagement circle's edge (m, negative inside),
    and that site's centre ahead of and to the left of the aircraft (m); (NO_SITE_MARGIN, 0, 0) without sites."""
    x, y, heading = info["x"], info["y"], info["heading"]
    tx, ty = info["target"]
    margin, nearest = NO_SITE_MARGIN, None
    for sx, sy, _, r_e in info["sites"]:
        if math.hypot(sx - x, sy - y) - r_e < margin:
            margin, nearest = math.hypot(sx - x, sy - y) - r_e, (sx, sy)
    ahead, left = ego_offset(x, y, heading, *nearest) if nearest else (0.0, 0.0)
    return relative_bearing(x, y, heading, tx, ty), math.hypot(tx - x, ty - y), margin, ahead, left


def _state(obs, info: dict) -> np.ndarray:
    """``STATE_KEYS``: the env's own state (position, heading, fuel), then :func:`ego_quantities`."""
    return np.array([info["x"], info["y"], info["heading"], info["fuel"], *ego_quantities(info)], np.float32)


def _features(s: np.ndarray) -> dict[str, np.ndarray]:
    """The probe's features: the map state (not drawn as such in the heading-up view), and the
    ego quantities clipped to what the view can show (the bearing tape shows the target's
    bearing at any distance; a site beyond the view's edge is read as at the edge)."""
    h, b = np.radians(s[:, 2]), np.radians(s[:, 4])
    return {"x": s[:, 0], "y": s[:, 1], "cos_heading": np.cos(h), "sin_heading": np.sin(h), "fuel": s[:, 3],
            "cos_target": np.cos(b), "sin_target": np.sin(b), "target_distance": np.minimum(s[:, 5], VIEW_AHEAD),
            "engage_margin": np.clip(s[:, 6], *MARGIN_RANGE), "site_ahead": np.clip(s[:, 7], -VIEW_BEHIND, VIEW_AHEAD),
            "site_left": np.clip(s[:, 8], -VIEW_SIDE, VIEW_SIDE)}


def inside_circle(next_state: np.ndarray) -> np.ndarray:
    """The steps that end inside an engagement circle (``engage_margin`` < 0): the only place
    where the aircraft can be shot down."""
    return next_state[:, STATE_KEYS.index("engage_margin")] < 0


PENETRATION = EnvSpec(
    name="penetration", gym_id=ENV_ID, max_episode_steps=MAX_EPISODE_STEPS, make=_make,
    action_keys=("left", "up", "right"),  # turn left, keep the heading, turn right
    presets={"ego4zt": ObsPreset(
        "ego4zt", (64, 64), ego_view, action_repeat=4,
        description="the aircraft's own heading-up view, 800 m across (640 m ahead, 12.5 m per pixel), with a 4-row "
                    "bearing tape under the fuel gauge; one decision every 4 env steps")},
    default_obs="ego4zt", state_of=_state, constant_reward=0.0,
    state_features=_features,
    # what decides a shot-down or an arrival, as the heading-up view shows it
    position_like=("cos_target", "sin_target", "target_distance", "engage_margin", "site_ahead", "site_left"),
    outcomes={"success_rate": "success", "shot_down_rate": "shot_down", "fuel_out_rate": "fuel_empty"},
    solved=("success_rate", 0.9), failure="shot_down",
    reference=scripted_policy, references=("random", "scripted"),
    episode_figure=("routes.png", routes_figure), decision_hazard=decision_hazard, danger=inside_circle,
    config={
        # half scripted, half random episodes, so that the data shows successes as well as failures
        "data": {"episodes": 1000, "steps": None, "test_fraction": 0.2, "policy": "mix:0.5"},
        # the colour-rarity weighting draws the small sites, target and tape; a 64-dimensional
        # latent puts the target's bearing and the circles' edges on straighter lines (state probe)
        "vae": {"epochs": 20, "colour_weight": 0.5, "z_dim": 64},
        "mdn": {"epochs": 200, "round_epochs": 60, "batch_size": 128, "beta_done": 2.5, "done_pos_weight": 1.0,
                "predict_reward": True, "terminal_reward": True, "head_hidden": 128, "heads_see_next": True},
        # 5 rounds of 100 controller episodes show M each controller's own mistakes
        "rounds": {"rounds": 5, "episodes": 100},
        # the last controller is an ensemble of 5 (one PPO draw moves the success rate by up to 5 points)
        "ppo": {"controller_width": 64, "total_steps": 2_000_000, "round_steps": 1_000_000, "final_controllers": 5},
        # the done head under-rates the rare shot-downs inside engagement circles
        "dream": {"failure_hazard": 4.0},
        # CMA-ES on the 64-unit controller's 20,739 parameters: a full covariance would cost 3.4 GB
        # and most of a generation's time, so the diagonal one (sep-CMA-ES). The searches get the
        # dream steps of one PPO controller trained from scratch (ppo.total_steps): 100 generations
        # of candidates that crash within a few decisions spend only about 0.5 million
        "es": {"cma_diagonal": True, "generations": 10_000, "dream_steps": 2_000_000},
        # a success rate from 200 episodes: a 95% interval about +-4 points wide at 90%. The shield
        # looks 8 decisions ahead in M before each real decision and takes another action when the
        # controller's is 30 points riskier (both chosen on validation episodes: docs/experiments.md;
        # a smaller margin steers round the circles so often that the aircraft runs out of fuel)
        # The dream's own rollouts of the final controller predict its success rate at temperature 0.2:
        # at the training dream's 1.0 its sampled flights drift into the circles (69.9-83.2% against the
        # real 90.5-97.0%); at 0.2 they came within -0.7 to +1.1 points of the real rate on the five
        # validation runs of seeds 15-17 (tools/rollout_temperature.py; seed 18's: +4.3, docs/experiments.md)
        "eval": {"episodes": 200, "shield_horizon": 8, "shield_margin": 0.3, "rollout_temperature": 0.2},
    },
    description="the penetration mission: fly through an air-defence area to a target (success, shot down, fuel out)",
)

register_env(PENETRATION, replace=True)
