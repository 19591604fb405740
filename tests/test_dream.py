"""The dream vector env (vmavc/Dream-v0): gymnasium vector API, auto-reset, seeding, done
modes, bad input, and PPO learning inside a small hand-built dream."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from conftest import action_latch

import vmavc  # noqa: F401  (registers vmavc/Dream-v0)
from vmavc import VmavcError
from vmavc.checkpoint import save_checkpoint
from vmavc.envs.dream import DreamVecEnv
from vmavc.models.mdnrnn import MDNRNN

Z, A, H, K = 4, 2, 16, 2
MAX_STEPS = 20


def dream_extra(**kw) -> dict:
    g = torch.Generator().manual_seed(0)
    d = {"env": "cartpole", "start_mu": torch.randn(10, Z, generator=g), "start_logstd": torch.full((10, Z), -1.0),
         "constant_reward": 1.0, "max_episode_steps": MAX_STEPS, "real_env_steps": 100}
    return {**d, **kw}


def save_mdn(d: Path, model: MDNRNN, **dream) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    save_checkpoint(d / "mdnrnn.pt", "mdnrnn", model.config, model.state_dict(), extra={"dream": dream_extra(**dream)})
    return d


def random_mdn(predict_reward: bool = False) -> MDNRNN:
    torch.manual_seed(0)
    return MDNRNN(z_dim=Z, n_actions=A, hidden=H, n_gaussians=K, predict_reward=predict_reward)


def done_index(m: MDNRNN) -> int:
    return m.k + 2 * m.k * m.z_dim


def constant_done_mdn(p_done: float) -> MDNRNN:
    """Random dynamics, but the done probability is p_done whatever the state."""
    m = random_mdn()
    with torch.no_grad():
        i = done_index(m)
        m.head.weight[i] = 0.0
        m.head.bias[i] = math.log(p_done / (1 - p_done))
    return m


def action_done_mdn() -> MDNRNN:
    """A dream where action 1 ends the episode (p ~ 0.99) and action 0 is safe (p ~ 2e-5).

    LSTM unit 0 copies the action just taken into h: input gate open (bias +10), forget
    gate shut (bias -10), output gate open (bias +10), cell input g = tanh(5 (a1 - a0)), so
    h_0 ~ +0.76 after action 1 and -0.76 after action 0; every other unit stays 0. The head's
    done logit is 10 h_0 - 3. The next z is N(0, 1) (mu = 0, log sigma = 0)."""
    m = MDNRNN(Z, A, H, K, predict_reward=False)
    action_latch(m)
    with torch.no_grad():
        m.lstm.weight_ih_l0[2 * H, Z] = -5.0  # g <- one-hot action 0
        m.lstm.weight_ih_l0[2 * H, Z + 1] = 5.0  # g <- one-hot action 1
        m.head.weight[done_index(m), 0] = 10.0
        m.head.bias[done_index(m)] = -3.0
    return m


@pytest.fixture
def ckpt_dir(tmp_path) -> Path:
    return save_mdn(tmp_path / "ck", random_mdn())


def make(ckpt_dir, num_envs=8, **kw) -> DreamVecEnv:
    return gymnasium.make_vec("vmavc/Dream-v0", num_envs=num_envs, checkpoint_dir=ckpt_dir, **kw)


def train(d: Path, *, seed: int = 0, total_steps: int, window: int = 4, controllers: int = 1, members=(), fresh=False,
          init_from=None, failures="sampled", **ppo):
    """PPO in the dream of ``d`` on one CPU thread, quietly."""
    from vmavc.agents.ppo import train_controller
    from vmavc.config import DreamConfig, PPOConfig

    return train_controller(d, PPOConfig(**ppo), DreamConfig(members=tuple(members), failures=failures), window=window,
                            total_steps=total_steps, controllers=controllers, seed=seed, progress=False,
                            tensorboard=False, fresh=fresh, init_from=init_from, threads=1, device="cpu")


# ---------------------------------------------------------------------------- API
def test_make_vec_builds_dream(ckpt_dir):
    env = make(ckpt_dir, temperature=1.2)
    assert isinstance(env, DreamVecEnv)
    assert env.num_envs == 8 and env.temperature == 1.2
    assert (env.z_dim, env.hidden, env.max_episode_steps, env.env_name) == (Z, H, MAX_STEPS, "cartpole")
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP


def test_spaces_and_reset(ckpt_dir):
    env = make(ckpt_dir)
    assert env.single_observation_space.shape == (Z + H,)
    assert env.observation_space.shape == (8, Z + H) and env.observation_space.dtype == np.float32
    assert env.single_action_space == gymnasium.spaces.Discrete(A)
    assert isinstance(env.action_space, gymnasium.spaces.MultiDiscrete)
    assert env.action_space.nvec.tolist() == [A] * 8
    obs, info = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == (8, Z + H)
    assert info == {}
    assert env.observation_space.contains(obs)
    assert np.all(obs[:, Z:] == 0.0)  # h = 0 at the start
    assert np.isfinite(obs[:, :Z]).all() and obs[:, :Z].std(0).min() > 0  # drawn starts, not one point


def test_step_numpy(ckpt_dir):
    env = make(ckpt_dir)
    env.reset(seed=0)
    actions = env.action_space.sample()
    obs, rew, term, trunc, info = env.step(actions)
    assert obs.shape == (8, Z + H) and obs.dtype == np.float32
    assert rew.shape == (8,) and rew.dtype == np.float32 and np.all(rew == 1.0)  # CartPole's constant reward
    assert term.shape == trunc.shape == (8,) and term.dtype == trunc.dtype == np.bool_
    p = info["done_prob"]
    assert p.shape == (8,) and np.all((p >= 0) & (p <= 1))
    assert not np.any(term & trunc)


def test_step_as_tensors(ckpt_dir):
    env = make(ckpt_dir, as_tensors=True)
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.dtype == torch.float32 and obs.shape == (8, Z + H)
    for actions in (torch.ones(8, dtype=torch.long), np.zeros(8, np.int64)):
        obs, rew, term, trunc, info = env.step(actions)
        assert all(isinstance(x, torch.Tensor) for x in (obs, rew, term, trunc, info["done_prob"]))
        assert obs.shape == (8, Z + H) and rew.dtype == torch.float32 and term.dtype == torch.bool
        assert torch.all(rew == 1.0)


def test_predicted_reward_used(tmp_path):
    m = random_mdn(predict_reward=True)
    with torch.no_grad():
        m.head.weight[-1] = 0.0
        m.head.bias[-1] = 0.7
    env = DreamVecEnv(save_mdn(tmp_path, m), num_envs=4)
    env.reset(seed=0)
    _, rew, *_ = env.step(np.zeros(4, np.int64))
    np.testing.assert_allclose(rew, 0.7, rtol=1e-6)  # the model's reward, not the constant 1


def constant_heads_mdn(done_logit: float, terminal: float, step_reward: float | None = None) -> MDNRNN:
    """An MDN-RNN with reward and terminal-reward heads whose done logit, terminal reward (and,
    if given, step reward) are the same constants everywhere (their head rows zeroed)."""
    torch.manual_seed(0)
    m = MDNRNN(z_dim=Z, n_actions=A, hidden=H, n_gaussians=K, predict_reward=True, terminal_reward=True)
    with torch.no_grad():
        i = done_index(m)
        m.head.weight[i:] = 0.0
        m.head.bias[i] = done_logit
        if step_reward is not None:
            m.head.bias[i + 1] = step_reward
        m.head.bias[i + 2] = terminal
    return m


def test_terminal_reward_paid_on_ending_steps(tmp_path):
    """With a terminal head, a step drawn as terminal pays the terminal prediction (-1 here)
    and a step that goes on pays the step reward (0.02)."""
    m = constant_heads_mdn(0.0, terminal=-1.0, step_reward=0.02)  # p(done) = 0.5 everywhere
    env = DreamVecEnv(save_mdn(tmp_path, m), num_envs=256)
    env.reset(seed=0)
    _, rew, term, trunc, _ = env.step(np.zeros(256, np.int64))
    assert 0 < term.sum() < 256 and not trunc.any()
    np.testing.assert_allclose(rew[term], -1.0, rtol=1e-6)
    np.testing.assert_allclose(rew[~term], 0.02, rtol=1e-6)


@pytest.mark.parametrize("terminal", [-1.0, 1.0])
def test_failure_hazard_raises_only_failure_endings(tmp_path, terminal):
    """failure_hazard k turns p(done) = 0.1 into 1 - 0.9^k where an ending would be paid a
    negative reward, and leaves it at 0.1 where it would be paid a positive one (a success)."""
    m = constant_heads_mdn(math.log(0.1 / 0.9), terminal)
    d = save_mdn(tmp_path, m)
    env = DreamVecEnv(d, num_envs=4096, failure_hazard=4)
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.zeros(4096, np.int64))
    want = 1 - 0.9**4 if terminal < 0 else 0.1
    np.testing.assert_allclose(info["done_prob"], want, rtol=1e-5)
    assert abs(term.mean() - want) < 0.03
    for bad in (0.5, float("nan"), float("inf")):
        with pytest.raises(VmavcError, match=r"failure_hazard must be a finite number in \[1"):
            DreamVecEnv(d, num_envs=4, failure_hazard=bad)
    with pytest.raises(VmavcError, match="terminal-reward head"):
        DreamVecEnv(save_mdn(tmp_path / "plain", random_mdn()), num_envs=4, failure_hazard=2)


@pytest.mark.parametrize("terminal", [-1.0, 1.0])
def test_dream_outcomes_count_each_ending_by_its_terminal_reward(tmp_path, terminal, monkeypatch):
    """The dream's own outcome rates: with p(done) = 0.1 every step and 20 steps, an episode
    reaches the limit with chance 0.9^20 and else ends paid the terminal reward: a failure where
    it is negative, another ending (a success) where it is not; the dream's failure hazard of 4
    (its chance 1 - 0.9^4) reaches only failures."""
    from types import SimpleNamespace

    from vmavc.agents.evaluate import dream_outcomes

    mdn = MDNRNN.load(save_mdn(tmp_path, constant_heads_mdn(math.log(0.1 / 0.9), terminal)) / "mdnrnn.pt")
    agent = SimpleNamespace(mdn=mdn, controller=SimpleNamespace(act=lambda z, h: torch.zeros(len(z), dtype=torch.long)))
    limit, ended = 0.9**MAX_STEPS, 1 - 0.9**MAX_STEPS
    r = dream_outcomes(agent, seed=0, episodes=4000)
    assert r["episodes"] == 4000 and abs(r["success_rate"] + r["failure_rate"] + r["limit_rate"] - 1) < 1e-9
    assert abs(r["limit_rate"] - limit) < 0.02
    assert abs(r["failure_rate" if terminal < 0 else "success_rate"] - ended) < 0.02
    assert r["success_rate" if terminal < 0 else "failure_rate"] == 0.0
    hazard = dream_outcomes(agent, seed=0, chance={"failure_hazard": 4.0}, episodes=4000)
    want = 1 - (0.9**4) ** MAX_STEPS if terminal < 0 else ended
    assert abs(hazard["failure_rate" if terminal < 0 else "success_rate"] - want) < 0.02
    assert r["temperature"] == hazard["temperature"] == 1.0  # the dream as PPO trains in it, by default
    import vmavc.agents.evaluate as evaluate_mod

    seen, dream = [], evaluate_mod.DreamVecEnv
    monkeypatch.setattr(evaluate_mod, "DreamVecEnv", lambda **k: seen.append(k["temperature"]) or dream(**k))
    cold = dream_outcomes(agent, seed=0, episodes=100, temperature=0.2)  # a colder dream: its temperature reaches M
    assert seen == [0.2] and cold["temperature"] == 0.2


@pytest.mark.parametrize("terminal", [-1.0, 1.0])
def test_expected_failures_weigh_instead_of_ending(tmp_path, terminal):
    """failures='expected': with p(done) = 0.2 (hazard 2: 1 - 0.8^2 = 0.36), a step whose ending
    would be a failure (terminal reward -1) never ends; it pays 0.64 * 0.05 + 0.36 * -1 and
    reports continue_prob 0.64. A success-like ending (+1) is drawn as before (continue_prob 1)."""
    m = constant_heads_mdn(math.log(0.2 / 0.8), terminal, step_reward=0.05)
    d = save_mdn(tmp_path, m)
    env = DreamVecEnv(d, num_envs=2048, failure_hazard=2, failures="expected")
    env.reset(seed=0)
    _, rew, term, _, info = env.step(np.zeros(2048, np.int64))
    if terminal < 0:
        assert not term.any()
        np.testing.assert_allclose(rew, 0.64 * 0.05 - 0.36, rtol=1e-5)
        np.testing.assert_allclose(info["continue_prob"], 0.64, rtol=1e-5)
    else:
        assert abs(term.mean() - 0.2) < 0.03
        np.testing.assert_allclose(rew[term], 1.0, rtol=1e-6)
        np.testing.assert_allclose(rew[~term], 0.05, rtol=1e-5)
        np.testing.assert_allclose(info["continue_prob"], 1.0)
    with pytest.raises(VmavcError, match="failures must be 'sampled' or 'expected'"):
        DreamVecEnv(d, num_envs=4, failures="mean")
    from vmavc.envs.sb3 import DreamSB3VecEnv

    with pytest.raises(VmavcError, match="continue_prob"):  # SB3 would not read the continuation
        DreamSB3VecEnv(env)
    with pytest.raises(VmavcError, match="done_mode='sample'"):
        DreamVecEnv(d, num_envs=4, failures="expected", done_mode="threshold")
    with pytest.raises(VmavcError, match="terminal-reward head"):
        DreamVecEnv(save_mdn(tmp_path / "plain", random_mdn()), num_envs=4, failures="expected")


def test_expected_failures_leave_success_endings_as_drawn(tmp_path):
    """Where every ending would be a success, failures='expected' is the sampled dream to the bit
    (the same draws of z, done and reward), with continue_prob 1; the default has no continue_prob."""
    torch.manual_seed(0)
    m = MDNRNN(z_dim=Z, n_actions=A, hidden=H, n_gaussians=K, predict_reward=True, terminal_reward=True)
    with torch.no_grad():
        i = done_index(m)
        m.head.weight[i + 2] = 0.0
        m.head.bias[i + 2] = 1.0  # every ending a success
    d = save_mdn(tmp_path, m)
    runs = []
    for mode in ("sampled", "expected"):
        env = DreamVecEnv(d, num_envs=64, seed=3, failures=mode)
        env.reset(seed=3)
        out = [env.step(np.ones(64, np.int64)) for _ in range(5)]
        assert all(("continue_prob" in o[4]) == (mode == "expected") for o in out)
        runs.append(np.concatenate([np.concatenate([o[0].ravel(), o[1], o[2]]) for o in out]))
    assert any(o[2].any() for o in out)  # some episodes did end
    np.testing.assert_array_equal(*runs)
    np.testing.assert_array_equal(out[0][4]["continue_prob"], 1.0)


def test_ensemble_dream_draws_outcomes_from_each_envs_member(tmp_path):
    """Two members: the main model never ends an episode, the other always does. Even
    sub-environments follow the main model, odd ones the member; every observation's h is the
    main model's, as a lone dream of it computes them."""
    main = constant_done_mdn(1e-6)
    torch.manual_seed(1)
    other = MDNRNN(z_dim=Z, n_actions=A, hidden=H, n_gaussians=K)
    with torch.no_grad():
        other.head.weight[done_index(other)] = 0.0
        other.head.bias[done_index(other)] = 20.0
    d = save_mdn(tmp_path, main)
    env = DreamVecEnv(d, num_envs=8, members=[other], as_tensors=True)
    alone = DreamVecEnv(d, num_envs=8, as_tensors=True)
    obs, _ = env.reset(seed=0)
    obs_alone, _ = alone.reset(seed=0)
    a = torch.tensor([0, 1] * 4)
    obs, _, term, _, info = env.step(a)
    obs_alone, *_ = alone.step(a)
    assert term[1::2].all() and not term[::2].any()
    torch.testing.assert_close(obs[::2, Z:], obs_alone[::2, Z:])  # h of the main model
    assert (obs[1::2, Z:] == 0).all()  # the odd ones ended and restarted with h = 0
    obs, _, term, *_ = env.step(a)
    assert term[1::2].all() and not term[::2].any()
    with pytest.raises(VmavcError, match="every dream member"):
        DreamVecEnv(d, num_envs=4, members=[MDNRNN(z_dim=Z + 1, n_actions=A, hidden=H, n_gaussians=K)])


