"""M's done heads as an ensemble: K heads on the shared LSTM, the extra ones trained on
bootstrapped sequences; their disagreement (zero on identical heads, larger off the data) and
the dream's pessimistic failure chance (never below any head's with ``max``)."""

from __future__ import annotations

import json
import math

import pytest
import torch
from conftest import SMOKE, one_error_line, run_script

from vmavc import VmavcError
from vmavc.config import resolve
from vmavc.models.mdnrnn import MDNRNN, MDNOutput, bootstrap_weights, member_loss


def test_one_done_head_draws_the_weights_it_always_drew():
    torch.manual_seed(0)
    one = MDNRNN(8, 2, 16)
    torch.manual_seed(0)
    three = MDNRNN(8, 2, 16, done_members=3)
    shared = one.state_dict()
    assert all(torch.equal(shared[k], three.state_dict()[k]) for k in shared)  # the extra heads come last
    assert "done_members" not in one.config and three.config["done_members"] == 3
    out, _ = three(torch.randn(2, 5, 8), torch.randint(0, 2, (2, 5)))
    assert out.done_members.shape == (2, 5, 3) and torch.equal(out.done_members[..., 0], out.done_logit)


def test_identical_heads_do_not_disagree_and_max_is_their_chance():
    m = MDNRNN(8, 2, 16, done_members=4)
    row = m.k + 2 * m.k * m.z_dim  # the combined head's done row
    with torch.no_grad():
        for head in m.members:
            head.weight.copy_(m.head.weight[row : row + 1])
            head.bias.copy_(m.head.bias[row : row + 1])
    out, _ = m(torch.randn(3, 6, 8), torch.randint(0, 2, (3, 6)))
    assert torch.allclose(out.disagreement(), torch.zeros(3, 6), atol=1e-7)
    assert torch.allclose(out.done_prob(pessimism="max"), torch.sigmoid(out.done_logit))
    assert torch.allclose(out.done_prob(pessimism="mean_std", pessimism_k=2.0), torch.sigmoid(out.done_logit), atol=1e-6)


def test_the_pessimistic_failure_chance_is_never_below_any_heads():
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(500, 5, generator=g) * 3
    terminal = torch.randn(500, generator=g)  # below zero: a failure ending
    out = MDNOutput(torch.zeros(500, 1), None, None, logits[:, 0], torch.zeros(500), torch.zeros(500, 4), terminal,
                    done_members=logits)
    q, fail = torch.sigmoid(logits), terminal < 0
    p = out.done_prob(pessimism="max")
    assert (p[fail][:, None] >= q[fail]).all() and torch.allclose(p[fail], q[fail].amax(-1))
    assert torch.allclose(p[~fail], q[~fail, 0])  # another ending: the first head's chance
    ms = out.done_prob(pessimism="mean_std", pessimism_k=1.0)
    assert (ms[fail] >= q[fail].mean(-1)).all() and (ms[fail] >= q[fail, 0]).all()
    # the failure hazard on top, as in the dream: 1 - (1 - p)^k on failures
    assert torch.allclose(out.done_prob(4.0, "max")[fail], 1 - (1 - q[fail].amax(-1)) ** 4)
    with pytest.raises(ValueError, match="several done heads"):
        MDNOutput(torch.zeros(2, 1), None, None, torch.zeros(2), None, torch.zeros(2, 4)).done_prob(pessimism="max")


def test_the_evaluations_chance_reads_the_configs_pessimism():
    """The calibration along the real episodes calls ``done_prob(**dream_chance(cfg))``: the
    saved config's keywords must be done_prob's (a run with pessimism on once failed there).
    Two heads at 0.2 and 0.6 on a failure step: max 0.6; mean_std at k 0.5: 0.4 + 0.5 x 0.2 = 0.5;
    with the penetration mission's failure hazard of 4 on top: 1 - (1 - p)^4."""
    from vmavc.config import dream_chance, to_dict

    logit = lambda p: math.log(p / (1 - p))  # noqa: E731
    out = MDNOutput(torch.zeros(1, 1), None, None, torch.tensor([logit(0.2)]), torch.zeros(1), torch.zeros(1, 4),
                    torch.tensor([-1.0]), done_members=torch.tensor([[logit(0.2), logit(0.6)]]))
    for pess, k, p in (("max", 1.0, 0.6), ("mean_std", 0.5, 0.5)):
        cfg = resolve("penetration", "smoke", {"mdn": {"done_members": 2}, "dream": {"pessimism": pess, "pessimism_k": k}})
        chance = dream_chance(cfg)
        assert chance == dream_chance(to_dict(cfg))  # the saved config's form says the same
        assert chance["failure_hazard"] == 4.0
        assert float(out.done_prob(**chance)[0]) == pytest.approx(1 - (1 - p) ** 4)


