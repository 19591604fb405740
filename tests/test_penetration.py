"""Tests for the penetration mission (vmavc/envs/penetration/): spec, rewards, drawing."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vmavc.envs import make_pixel_env
from vmavc.envs import penetration as pen
from vmavc.envs.penetration import PenetrationEnv, decision_hazard, dynamics, engagement_probability, reference, world_to_pixel
from vmavc.errors import VmavcError

pen.register_envs()


def make_env(**kwargs) -> PenetrationEnv:
    env = PenetrationEnv(**kwargs)
    env.reset(seed=0)
    return env


def pixel(img: np.ndarray, x: float, y: float) -> tuple[int, int, int]:
    h, w = img.shape[:2]
    col, row = world_to_pixel(x, y, (h, w))
    return tuple(int(v) for v in img[min(int(row), h - 1), min(int(col), w - 1)])


def run_episode(seed: int, actions: np.ndarray):
    env = PenetrationEnv()
    obs, info = env.reset(seed=seed)
    frames, rewards, infos = [obs], [], [info]
    for a in actions:
        obs, r, terminated, truncated, info = env.step(int(a))
        frames.append(obs)
        rewards.append(r)
        infos.append(info)
        if terminated:
            break
    return np.stack(frames), np.array(rewards), infos


# ---- registration, checker, errors ------------------------------------------------------------
def test_registered_with_time_limit_400():
    pen.register_envs()  # idempotent
    pen.register_envs()
    env = gym.make(pen.ENV_ID)
    assert env.spec.max_episode_steps == 400
    assert isinstance(env.unwrapped, PenetrationEnv)
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    env.close()


def test_check_env_passes_without_unexpected_warnings():
    env = gym.make(pen.ENV_ID)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # also builds and renders "rgb_array" and "human" envs
    unexpected = [str(w.message) for w in caught if "different from the unwrapped" not in str(w.message)]
    assert unexpected == []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(PenetrationEnv(render_mode="rgb_array"))  # the raw env, rendering
    env.close()


def test_bad_input_raises_clear_errors():
    with pytest.raises(VmavcError, match="obs_size"):
        PenetrationEnv(obs_size=(8, 8))
    with pytest.raises(VmavcError, match="render_mode"):
        PenetrationEnv(render_mode="ansi")
    env = PenetrationEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(1)
    env.reset(seed=0)
    with pytest.raises(VmavcError, match="action"):
        env.step(3)


def test_imports_and_draws_without_a_display():
    env_vars = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    code = (
        "import sys; import vmavc.envs.penetration as p; assert 'pygame' not in sys.modules; "
        "e = p.PenetrationEnv(render_mode='rgb_array'); o, _ = e.reset(seed=1); "
        "assert o.shape == (64, 64, 3) and e.render().shape == (400, 400, 3); print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env_vars, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


# ---- determinism -----------------------------------------------------------------------------
def test_same_seed_same_map_frames_rewards_shots():
    actions = np.random.default_rng(0).integers(0, 3, size=80)
    f1, r1, i1 = run_episode(7, actions)
    f2, r2, i2 = run_episode(7, actions)
    assert len(r1) > 5
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(r1, r2)
    assert i1 == i2
    f3, _, i3 = run_episode(8, actions)
    assert i3[0]["sites"] != i1[0]["sites"] and i3[0]["target"] != i1[0]["target"]
    assert not np.array_equal(f3[0], f1[0])


def _shot_step(seed: int) -> int:
    """Circle over the middle of a big site until shot down; return the step."""
    env = PenetrationEnv()
    env.reset(seed=seed)
    env._set_state(x=500, y=500, heading=0, fuel=100, target=(900, 900), sites=[(500, 520, 400, 300)])
    for t in range(1, 400):
        *_, terminated, _, info = env.step(0)
        if terminated:
            assert info["outcome"] == "shot_down"
            return t
    raise AssertionError("never shot down")


def test_shots_are_seeded():
    first = [_shot_step(s) for s in range(8)]
    assert first == [_shot_step(s) for s in range(8)]
    assert len(set(first)) > 1  # different seeds, different shots


# ---- maps ----------------------------------------------------------------------------------
def test_maps_follow_the_spec_and_leave_a_corridor():
    env = PenetrationEnv()
    for seed in range(30):
        _, info = env.reset(seed=seed)
        sx, sy, tx, ty = info["x"], info["y"], *info["target"]
        assert 40 <= sx <= 100 and 150 <= sy <= 850 and abs(info["heading"]) <= 20
        assert 860 <= tx <= 920 and 150 <= ty <= 850 and info["fuel"] == 1.0 and info["outcome"] is None
        assert 2 <= len(info["sites"]) <= 4
        for x, y, r_radar, r_engage in info["sites"]:
            assert 90 <= r_engage <= 140 and 1.5 * r_engage <= r_radar <= 1.8 * r_engage
            assert math.hypot(x - sx, y - sy) >= r_engage + dynamics.START_CLEARANCE
            assert math.hypot(x - tx, y - ty) >= r_engage + pen.TARGET_RADIUS + dynamics.TARGET_CLEARANCE
        # site 0 defends the straight route
        x0, y0, _, _ = info["sites"][0]
        line = abs((tx - sx) * (y0 - sy) - (ty - sy) * (x0 - sx)) / math.hypot(tx - sx, ty - sy)
        assert line <= dynamics.BLOCKER_OFFSET + 1e-6
        assert dynamics._corridor_exists((sx, sy), (tx, ty), info["sites"])


def test_corridor_check_detects_a_wall():
    wall = [(500.0, y, 200.0, 110.0) for y in range(0, 1001, 150)]
    assert not dynamics._corridor_exists((60.0, 500.0), (900.0, 500.0), wall)
    assert dynamics._corridor_exists((60.0, 500.0), (900.0, 500.0), wall[:-3])


# ---- rewards and episode end ---------------------------------------------------------------------
OPEN = dict(target=(900.0, 500.0), sites=[], fuel=1.0)


def test_reward_straight_step_is_progress_minus_base_fuel():
    env = make_env()
    env._set_state(x=100, y=500, heading=0, **OPEN)
    _, r, terminated, truncated, info = env.step(1)
    assert r == pytest.approx(-0.5 * 0.004 + 1e-3 * 10.0)  # 0.008
    assert info["fuel"] == pytest.approx(0.996)
    assert (info["x"], info["y"], info["heading"]) == pytest.approx((110.0, 500.0, 0.0))
    assert info["distance"] == pytest.approx(790.0)
    assert not terminated and not truncated and info["outcome"] is None


@pytest.mark.parametrize("action, heading", [(0, 15.0), (2, -15.0)])
def test_reward_turn_step_burns_double_fuel(action, heading):
    env = make_env()
    env._set_state(x=100, y=500, heading=0, **OPEN)
    _, r, _, _, info = env.step(action)
    h = math.radians(heading)
    x, y = 100 + 10 * math.cos(h), 500 + 10 * math.sin(h)
    dist_now = math.hypot(900 - x, 500 - y)
    assert info["heading"] == pytest.approx(heading)
    assert (info["x"], info["y"]) == pytest.approx((x, y))
    assert info["fuel"] == pytest.approx(0.992)
    assert r == pytest.approx(-0.5 * 0.008 + 1e-3 * (800.0 - dist_now))


def test_moving_away_is_penalised():
    env = make_env()
    env._set_state(x=500, y=500, heading=180, **OPEN)
    _, r, _, _, _ = env.step(1)
    assert r == pytest.approx(-0.002 - 0.01)


def test_success_reward_and_termination():
    env = make_env()
    env._set_state(x=840, y=500, heading=0, **OPEN)  # one step reaches the 50 m circle
    _, r, terminated, truncated, info = env.step(1)
    assert terminated and not truncated and info["outcome"] == "success"
    assert r == pytest.approx(-0.002 + 0.01 + 1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(1)


def test_off_map_reward_and_termination():
    env = make_env()
    env._set_state(x=995, y=300, heading=0, **OPEN)
    d0 = math.hypot(95, 200)
    _, r, terminated, _, info = env.step(1)
    assert terminated and info["outcome"] == "off_map" and info["x"] == pytest.approx(1005.0)
    assert r == pytest.approx(-0.002 + 1e-3 * (d0 - math.hypot(105, 200)) - 1.0)


def test_fuel_empty_reward_and_termination():
    env = make_env()
    env._set_state(x=100, y=500, heading=0, target=(900.0, 500.0), sites=[], fuel=0.006)
    _, r, terminated, _, info = env.step(1)  # 0.006 -> 0.002: still flying
    assert not terminated and info["fuel"] == pytest.approx(0.002)
    _, r, terminated, _, info = env.step(0)  # a turn wants 0.008, only 0.002 left
    assert terminated and info["outcome"] == "fuel_empty" and info["fuel"] == 0.0
    h = math.radians(15)
    dist_now = math.hypot(900 - 110 - 10 * math.cos(h), 10 * math.sin(h))
    assert r == pytest.approx(-0.5 * 0.002 + 1e-3 * (790.0 - dist_now) - 1.0)


def test_tank_lasts_125_turning_steps():
    env = PenetrationEnv()
    for seed in range(5):
        _, info = env.reset(seed=seed)
        action = 2 if info["heading"] > 0 else 0  # circle (radius ~38 m) on the map side
        steps = 0
        while info["outcome"] is None:
            *_, info = env.step(action)  # stays within 77 m of the start: clear of every site
            steps += 1
        assert info["outcome"] == "fuel_empty" and steps == 125


@pytest.mark.parametrize("margin, shot", [(0.01, True), (-0.01, False)])
def test_shot_down_exactly_when_uniform_below_p(margin, shot):
    env = PenetrationEnv()
    for seed in range(100):  # a seed whose next uniform draw leaves room for p = u +- 0.01
        env.reset(seed=seed)
        u = copy.deepcopy(env.np_random).random()
        if 0.02 < u < 0.28:
            break
    q = u + margin
    r_e = 120.0
    d = r_e * (1 - math.sqrt(q / dynamics.P_MAX))  # engagement_probability(d) == q
    env._set_state(x=490, y=500, heading=0, fuel=1.0, target=(900, 900), sites=[(500, 500 + d, 200, r_e)])
    assert engagement_probability(d, r_e) == pytest.approx(q)
    d0 = math.hypot(410, 400)
    _, r, terminated, _, info = env.step(1)  # moves to (500, 500), then draws u
    shaping = -0.002 + 1e-3 * (d0 - math.hypot(400, 400))
    if shot:
        assert terminated and info["outcome"] == "shot_down"
        assert r == pytest.approx(shaping - 1.0)
    else:
        assert not terminated and info["outcome"] is None
        assert r == pytest.approx(shaping)


def test_truncation_at_400_through_time_limit():
    env = gym.make(pen.ENV_ID)
    env.reset(seed=0)
    env.unwrapped._set_state(x=500, y=500, heading=0, fuel=100.0, target=(900, 900), sites=[])
    for t in range(1, 401):
        *_, terminated, truncated, info = env.step(0)  # circle forever, tank refilled
        assert not terminated and info["outcome"] is None
        assert truncated == (t == 400)
    env.close()


# ---- engagement probability -----------------------------------------------------------------
def test_engagement_probability():
    """p = 0.3 * (1 - d / r_engage) ** 2 inside the engagement circle, 0 at and beyond its edge
    (expected values worked out by hand)."""
    assert engagement_probability(0.0, 120.0) == pytest.approx(0.3, rel=1e-12)  # the centre
    assert engagement_probability(60.0, 120.0) == pytest.approx(0.075, rel=1e-12)  # half way in: 0.3 / 4
    assert engagement_probability(30.0, 120.0) == pytest.approx(0.16875, rel=1e-12)  # 0.3 * 0.75 ** 2
    assert engagement_probability(100.0, 120.0) == pytest.approx(0.3 / 36, rel=1e-12)  # 0.3 * (1 / 6) ** 2
    # off the grid above: 0.3 * (1 - 37 / 110) ** 2 = 0.3 * 73 ** 2 / 110 ** 2 = 1598.7 / 12100
    assert engagement_probability(37.0, 110.0) == pytest.approx(0.132123966942, rel=1e-11)
    assert engagement_probability(120.0, 120.0) == 0.0  # the edge
    assert engagement_probability(500.0, 120.0) == 0.0  # beyond it
    assert 0.0 < engagement_probability(119.9, 120.0) < 1e-6  # 0.3 * (0.1 / 120) ** 2 = 2.1e-7
    assert engagement_probability(50.0, 100.0, p_max=0.5, k=1.0) == pytest.approx(0.25, rel=1e-12)
    ps = [engagement_probability(d, 120.0) for d in np.linspace(0, 130, 27)]
    assert all(a > b for a, b in zip(ps[:24], ps[1:25]))  # strictly grows towards the centre


def test_shot_probability_of_overlapping_sites():
    """Sites fire independently: 1 - (1 - p1) (1 - p2); radar radii play no part."""
    sites = [(0.0, 0.0, 200.0, 120.0), (90.0, 0.0, 150.0, 100.0)]
    # at (30, 0): 30 m from site 0, p1 = 0.3 * 0.75 ** 2 = 0.16875; 60 m from site 1, p2 = 0.3 * 0.4 ** 2 = 0.048
    assert pen.shot_probability(30.0, 0.0, sites) == pytest.approx(1 - (1 - 0.16875) * (1 - 0.048), rel=1e-12)
    assert pen.shot_probability(30.0, 0.0, sites) == pytest.approx(0.20865, rel=1e-12)
    # at (-100, 0): inside site 0 only (p = 0.3 / 36), 190 m from site 1
    assert pen.shot_probability(-100.0, 0.0, sites) == pytest.approx(0.3 / 36, rel=1e-12)
    assert pen.shot_probability(700.0, 0.0, sites) == 0.0
    assert pen.shot_probability(30.0, 0.0, []) == 0.0


# ---- drawing -------------------------------------------------------------------------------
def test_observation_and_render_shapes():
    env = PenetrationEnv(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    obs2, *_ = env.step(1)
    assert obs2 is not obs and not np.array_equal(obs2, obs)  # the aircraft moved
    env2 = PenetrationEnv(obs_size=(48, 80), render_size=(200, 300))
    obs, _ = env2.reset(seed=0)
    assert obs.shape == (48, 80, 3) and env2.observation_space.shape == (48, 80, 3)
    no_mode = make_env()
    with pytest.warns(UserWarning, match="render_mode"):
        assert no_mode.render() is None


@pytest.mark.parametrize("size", [(64, 64), (400, 400)])
def test_pixels_show_the_true_state(size):
    env = PenetrationEnv(obs_size=size)
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        for _ in range(15):
            obs, *_, info = env.step(1)
        assert pixel(obs, info["x"], info["y"]) == pen.COLOR_AIRCRAFT
        assert pixel(obs, *info["target"]) == pen.COLOR_TARGET
        for x, y, r_radar, r_engage in info["sites"]:
            assert pixel(obs, x, y) == pen.COLOR_ENGAGE
            # a point in the radar ring, if no other circle covers it
            for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                rr = 0.5 * (r_radar + r_engage)
                px, py = x + rr * math.cos(ang), y + rr * math.sin(ang)
                covered = any(math.hypot(px - a, py - b) < re + 20 for a, b, _, re in info["sites"])
                covered |= math.hypot(px - info["target"][0], py - info["target"][1]) < 70
                covered |= math.hypot(px - info["x"], py - info["y"]) < 80 or not (40 < py < 960)
                covered |= not (5 < px < 995)
                if not covered:
                    assert pixel(obs, px, py) == pen.COLOR_RADAR
        # background far from everything
        assert pixel(obs, 5.0, 5.0) in (pen.COLOR_BACKGROUND, pen.COLOR_RADAR)


def test_aircraft_drawn_at_any_position_and_heading_with_visible_nose():
    rng = np.random.default_rng(0)
    env = make_env(obs_size=(64, 64), render_size=(400, 400), render_mode="rgb_array")
    for _ in range(60):
        x, y, hdg = rng.uniform(80, 920), rng.uniform(80, 900), rng.uniform(-180, 180)
        env._set_state(x=x, y=y, heading=hdg, sites=[], target=(2000, 2000))
        obs = env._get_obs()
        assert pixel(obs, x, y) == pen.COLOR_AIRCRAFT
        big = env.render()
        h = math.radians(hdg)
        assert pixel(big, x + 40 * math.cos(h), y + 40 * math.sin(h)) == pen.COLOR_AIRCRAFT  # nose
        assert pixel(big, x - 40 * math.cos(h), y - 40 * math.sin(h)) == pen.COLOR_BACKGROUND  # no tail
        # at 64x64 the farthest aircraft pixel lies ahead: the heading is visible
        rows, cols = np.nonzero((obs == pen.COLOR_AIRCRAFT).all(axis=2))
        assert 8 <= len(rows) <= 30  # measured 10-26 pixels at 64x64
        col0, row0 = world_to_pixel(x, y, (64, 64))
        dx, dy = cols + 0.5 - col0, -(rows + 0.5 - row0)  # to map axes (north up)
        k = np.argmax(dx**2 + dy**2)
        assert math.cos(math.atan2(dy[k], dx[k]) - h) > math.cos(math.radians(30))  # measured <= 9 deg


def test_fuel_gauge_shows_fuel():
    env = make_env()
    env._set_state(fuel=0.5)
    obs = env._get_obs()
    assert tuple(obs[0, 16]) == pen.COLOR_FUEL and tuple(obs[1, 16]) == pen.COLOR_FUEL
    assert tuple(obs[0, 48]) == pen.COLOR_FUEL_EMPTY
    env._set_state(fuel=0.0)
    assert tuple(env._get_obs()[0, 2]) == pen.COLOR_FUEL_EMPTY


# ---- reference policies ------------------------------------------------------------------------
def test_scripted_beats_random():
    from vmavc.agents.evaluate import evaluate_policy

    scripted = evaluate_policy("penetration", "ego4zt", "scripted", 20, 100)
    random = evaluate_policy("penetration", "ego4zt", "random", 20, 100)
    for res in (scripted, random):
        assert res["episodes"] == 20 and len(res["outcomes"]) == 20
        assert set(res["outcomes"]) <= {"success", "shot_down", "fuel_empty", "off_map", None}
        assert res["success_rate"] == res["outcomes"].count("success") / 20
    assert scripted["success_rate"] >= 0.9
    assert random["success_rate"] <= 0.2
    assert scripted["mean_return"] > random["mean_return"] + 1.0
    assert 70 / 4 <= scripted["mean_length"] <= 150 / 4  # decisions of 4 env steps


def test_reference_results_kept_for_the_process(monkeypatch):
    """A reference flies the same seeded episodes the same way every time: flown once per
    process (every round's evaluation reuses it), returned as a copy; other episodes are flown."""
    from vmavc.agents import evaluate as ev

    flown, real_loop = [], ev.run_episodes
    def counted(envs, pol, seeds, **kw):
        flown.append(len(seeds))
        return real_loop(envs, pol, seeds, **kw)

    monkeypatch.setattr(ev, "run_episodes", counted)
    monkeypatch.setattr(ev, "_POLICY_RESULTS", {})
    first = ev.evaluate_policy("penetration", "ego4zt", "random", 3, 7)
    first["outcomes"].append("tampered")
    again = ev.evaluate_policy("penetration", "ego4zt", "random", 3, 7)
    assert flown == [3] and len(again["outcomes"]) == 3
    ev.evaluate_policy("penetration", "ego4zt", "random", 3, 8)
    ev.evaluate_policy("penetration", "ego4zt", "scripted", 3, 7)
    assert flown == [3, 3, 3]
    monkeypatch.setattr(ev, "_POLICY_RESULTS", {})
    assert ev.evaluate_policy("penetration", "ego4zt", "random", 3, 7) == again and flown == [3, 3, 3, 3]


def test_reference_at_the_agents_decision_rate():
    """Through the agent's view the reference decides once per 4 env steps (its action held in
    between: the fuel burned between two decisions is that of 4 steps) and still succeeds."""
    from vmavc.envs.episodes import ReferencePolicy, run_episodes
    from vmavc.seeding import episode_seed

    fuel = []
    policy = ReferencePolicy(lambda info: fuel.append(info["fuel"]) or reference.scripted_policy(info))
    env = make_pixel_env("penetration")
    recs = list(run_episodes([env], policy, [episode_seed(100, i) for i in range(5)]))
    assert [r.final_info["outcome"] for r in recs] == ["success"] * 5
    assert len(fuel) == sum(r.length for r in recs)  # one call per decision
    burns = -np.diff(np.array(fuel))
    burns = burns[burns > 0]  # within episodes (a new episode refills the tank)
    assert burns.min() >= 4 * 0.004 - 1e-9 and burns.max() <= 4 * 0.008 + 1e-9


def test_danger_is_inside_an_engagement_circle():
    """The spec's danger marks the steps whose next state is inside a circle (engage_margin < 0,
    the 7th state value)."""
    from vmavc.envs.registry import get_spec

    spec = get_spec("penetration")
    states = np.zeros((4, 9), np.float32)
    states[:, 6] = [-80.0, 0.0, 35.0, -0.5]
    assert spec.danger_of(states).tolist() == [True, False, False, True]
    with pytest.raises(VmavcError, match="marks no steps of danger"):
        get_spec("cartpole").danger_of(np.zeros((2, 4), np.float32))


def test_decision_hazard_by_hand():
    """The true shot-down probability of one decision: each of its env steps' shot probability
    at the position that step reaches, skipped on a step that reaches the target or leaves the
    map; fewer steps where the episode ended part-way."""
    from vmavc.lab.hazard import hazard_bins

    site = (500.0, 500.0, 200.0, 100.0)
    before = {"x": 430.0, "y": 500.0, "heading": 0.0, "target": (900.0, 500.0), "sites": [site]}
    after = {"x": 470.0, "y": 500.0}  # 4 straight steps east: 60, 50, 40, 30 m from the site
    p = [0.3 * (1 - d / 100.0) ** 2 for d in (60, 50, 40, 30)]
    expected = 1 - (1 - p[0]) * (1 - p[1]) * (1 - p[2]) * (1 - p[3])
    assert decision_hazard(before, 1, after, repeat=4) == pytest.approx(expected)
    assert decision_hazard(before, 1, {"x": 450.0, "y": 500.0}, repeat=4) == pytest.approx(1 - (1 - p[0]) * (1 - p[1]))
    far = dict(before, x=100.0)
    assert decision_hazard(far, 1, {"x": 140.0, "y": 500.0}, repeat=4) == 0.0
    # a step that reaches the target is not also a chance to be shot (the env checks success first)
    on_target = dict(before, target=(440.0, 500.0))
    assert decision_hazard(on_target, 1, {"x": 440.0, "y": 500.0}, repeat=4) == 0.0
    # a left turn: heading +15 degrees before each move
    x, y, h = 430.0, 500.0, 0.0
    for _ in range(4):
        h += 15.0
        x, y = x + 10 * math.cos(math.radians(h)), y + 10 * math.sin(math.radians(h))
    assert decision_hazard(before, 0, {"x": x, "y": y}, repeat=4) > 0.0
    with pytest.raises(VmavcError, match="do not reach"):
        decision_hazard(before, 2, after, repeat=4)  # turning right never reaches the straight end point
    bins = hazard_bins(np.array([0.0, 0.01, 0.3, 1.0]), np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, 0.6, 0.7, 0.8]),
                       np.array([0.0, 0.0, 1.0, 1.0]))
    assert [b["decisions"] for b in bins] == [1, 1, 0, 0, 0, 2]
    assert bins[5]["mean_true"] == pytest.approx(0.65) and bins[5]["mean_p_dream"] == pytest.approx(0.75)
    assert bins[5]["failures"] == 2 and bins[2]["mean_true"] is None


