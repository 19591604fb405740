"""Double DQN beside DQN: SB3's DQN whose TD target takes the next action from the online network
and its value from the target network, on the DQN row's pixels, settings, budget and episodes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from vmavc.lab import model_free
from vmavc.lab.methods import get
from vmavc.run import Run

GAMMA = 0.9


def _fixed(q: torch.Tensor) -> torch.nn.Module:
    """A Q network that answers the rows of ``q`` for next-observations 0..N-1 (their first feature)."""

    class Table(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.q = torch.nn.Parameter(q.clone())

        def forward(self, obs):
            return self.q[obs[:, 0].long()]

    return Table()


def _batch(n: int) -> ReplayBufferSamples:
    obs = torch.arange(n, dtype=torch.float32).reshape(n, 1).repeat(1, 4)
    return ReplayBufferSamples(observations=obs, actions=torch.zeros(n, 1, dtype=torch.long), next_observations=obs,
                               dones=torch.tensor([[0.0], [0.0], [1.0]]), rewards=torch.tensor([[1.0], [0.5], [2.0]]))


# next states 0..2: the online net prefers action 1 in state 0 where the target net prefers action 0;
# they agree in state 1; state 2 is terminal
ONLINE = torch.tensor([[0.0, 5.0], [1.0, 3.0], [9.0, 0.0]])
TARGET = torch.tensor([[4.0, 2.0], [0.5, 1.5], [0.0, 7.0]])
WANT_DDQN = [1.0 + GAMMA * 2.0, 0.5 + GAMMA * 1.5, 2.0]  # r + gamma * Q_target(s', argmax_a Q_online(s', a))
WANT_DQN = [1.0 + GAMMA * 4.0, 0.5 + GAMMA * 1.5, 2.0]  # r + gamma * max_a Q_target(s', a)


def test_the_double_q_target_values_the_online_networks_choice_with_the_target_network():
    b = _batch(3)
    got = model_free.double_q_target(_fixed(ONLINE), _fixed(TARGET), b.next_observations, b.rewards, b.dones, GAMMA)
    assert got.shape == (3, 1) and got.flatten().tolist() == pytest.approx(WANT_DDQN)


@pytest.mark.parametrize("algo,want", [("ddqn", WANT_DDQN), ("dqn", WANT_DQN)])
def test_the_train_step_regresses_on_its_own_target_on_a_hand_made_batch(monkeypatch, algo, want):
    """DDQN's train step (and DQN's, for contrast) on one hand-made replay batch: the target its
    loss regresses the Q value on. They differ exactly where the two networks disagree (state 0)."""
    import gymnasium as gym
    import torch.nn.functional as F

    cls = model_free._algo(algo)
    model = model_free.silence(cls("MlpPolicy", gym.make("CartPole-v1"), gamma=GAMMA, learning_starts=0, seed=0, device="cpu"))
    model.q_net, model.q_net_target = _fixed(ONLINE), _fixed(TARGET)
    model.policy.optimizer = torch.optim.SGD(model.q_net.parameters(), lr=0.0)
    batch, seen = _batch(3), {}
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *a, **k: batch)
    real = F.smooth_l1_loss

    def loss(current, target):
        seen["target"] = target.flatten().tolist()
        return real(current, target)

    monkeypatch.setattr(F, "smooth_l1_loss", loss)
    model.train(gradient_steps=1, batch_size=3)
    assert seen["target"] == pytest.approx(want)


def test_the_ddqn_row_is_the_dqn_rows_settings_with_its_own_file():
    dqn, ddqn = get("sb3_dqn"), get("sb3_ddqn")
    assert (ddqn.algo, ddqn.times, ddqn.model_free, ddqn.default) == ("ddqn", 1, True, False)
    assert ddqn.artefact(Run("ck")).name == "sb3_ddqn.zip" and dqn.artefact(Run("ck")).name == "sb3_dqn.zip"
    assert model_free.settings("ddqn", 5000) == model_free.settings("dqn", 5000)
    assert issubclass(model_free._algo("ddqn"), model_free._algo("dqn"))


def test_a_tiny_ddqn_run_trains_saves_resumes_nothing_and_evaluates(tmp_path):
    """A few hundred env steps of pixel CartPole (learning from step 120, the DQN row's rule), saved, then greedy on
    two episodes through the real-env loop."""
    out = tmp_path / "sb3_ddqn.zip"
    meta = model_free.train("ddqn", "cartpole", "strip", 240, out, seed=0)
    assert meta["skipped"] is False and meta["identity"]["algo"] == "ddqn" and meta["real_env_steps"] == 240
    assert meta["identity"]["kwargs"] == model_free.settings("dqn", 240)["kwargs"]
    model = model_free._algo("ddqn").load(out, device="cpu")
    assert type(model).__name__ == "DDQN" and model._n_updates > 0  # its own train step ran
    assert model_free.train("ddqn", "cartpole", "strip", 240, out, seed=0)["skipped"] is True
    ev = model_free.evaluate("ddqn", out, "cartpole", "strip", episodes=2, base_seed=7)
    assert ev["episodes"] == 2 and all(np.isfinite(ev["returns"])) and all(r >= 1 for r in ev["returns"])
