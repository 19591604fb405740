"""V and M: shapes for every preset, the losses against hand-computed values, step == forward."""

import math

import numpy as np
import pytest
import torch

from vmavc.envs import env_names, get_spec
from vmavc.models.mdnrnn import MDNRNN, MDNOutput, gmm_log_prob, mdn_loss, sample_next
from vmavc.models.vae import VAE, colour_bins, colour_weights, conv_plan, vae_loss

SIZES = sorted({p.size for name in env_names() for p in get_spec(name).presets.values()} | {(37, 53)})


@pytest.mark.parametrize("size", SIZES)
def test_vae_shapes_every_preset(size):
    h, w = size
    vae = VAE((h, w, 3), z_dim=8, channels=(4, 8, 8, 8))
    frames = torch.randint(0, 256, (3, h, w, 3), dtype=torch.uint8)
    mu, logstd = vae.encode(frames)
    assert mu.shape == logstd.shape == (3, 8)
    out = vae.decode(mu)
    assert out.shape == (3, h, w, 3) and out.min() >= 0 and out.max() <= 1
    recon, mu2, _ = vae(VAE.to_input(frames))
    assert recon.shape == (3, 3, h, w)


def test_conv_plan_and_bad_size():
    assert conv_plan(48, 80) == [(48, 80), (24, 40), (12, 20), (6, 10), (3, 5)]
    assert conv_plan(40, 80)[-1] == (5, 10)  # stops before a side drops under 3
    with pytest.raises(ValueError, match="too small"):
        conv_plan(4, 4)
    with pytest.raises(ValueError, match="takes frames of shape"):
        VAE((48, 80, 3), 8, (4, 8)).encode(torch.zeros(1, 40, 80, 3, dtype=torch.uint8))


def test_vae_loss_by_hand():
    recon = torch.tensor([[[[0.5, 1.0]]]])  # (1, 1, 1, 2)
    target = torch.tensor([[[[0.0, 1.0]]]])
    mu = torch.tensor([[1.0, 0.0]])
    logstd = torch.tensor([[0.0, math.log(2.0)]])
    parts = vae_loss(recon, target, mu, logstd)
    assert parts["recon"].item() == pytest.approx(0.25)
    # 1/2 * [(1 + 1 - 0 - 1) + (0 + 4 - ln 4 - 1)]
    kl = 0.5 * (1.0 + (3.0 - math.log(4.0)))
    assert parts["kl"].item() == pytest.approx(kl)
    assert parts["loss"].item() == pytest.approx(0.25 + kl)
    floored = vae_loss(recon, target, mu, logstd, kl_tolerance=2.0)  # floor = 2 * Z = 4 nats
    assert floored["loss"].item() == pytest.approx(0.25 + 4.0)


def test_vae_loss_pixel_weight():
    recon = torch.tensor([[[[0.5, 1.0]], [[0.0, 0.0]]]])  # (1, 2 channels, 1, 2)
    target = torch.tensor([[[[0.0, 1.0]], [[0.5, 0.5]]]])
    mu, logstd = torch.zeros(1, 2), torch.zeros(1, 2)
    plain = vae_loss(recon, target, mu, logstd)["recon"].item()  # 0.25 + 0 + 0.25 + 0.25
    assert plain == pytest.approx(0.75)
    assert vae_loss(recon, target, mu, logstd, pixel_weight=torch.ones(1, 1, 2))["recon"].item() == pytest.approx(plain)
    # pixel 0 errs by 0.25 + 0.25 (both channels), pixel 1 by 0 + 0.25
    w = torch.tensor([[[4.0, 2.0]]])
    assert vae_loss(recon, target, mu, logstd, pixel_weight=w)["recon"].item() == pytest.approx(4 * 0.5 + 2 * 0.25)


