"""The dream as an SB3 VecEnv: its reset/step conventions, SB3's own wrappers on it, SB3 PPO
learning inside a hand-built dream, and an SB3 policy flying the real env as the agent's controller."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_dream import MAX_STEPS, Z, action_done_mdn, constant_done_mdn, save_mdn

from vmavc import VmavcError
from vmavc.envs import dream_sb3
from vmavc.envs.sb3 import DreamSB3VecEnv, SB3Controller
from vmavc.lab.model_free import silence


def test_truncated_episodes_carry_terminal_observation_and_the_time_limit_flag(tmp_path):
    d = save_mdn(tmp_path / "ck", constant_done_mdn(1e-6))
    env = dream_sb3(d, num_envs=4, seed=0)
    assert isinstance(env, DreamSB3VecEnv)
    with pytest.raises(VmavcError, match="wraps the dream"):
        DreamSB3VecEnv(object())
    with pytest.raises(VmavcError, match="before reset"):
        env.step_async(np.zeros(4))
    obs = env.reset()
    assert obs.shape == (4, env.observation_space.shape[0]) and obs.dtype == np.float32
    for t in range(MAX_STEPS):
        obs, rewards, dones, infos = env.step(np.zeros(4, dtype=np.int64))
        assert rewards.dtype == np.float32 and (rewards == 1.0).all()  # CartPole's constant reward
        if t < MAX_STEPS - 1:
            assert not dones.any() and all(i == {} for i in infos)
    assert dones.all()
    for i in infos:
        assert i["TimeLimit.truncated"] is True
        assert i["terminal_observation"].shape == obs.shape[1:]
    assert not np.allclose(infos[0]["terminal_observation"], obs[0])  # the new episode's first observation differs


def test_terminated_episodes_are_not_marked_truncated(tmp_path):
    d = save_mdn(tmp_path / "ck", constant_done_mdn(0.999))
    env = dream_sb3(d, num_envs=8, seed=0)
    env.reset()
    _, _, dones, infos = env.step(np.ones(8, dtype=np.int64))
    assert dones.sum() >= 7
    assert all(i["TimeLimit.truncated"] is False for i, dn in zip(infos, dones) if dn)


def test_sb3_wrappers_run_on_the_dream(tmp_path):
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

    d = save_mdn(tmp_path / "ck", constant_done_mdn(1e-6))
    env = VecCheckNan(VecMonitor(dream_sb3(d, num_envs=3, seed=0)), raise_exception=True)
    env.reset()
    for _ in range(MAX_STEPS):
        _, _, dones, infos = env.step(np.zeros(3, dtype=np.int64))
    assert dones.all() and all(i["episode"]["r"] == MAX_STEPS and i["episode"]["l"] == MAX_STEPS for i in infos)
    assert env.get_attr("render_mode") == [None] * 3 and env.env_is_wrapped(VecMonitor) == [False] * 3


def test_sb3_ppo_learns_the_safe_action_in_a_dream(tmp_path):
    from stable_baselines3 import PPO

    torch.manual_seed(0)
    d = save_mdn(tmp_path / "ck", action_done_mdn())  # action 1 ends the episode, action 0 is safe
    model = silence(PPO("MlpPolicy", dream_sb3(d, num_envs=32, seed=0), n_steps=32, batch_size=256, learning_rate=3e-3,
                        seed=0, device="cpu", verbose=0))
    model.learn(12_288)
    ctrl = SB3Controller(model)
    from vmavc.envs.dream import DreamVecEnv

    env = DreamVecEnv(d, num_envs=128, as_tensors=True, seed=3)
    obs, _ = env.reset(seed=3)
    ret, alive = torch.zeros(128), torch.ones(128, dtype=torch.bool)
    for _ in range(MAX_STEPS):
        obs, r, term, trunc, _ = env.step(ctrl.act(obs[:, :Z], obs[:, Z:]))
        ret += r * alive
        alive &= ~(term | trunc)
    assert ret.mean() > 15  # a random policy lasts about 2 steps


def test_an_sb3_policy_flies_the_real_env_as_the_agents_controller(smoke_run):
    from stable_baselines3 import PPO

    from vmavc.agents.agent import Agent
    from vmavc.agents.evaluate import evaluate_real
    from vmavc.envs import make_pixel_env

    ck = smoke_run / "checkpoints" / "cartpole"
    model = silence(PPO("MlpPolicy", dream_sb3(ck, num_envs=8, seed=0), n_steps=16, batch_size=64, seed=0, device="cpu"))
    model.learn(128)
    agent = Agent(ck, controller=SB3Controller(model))
    env = make_pixel_env("cartpole", agent.obs_preset)
    frame, _ = env.reset(seed=0)
    h_before = agent.state[0].clone()
    a = agent.act(frame[None])
    z = agent.last_z
    want, _ = model.predict(torch.cat([z, h_before], -1).numpy(), deterministic=True)
    assert a.tolist() == np.asarray(want).tolist()  # the SB3 policy's action on [z, h]
    assert not torch.equal(agent.state[0], h_before)  # and M advanced with it
    real = evaluate_real(Agent(ck, batch=2, controller=SB3Controller(model)), episodes=2, seed=5, progress=False)
    assert len(real["returns"]) == 2 and all(r >= 1 for r in real["returns"])
    with pytest.raises(VmavcError, match="controller must be"):
        Agent(ck, controller=3)


@pytest.mark.parametrize("env,repeat", [("cartpole", 1), ("penetration", 4)])
def test_model_free_budget_counts_env_steps_not_decisions(tmp_path, env, repeat):
    from vmavc.envs import get_spec
    from vmavc.lab import model_free

    obs = get_spec(env).default_obs
    meta = model_free.train("dqn", env, obs, 240, tmp_path / "dqn.zip", seed=0)
    # one env: training stops before a decision could pass the budget (less than one repeat under
    # it); CartPole's random episodes end every ~20 steps, so a count that missed a reset would run long
    assert 240 - repeat < meta["real_env_steps"] <= 240
    if repeat == 1:
        assert meta["decisions"] == meta["real_env_steps"] == 240
    else:  # 4 env steps a decision (fewer only on an episode's last one)
        assert 60 <= meta["decisions"] < 120
    curve = meta["learning_curve"]  # the training episodes' returns against env steps
    assert curve["env_steps"][-1] == 240 and len(curve["env_steps"]) == model_free.CURVE_BINS
    if env == "cartpole":  # random early episodes of ~20 steps: several end, each returning its length (>= 8)
        assert sum(curve["episodes"]) >= 5
        assert all(m is None or 8 <= m <= 240 for m in curve["mean_return"])
    again = model_free.train("dqn", env, obs, 240, tmp_path / "dqn.zip", seed=0)  # complete: not trained again
    assert again.pop("skipped") is True and meta.pop("skipped") is False and again == meta


def test_a_killed_model_free_run_resumes_from_its_partial_save(tmp_path, monkeypatch):
    import pickle

    from vmavc.lab import model_free

    out, real_save, seen = tmp_path / "dqn.zip", model_free.Partial.save, {}

    def save_then_die(self, model, identity, budget, seconds, resumes):
        if budget.env_steps < 120:  # save_every=0 asks at every rollout (DQN: 4 steps): save once, at half the budget
            return
        real_save(self, model, identity, budget, seconds, resumes)
        seen["state"] = json.loads(self.meta.read_text())
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(model_free.Partial, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        model_free.train("dqn", "cartpole", "strip", 240, out, seed=0, save_every=0)
    state = seen["state"]
    assert state["env_steps"] == 120 and not out.exists()
    with open(tmp_path / state["replay"], "rb") as fh:  # the replay holds every transition played
        assert pickle.load(fh).pos == 120
    monkeypatch.setattr(model_free.Partial, "save", real_save)
    meta = model_free.train("dqn", "cartpole", "strip", 240, out, seed=0)
    assert meta["resumes"] == 1 and meta["skipped"] is False
    # the counts go on from the save: 120 env steps before it, 120 after, one decision each
    assert meta["real_env_steps"] == meta["decisions"] == 240
    assert sum(meta["learning_curve"]["episodes"]) > len(state["episodes"]) >= 2  # the episodes before the kill kept
    assert meta["seconds"] > state["seconds"]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["dqn.json", "dqn.zip"]  # the partial save is gone once complete


def test_learning_curve_bins_training_episodes_by_hand():
    from vmavc.lab.model_free import learning_curve

    c = learning_curve([(5, 1.0), (10, 3.0), (25, 4.0), (30, 5.0), (100, 7.0)], budget=100, bins=4)
    assert c["env_steps"] == [25, 50, 75, 100]
    assert c["mean_return"] == [8.0 / 3, 5.0, None, 7.0]  # (0, 25]: 1, 3 and 4; (25, 50]: 5; none; 7
    assert c["episodes"] == [3, 1, 0, 1]


def test_silenced_models_leave_no_log_folder_behind(tmp_path, monkeypatch):
    from stable_baselines3 import PPO

    env = dream_sb3(save_mdn(tmp_path / "ck", constant_done_mdn(0.5)), num_envs=2, seed=0)
    kwargs = dict(n_steps=16, batch_size=32, n_epochs=1, seed=0, verbose=0)
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "plain"))  # where SB3 puts its folder when none is given
    PPO("MlpPolicy", env, **kwargs).learn(32)
    assert (tmp_path / "plain").is_dir()  # the folder the default logger makes on every learn()
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "silenced"))
    model = silence(PPO("MlpPolicy", env, **kwargs))
    model.learn(32)
    assert model.num_timesteps >= 32 and not (tmp_path / "silenced").exists()
