"""Adding an env is registering one EnvSpec: a small gymnasium env the project ships no
presets for (FrozenLake) runs the whole pipeline from pixels with nothing else changed."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vmavc import VmavcError, pipeline
from vmavc.config import resolve
from vmavc.envs import EnvSpec, ObsPreset, env_names, get_spec, make_pixel_env, register_env, resize_view, unregister_env


def _make(preset, **kwargs):
    return gym.make("FrozenLake-v1", render_mode="rgb_array", is_slippery=False, **kwargs)


FROZENLAKE = EnvSpec(
    name="frozenlake", gym_id="FrozenLake-v1", max_episode_steps=100, make=_make,
    presets={"small": ObsPreset("small", (32, 32), resize_view(), description="the whole 256x256 frame at 32x32")},
    default_obs="small",
    config={"data": {"episodes": 300, "steps": None}, "mdn": {"predict_reward": True}},
    description="FrozenLake-v1, 4x4, not slippery: reach the goal (+1)",
)


@pytest.fixture
def frozenlake():
    register_env(FROZENLAKE)
    yield FROZENLAKE
    unregister_env("frozenlake")


def test_registered_spec_makes_a_pixel_env(frozenlake):
    assert "frozenlake" in env_names() and get_spec("frozenlake") is frozenlake
    e = make_pixel_env("frozenlake")
    obs, info = e.reset(seed=0)
    assert obs.shape == (32, 32, 3) and obs.dtype == np.uint8
    assert info["state"].tolist() == [0.0]  # the start cell: FrozenLake's own observation
    check_env(e, skip_render_check=True)
    cfg = resolve("frozenlake")
    assert cfg.data.episodes == 300 and cfg.data.obs == "small" and cfg.mdn.predict_reward  # its overlay
    with pytest.raises(ValueError, match="already registered"):
        register_env(frozenlake)


def test_a_new_env_runs_the_whole_pipeline(frozenlake, tmp_path):
    cfg = resolve("frozenlake", "smoke", {"data": {"workers": 1}}, root=tmp_path)
    result = pipeline.main(cfg)
    ck = tmp_path / "checkpoints" / "frozenlake"
    report = json.loads((ck / "eval.json").read_text())
    assert report["env_id"] == "FrozenLake-v1" and report["episodes"] == 3 == len(report["returns"])
    assert set(report["returns"]) <= {0.0, 1.0} and all(1 <= n <= 100 for n in report["lengths"])
    assert result["eval"]["mean_return"] == report["mean_return"]
    assert "outcomes" not in report and "references" not in report  # its spec names none
    for name in ("vae.pt", "mdnrnn.pt", "avf.pt", "controller.pt", "dream_compare.gif", "config.json"):
        assert (ck / name).exists(), name


def test_unknown_names():
    with pytest.raises(VmavcError, match="unknown env 'frozenlake'"):
        get_spec("frozenlake")
    with pytest.raises(VmavcError, match="unknown observation preset 'nope' for cartpole"):
        get_spec("cartpole").preset("nope")
