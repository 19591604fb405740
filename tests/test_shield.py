"""The shield: a look-ahead in M before each real decision, on hand-built world models whose
endings depend on the action taken."""

from __future__ import annotations

import pytest
import torch
from conftest import action_latch

from vmavc import VmavcError
from vmavc.agents.shield import Shield
from vmavc.models.mdnrnn import MDNRNN

Z, A, H, K = 2, 3, 8, 2


def action_fails_mdn(bad: int = 0, terminal: float = -1.0) -> MDNRNN:
    """A world model where the step after action ``bad`` ends (p ~ 1) with reward ``terminal``
    and every other action goes on (p ~ 3e-7), paid 0.

    LSTM unit 0 copies "the last action was ``bad``" into h: input and output gates open (bias
    +10), forget gate shut (bias -10), cell input g = tanh(10) for that action's one-hot, 0
    otherwise, so h_0 ~ 0.76 after it and 0 after any other. The done logit is 40 h_0 - 15."""
    m = MDNRNN(Z, A, H, K, predict_reward=True, terminal_reward=True)
    action_latch(m)
    with torch.no_grad():
        m.lstm.weight_ih_l0[2 * H, Z + bad] = 10.0  # g <- one-hot of the bad action
        i = m.k + 2 * m.k * m.z_dim  # the done logit's row; then reward, terminal reward
        m.head.weight[i, 0] = 40.0
        m.head.bias[i] = -15.0
        m.head.bias[i + 2] = terminal
    return m


class Always:
    """A controller that always picks one action."""

    def __init__(self, action: int):
        self.action = action

    def act(self, z, h, greedy=True):
        return torch.full((len(z),), self.action, dtype=torch.long)


def state(b: int):
    return torch.zeros(b, H), torch.zeros(b, H)


def test_overrides_the_action_that_ends_in_failure():
    """One decision ahead, the controller's action 0 ends in a failure, 1 and 2 do not: the
    shield takes 1 (the first of the safe ones); a controller already choosing 2 is left alone."""
    sh = Shield(action_fails_mdn(0), batch=2, horizon=1, draws=4, margin=0.05)
    z = torch.zeros(2, Z)
    r = sh.risks(Always(0), z, state(2))
    assert r.shape == (2, A)
    assert r[:, 0].min() > 0.99 and r[:, 1:].abs().max() < 1e-5
    assert sh.filter(Always(0), z, state(2), torch.tensor([0, 2])).tolist() == [1, 2]
    assert (sh.decisions, sh.overrides) == (2, 1)


def test_a_success_is_no_risk():
    """An ending paid +1 (an arrival) is not a failure: nothing is overridden."""
    m = action_fails_mdn(0, terminal=1.0)
    z = torch.zeros(1, Z)
    sh = Shield(m, horizon=1, draws=2)
    assert sh.risks(Always(0), z, state(1)).abs().max() < 1e-6
    assert sh.filter(Always(0), z, state(1), torch.tensor([0])).item() == 0


def test_margin_and_horizon():
    """A margin of 1 never overrides. Two decisions ahead, with a controller that then takes the
    bad action, every first action fails within the horizon: nothing to gain, nothing overridden."""
    m = action_fails_mdn(0)
    z = torch.zeros(1, Z)
    assert Shield(m, horizon=1, margin=1.0).filter(Always(0), z, state(1), torch.tensor([0])).item() == 0
    sh = Shield(m, horizon=2, draws=2)
    assert sh.risks(Always(0), z, state(1)).min() > 0.99
    assert sh.filter(Always(0), z, state(1), torch.tensor([0])).item() == 0


def test_failure_hazard_weighs_the_risk():
    """p(done) 0.5 after every action, each ending a failure: the risk one decision ahead is 0.5,
    and 1 - 0.5^3 under hazard 3; two decisions ahead 0.5 + 0.5 * 0.5."""
    m = action_fails_mdn(0)
    with torch.no_grad():
        i = m.k + 2 * m.k * m.z_dim
        m.head.weight[i] = 0.0
        m.head.bias[i] = 0.0
    z = torch.zeros(1, Z)
    r1 = Shield(m, horizon=1, draws=2).risks(Always(0), z, state(1))
    r3 = Shield(m, horizon=1, draws=2, failure_hazard=3).risks(Always(0), z, state(1))
    torch.testing.assert_close(r1, torch.full((1, A), 0.5))
    torch.testing.assert_close(r3, torch.full((1, A), 1 - 0.5**3))
    torch.testing.assert_close(Shield(m, horizon=2, draws=2).risks(Always(0), z, state(1)), torch.full((1, A), 0.75))


def test_each_row_draws_its_own_numbers():
    """A row's look-ahead depends on its episode's seed, not on the other rows of the batch: row
    1 of a batch of 3 gets the risks it gets alone in a batch of 1 with the same seed."""
    torch.manual_seed(0)
    m = MDNRNN(Z, A, H, K, predict_reward=True, terminal_reward=True)
    with torch.no_grad():
        i = m.k + 2 * m.k * m.z_dim
        m.head.bias[i] = -1.0  # endings likely enough to show in the risks
        m.head.bias[i + 2] = -1.0
    ctrl = Always(1)
    z, (h, c) = torch.randn(3, Z), (torch.randn(3, H), torch.randn(3, H))
    big = Shield(m, batch=3, horizon=4, draws=8)
    for j, seed in enumerate((11, 12, 13)):
        big.begin(j, seed)
    r3 = big.risks(ctrl, z, (h, c))
    alone = Shield(m, batch=1, horizon=4, draws=8)
    alone.begin(0, 12)
    r1 = alone.risks(ctrl, z[1:2], (h[1:2], c[1:2]))
    torch.testing.assert_close(r3[1], r1[0])
    assert not torch.allclose(r3[0], r3[1])
    alone.begin(0, 12)  # the same seed again: the same numbers
    torch.testing.assert_close(alone.risks(ctrl, z[1:2], (h[1:2], c[1:2])), r1)


def test_idle_rows_are_not_counted():
    sh = Shield(action_fails_mdn(0), batch=2, horizon=1, draws=2)
    sh.idle(1)
    out = sh.filter(Always(0), torch.zeros(2, Z), state(2), torch.tensor([0, 0]))
    assert out.tolist() == [1, 0] and (sh.decisions, sh.overrides) == (1, 1)
    sh.begin(1, 5)
    sh.filter(Always(0), torch.zeros(2, Z), state(2), torch.tensor([0, 0]))
    assert (sh.decisions, sh.overrides) == (3, 3)


def test_bad_settings_raise():
    with pytest.raises(VmavcError, match="terminal-reward head"):
        Shield(MDNRNN(Z, A, H, K))
    m = action_fails_mdn()
    for kw, msg in (({"horizon": 0}, "positive"), ({"draws": 0}, "positive"), ({"margin": -0.1}, "margin"),
                    ({"failure_hazard": 0.5}, "failure_hazard")):
        with pytest.raises(VmavcError, match=msg):
            Shield(m, **kw)
