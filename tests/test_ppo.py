"""PPO's pieces by hand: the clipped loss, GAE, the AVF and its history windows, the controller."""

from __future__ import annotations

import math

import pytest
import torch

from vmavc.agents.ppo import HistoryBuffer, gae, make_critic, ppo_loss, train_controller
from vmavc.checkpoint import load_checkpoint, save_checkpoint
from vmavc.config import DreamConfig, PPOConfig
from vmavc.io import file_sha256
from vmavc.models.avf import AVF, MLPCritic, push_history
from vmavc.models.controller import Controller
from vmavc.models.mdnrnn import MDNRNN
from vmavc.run import Run


# ---------------------------------------------------------------------------- ppo_loss
def test_ppo_loss_by_hand():
    eps = 0.2
    ratio = torch.tensor([1.0, 1.5, 0.5, 1.05, 0.5, 1.5])
    adv = torch.tensor([1.0, 1.0, -1.0, -2.0, 1.0, -1.0])
    # min(r A, clip(r) A) per sample:
    #   r=1    A=+1 -> 1        r=1.5 A=+1 -> 1.2 (clipped)   r=0.5 A=-1 -> -0.8 (clipped)
    #   r=1.05 A=-2 -> -2.1     r=0.5 A=+1 -> 0.5 (unclipped: pessimistic)  r=1.5 A=-1 -> -1.5
    surrogate = [1.0, 1.2, -0.8, -2.1, 0.5, -1.5]
    old_logp = torch.tensor([-0.7, -1.2, -0.3, -2.0, -0.9, -0.1])
    new_logp = (old_logp + ratio.log()).requires_grad_()
    new_v = torch.tensor([1.0, 2.0, 0.0, -1.0, 0.5, 3.0])
    returns = torch.tensor([0.0, 2.0, 1.0, 1.0, 0.5, 1.0])  # errors 1, 0, -1, -2, 0, 2 -> mean sq 10/6
    entropy = torch.tensor([0.6, 0.5, 0.4, 0.3, 0.2, 0.1])
    p = ppo_loss(new_logp, old_logp, adv, entropy, new_v, returns, clip=eps, vf_coef=0.5, ent_coef=0.01)
    pg = -sum(surrogate) / 6
    v = 0.5 * 10 / 6
    h = 2.1 / 6
    assert p["policy"].item() == pytest.approx(pg, rel=1e-5)
    assert p["value"].item() == pytest.approx(v, rel=1e-6)
    assert p["entropy"].item() == pytest.approx(h, rel=1e-6)
    assert p["loss"].item() == pytest.approx(pg + 0.5 * v - 0.01 * h, rel=1e-5)
    assert p["clip_frac"].item() == pytest.approx(4 / 6)  # |r - 1| > 0.2: 1.5, 0.5, 0.5, 1.5
    kl = sum((r - 1) - math.log(r) for r in ratio.tolist()) / 6
    assert p["approx_kl"].item() == pytest.approx(kl, rel=1e-5)
    # clipped samples carry no policy gradient; d(-r A / 6)/d logp = -r A / 6 elsewhere
    p["policy"].backward()
    expect = [-(r * a) / 6 if s_clipped is False else 0.0
              for r, a, s_clipped in zip(ratio.tolist(), adv.tolist(), [False, True, True, False, False, False])]
    torch.testing.assert_close(new_logp.grad, torch.tensor(expect), rtol=1e-5, atol=1e-7)


def test_ppo_loss_ratio_one_is_plain_policy_gradient():
    logp = torch.log(torch.tensor([0.2, 0.5, 0.9]))
    adv = torch.tensor([2.0, -1.0, 0.5])
    z = torch.zeros(3)
    p = ppo_loss(logp, logp, adv, z, z, z, clip=0.1, vf_coef=1.0, ent_coef=0.0)
    assert p["policy"].item() == pytest.approx(-adv.mean().item())
    assert p["clip_frac"].item() == 0.0 and p["approx_kl"].item() == pytest.approx(0.0, abs=1e-7)
    assert p["value"].item() == 0.0


# ---------------------------------------------------------------------------- gae
def _gae_inputs():
    # two envs; env 0 ends after step 1, env 1 never
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0], [3.0, 1.0]])
    values = torch.tensor([[0.5, 1.0], [1.0, 1.0], [1.5, 1.0]])
    next_values = torch.tensor([[1.0, 1.0], [9.0, 1.0], [2.0, 4.0]])  # 9: after a done, must be ignored
    dones = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    return rewards, values, next_values, dones


