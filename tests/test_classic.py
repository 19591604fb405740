"""MountainCar's shaped-reward option, Acrobot's probe features, the validation/test split of
the evaluation, and a tiny pipeline of each classic env."""

import json
import math

import h5py
import numpy as np
import pytest
from conftest import SMOKE, run_script

from vmavc.config import eval_base_seed, resolve
from vmavc.envs import get_spec
from vmavc.errors import VmavcError


def test_mountaincar_shaped_reward_by_hand():
    spec = get_spec("mountaincar")
    rewards = np.array([-1.0, -1.0, -1.0, -1.0], np.float32)
    terminated = np.array([False, False, False, True])
    next_state = np.array([[-0.5, 0.01], [-1.2, -0.02], [0.1, 0.03], [0.52, 0.04]], np.float32)
    shaped = spec.learnt_reward("shaped", rewards, terminated, next_state)
    # 0.1 * |position + 0.5| of the state each step led to, +10 on the step that reaches the flag
    assert shaped == pytest.approx([0.0, 0.07, 0.06, 0.102 + 10.0], abs=1e-6)
    assert spec.learnt_reward("env", rewards, terminated, next_state) is rewards
    with pytest.raises(VmavcError, match="no reward 'bonus'"):
        spec.learnt_reward("bonus", rewards, terminated, next_state)


def test_reward_option_is_checked():
    with pytest.raises(VmavcError, match="unknown --mdn.reward 'shaped' for cartpole; choose one of: env"):
        resolve("cartpole", overrides={"mdn": {"reward": "shaped"}})
    with pytest.raises(VmavcError, match="needs a reward head"):
        resolve("mountaincar", overrides={"mdn": {"reward": "shaped", "predict_reward": False}})
    assert resolve("mountaincar", overrides={"mdn": {"reward": "env"}}).mdn.reward == "env"


def test_acrobot_features_read_both_links():
    spec = get_spec("acrobot")
    t1, t2 = np.array([0.0, math.pi / 2, math.pi]), np.array([0.0, math.pi / 2, 0.0])
    s = np.stack([np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2), np.zeros(3), np.zeros(3)], axis=1)
    f = spec.features(s)
    # hanging straight down: tip 2 below the pivot; link 1 sideways and link 2 bent up: tip level
    # with the pivot (height 0 + 0 ... -cos(pi/2) - cos(pi) = 1); both links up: tip 2 above it
    assert f["tip_height"] == pytest.approx([-2.0, 1.0, 2.0], abs=1e-9)
    assert f["cos_12"] == pytest.approx(np.cos(t1 + t2)) and f["sin_12"] == pytest.approx(np.sin(t1 + t2))
    assert spec.position_like == ("cos_1", "sin_1", "cos_12", "sin_12")


def test_eval_split_ranges():
    cfg = resolve("cartpole", seed=3)
    assert cfg.eval.split == "test" and eval_base_seed(cfg) == 3 + 1_000_000
    assert eval_base_seed(cfg, "validation") == 3 + 1000
    assert eval_base_seed(resolve("cartpole", seed=3, overrides={"eval": {"split": "validation"}})) == 1003
    with pytest.raises(VmavcError, match="must differ"):
        resolve("cartpole", overrides={"eval": {"test_seed_offset": 1000}})


def _true_returns_check(report: dict, reward: float) -> None:
    # the real return is the env's own: -1 per env step until the end (MountainCar decides every
    # 4 env steps: 4 env steps per decision, fewer in a decision where the episode ended)
    repeat = report["action_repeat"]
    assert all(repeat * (d - 1) < n <= repeat * d for d, n in zip(report["lengths"], report["env_lengths"]))
    assert report["returns"] == [reward * n for n in report["env_lengths"]]


