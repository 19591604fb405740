"""Environments: the env registry (one :class:`EnvSpec` per env), pixel observations, the
classic-control envs, the penetration mission, and the learned dream (a VAE + MDN-RNN as a
gymnasium vector environment, ``vmavc/Dream-v0``)."""

from __future__ import annotations

import gymnasium as gym

from vmavc.envs import classic  # noqa: F401  (registers cartpole, mountaincar, acrobot)
from vmavc.envs.penetration import spec as _penetration_spec  # noqa: F401  (registers penetration)
from vmavc.envs.penetration.env import register_envs as _register_penetration
from vmavc.envs.pixels import ObsPreset, PixelObservation, resize_view
from vmavc.envs.registry import EnvSpec, agent_steps, env_names, get_spec, make_pixel_env, register_env, unregister_env

DREAM_ID = "vmavc/Dream-v0"


def dream_sb3(checkpoint_dir=None, num_envs: int = 64, **kwargs):
    """The dream as a Stable-Baselines3 ``VecEnv`` (:mod:`vmavc.envs.sb3`; imports SB3 on first use)."""
    from vmavc.envs.sb3 import dream_sb3 as make

    return make(checkpoint_dir, num_envs=num_envs, **kwargs)


def register_envs() -> None:
    """Register vmavc's gymnasium ids (idempotent; called on ``import vmavc`` and through the
    ``gymnasium.envs`` entry point)."""
    _register_penetration()
    if DREAM_ID not in gym.registry:
        gym.register(id=DREAM_ID, vector_entry_point="vmavc.envs.dream:make_dream_vec_env")


__all__ = [
    "DREAM_ID",
    "EnvSpec",
    "ObsPreset",
    "PixelObservation",
    "agent_steps",
    "dream_sb3",
    "env_names",
    "get_spec",
    "make_pixel_env",
    "register_env",
    "register_envs",
    "resize_view",
    "unregister_env",
]