def test_gae_by_hand():
    r, v, nv, d = _gae_inputs()
    adv, ret = gae(r, v, nv, d, gamma=0.5, lam=0.5)
    # env 0: delta = [1 + .5*1 - .5, 2 - 1, 3 + .5*2 - 1.5] = [1, 1, 2.5]
    #        adv2 = 2.5; adv1 = 1 (cut by the done); adv0 = 1 + .25 * 1 = 1.25
    # env 1: delta = [0 + .5 - 1, 1 + .5 - 1, 1 + 2 - 1] = [-.5, .5, 2]
    #        adv2 = 2; adv1 = .5 + .25 * 2 = 1; adv0 = -.5 + .25 * 1 = -.25
    torch.testing.assert_close(adv, torch.tensor([[1.25, -0.25], [1.0, 1.0], [2.5, 2.0]]))
    torch.testing.assert_close(ret, adv + v)


def test_gae_continuation_weighs_the_future():
    """continues c_t multiply the discount after step t: c = 1 is plain GAE, c = 0.5 at env 1's
    step 1 halves what follows it."""
    r, v, nv, d = _gae_inputs()
    c = torch.ones_like(r)
    torch.testing.assert_close(gae(r, v, nv, d, 0.5, 0.5, c)[0], gae(r, v, nv, d, 0.5, 0.5)[0])
    c[1, 1] = 0.5
    adv, ret = gae(r, v, nv, d, gamma=0.5, lam=0.5, continues=c)
    # env 1: delta = [-.5, 1 + .5 * .5 * 1 - 1, 2] = [-.5, .25, 2]
    #        adv2 = 2; adv1 = .25 + .25 * .5 * 2 = .5; adv0 = -.5 + .25 * .5 = -.375
    torch.testing.assert_close(adv[:, 1], torch.tensor([-0.375, 0.5, 2.0]))
    torch.testing.assert_close(adv[:, 0], torch.tensor([1.25, 1.0, 2.5]))  # env 0 untouched
    torch.testing.assert_close(ret, adv + v)


def test_gae_lambda_zero_is_one_step_td():
    r, v, nv, d = _gae_inputs()
    adv, ret = gae(r, v, nv, d, gamma=0.5, lam=0.0)
    td = r + 0.5 * nv * (1 - d) - v
    torch.testing.assert_close(adv, td)
    torch.testing.assert_close(ret, r + 0.5 * nv * (1 - d))


def test_gae_lambda_one_is_monte_carlo():
    r, v, nv, d = _gae_inputs()
    _, ret = gae(r, v, nv, d, gamma=0.5, lam=1.0)
    # env 0: G2 = 3 + .5 * V(s3) = 4; G1 = 2 (done); G0 = 1 + .5 * 2 = 2
    # env 1: G2 = 1 + .5 * 4 = 3; G1 = 1 + .5 * 3 = 2.5; G0 = 0 + .5 * 2.5 = 1.25
    torch.testing.assert_close(ret, torch.tensor([[2.0, 1.25], [2.0, 2.5], [4.0, 3.0]]))


# ---------------------------------------------------------------------------- AVF
def test_avf_attention_normalised_and_masked():
    torch.manual_seed(0)
    avf = AVF(z_dim=3, hidden=5, window=4)
    z, hist = torch.randn(6, 3), torch.randn(6, 4, 5)
    count = torch.tensor([1, 2, 3, 4, 4, 1])
    mask = torch.arange(4)[None] >= (4 - count)[:, None]
    v, alpha = avf(z, hist, mask)
    assert v.shape == (6,) and alpha.shape == (6, 4)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(6))
    assert torch.all(alpha[~mask] == 0) and torch.all(alpha[mask] > 0)
    # what is masked out does not matter
    v2, _ = avf(z, torch.where(mask[..., None], hist, torch.full_like(hist, 1e3)), mask)
    torch.testing.assert_close(v, v2)
    _, a_nomask = avf(z, hist)
    torch.testing.assert_close(a_nomask.sum(-1), torch.ones(6))
    assert torch.all(a_nomask > 0)