def test_colour_weights():
    frames = np.zeros((2, 10, 10, 3), np.uint8)  # 196 black pixels, 4 white ones
    frames[0, :2, :2] = 255
    bins = colour_bins(frames)
    assert bins.shape == (2, 10, 10) and bins[0, 0, 0].item() == 511 and bins[1, 0, 0].item() == 0
    assert colour_bins(np.array([[32, 64, 255]], np.uint8)).item() == (1 * 8 + 2) * 8 + 7
    # every colour against the definition, channel by channel: floor(v / 32) per channel
    rng = np.random.default_rng(0)  # every value in every channel, in shuffled combinations
    every = np.stack([rng.permutation(256) for _ in range(3)], -1).astype(np.uint8)
    q = every.astype(np.int64) // 32
    assert np.array_equal(colour_bins(every).numpy(), (q[..., 0] * 8 + q[..., 1]) * 8 + q[..., 2])
    q6 = every.astype(np.int64) // (256 // 6)  # a step that is not a power of two
    assert np.array_equal(colour_bins(every, levels=6).numpy(), (q6[..., 0] * 6 + q6[..., 1]) * 6 + q6[..., 2])
    with pytest.raises(ValueError, match="uint8"):
        colour_bins(np.zeros((1, 3), np.float32))
    w = colour_weights(frames, 0.5)
    # freq 0.98 and 0.02, weights freq ** -0.5 normalised to a pixel mean of 1
    raw_black, raw_white = 0.98**-0.5, 0.02**-0.5
    norm = 0.98 * raw_black + 0.02 * raw_white
    assert w[0].item() == pytest.approx(raw_black / norm) and w[511].item() == pytest.approx(raw_white / norm)
    assert w[bins].mean().item() == pytest.approx(1.0)
    assert w[5].item() == 1.0  # a colour never seen
    assert torch.equal(colour_weights(frames, 0.0), torch.ones(512))
    assert colour_weights(frames, 1.0, max_weight=3.0).max().item() == 3.0


def test_gmm_log_prob_by_hand():
    # one dimension, two components: 0.25 N(0 | 0, 1) + 0.75 N(0 | 2, 2^2)
    z = torch.tensor([[0.0]])
    logpi = torch.log(torch.tensor([[0.25, 0.75]]))
    mu = torch.tensor([[[0.0], [2.0]]])
    logsigma = torch.log(torch.tensor([[[1.0], [2.0]]]))
    n1 = 1 / math.sqrt(2 * math.pi)
    n2 = math.exp(-0.5) / (2 * math.sqrt(2 * math.pi))
    assert gmm_log_prob(z, logpi, mu, logsigma).item() == pytest.approx(math.log(0.25 * n1 + 0.75 * n2))
    # stable far from every component (no -inf / nan)
    far = gmm_log_prob(torch.tensor([[1e4]]), logpi, mu, torch.full_like(logsigma, -7.0))
    assert torch.isfinite(far).all()


def test_mdn_loss_by_hand_and_mask():
    out = MDNOutput(
        logpi=torch.zeros(1, 2, 1), mu=torch.zeros(1, 2, 1, 1), logsigma=torch.zeros(1, 2, 1, 1),
        done_logit=torch.tensor([[0.0, 100.0]]), reward=torch.tensor([[1.0, 5.0]]), h=torch.zeros(1, 2, 4),
    )
    z_next = torch.tensor([[[1.0], [123.0]]])
    done = torch.tensor([[1.0, 0.0]])
    mask = torch.tensor([[True, False]])  # the second step is padding: it must not count
    parts = mdn_loss(out, z_next, done, mask, torch.tensor([[3.0, 0.0]]), {"gmm": 1.0, "done": 2.0, "reward": 0.5})
    gmm = 0.5 + 0.5 * math.log(2 * math.pi)
    bce = math.log(2.0)
    assert parts["gmm"].item() == pytest.approx(gmm)
    assert parts["done"].item() == pytest.approx(bce)
    assert parts["reward"].item() == pytest.approx(4.0)
    assert parts["loss"].item() == pytest.approx(gmm + 2 * bce + 0.5 * 4.0)
    with pytest.raises(AssertionError, match="do not match"):
        mdn_loss(out, z_next, done, mask, torch.zeros(1, 2), {"gmm": 1.0, "done": 1.0})


