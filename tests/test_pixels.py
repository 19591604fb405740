import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vmavc import VmavcError
from vmavc.envs import ObsPreset, agent_steps, get_spec, make_pixel_env
from vmavc.envs.pixels import resize_view

CASES = [(env, obs) for env in ("cartpole", "mountaincar", "acrobot") for obs in get_spec(env).presets]


def get_obs_preset(env, obs=None):
    return get_spec(env).preset(obs)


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
        o = e.get_wrapper_attr("observation")(None)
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
    o = e.get_wrapper_attr("observation")(None)
    assert o.shape == (40, 80, 3)
    assert (o[:, -10:] == 255).all()  # beyond the frame's right edge: white padding


@pytest.mark.parametrize("name", ["cartpole", "acrobot", "mountaincar"])
def test_frames_read_in_place_are_the_envs_own(name):
    """render_frame reads gymnasium's pygame surface in place: every window of it, and every
    observation of every preset built on it, equals what the env's own render() gives (the
    ordinary path, forced on a second env), over a random episode with resets."""
    from vmavc.envs.pixels import render_frame

    for preset in get_spec(name).presets:
        fast, slow = make_pixel_env(name, preset), make_pixel_env(name, preset)
        slow.unwrapped._vmavc_fast_render = False
        rng = np.random.default_rng(0)
        (o1, _), (o2, _) = fast.reset(seed=3), slow.reset(seed=3)
        for t in range(60):
            np.testing.assert_array_equal(o1, o2)
            a = int(rng.integers(fast.action_space.n))
            o1, _, te, tr, _ = fast.step(a)
            o2, *_ = slow.step(a)
            if te or tr:
                (o1, _), (o2, _) = fast.reset(seed=t), slow.reset(seed=t)
        assert fast.unwrapped._vmavc_fast_render is True  # the in-place path was the one taken
    env = make_pixel_env(name, get_spec(name).default_obs)
    env.reset(seed=1)
    render_frame(env)
    frame, theirs = render_frame(env), env.render()
    assert frame.shape == theirs.shape
    np.testing.assert_array_equal(np.asarray(frame.window()), theirs)
    np.testing.assert_array_equal(np.asarray(frame.window(slice(7, 300, 3), slice(20, 41))), theirs[7:300:3, 20:41])