def test_bootstrapped_heads_agree_on_the_data_and_part_off_it():
    """Heads that read [h, z_{t+1}], trained on inputs that vary along the first feature alone
    (done where it is positive), each on its own bootstrap; at the same first feature, inputs
    that also vary along the others (never seen) make them disagree several times as much."""
    torch.manual_seed(0)
    m = MDNRNN(4, 2, 8, heads_see_next=True, done_members=6)
    g = torch.Generator().manual_seed(1)

    def inputs(spread: float):
        x = torch.randn(64, 16, 12, generator=g) * spread
        x[..., 0] = torch.rand(64, 16, generator=g) * 2 - 1
        return x[..., :8], x[..., 8:]

    def heads(h, z):
        return m.scalars(MDNOutput(torch.zeros(*h.shape[:2], 1), None, None, None, None, h), z)

    h, z = inputs(0.01)
    done, mask = (h[..., 0] > 0).float(), torch.ones(64, 16, dtype=torch.bool)
    opt = torch.optim.Adam(list(m.scalar_head.parameters()) + list(m.members.parameters()), lr=0.03)
    for step in range(300):
        out = heads(h, z)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(out.done_logit, done) + member_loss(
            out.done_members[..., 1:], done, mask, bootstrap_weights(64, 5, [0, step]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        near_h, near_z = inputs(0.01)
        far_h, far_z = inputs(2.0)
        for x in (near_h, far_h):
            x[..., 0] = -0.3  # the same side of the boundary, not at it
        near, far = heads(near_h, near_z).disagreement().mean(), heads(far_h, far_z).disagreement().mean()
    assert float(far) > 3 * float(near)


def test_bootstrap_weights_are_poisson_and_their_own():
    w = bootstrap_weights(4000, 3, [7, 0, 0])
    assert w.shape == (4000, 3) and abs(float(w.mean()) - 1.0) < 0.05 and float((w == 0).float().mean()) > 0.3
    assert torch.equal(w, bootstrap_weights(4000, 3, [7, 0, 0])) and not torch.equal(w, bootstrap_weights(4000, 3, [7, 0, 1]))


def test_pessimism_needs_several_done_heads():
    with pytest.raises(VmavcError, match="needs --mdn.done-members 2 or more"):
        resolve("cartpole", "smoke", {"dream": {"pessimism": "max"}})
    from vmavc.envs.dream import DreamVecEnv

    with pytest.raises(VmavcError, match="this MDN-RNN has one"):
        DreamVecEnv(model=MDNRNN(4, 2, 8), pessimism="max")


def test_a_pipeline_with_bootstrapped_done_heads_and_a_pessimistic_dream(tmp_path):
    """The penetration mission (an env with a failure outcome: its evaluation reports the dream's
    calibration along the real episodes, read with the same pessimism) on smoke settings."""
    res = run_script("run_pipeline.py", "--env", "penetration", "--root", tmp_path, *SMOKE, "--rounds.rounds", "0",
                     "--mdn.done-members", "3", "--dream.pessimism", "mean_std", "--dream.pessimism-k", "2", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck = tmp_path / "checkpoints" / "penetration"
    m = torch.load(ck / "mdnrnn.pt", weights_only=False)
    assert m["config"]["done_members"] == 3 and m["metrics"]["done_disagreement"] >= 0
    c = torch.load(ck / "controller.pt", weights_only=False)
    assert c["train_state"]["identity"]["dream"]["pessimism"] == "mean_std"  # the dream it was trained in says so
    ev = json.loads((ck / "eval.json").read_text())
    cal = ev["calibration"]
    assert cal["failures"] == sum(o != "success" for o in ev["outcomes"])  # every other ending a failure
    assert 0 <= cal["brier"] <= 1 and cal["sum_p_failure"] >= 0
    # the pessimism (mean + 2 std, never below member 0's) and the hazard over member 0's own chances
    assert cal["pessimism"] == "mean_std" and cal["done_head"]["sum_p_failure"] <= cal["sum_p_failure"]
    bad = run_script("run_pipeline.py", "--root", tmp_path / "b", *SMOKE, "--dream.pessimism", "max")
    assert "needs --mdn.done-members 2 or more" in one_error_line(bad)