def test_done_loss_weighted_per_step_by_hand():
    """``done_weight`` scales each real step's BCE (both classes), the mean still over real steps."""
    out = MDNOutput(
        logpi=torch.zeros(1, 3, 1), mu=torch.zeros(1, 3, 1, 1), logsigma=torch.zeros(1, 3, 1, 1),
        done_logit=torch.tensor([[0.0, math.log(3.0), 5.0]]), reward=None, h=torch.zeros(1, 3, 4),
    )
    done, mask = torch.tensor([[1.0, 0.0, 1.0]]), torch.tensor([[True, True, False]])
    weight = torch.tensor([[4.0, 2.0, 100.0]])  # the padded step's weight must not count
    parts = mdn_loss(out, torch.zeros(1, 3, 1), done, mask, done_weight=weight)
    # step 0: q = 1/2, d = 1 -> log 2; step 1: q = 3/4, d = 0 -> -log(1/4) = log 4
    assert parts["done"].item() == pytest.approx((4 * math.log(2) + 2 * math.log(4)) / 2)
    plain = mdn_loss(out, torch.zeros(1, 3, 1), done, mask)["done"].item()
    assert plain == pytest.approx((math.log(2) + math.log(4)) / 2)
    assert mdn_loss(out, torch.zeros(1, 3, 1), done, mask, done_weight=torch.ones(1, 3))["done"].item() == pytest.approx(plain)


def test_terminal_reward_head_in_loss():
    """The terminal head is scored on done steps, the reward head on the others."""
    out = MDNOutput(
        logpi=torch.zeros(1, 3, 1), mu=torch.zeros(1, 3, 1, 1), logsigma=torch.zeros(1, 3, 1, 1),
        done_logit=torch.zeros(1, 3), reward=torch.tensor([[0.5, 7.0, 0.0]]), h=torch.zeros(1, 3, 4),
        terminal_reward=torch.tensor([[9.0, -0.5, 0.0]]),
    )
    done, mask = torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[True, True, False]])
    assert torch.equal(out.reward_given(done), torch.tensor([[0.5, -0.5, 0.0]]))
    parts = mdn_loss(out, torch.zeros(1, 3, 1), done, mask, torch.tensor([[0.0, -1.0, 0.0]]))
    assert parts["reward"].item() == pytest.approx((0.5**2 + 0.5**2) / 2)
    m = MDNRNN(z_dim=3, n_actions=2, hidden=8, n_gaussians=2, predict_reward=True, terminal_reward=True)
    o, _ = m(torch.zeros(2, 4, 3), torch.zeros(2, 4, dtype=torch.long))
    assert o.terminal_reward.shape == o.reward.shape == (2, 4) and m.config["terminal_reward"] is True
    assert "terminal_reward" not in MDNRNN(predict_reward=True).config  # older checkpoints' configs still match
    with pytest.raises(ValueError, match="needs predict_reward"):
        MDNRNN(terminal_reward=True)


def test_heads_that_read_the_next_latent():
    torch.manual_seed(0)
    m = MDNRNN(z_dim=3, n_actions=2, hidden=8, n_gaussians=2, predict_reward=True, terminal_reward=True,
               head_hidden=16, heads_see_next=True)
    z, a = torch.randn(2, 5, 3), torch.randint(0, 2, (2, 5))
    z_next = torch.randn(2, 5, 3)
    seq, _ = m(z, a, z_next=z_next)
    state = m.initial_state(2)
    for t in range(5):
        out, state = m.step(z[:, t], a[:, t], state)
        assert out.done_logit is None and out.reward is None  # needs z_{t+1}
        with pytest.raises(ValueError, match="pass z_next"):
            m.scalars(out, None)
        out = m.scalars(out, z_next[:, t])
        torch.testing.assert_close(out.done_logit, seq.done_logit[:, t], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.terminal_reward, seq.terminal_reward[:, t], atol=1e-5, rtol=1e-5)
    other = m.scalars(m.step(z[:, 0], a[:, 0], m.initial_state(2))[0], z_next[:, 0] + 1.0)
    assert not torch.allclose(other.done_logit, seq.done_logit[:, 0])  # the heads do read z_{t+1}
    out, z1, _ = m.sample_step(z[:, 0], a[:, 0], m.initial_state(2), generator=torch.Generator().manual_seed(0))
    assert z1.shape == (2, 3) and out.done_logit.shape == (2,)
    no_next, _ = m(z, a)
    assert no_next.done_logit is None and no_next.logpi.shape == (2, 5, 2)


