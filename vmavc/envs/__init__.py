"""Environments: pixel wrappers over gymnasium's classic control, the penetration mission,
and the learned dream (VAE + MDN-RNN as a vector environment)."""

from __future__ import annotations

import gymnasium as gym

from vmavc.envs.penetration import ENV_ID as PENETRATION_ID
from vmavc.envs.penetration import register_envs as _register_penetration
from vmavc.envs.pixels import (
    DEFAULT_OBS,
    ENV_IDS,
    OBS_PRESETS,
    ObsPreset,
    PixelObservation,
    get_obs_preset,
    make_pixel_env,
)

DREAM_ID = "vmavc/Dream-v0"


def register_envs() -> None:
    """Register vmavc's environments with gymnasium (idempotent; called on ``import vmavc``
    and through the ``gymnasium.envs`` entry point)."""
    _register_penetration()
    if DREAM_ID not in gym.registry:
        gym.register(id=DREAM_ID, vector_entry_point="vmavc.envs.dream:make_dream_vec_env")


__all__ = [
    "DEFAULT_OBS",
    "DREAM_ID",
    "ENV_IDS",
    "OBS_PRESETS",
    "ObsPreset",
    "PENETRATION_ID",
    "PixelObservation",
    "get_obs_preset",
    "make_pixel_env",
    "register_envs",
]