def test_hazard_calibration_asks_the_spec_for_its_failure(monkeypatch, tmp_path):
    """The calibration counts the outcome the env's spec names as its failure; a spec with a true
    hazard and no failure outcome is a clear error (before any checkpoint is read)."""
    import dataclasses

    from vmavc.lab import hazard

    spec = hazard.get_spec("penetration")
    assert spec.failure == "shot_down" and spec.decision_hazard is not None
    monkeypatch.setattr(hazard, "get_spec", lambda env: dataclasses.replace(spec, failure=None))
    with pytest.raises(VmavcError, match="names no failure outcome"):
        hazard.hazard_calibration(tmp_path, "penetration", episodes=1)


def test_advance_is_the_env_step_kinematics():
    """One kinematics for the env, the scripted lookahead and decision_hazard: turn, wrap the
    heading to (-180, 180] (unless wrap=False), then 10 m along the new heading."""
    assert dynamics.advance(100.0, 500.0, 0.0, 1) == (110.0, 500.0, 0.0)
    x, y, h = dynamics.advance(100.0, 500.0, 0.0, 0)
    assert h == 15.0 and (x, y) == pytest.approx((100 + 10 * math.cos(math.radians(15)), 500 + 10 * math.sin(math.radians(15))))
    assert dynamics.advance(0.0, 0.0, 0.0, 2)[2] == -15.0
    assert dynamics.advance(0.0, 0.0, 175.0, 0)[2] == -170.0  # wrapped
    x, y, h = dynamics.advance(0.0, 0.0, 175.0, 0, wrap=False)
    assert h == 190.0 and (x, y) == pytest.approx((-10 * math.cos(math.radians(10)), -10 * math.sin(math.radians(10))))
    assert dynamics.advance(0.0, 0.0, -175.0, 2)[2] == 170.0
    env = make_env()
    for a in (0, 0, 2, 1, 2):
        before = (env.x, env.y, env.heading)
        *_, info = env.step(a)
        assert (info["x"], info["y"], info["heading"]) == dynamics.advance(*before, a)