def test_avf_by_hand():
    avf = AVF(z_dim=1, hidden=2, window=2)
    with torch.no_grad():
        avf.score.weight.copy_(torch.tensor([[1.0, 0.0, 5.0]]))  # e_i = h_i[0] + 5 z (z shifts all e alike)
        avf.score.bias.fill_(0.3)
        avf.value.weight.copy_(torch.tensor([[2.0, 1.0, -1.0]]))  # V = 2 z + c[0] - c[1] + 0.5
        avf.value.bias.fill_(0.5)
    z = torch.tensor([[1.0]])
    hist = torch.tensor([[[0.0, 1.0], [math.log(3.0), 0.0]]])
    v, alpha = avf(z, hist)
    # e = [0, ln 3] + const -> alpha = [1/4, 3/4]; c = [3/4 ln 3, 1/4]
    torch.testing.assert_close(alpha, torch.tensor([[0.25, 0.75]]))
    assert v.item() == pytest.approx(2.0 + 0.75 * math.log(3.0) - 0.25 + 0.5, rel=1e-6)
    v, alpha = avf(z, hist, torch.tensor([[False, True]]))
    torch.testing.assert_close(alpha, torch.tensor([[0.0, 1.0]]))
    assert v.item() == pytest.approx(2.0 + math.log(3.0) + 0.5, rel=1e-6)


@pytest.mark.parametrize("kind", ["avf", "mlp"])
def test_critic_on_feature_windows_equals_hidden_state_windows(kind):
    """PPO's update gathers windows of ``state_features`` of the whole buffer: the values and
    the parameter gradients equal those of the critic on windows of the hidden states, which
    are computed here without the critic's own code (c = sum alpha h, V = W_v [z, c] + b_v)."""
    torch.manual_seed(0)
    Z, H, N, T, n = 3, 6, 5, 4, 4
    critic = make_critic(kind, Z, H, n)
    hb = HistoryBuffer(critic.window, T, N, H, "cpu")
    hb.h.normal_()
    hb.count.random_(1, critic.window + 1)
    t_idx, e_idx = torch.tensor([0, 3, 2, 4, 1, 0]), torch.tensor([4, 0, 2, 1, 3, 3])
    z = torch.randn(len(t_idx), Z)
    hist, mask = hb.windows(t_idx, e_idx)
    assert hist.shape == (6, critic.window, H)
    assert critic.window == 1 or not mask.all()  # some windows reach an episode start
    if kind == "avf":
        w, wv = critic.score.weight[0], critic.value.weight[0]
        e = (hist * w[:H]).sum(-1) + (z * w[H:]).sum(-1, keepdim=True) + critic.score.bias
        alpha = torch.softmax(e.masked_fill(~mask, float("-inf")), -1)
        c = (alpha[..., None] * hist).sum(1)
        ref = (z * wv[:Z]).sum(-1) + (c * wv[Z:]).sum(-1) + critic.value.bias
    else:
        ref = critic.net(torch.cat([z, hist[:, -1]], -1)).squeeze(-1)
    feats, fmask = hb.windows(t_idx, e_idx, source=critic.state_features(hb.h))
    assert torch.equal(fmask, mask) and feats.shape[-1] == (2 if kind == "avf" else H)
    v, _ = critic.from_features(z, feats, fmask)
    torch.testing.assert_close(v, ref)
    g = torch.autograd.grad((v * torch.arange(6.0)).sum(), list(critic.parameters()))
    g_ref = torch.autograd.grad((ref * torch.arange(6.0)).sum(), list(critic.parameters()))
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b)
    assert any(a.abs().sum() > 0 for a in g)


def test_mlp_critic_reads_last_state():
    torch.manual_seed(0)
    c = make_critic("mlp", 3, 4, 16)
    assert isinstance(c, MLPCritic) and c.window == 1
    assert isinstance(make_critic("avf", 3, 4, 7), AVF) and make_critic("avf", 3, 4, 7).window == 7
    z, hist = torch.randn(5, 3), torch.randn(5, 2, 4)
    v, alpha = c(z, hist)
    assert v.shape == (5,) and alpha is None
    v2, _ = c(z, torch.cat([torch.randn(5, 1, 4), hist[:, -1:]], 1))  # only h_t counts
    torch.testing.assert_close(v, v2)