def test_truncation_at_max_episode_steps(tmp_path):
    env = DreamVecEnv(save_mdn(tmp_path, constant_done_mdn(1e-6)), num_envs=8, done_mode="threshold")
    env.reset(seed=0)
    a = np.zeros(8, np.int64)
    for t in range(1, 2 * MAX_STEPS + 1):
        obs, rew, term, trunc, info = env.step(a)
        assert not term.any()
        if t % MAX_STEPS:
            assert not trunc.any() and "final_obs" not in info, t
        else:
            assert trunc.all(), t
            assert info["_final_obs"].all() and info["final_obs"].shape == (8, Z + H)
            assert np.abs(info["final_obs"][:, Z:]).sum() > 0  # the last state of the old episode
            assert np.all(obs[:, Z:] == 0.0)  # the new episode's first
    # the limit can be overridden
    env = DreamVecEnv(tmp_path, num_envs=2, done_mode="threshold", max_episode_steps=3)
    env.reset(seed=0)
    truncs = [env.step(np.zeros(2, np.int64))[3].all() for _ in range(6)]
    assert truncs == [False, False, True, False, False, True]


def test_autoreset_same_step(tmp_path):
    """Action 1 ends the episode: those rows restart in the same step (z from a start
    latent, h = 0), the others go on; final_obs holds the finished rows' last observation."""
    start_mu = torch.randn(10, Z)
    d = save_mdn(tmp_path, action_done_mdn(), start_mu=start_mu, start_logstd=torch.full((10, Z), -20.0))
    env = DreamVecEnv(d, num_envs=6, done_mode="threshold", as_tensors=True)
    obs0, _ = env.reset(seed=0)
    a = torch.tensor([1, 0, 1, 0, 0, 1])
    obs, rew, term, trunc, info = env.step(a)
    assert term.tolist() == [True, False, True, False, False, True] and not trunc.any()
    assert info["_final_obs"].tolist() == term.tolist()
    # the finished rows' final h is the MDN-RNN's step from the start state
    _, (h1, _) = env.model.step(obs0[:, :Z], a, env.model.initial_state(6))
    torch.testing.assert_close(info["final_obs"][term][:, Z:], h1[term])
    assert torch.all(obs[term][:, Z:] == 0.0)  # fresh memory
    torch.testing.assert_close(obs[~term][:, Z:], h1[~term])  # the others go on
    # every restarted z is one of the start latents (sigma ~ 0 here)
    dist = (obs[term][:, None, :Z] - start_mu[None]).abs().amax(-1).amin(-1)
    assert dist.max() < 1e-5
    # the step counters restart too: rows restarted at step 1 truncate one step later
    for t in range(2, MAX_STEPS + 2):
        obs, rew, term, trunc, info = env.step(torch.zeros(6, dtype=torch.long))
        assert not term.any()
        expect = [False, True, False, True, True, False] if t == MAX_STEPS else (
            [True, False, True, False, False, True] if t == MAX_STEPS + 1 else [False] * 6)
        assert trunc.tolist() == expect, t