def test_ego_quantities_by_hand():
    """The probe's state: the target's bearing (positive to the left) and distance, the nearest
    engagement edge (negative inside) and that site's centre in the aircraft's own frame."""
    from vmavc.envs.penetration.spec import PENETRATION, STATE_KEYS, ego_quantities

    # heading north; target 300 m east (90 degrees to the right); two sites, the nearer edge first
    info = {"x": 500.0, "y": 200.0, "heading": 90.0, "fuel": 0.5, "target": (800.0, 200.0),
            "sites": [(500.0, 600.0, 200.0, 100.0), (400.0, 200.0, 150.0, 120.0)]}
    bearing, dist, margin, ahead, left = ego_quantities(info)
    assert bearing == pytest.approx(-90.0) and dist == pytest.approx(300.0)
    assert margin == pytest.approx(100.0 - 120.0)  # inside the second site's circle, 100 m from its centre
    assert ahead == pytest.approx(0.0, abs=1e-9) and left == pytest.approx(100.0)  # west is to the left when heading north
    env = make_pixel_env("penetration")
    env.reset(seed=1)
    env.unwrapped._set_state(x=500.0, y=200.0, heading=90.0, target=(800.0, 200.0), sites=info["sites"])
    _, _, _, _, step = env.step(1)  # straight on 40 m: the first site's edge 260 m ahead, the second now behind-left
    assert len(step["state"]) == len(STATE_KEYS)
    assert step["state"][:4].tolist() == pytest.approx([500.0, 240.0, 90.0, step["fuel"]])
    assert step["state"][4:].tolist() == pytest.approx([-90.0 - math.degrees(math.atan2(40, 300)), math.hypot(300, 40),
                                                        math.hypot(100, 40) - 120.0, -40.0, 100.0], rel=1e-5)
    f = PENETRATION.features(np.array([[0, 0, 0, 1, 170.0, 900.0, 500.0, -300.0, 450.0]], np.float32))
    assert f["cos_target"][0] == pytest.approx(math.cos(math.radians(170)), rel=1e-6)
    # clipped to what the 800 m heading-up view shows: 640 m ahead, 160 behind, 400 to either side
    assert [f[k][0] for k in ("target_distance", "engage_margin", "site_ahead", "site_left")] == [640.0, 320.0, -160.0, 400.0]


def test_rate_interval_is_wilsons():
    """95% Wilson intervals, from the textbook formula's values: 9 of 10 and 0 of 20 episodes."""
    from vmavc.agents.evaluate import rate_interval

    assert rate_interval(9, 10) == pytest.approx([0.5958, 0.9821], abs=1e-4)
    assert rate_interval(0, 20) == pytest.approx([0.0, 3.8415 / 23.8415], abs=1e-4)
    assert rate_interval(180, 200)[0] < 0.9 < rate_interval(180, 200)[1]