@pytest.mark.parametrize("env", ["mountaincar", "acrobot"])
def test_tiny_pipeline(env, tmp_path):
    """Each classic env's pipeline on smoke settings: MountainCar with its shaped reward learnt by
    M and paid in the dream, the real evaluation in the env's own reward; Acrobot's probe."""
    extra = (["--data.episodes", "4", "--data.steps", "None", "--eval.video-episodes", "0"] if env == "acrobot" else
             ["--data.episodes", "5", "--rounds.rounds", "1", "--mdn.reward", "shaped"])
    out = run_script("run_pipeline.py", "--env", env, "--root", tmp_path, *SMOKE, *extra, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    ck = tmp_path / "checkpoints" / env
    report = json.loads((ck / "eval.json").read_text())
    _true_returns_check(report, -1.0)
    probe = json.loads((ck / "probe.json").read_text())
    assert set(get_spec(env).position_like) <= set(probe["r2"])
    if env == "mountaincar":
        import torch

        from vmavc.data.latents import LatentEpisodes

        mdn = torch.load(ck / "mdnrnn.pt", weights_only=False)
        assert mdn["extra"]["dream"]["reward"] == "shaped" and report["dream_reward"] == "shaped"
        data = LatentEpisodes(tmp_path / "data" / env / "latents.h5", tmp_path / "data" / env / "episodes.h5", "shaped")
        with h5py.File(tmp_path / "data" / env / "episodes.h5") as f:
            pos, lengths, starts = f["state"][:, 0], f["episodes/length"][:], f["episodes/frame_start"][:]
            terminated = f["terminated"][:]
            # the file keeps the env's own reward: -1 per env step, summed over a decision's 4
            ends = f["episodes/step_start"][:] + lengths - 1  # an episode's last decision may be cut short
            inner = np.setdiff1d(np.arange(len(f["rewards"])), ends)
            assert (f["rewards"][:][inner] == -4.0).all() and np.isin(f["rewards"][:][ends], [-1.0, -2.0, -3.0, -4.0]).all()
            assert int(f["episodes/env_steps"][:].sum()) == -int(f["rewards"][:].sum())
        # step t of an episode pays 0.1 * |position_{t+1} + 0.5|, and 10 more if it reached the flag
        expect = np.concatenate([0.1 * np.abs(pos[s + 1 : s + n + 1] + 0.5) for s, n in zip(starts, lengths)])
        expect = expect + 10.0 * terminated
        assert data.rewards == pytest.approx(expect, abs=1e-6)


def test_sticky_random_policy_holds_actions():
    from vmavc.agents.policies import make_policy
    from vmavc.config import parse_policy

    assert parse_policy("sticky:8", "mountaincar") == ("sticky", 8.0, 0.0)
    for bad in ("sticky:0.5", "sticky:x", "sticky:inf"):
        with pytest.raises(VmavcError, match="bad policy"):
            parse_policy(bad, "mountaincar")
    obs = np.zeros((1, 2))

    def actions(spec: str, seed: int, n: int = 4000) -> np.ndarray:
        p = make_policy(spec, "mountaincar", 3)
        p.begin(0, seed)
        return np.array([int(p.act(obs, [{}])[0]) for _ in range(n)])

    plain, sticky = actions("random", 5), actions("sticky:8", 5)
    # the plain policy draws every step: it equals its own generator's draws
    assert (plain == np.random.default_rng(5).integers(3, size=4000)).all()
    # sticky: runs of one action with a mean length near 8 (a new draw with probability 1/8 keeps
    # the old action a third of the time, so the mean run is 8 / (1 - 1/3) = 12), every action used
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[-1], sticky, [-1]])) != 0))
    assert 10 < runs.mean() < 14 and set(sticky) == {0, 1, 2}
    assert 1.3 < np.diff(np.flatnonzero(np.diff(np.concatenate([[-1], plain, [-1]])) != 0)).mean() < 1.7
    assert (actions("sticky:8", 5) == sticky).all() and not (actions("sticky:8", 6) == sticky).all()