def test_push_history_shifts_resets_and_masks():
    hist, count = torch.zeros(2, 3, 1), torch.zeros(2, dtype=torch.long)
    hist, count, mask = push_history(hist, count, torch.tensor([[1.0], [10.0]]))
    assert hist[..., 0].tolist() == [[0, 0, 1], [0, 0, 10]] and count.tolist() == [1, 1]
    assert mask.tolist() == [[False, False, True]] * 2
    hist, count, mask = push_history(hist, count, torch.tensor([[2.0], [20.0]]))
    assert hist[..., 0].tolist() == [[0, 1, 2], [0, 10, 20]] and mask.tolist() == [[False, True, True]] * 2
    before = hist.clone()
    hist, count, mask = push_history(hist, count, torch.tensor([[3.0], [30.0]]), reset=torch.tensor([False, True]))
    assert torch.equal(before, torch.tensor([[[0.0], [1.0], [2.0]], [[0.0], [10.0], [20.0]]]))  # input untouched
    assert hist[..., 0].tolist() == [[1, 2, 3], [0, 0, 30]] and count.tolist() == [3, 1]
    assert mask.tolist() == [[True, True, True], [False, False, True]]
    hist, count, mask = push_history(hist, count, torch.tensor([[4.0], [40.0]]))
    assert hist[..., 0].tolist() == [[2, 3, 4], [0, 30, 40]] and count.tolist() == [3, 2]  # count capped at n
    assert mask.tolist() == [[True, True, True], [False, True, True]]