def test_frames_fall_back_to_render_where_no_surface_is_drawn():
    """An env that draws no pygame surface (its render() returns the frame in any mode) is
    rendered the ordinary way, and said so once."""
    from vmavc.envs.pixels import render_frame

    class Painted(gym.Env):
        observation_space, action_space = gym.spaces.Discrete(1), gym.spaces.Discrete(1)
        render_mode = "rgb_array"

        def render(self):
            return np.full((4, 6, 3), 7, np.uint8)

    class Strict(Painted):  # refuses render modes it does not know
        def render(self):
            assert self.render_mode == "rgb_array"
            return super().render()

    for env in (Painted(), Strict()):
        for _ in range(2):
            frame = render_frame(env)
            np.testing.assert_array_equal(np.asarray(frame.window()), np.full((4, 6, 3), 7, np.uint8))
        assert env._vmavc_fast_render is False


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(name="pong"), "unknown env"),
        (dict(name="cartpole", obs="nope"), "unknown observation preset"),
        (dict(name="cartpole", size=(2, 80)), "impossible observation size"),
        (dict(name="mountaincar", size=(0, -3)), "impossible observation size"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(VmavcError, match=match):
        make_pixel_env(**kwargs)


def test_penetration_action_repeat():
    """The default view ('ego4zt') decides every 4 env steps: one step is four steps of the bare
    env with the same action (summed reward, state), its frame the egocentric view of the state
    reached, and it stops on the inner step where the episode ends."""
    from vmavc.envs.penetration import ENV_ID

    assert get_obs_preset("penetration").name == "ego4zt" and get_obs_preset("penetration").action_repeat == 4
    agent, bare = make_pixel_env("penetration"), gym.make(ENV_ID)
    check_env(agent, skip_render_check=True)
    agent.reset(seed=5)
    bare.reset(seed=5)
    for a in (0, 1, 2, 1):
        o1, r1, t1, _, i1 = agent.step(a)
        r2 = 0.0
        for _ in range(4):
            _, r, t2, _, i2 = bare.step(a)
            r2 += r
        assert np.array_equal(o1, bare.unwrapped.draw_egocentric((64, 64), view=800.0, tape=4))
        assert r1 == pytest.approx(r2) and not t1 and not t2
        assert (i1["x"], i1["y"], i1["heading"], i1["fuel"]) == (i2["x"], i2["y"], i2["heading"], i2["fuel"])
        assert np.allclose(i1["state"][:4], [i2["x"], i2["y"], i2["heading"], i2["fuel"]])
    agent.unwrapped._set_state(x=995.0, y=500.0, heading=0.0, target=(900.0, 150.0), sites=[])
    _, r, term, _, info = agent.step(1)
    assert term and info["outcome"] == "off_map" and info["x"] == pytest.approx(1005.0)
    assert r == pytest.approx(-1.0 - 0.5 * 0.004 + 1e-3 * (np.hypot(95, 350) - np.hypot(105, 350)))


def test_agent_steps():
    assert [agent_steps(400, 4), agent_steps(401, 4), agent_steps(400, 1), agent_steps(3, 4)] == [100, 101, 400, 1]


def test_bad_action_repeat(monkeypatch):
    monkeypatch.setitem(get_spec("acrobot").presets, "bad", ObsPreset("bad", (64, 64), resize_view(), action_repeat=0))
    with pytest.raises(VmavcError, match="action_repeat must be a positive integer"):
        make_pixel_env("acrobot", "bad")


def test_penetration_egocentric_view():
    """``draw_egocentric``: the aircraft's own heading-up view; each thing is drawn where
    ``ego_pixel`` says, the aircraft fixed at the centre column, 4/5 of the way down (at the
    default 1200 m across: 18.75 m per pixel)."""
    from vmavc.envs import penetration as pen

    e = make_pixel_env("penetration")
    check_env(e, skip_render_check=True)
    o, _ = e.reset(seed=0)
    assert o.shape == (64, 64, 3) and e.observation_space.contains(o)
    env = e.unwrapped
    m = 1200 / 64  # metres per pixel
    # heading north; target 300 m straight ahead; one site 300 m to the right (east)
    env._set_state(x=500.0, y=150.0, heading=90.0, target=(500.0, 450.0), sites=[(800.0, 150.0, 180.0, 120.0)])
    o = env.draw_egocentric((64, 64))
    assert tuple(o[50, 32]) == pen.COLOR_AIRCRAFT  # the aircraft's pixel is (32, 51.2)
    col, row = env.ego_pixel(500.0, 450.0, (64, 64))
    assert (col, row) == pytest.approx((32.0, 51.2 - 300 / m))
    assert tuple(o[int(row), int(col)]) == pen.COLOR_TARGET
    col, row = env.ego_pixel(800.0, 150.0, (64, 64))
    assert (col, row) == pytest.approx((32.0 + 300 / m, 51.2))  # east is to the right when flying north
    assert tuple(o[int(row), int(col)]) == pen.COLOR_ENGAGE
    assert tuple(o[51, 56]) == pen.COLOR_RADAR  # 8 px from the site: between 120 and 180 m
    assert tuple(o[40, 61]) == pen.COLOR_OFF_MAP  # 550 m east of the aircraft is beyond x = 1000
    assert tuple(o[62, 20]) == pen.COLOR_OFF_MAP  # 200 m behind it is south of y = 0
    col, row = env.ego_pixel(500.0, 450.0, (64, 64))
    green = np.argwhere((o == pen.COLOR_TARGET).all(-1)) + 0.5
    assert len(green) >= 9 and (np.hypot(green[:, 0] - row, green[:, 1] - col) < 50 / m + 1).all()  # no pip
    # turning the aircraft turns the view: heading east, the target (north) is on the left
    env._set_state(heading=0.0)
    col, row = env.ego_pixel(500.0, 450.0, (64, 64))
    assert (col, row) == pytest.approx((32.0 - 300 / m, 51.2))
    assert tuple(env.draw_egocentric((64, 64))[int(row), int(col)]) == pen.COLOR_TARGET
    # a target out of view (800 m behind) is a 3x3 pip on the bottom edge, straight below
    env._set_state(x=500.0, y=900.0, heading=90.0, target=(500.0, 100.0), sites=[])
    green = np.argwhere((env.draw_egocentric((64, 64)) == pen.COLOR_TARGET).all(-1))
    assert len(green) == 9 and set(green[:, 0]) == {61, 62, 63} and set(green[:, 1]) <= {30, 31, 32, 33}


def test_penetration_zoomed_egocentric_view():
    """The agent's view is zoomed to 800 m (12.5 m per pixel), so the target disc and the
    map's edge sit 1.5 times farther apart on the frame than at 1200 m."""
    from vmavc.envs import penetration as pen

    e = make_pixel_env("penetration")
    e.reset(seed=0)
    env = e.unwrapped
    env._set_state(x=500.0, y=150.0, heading=90.0, target=(500.0, 450.0), sites=[(800.0, 150.0, 180.0, 120.0)])
    o = env.draw_egocentric((64, 64), view=800.0)
    assert not np.array_equal(o, env.draw_egocentric((64, 64)))
    col, row = env.ego_pixel(500.0, 450.0, (64, 64), view=800.0)
    assert (col, row) == pytest.approx((32.0, 51.2 - 300 / 12.5))
    green = np.argwhere((o == pen.COLOR_TARGET).all(-1)) + 0.5
    assert (np.hypot(green[:, 0] - row, green[:, 1] - col) < 50 / 12.5 + 1).all()
    assert len(green) >= 40  # a disc of radius 4 px (pygame draws 44), against radius 2.7 in ego4
    assert tuple(o[int(51.2), int(32 + 300 / 12.5)]) == pen.COLOR_ENGAGE  # the site, 300 m east
    assert tuple(o[20, 63]) == pen.COLOR_BACKGROUND  # 394 m east, 390 m ahead: on the map (ego4: off it)
    assert tuple(env.draw_egocentric((64, 64))[20, 63]) == pen.COLOR_OFF_MAP  # at 1200 m: 590 m east, off the map


def test_penetration_bearing_tape():
    """'ego4zt': a 4-row black tape under the fuel gauge with a 4x4 green square at the
    target's bearing (centre ahead, left of centre to the left, wrapping at the edges behind),
    shown whether or not the target is in view; the pip of a target out of view sits below it."""
    from vmavc.envs import penetration as pen

    e = make_pixel_env("penetration", "ego4zt")
    check_env(e, skip_render_check=True)
    e.reset(seed=0)
    env = e.unwrapped
    bar = 2  # the fuel gauge's rows at 64x64

    def tape_green(o):
        band = o[bar : bar + 4]
        assert ((band == pen.COLOR_TAPE).all(-1) | (band == pen.COLOR_TARGET).all(-1)).all()
        cols = np.flatnonzero((band == pen.COLOR_TARGET).all(-1).all(0))
        assert (band == pen.COLOR_TARGET).all(-1).sum() == 16  # one 4x4 square (split over the edges behind)
        return set(cols.tolist())

    env._set_state(x=500.0, y=150.0, heading=90.0, target=(500.0, 450.0), sites=[])  # dead ahead
    o = e.get_wrapper_attr("observation")(None)
    assert np.array_equal(o, env.draw_egocentric((64, 64), view=800.0, tape=4))
    assert env.tape_column(64) == pytest.approx(32.0) and tape_green(o) == {30, 31, 32, 33}
    env._set_state(target=(100.0, 150.0))  # 90 degrees to the left (west, flying north)
    assert env.tape_column(64) == pytest.approx(16.0) and tape_green(e.get_wrapper_attr("observation")(None)) == {14, 15, 16, 17}
    env._set_state(x=500.0, y=900.0, target=(502.0, 100.0))  # just off straight behind, out of view
    assert env.tape_column(64) == pytest.approx(64 * (1 - 0.143 / 360), abs=1e-3)  # 0.143 degrees right of behind
    o = e.get_wrapper_attr("observation")(None)
    assert tape_green(o) == {62, 63, 0, 1}
    pip = np.argwhere((o[bar + 4 :] == pen.COLOR_TARGET).all(-1))
    assert len(pip) == 9 and set(pip[:, 0] + bar + 4) == {61, 62, 63}  # the pip: bottom edge, below the tape
    e.reset(seed=1)
    o, *_ = e.step(0)
    assert np.array_equal(o, env.draw_egocentric((64, 64), view=800.0, tape=4))