def _trajectory(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, rew, term, trunc, _ = env.step(a)
        out += [obs, rew, term, trunc]
    return out


def test_seeding(ckpt_dir):
    rng = np.random.default_rng(0)
    actions = [rng.integers(0, A, 8) for _ in range(25)]  # long enough for auto-resets
    t1 = _trajectory(make(ckpt_dir), 7, actions)
    t2 = _trajectory(make(ckpt_dir), 7, actions)
    assert all(np.array_equal(x, y) for x, y in zip(t1, t2))
    assert any(x.any() for x in t1[3::4])  # some episodes did end (the resets are covered)
    env = make(ckpt_dir)
    assert all(np.array_equal(x, y) for x, y in zip(_trajectory(env, 7, actions), _trajectory(env, 7, actions)))
    t3 = _trajectory(make(ckpt_dir), 8, actions)
    assert not np.array_equal(t1[0], t3[0]) and not np.array_equal(t1[-4], t3[-4])
    # the constructor's seed fixes the stream too
    e1, e2 = make(ckpt_dir, seed=3), make(ckpt_dir, seed=3)
    assert np.array_equal(e1.reset()[0], e2.reset()[0])


def test_done_modes(tmp_path):
    d = save_mdn(tmp_path / "lo", constant_done_mdn(0.3))
    thr = DreamVecEnv(d, num_envs=512, done_mode="threshold")
    smp = DreamVecEnv(d, num_envs=512, done_mode="sample")
    thr.reset(seed=0)
    smp.reset(seed=0)
    a = np.zeros(512, np.int64)
    terms = []
    for _ in range(10):
        _, _, t_thr, _, info = thr.step(a)
        assert not t_thr.any()  # 0.3 < 0.5
        np.testing.assert_allclose(info["done_prob"], 0.3, rtol=1e-5)
        terms.append(smp.step(a)[2])
    assert 0.26 < np.mean(terms) < 0.34  # Bernoulli(0.3)
    hi = DreamVecEnv(save_mdn(tmp_path / "hi", constant_done_mdn(0.7)), num_envs=64, done_mode="threshold")
    hi.reset(seed=0)
    assert all(hi.step(a[:64])[2].all() for _ in range(5))


@pytest.mark.parametrize("kw,msg", [
    ({"temperature": 0.0}, r"temperature must be a finite number in \(0"),
    ({"temperature": -1.0}, r"temperature must be a finite number in \(0"),
    ({"temperature": float("nan")}, r"temperature must be a finite number"),
    ({"temperature": float("inf")}, r"temperature must be a finite number"),
    ({"num_envs": 0}, r"num_envs must be an integer in \[1"),
    ({"num_envs": 10**9}, r"num_envs must be an integer in \[1"),
    ({"num_envs": 2.5}, r"num_envs must be an integer"),
    ({"done_mode": "coin"}, "done_mode must be"),
    ({"max_episode_steps": 0}, "max_episode_steps must be an integer"),
    ({"max_episode_steps": float("inf")}, "max_episode_steps must be an integer"),
    ({"seed": -3}, "seed must be a non-negative integer"),
])
def test_bad_arguments(ckpt_dir, kw, msg):
    with pytest.raises(VmavcError, match=msg):
        make(ckpt_dir, **{"num_envs": 8, **kw})


def test_step_checks_its_actions(ckpt_dir):
    env = make(ckpt_dir, num_envs=4)
    with pytest.raises(VmavcError, match="before reset"):
        env.step(np.zeros(4, np.int64))
    env.reset(seed=0)
    for bad, msg in [(np.zeros(3, np.int64), r"shape \(4,\)"), (np.zeros((4, 2), np.int64), "shape"),
                     (np.full(4, 0.5), "integers"), (np.array([0, 1, 2, 0]), r"in \[0, 2\)"),
                     (np.array([0, -1, 0, 0]), r"in \[0, 2\)"), (["a", "b", "c", "d"], "integers"),
                     (np.array([True, False, True, False]), "integers")]:
        with pytest.raises(VmavcError, match=msg):
            env.step(bad)
    obs, *_ = env.step(np.array([0.0, 1.0, 1.0, 0.0]))  # whole-valued floats are actions too
    assert obs.shape == (4, Z + H)
    env.step(torch.tensor([1, 0, 1, 0]))


def test_state_round_trip_continues_identically(ckpt_dir):
    """get_state/set_state (a resumable PPO run): the restored dream goes on exactly as the original."""
    a = DreamVecEnv(ckpt_dir, num_envs=16, as_tensors=True, seed=3)
    a.reset(seed=3)
    acts = torch.randint(0, A, (30, 16), generator=torch.Generator().manual_seed(1))
    for t in range(10):
        a.step(acts[t])
    saved = a.get_state()
    b = DreamVecEnv(ckpt_dir, num_envs=16, as_tensors=True, seed=99)
    b.set_state(saved)
    for t in range(10, 30):
        oa, ra, ta, *_ = a.step(acts[t])
        ob, rb, tb, *_ = b.step(acts[t])
        assert torch.equal(oa, ob) and torch.equal(ra, rb) and torch.equal(ta, tb)


def test_bad_checkpoints(tmp_path):
    with pytest.raises(VmavcError, match="checkpoint_dir"):
        DreamVecEnv()
    with pytest.raises(VmavcError, match="no checkpoint at"):
        make(tmp_path)
    with pytest.raises(VmavcError, match="no dream start states"):
        DreamVecEnv(model=random_mdn())  # a bare model, not loaded from a checkpoint
    save_checkpoint(tmp_path / "mdnrnn.pt", "vae", {}, {})
    with pytest.raises(VmavcError, match="not a mdnrnn"):
        make(tmp_path)


def test_checkpoint_without_dream_states(tmp_path):
    m = random_mdn()
    save_checkpoint(tmp_path / "mdnrnn.pt", "mdnrnn", m.config, m.state_dict())  # extra = {}: no "dream"
    with pytest.raises(VmavcError, match="no dream start states"):
        make(tmp_path)


# ---------------------------------------------------------------------------- learning
def _greedy_dream_return(ckpt_dir: Path, policy, n: int = 256) -> float:
    env = DreamVecEnv(ckpt_dir, num_envs=n, as_tensors=True, seed=123)
    obs, _ = env.reset(seed=123)
    ret, alive = torch.zeros(n), torch.ones(n, dtype=torch.bool)
    for _ in range(env.max_episode_steps):
        obs, r, term, trunc, _ = env.step(policy(obs))
        ret += r * alive
        alive &= ~(term | trunc)
    return float(ret.mean())


def test_ppo_learns_safe_action_with_expected_failures(tmp_path):
    """action_done_mdn with reward heads: every step pays 0.1, an ending -1 (a failure). With
    failures='expected' no dream episode ends before the step limit, yet PPO learns to avoid
    the action whose failure chance it is charged (and the run's identity records the mode)."""
    from vmavc.checkpoint import load_checkpoint
    from vmavc.models.controller import Controller

    base = action_done_mdn()
    m = MDNRNN(Z, A, H, K, predict_reward=True, terminal_reward=True)
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        m.lstm.load_state_dict(base.lstm.state_dict())
        i = done_index(m)
        m.head.weight[i, 0], m.head.bias[i] = 10.0, -3.0
        m.head.bias[i + 1], m.head.bias[i + 2] = 0.1, -1.0
    d = save_mdn(tmp_path, m)
    env = DreamVecEnv(d, num_envs=64, as_tensors=True, seed=1, failures="expected")
    env.reset(seed=1)
    for _ in range(MAX_STEPS - 1):
        _, _, term, trunc, info = env.step(torch.ones(64, dtype=torch.long))  # the unsafe action
        assert not (term | trunc).any() and torch.all(info["continue_prob"] < 0.05)
    m_ = train(d, fresh=True, failures="expected", num_envs=64, num_steps=16, total_steps=32768, lr=5e-3)
    assert m_["skipped"] is False
    ident = load_checkpoint(d / "controller.pt")["train_state"]["identity"]
    assert ident["dream"]["failures"] == "expected"
    ctrl = Controller.load(d / "controller.pt")
    obs, _ = env.reset(seed=5)
    with torch.no_grad():
        p_safe = torch.softmax(ctrl(obs[:, :Z], obs[:, Z:]), -1)[:, 0]
    assert p_safe.mean() > 0.9


@pytest.mark.parametrize("critic", ["avf", "mlp"])
def test_ppo_learns_safe_action_in_dream(tmp_path, critic):
    from vmavc.models.controller import Controller

    d = save_mdn(tmp_path, action_done_mdn())
    gen = torch.Generator().manual_seed(0)
    random_ret = _greedy_dream_return(d, lambda o: torch.randint(0, A, (len(o),), generator=gen))
    assert random_ret < 4.0  # p(done) ~ 1/2 per step
    assert _greedy_dream_return(d, lambda o: torch.zeros(len(o), dtype=torch.long)) > MAX_STEPS - 0.5

    cfg = dict(critic=critic, num_envs=64, num_steps=16, total_steps=32768, lr=5e-3)
    m = train(d, fresh=True, **cfg)
    assert m["skipped"] is False and m["critic"] == critic and m["dream_steps"] == 32768
    assert (d / "controller.pt").exists() and (d / f"critic_{critic}.pt").exists()
    curve = [c["dream_return"] for c in m["curve"]]
    assert curve[-1] > curve[0] + 5  # the dream return rose during training

    ctrl = Controller.load(d / "controller.pt")
    trained_ret = _greedy_dream_return(d, lambda o: ctrl.act(o[:, :Z], o[:, Z:]))
    assert trained_ret > 15.0 > random_ret + 10
    # on states the dream visits, the safe action is clearly preferred
    env = DreamVecEnv(d, num_envs=256, as_tensors=True, seed=5)
    obs, _ = env.reset(seed=5)
    probs = []
    with torch.no_grad():
        for _ in range(10):
            probs.append(torch.softmax(ctrl(obs[:, :Z], obs[:, Z:]), -1)[:, 0])
            obs, *_ = env.step(ctrl.act(obs[:, :Z], obs[:, Z:], greedy=False))
    assert torch.cat(probs).mean() > 0.9
    # the weights kept along the run (Fig. 7's real return): 32 updates of 1,024 dream steps,
    # the untrained controller first (a uniform policy), then after updates 3, 6, 10, ... 32
    from vmavc.agents.ppo import snapshot_controllers

    snaps = snapshot_controllers(d / "controller.pt")
    assert [step for step, _ in snaps] == [1024 * u for u in (0, 3, 6, 10, 13, 16, 19, 22, 26, 29, 32)]
    with torch.no_grad():
        first = torch.softmax(snaps[0][1](obs[:, :Z], obs[:, Z:]), -1)
        assert torch.allclose(first, torch.full_like(first, 1 / A))
    for k, v in ctrl.state_dict().items():
        assert torch.equal(snaps[-1][1].state_dict()[k], v)
    # a finished run on the same MDN-RNN is skipped
    assert train(d, **cfg)["skipped"] is True
    assert train(d, seed=1, **cfg)["skipped"] is False  # another seed is another controller


def test_ppo_in_an_ensemble_dream_heeds_every_member(tmp_path):
    """The main model never ends an episode whatever the action; the member ends it on action
    1. Alone, the main model's dream gives no reason to prefer either action; with the member
    in the ensemble (half the dream envs), PPO learns to keep to action 0."""
    from vmavc.models.controller import Controller

    d = save_mdn(tmp_path / "main", constant_done_mdn(1e-6))
    member = save_mdn(tmp_path / "member", action_done_mdn()) / "mdnrnn.pt"
    m = train(d, num_envs=64, num_steps=16, total_steps=16384, lr=5e-3, members=(member,), fresh=True)
    assert m["dream_steps"] == 16384
    ctrl = Controller.load(d / "controller.pt")
    env = DreamVecEnv(d, num_envs=256, as_tensors=True, seed=5)
    obs, _ = env.reset(seed=5)
    with torch.no_grad():
        p0 = torch.softmax(ctrl(obs[:, :Z], obs[:, Z:]), -1)[:, 0]
    assert p0.mean() > 0.8


def test_ppo_init_from_goes_on_from_a_controller(tmp_path):
    """--init-from: a round's controller starts from the previous one's weights (one short
    update keeps its safe policy; from random weights one update is still near random), and
    another architecture is refused."""
    import shutil

    from vmavc.models.controller import Controller

    d = save_mdn(tmp_path, action_done_mdn())
    cfg = dict(num_envs=64, num_steps=16, lr=5e-3, controller_width=0)
    train(d, total_steps=32768, fresh=True, **cfg)
    shutil.copyfile(d / "controller.pt", tmp_path / "prev.pt")

    def safe_prob_after_one_update(init_from):
        train(d, total_steps=1024, seed=1, fresh=True, init_from=init_from, **{**cfg, "lr": 1e-5})
        ctrl = Controller.load(d / "controller.pt")
        obs, _ = DreamVecEnv(d, num_envs=256, as_tensors=True, seed=5).reset(seed=5)
        with torch.no_grad():
            return float(torch.softmax(ctrl(obs[:, :Z], obs[:, Z:]), -1)[:, 0].mean())

    assert safe_prob_after_one_update(tmp_path / "prev.pt") > 0.9
    assert abs(safe_prob_after_one_update(None) - 0.5) < 0.05  # a fresh controller starts uniform
    with pytest.raises(VmavcError, match="another controller"):
        train(d, total_steps=1024, fresh=True, init_from=tmp_path / "prev.pt", **{**cfg, "controller_width": 8})


def test_ppo_ensemble_trains_members_apart(tmp_path):
    """--controllers K: member 0 is the controller one PPO run with the same seed gives, member
    1 another seed's; controller.pt holds both as an ensemble; a complete run is skipped, a
    larger K trains only the new member, and an ensemble start must have K members."""
    d = save_mdn(tmp_path, action_done_mdn())
    run = lambda k, **kw: train(d, controllers=k, seed=4, num_envs=32, num_steps=8, total_steps=512, lr=5e-3, **kw)  # noqa: E731
    run(1, fresh=True)
    single = torch.load(d / "controller.pt", weights_only=False)
    m = run(2)  # controller.pt holds one controller: not complete for K = 2
    assert m["skipped"] is False and m["dream_steps"] == 1024 and len(m["member_dream_returns"]) == 2
    ens = torch.load(d / "controller.pt", weights_only=False)
    assert ens["kind"] == "controller_ensemble" and ens["train_state"]["member_seeds"] == [4, 1004]
    m0, m1 = (torch.load(d / f"controller_member{j}.pt", weights_only=False) for j in (0, 1))
    assert all(torch.equal(v, m0["state_dict"][k]) for k, v in single["state_dict"].items())  # the same run
    assert not all(torch.equal(v, m1["state_dict"][k]) for k, v in single["state_dict"].items())
    for j, mj in enumerate((m0, m1)):
        assert all(torch.equal(v, ens["state_dict"][f"members.{j}.{k}"]) for k, v in mj["state_dict"].items())
    assert run(2)["skipped"] is True
    before = [(d / f"controller_member{j}.pt").read_bytes() for j in (0, 1)]
    assert run(3)["dream_steps"] == 1536
    assert [(d / f"controller_member{j}.pt").read_bytes() for j in (0, 1)] == before  # reused, not retrained
    assert torch.load(d / "controller_member2.pt", weights_only=False)["train_state"]["seed"] == 2004
    ens3 = d / "controller.pt"
    run(3, fresh=True, init_from=ens3)  # member j goes on from member j
    with pytest.raises(VmavcError, match="another controller"):
        run(2, fresh=True, init_from=ens3)