@pytest.mark.parametrize("window,steps", [(4, 6), (4, 2), (5, 3), (1, 3)])
def test_history_buffer_rebuilds_live_windows(window, steps):
    """Replay train_controller's bookkeeping: the windows rebuilt at update time equal the
    live push_history windows the rollout used, across resets and rollouts."""
    g = torch.Generator().manual_seed(0)
    N, Hd = 4, 2
    hb = HistoryBuffer(window, steps, N, Hd, "cpu")
    h = torch.randn(N, Hd, generator=g)
    hist, count = torch.zeros(N, window, Hd), torch.zeros(N, dtype=torch.long)
    hist, count, mask = push_history(hist, count, h)
    n_resets, reached_back = 0, 0
    for rollout in range(4):
        hb.carry_over(steps)
        live = []
        for t in range(steps):
            live.append((hist.clone(), mask.clone()))
            if rollout > 0:  # windows that hold states of the previous rollout
                reached_back += int((count > t + 1).sum())
            hb.put(t, h, count)
            done = torch.rand(N, generator=g) < 0.15
            n_resets += int(done.sum())
            h = torch.where(done[:, None], torch.zeros(N, Hd), torch.randn(N, Hd, generator=g))
            hist, count, mask = push_history(hist, count, h, reset=done)
        hb.put(steps, h, count)
        live.append((hist.clone(), mask.clone()))
        for t, (lh, lm) in enumerate(live):
            bh, bm = hb.windows(torch.full((N,), t), torch.arange(N))
            assert torch.equal(bm, lm), (rollout, t, bm, lm)
            torch.testing.assert_close(bh * bm[..., None], lh * lm[..., None])
    # random single-index lookups agree with the per-step ones
    t_idx, e_idx = torch.tensor([steps - 1, 0, steps // 2]), torch.tensor([0, N - 1, 1])
    bh, bm = hb.windows(t_idx, e_idx)
    for i in range(3):
        lh, lm = live[int(t_idx[i])]
        assert torch.equal(bm[i], lm[e_idx[i]])
    assert n_resets > 0
    assert reached_back > 0 or window == 1


# ---------------------------------------------------------------------------- controller
@pytest.mark.parametrize("width", [0, 8])
def test_controller_first_policy_is_uniform(width):
    torch.manual_seed(0)
    c = Controller(z_dim=4, hidden=6, n_actions=3, width=width)
    probs = c.dist(torch.randn(10, 4), torch.randn(10, 6)).probs
    torch.testing.assert_close(probs, torch.full((10, 3), 1 / 3))


@pytest.mark.parametrize("width", [0, 8])
def test_controller_first_policy_ignores_state(width):
    torch.manual_seed(0)
    c = Controller(z_dim=4, hidden=6, n_actions=3, width=width)
    logits = c(torch.randn(10, 4) * 5, torch.randn(10, 6) * 5)
    torch.testing.assert_close(logits, logits[:1].expand(10, 3))


def test_controller_shapes():
    c0 = Controller(4, 6, 3)
    assert isinstance(c0.net, torch.nn.Linear) and c0.net.in_features == 10
    c = Controller(4, 6, 3, width=8)
    assert c.config == {"z_dim": 4, "hidden": 6, "n_actions": 3, "width": 8}
    assert [m.__class__.__name__ for m in c.net] == ["Linear", "Tanh", "Linear"]
    assert c.net[0].weight.shape == (8, 10) and c.net[-1].weight.shape == (3, 8)
    z, h = torch.randn(5, 4), torch.randn(5, 6)
    assert c(z, h).shape == (5, 3)
    a = c.act(z, h)
    assert a.shape == (5,) and a.dtype == torch.long and a.min() >= 0 and a.max() < 3
    s = c.act(z, h, greedy=False)
    assert s.shape == (5,) and s.max() < 3
    with torch.no_grad():
        c.net[-1].weight.normal_()
    assert torch.equal(c.act(z, h), c(z, h).argmax(-1))


# ---------------------------------------------------------------------------- the critic's start
def _tiny_dream(d) -> Run:
    """A random MDN-RNN (z 4, h 16) of a CartPole-like dream in ``d``."""
    torch.manual_seed(0)
    m = MDNRNN(z_dim=4, n_actions=2, hidden=16, n_gaussians=2, predict_reward=False)
    dream = {"env": "cartpole", "start_mu": torch.randn(10, 4), "start_logstd": torch.full((10, 4), -1.0),
             "constant_reward": 1.0, "max_episode_steps": 20, "real_env_steps": 100}
    run = Run(d)
    d.mkdir(parents=True, exist_ok=True)
    save_checkpoint(run.mdnrnn, "mdnrnn", m.config, m.state_dict(), extra={"dream": dream})
    return run


def _pretrained_avf(run: Run, window: int) -> AVF:
    torch.manual_seed(1)
    avf = AVF(4, 16, window)
    save_checkpoint(run.avf, "avf", avf.config, avf.state_dict(), dataset={"mdnrnn_sha256": file_sha256(run.mdnrnn)})
    return avf


def _train(run: Run) -> dict:
    # lr 0: the critic PPO keeps is the one it started from
    return train_controller(run.ckpt, PPOConfig(num_envs=8, num_steps=8, lr=0.0), DreamConfig(), window=4,
                            total_steps=128, progress=False, tensorboard=False, fresh=True, threads=1, device="cpu")


def test_ppo_says_when_the_pretrained_avf_is_of_another_window(tmp_path, capsys):
    """A pre-trained AVF of another window than the critic's cannot be its start: PPO trains
    from an untrained critic, says so on stdout and in its metrics; one of the same window is
    the start (Algorithm 1 step 5), without a word."""
    run = _tiny_dream(tmp_path)
    other = _pretrained_avf(run, window=8)
    m = _train(run)
    out = capsys.readouterr().out
    assert f"controller: {run.avf} was pre-trained with window 8, not 4: the AVF critic starts untrained" in out
    assert m["critic_init"] == "untrained (avf.pt was pre-trained with window 8, not 4)"
    assert m["dream_steps"] == 128 and run.controller().exists()
    kept = load_checkpoint(run.critic("avf"), "avf")
    assert kept["config"]["window"] == 4
    assert not torch.equal(kept["state_dict"]["score.weight"], other.state_dict()["score.weight"])

    same = _pretrained_avf(run, window=4)
    m = _train(run)
    assert capsys.readouterr().out == "" and m["critic_init"] == "pretrained"
    kept = load_checkpoint(run.critic("avf"), "avf")["state_dict"]
    assert all(torch.equal(v, kept[k]) for k, v in same.state_dict().items())


def test_the_avf_logs_the_scale_of_its_moving_targets():
    """The TD loss is measured against targets that bootstrap from the AVF: the targets' mean
    and variance over the real steps, by hand (the padding outside the mask left out)."""
    from vmavc.train.avf import target_moments

    y = torch.tensor([[1.0, 3.0, 100.0], [5.0, 7.0, -50.0]])
    mask = torch.tensor([[1, 1, 0], [1, 1, 0]], dtype=torch.bool)
    mean, var = target_moments(y, mask)
    assert mean == pytest.approx(4.0) and var == pytest.approx((9 + 1 + 1 + 9) / 4)
    assert target_moments(torch.zeros(2, 3), torch.zeros(2, 3, dtype=torch.bool)) == (0.0, 0.0)


def test_the_avf_line_says_which_a_rising_loss_is_and_when_the_fit_is_still_worse_than_a_constant():
    from vmavc.pipeline import avf_fit_verdict

    # Acrobot seed 41's first round: the loss rose with the targets, the share explained rose but stays below 0
    line = avf_fit_verdict([22.157, 23.357], [-23.22, -15.08], [-4.58, -7.10])
    assert "22.157 -> 23.357 over 2 epochs (" in line and "the fit improved" in line and "still below 0" in line
    assert "--avf.min-steps" in line
    assert "over 2 epochs, 14 gradient steps (" in avf_fit_verdict([22.157, 23.357], [-23.22, -15.08], [-4.58, -7.10], 14)
    assert "a worse fit" in avf_fit_verdict([1.0, 2.0], [0.5, 0.2], [0.0, -1.0])
    plain = avf_fit_verdict([2.0, 1.0], [0.1, 0.6], [0.0, 0.0])  # a falling loss, a positive share: nothing to say
    assert "improved" not in plain and "worse" not in plain and "below 0" not in plain


def test_the_dreams_ending_chances_against_what_happened_by_hand():
    """Three episodes of the penetration mission: shot down at its 2nd step, a success, and one
    cut by the time limit (no ending); the chances of each step's failure / other ending."""
    from vmavc.agents.evaluate import ending_calibration
    from vmavc.envs.registry import get_spec

    c = ending_calibration(get_spec("penetration"), fail=[[0.1, 0.5], [0.0, 0.2], [0.3]],
                           other=[[0.0, 0.0], [0.5, 0.0], [0.0]], outcomes=["shot_down", "success", None],
                           truncated=[False, False, True], chance={"failure_hazard": 4.0})
    assert c["decisions"] == 5 and c["failures"] == 1 and c["sum_p_failure"] == pytest.approx(1.1)
    assert c["p_failure_over_failures"] == pytest.approx(1.1)
    # the failure step of the failed episode is the event: (0.1)^2 + (0.5 - 1)^2 + 0 + 0.2^2 + 0.3^2 over 5
    assert c["brier"] == pytest.approx((0.01 + 0.25 + 0.04 + 0.09) / 5)
    # each episode's chance of that ending first along its route: 0.1 + 0.9 x 0.5; 0.5 x 0.2; 0.3
    assert c["predicted_failure_rate"] == pytest.approx((0.55 + 0.1 + 0.3) / 3)
    assert c["predicted_success_rate"] == pytest.approx(0.5 / 3)
    assert c["success_rate"] == pytest.approx(1 / 3) and c["failure_rate"] == pytest.approx(1 / 3)
    # at the step each ending happened: the success at its 2nd step had 0.0 of another ending there,
    # the failure at its 2nd step 0.5 of a failure; the cut episode has no ending
    assert c["chance_at_success"] == 0.0 and c["chance_at_failure"] == pytest.approx(0.5)
    none = ending_calibration(get_spec("penetration"), [[0.0]], [[0.0]], ["success"], [False], {})
    assert none["failures"] == 0 and none["p_failure_over_failures"] is None
    assert none["chance_at_failure"] is None and none["chance_at_success"] == 0.0


def test_the_avf_floor_of_gradient_steps_by_hand():
    """15,000 Acrobot steps tile into 442 windows: 7 batches of 64 a pass, 70 steps in 10 passes;
    a floor of 1,000 steps asks for ceil(1000 / 7) = 143 passes; a cap of 3 batches a pass, 334."""
    from vmavc.config import AVFConfig
    from vmavc.errors import VmavcError
    from vmavc.train.avf import planned_epochs

    assert planned_epochs(AVFConfig(), 442) == (10, 7)
    assert planned_epochs(AVFConfig(min_steps=1000), 442) == (143, 7)
    assert planned_epochs(AVFConfig(min_steps=50), 442) == (10, 7)  # the epochs already give 70
    assert planned_epochs(AVFConfig(min_steps=1000, max_batches_per_epoch=3), 442) == (334, 3)
    with pytest.raises(VmavcError, match="no training windows"):
        planned_epochs(AVFConfig(min_steps=10), 0)


def test_the_avf_pretraining_takes_the_floor_of_steps_and_a_run_without_it_stays_complete(smoke_run, tmp_path):
    import shutil

    from vmavc.config import AVFConfig
    from vmavc.train.avf import avf_complete, pretrain_avf

    root = tmp_path / "run"
    shutil.copytree(smoke_run, root)
    run = Run.of(root, "cartpole")
    kw = dict(gamma=0.99, seed=0, progress=False, tensorboard=False, threads=1, device="cpu")
    plain = AVFConfig(epochs=1, batch_size=2, max_batches_per_epoch=3)
    m = pretrain_avf(run.episodes, run.latents, run.ckpt, plain, **kw)
    assert m["steps"] == 3 and len(m["losses"]) == 1
    # what a run made before the floor existed saved: these keys, no min_steps; it stays complete
    saved = load_checkpoint(run.avf, "avf")["train_state"]["avf_config"]
    assert set(saved) == {"window", "n_step", "epochs", "batch_size", "lr", "max_batches_per_epoch", "gamma"}
    assert avf_complete(run.ckpt, plain, 0.99)
    floored = AVFConfig(epochs=1, batch_size=2, max_batches_per_epoch=3, min_steps=7)
    assert not avf_complete(run.ckpt, floored, 0.99)  # another pre-training
    m = pretrain_avf(run.episodes, run.latents, run.ckpt, floored, **kw)
    assert m["steps"] == 9 and len(m["losses"]) == 3 == len(m["explained"])  # ceil(7 / 3) passes of 3
    assert avf_complete(run.ckpt, floored, 0.99) and not avf_complete(run.ckpt, plain, 0.99)


def test_nstep_targets_by_hand():
    """gamma 0.5. A termination ends the sum (no bootstrap), a padded step stops it, and a sum
    that runs past the window's last step bootstraps from the value after it."""
    from vmavc.train.avf import nstep_targets

    r = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    v = torch.tensor([[10.0, 20.0, 30.0, 40.0, 50.0]])
    done, mask = torch.tensor([[0.0, 1.0, 0.0, 0.0]]), torch.tensor([[True, True, True, False]])
    # t=0: 1 + 0.5 * 2, ends at the termination; t=1: 2, ends; t=2: 3 + 0.5 * V(3) (step 3 is padding); t=3: padding
    assert nstep_targets(r, done, mask, v, 0.5, 2).tolist() == [[2.0, 2.0, 23.0, 0.0]]
    free, full = torch.zeros(1, 4), torch.ones(1, 4, dtype=torch.bool)
    # n=3: t=0: 1 + 1 + 0.75 + 0.125 * V(3); t=1: 2 + 1.5 + 1 + 0.125 * V(4); t=2: 3 + 2 + 0.25 * V(4); t=3: 4 + 0.5 * V(4)
    assert nstep_targets(r, free, full, v, 0.5, 3).tolist() == [[7.75, 10.75, 17.5, 29.0]]


def _nstep_targets_per_start(rewards, done, mask, values, gamma, n):
    """The n-step targets one start at a time (the loop the vectorised version replaced)."""
    b, L = rewards.shape
    y = torch.zeros_like(rewards)
    maskf, donef = mask.float(), done.float()
    for t in range(L):
        acc, disc = torch.zeros(b), torch.ones(b)
        alive, m = maskf[:, t].clone(), torch.zeros(b, dtype=torch.long)
        for j in range(t, min(t + n, L)):
            valid = maskf[:, j] * (alive > 0).float()
            acc = acc + valid * disc * rewards[:, j]
            disc = torch.where(valid > 0, disc * gamma, disc)
            m = m + valid.long()
            alive = torch.where(valid > 0, alive * (1.0 - donef[:, j]), alive)
        y[:, t] = acc + alive * disc * values.gather(1, (t + m).clamp(max=L)[:, None]).squeeze(1)
    return y


@pytest.mark.parametrize("n", [1, 5, 40])
def test_nstep_targets_equal_the_per_start_sums_to_the_bit(n):
    from vmavc.train.avf import nstep_targets

    g = torch.Generator().manual_seed(n)
    b, L = 16, 32
    r, v = torch.randn(b, L, generator=g), torch.randn(b, L + 1, generator=g) * 10
    done = (torch.rand(b, L, generator=g) < 0.05).float()
    lengths = torch.randint(1, L + 1, (b,), generator=g)
    mask = torch.arange(L)[None, :] < lengths[:, None]
    assert torch.equal(nstep_targets(r, done, mask, v, 0.99, n), _nstep_targets_per_start(r, done, mask, v, 0.99, n))
