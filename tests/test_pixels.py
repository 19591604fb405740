import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vmavc import VmavcError
from vmavc.envs import OBS_PRESETS, get_obs_preset, make_pixel_env

CASES = [(env, obs) for env, presets in OBS_PRESETS.items() if env != "penetration" for obs in presets]


@pytest.mark.parametrize("env,obs", CASES)
def test_spaces_and_check_env(env, obs):
    e = make_pixel_env(env, obs)
    h, w = get_obs_preset(env, obs).size
    assert e.observation_space.shape == (h, w, 3) and e.observation_space.dtype == np.uint8
    o, info = e.reset(seed=3)
    assert o.shape == (h, w, 3) and o.dtype == np.uint8
    assert e.observation_space.contains(o)
    assert "state" in info and info["state"].ndim == 1
    # a frame is not blank: the env's drawing shows up
    assert o.min() < 128 and o.max() > 128
    check_env(e, skip_render_check=True)


def test_size_override():
    e = make_pixel_env("acrobot", "paper", size=(64, 64))
    o, _ = e.reset(seed=0)
    assert o.shape == (64, 64, 3)


def test_cartpole_strip_shows_cart_position():
    """In the 'strip' view the dark cart in the bottom rows moves with x; in 'paper' it does not."""
    def cart_col(obs_name, x):
        e = make_pixel_env("cartpole", obs_name)
        e.reset(seed=0)
        e.unwrapped.state = np.array([x, 0.0, 0.0, 0.0])
        o = e.unwrapped.render()
        o = e.transform(o)
        rows = o[-8:] if obs_name == "strip" else o[-10:]
        dark = rows.mean(axis=2) < 60
        return np.flatnonzero(dark.any(axis=0)).mean()

    left, right = cart_col("strip", -1.5), cart_col("strip", 1.5)
    assert right - left > 30  # 3 units of 4.8 across 75 columns: ~47 columns apart
    assert abs(cart_col("paper", -1.5) - cart_col("paper", 1.5)) < 1  # the paper's crop follows the cart


def test_cartpole_follow_crop_at_track_edge():
    e = make_pixel_env("cartpole", "paper")
    e.reset(seed=0)
    e.unwrapped.state = np.array([2.39, 0.0, 0.0, 0.0])
    o = e.transform(e.unwrapped.render())
    assert o.shape == (40, 80, 3)
    assert (o[:, -10:] == 255).all()  # beyond the frame's right edge: white padding


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(env="pong"), "unknown env"),
        (dict(env="cartpole", obs="nope"), "unknown observation preset"),
        (dict(env="cartpole", size=(2, 80)), "impossible observation size"),
        (dict(env="mountaincar", size=(0, -3)), "impossible observation size"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(VmavcError, match=match):
        make_pixel_env(**kwargs)