@pytest.mark.parametrize("kw", [{}, {"terminal_reward": True, "head_hidden": 8}])
def test_step_matches_forward(kw):
    torch.manual_seed(0)
    m = MDNRNN(z_dim=6, n_actions=3, hidden=16, n_gaussians=4, predict_reward=True, **kw)
    assert (m.scalar_head is not None) == bool(kw) and m.config.get("head_hidden", 0) == kw.get("head_hidden", 0)
    z, a = torch.randn(2, 5, 6), torch.randint(0, 3, (2, 5))
    seq, (hn, cn) = m(z, a)
    state = m.initial_state(2)
    for t in range(5):
        out, state = m.step(z[:, t], a[:, t], state)
        torch.testing.assert_close(out.mu, seq.mu[:, t], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.done_logit, seq.done_logit[:, t], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.reward, seq.reward[:, t], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(state[0], hn, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kw", [{}, {"predict_reward": True, "terminal_reward": True},
                                {"predict_reward": True, "heads_see_next": True, "head_hidden": 8}])
@pytest.mark.parametrize("in_place", [False, True])
def test_sample_step_draws_what_step_and_sample_next_draw(kw, in_place):
    """The dream's step computes only the drawn component's mean and sigma, with its own LSTM
    cell: the same z_{t+1}, done and reward (up to float rounding) as step() + sample_next()
    from the same generator state, over several steps and temperatures; ``in_place`` writes
    the new state over the given tensors."""
    torch.manual_seed(0)
    m = MDNRNN(z_dim=6, n_actions=3, hidden=16, n_gaussians=4, **kw)
    with torch.no_grad():
        m.head.weight.mul_(3.0)  # spread the mixture so that every component gets drawn
    B = 300
    z, a = torch.randn(B, 6), torch.randint(0, 3, (B, 4))
    ref_state, state = m.initial_state(B), m.initial_state(B)
    z_ref = z_fast = z
    for t, tau in enumerate((1.0, 0.5, 2.0, 1.0)):
        g1, g2 = torch.Generator().manual_seed(t), torch.Generator().manual_seed(t)
        with torch.no_grad():
            out, ref_state = m.step(z_ref, a[:, t], ref_state)
            z_ref = sample_next(out, tau, g1)
            out = m.scalars(out, z_ref)
            given = state
            fast, z_fast, state = m.sample_step(z_fast, a[:, t], state, tau, g2, in_place=in_place)
        assert fast.mu is None and fast.logsigma is None
        assert (state[0] is given[0]) == in_place and (state[1] is given[1]) == in_place
        torch.testing.assert_close(z_fast, z_ref, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(state[0], ref_state[0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(fast.done_logit, out.done_logit, atol=1e-5, rtol=1e-5)
        if m.predict_reward:
            torch.testing.assert_close(fast.reward, out.reward, atol=1e-5, rtol=1e-5)
        assert len(torch.unique(out.logpi.argmax(-1))) > 1


def test_temperature_sampling():
    g = torch.Generator().manual_seed(0)
    out = MDNOutput(
        logpi=torch.log(torch.tensor([[0.9, 0.1]])).expand(20000, 2), mu=torch.tensor([[[0.0], [10.0]]]).expand(20000, 2, 1),
        logsigma=torch.zeros(20000, 2, 1), done_logit=torch.zeros(20000), reward=None, h=torch.zeros(20000, 1),
    )
    cold = sample_next(out, 1.0, g)
    hot = sample_next(out, 4.0, g)
    assert (cold > 5).float().mean().item() == pytest.approx(0.1, abs=0.02)
    # tau = 4: weights softmax(log p / 4) -> 0.9^.25 / (0.9^.25 + 0.1^.25) ~ 0.634 / 0.366
    assert (hot > 5).float().mean().item() == pytest.approx(0.1**0.25 / (0.9**0.25 + 0.1**0.25), abs=0.02)
    near0 = hot[hot < 5]
    assert near0.std().item() == pytest.approx(2.0, abs=0.1)  # sigma * sqrt(4)


# ---------------------------------------------------------------------------- controller ensemble
def test_controller_ensemble_is_the_mean_of_its_members(tmp_path):
    """Soft vote: p(a) = mean_k softmax(logits_k)(a), worked by hand on two linear members that
    disagree; greedy acts on the mean; both kinds load through load_controller."""
    from vmavc import VmavcError
    from vmavc.checkpoint import save_checkpoint
    from vmavc.models.controller import Controller, ControllerEnsemble, load_controller

    ens = ControllerEnsemble(z_dim=1, hidden=1, n_actions=2, width=0, members=2)
    with torch.no_grad():
        for m, b in zip(ens.members, ([2.0, 0.0], [0.0, 1.0])):  # logits = bias: member 0 likes 0, member 1 likes 1
            m.net.weight.zero_()
            m.net.bias.copy_(torch.tensor(b))
    z = h = torch.zeros(3, 1)
    p0 = (math.exp(2) / (math.exp(2) + 1) + 1 / (1 + math.e)) / 2
    with torch.no_grad():
        probs = ens.dist(z, h).probs
    assert probs[:, 0].tolist() == pytest.approx([p0] * 3, abs=1e-6) and probs.sum(-1).tolist() == pytest.approx([1.0] * 3)
    assert ens.act(z, h).tolist() == [0, 0, 0]  # p0 = 0.575 > 0.5, though member 1 alone picks 1
    assert ens.members[1].act(z, h).tolist() == [1, 1, 1]

    save_checkpoint(tmp_path / "ens.pt", "controller_ensemble", ens.config, ens.state_dict())
    back = load_controller(tmp_path / "ens.pt")
    assert isinstance(back, ControllerEnsemble) and torch.allclose(back.dist(z, h).probs, probs)
    one = Controller(1, 1, 2, 0)
    save_checkpoint(tmp_path / "one.pt", "controller", one.config, one.state_dict())
    assert type(load_controller(tmp_path / "one.pt")) is Controller
    save_checkpoint(tmp_path / "avf.pt", "avf", {}, {})
    with pytest.raises(VmavcError, match="holds a avf checkpoint, not a controller"):
        load_controller(tmp_path / "avf.pt")
    with pytest.raises(VmavcError, match="at least 2"):
        ControllerEnsemble(1, 1, 2, 0, members=1)


def test_mixed_precision_keeps_outputs_and_heads_in_float32():
    """Under bf16 autocast V's convolutions and M's LSTM run in bfloat16, but what the losses
    read comes out float32, and M's mixture head is computed in float32 from h (the same
    numbers as the head applied to h by hand), within bfloat16's rounding of the fp32 model."""
    torch.manual_seed(0)
    vae = VAE((16, 24, 3), 4, (8, 16))
    x = torch.rand(5, 3, 16, 24)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        recon, mu, logstd = vae(x)
    assert recon.dtype == mu.dtype == logstd.dtype == torch.float32
    from vmavc.train.common import cpu_bf16_lstm_runs

    if not cpu_bf16_lstm_runs():
        pytest.skip("this CPU has no bfloat16 LSTM (oneDNN needs AVX-512); V's half was checked")
    m = MDNRNN(4, 2, 16, 3, True)
    z, a = torch.randn(3, 7, 4), torch.randint(0, 2, (3, 7))
    ref, _ = m(z, a)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, (h, c) = m(z, a)
    assert out.mu.dtype == out.logpi.dtype == out.done_logit.dtype == h.dtype == c.dtype == torch.float32
    assert out.h.dtype == torch.float32
    by_hand = torch.nn.functional.linear(out.h.float(), m.head.weight, m.head.bias)
    assert torch.allclose(out.done_logit, by_hand[..., -2])  # [logits, mu, logsigma, done, reward]
    assert torch.allclose(out.mu, ref.mu, atol=0.05) and not torch.equal(out.mu, ref.mu)


def test_bf16_lstm_where_the_cpu_cannot_is_a_clear_error(monkeypatch):
    from vmavc.errors import VmavcError
    from vmavc.train import common

    monkeypatch.setattr(common, "cpu_bf16_lstm_runs", lambda: False)
    with pytest.raises(VmavcError, match="cannot run the LSTM in bfloat16"):
        common.check_lstm_precision("bf16", torch.device("cpu"))
    assert common.check_lstm_precision("fp32", torch.device("cpu")) == "fp32"


def test_mdnrnn_hidden_states_are_the_forwards_without_the_heads():
    torch.manual_seed(0)
    m = MDNRNN(z_dim=6, n_actions=3, hidden=16, n_gaussians=2)
    z, a = torch.randn(4, 7, 6), torch.randint(0, 3, (4, 7))
    out, (hn, _) = m(z, a)
    h = m.hidden_states(z, a)
    assert h.shape == (4, 7, 16) and torch.equal(h, out.h) and torch.equal(h[:, -1], hn)
