"""Evolution strategies in the dream: PGPE's gradient with its baselines by hand, the batched
population against the controller it stands for, and CMA-ES / PGPE learning a hand-built dream."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from test_dream import MAX_STEPS, Z, action_done_mdn, done_index, save_mdn

from vmavc import VmavcError
from vmavc.config import DreamConfig, resolve
from vmavc.envs.dream import DreamVecEnv
from vmavc.lab.config import ESConfig, LabConfig
from vmavc.lab.es import Population, dream_returns, gradient_variance, train_es
from vmavc.lab.pgpe import baseline, gradient
from vmavc.models.controller import Controller


# ---------------------------------------------------------------------------- PGPE by hand
def _case():
    # sigma 0.5; samples eps = 0.5 and -0.25 (one dimension); returns 2 and 1.
    # scores: mu: eps / sigma^2 = 2, -1; sigma: (eps^2 - sigma^2) / sigma^3 = 0, -1.5
    return torch.tensor([[0.5], [-0.25]]), torch.tensor([0.5]), torch.tensor([2.0, 1.0])


def test_pgpe_gradient_without_baseline_by_hand():
    eps, sigma, R = _case()
    g_mu, g_sigma = gradient(eps, sigma, R, "none")
    assert g_mu.tolist() == pytest.approx([(2 * 2 + -1 * 1) / 2])  # 1.5
    assert g_sigma.tolist() == pytest.approx([(0 * 2 + -1.5 * 1) / 2])  # -0.75


def test_pgpe_vector_baseline_by_hand():
    eps, sigma, R = _case()
    # c_mu = (4*2 + 1*1) / (4 + 1) = 1.8; c_sigma = (0*2 + 2.25*1) / 2.25 = 1
    s = torch.tensor([[2.0, 0.0], [-1.0, -1.5]])
    assert baseline(s, R, "vector").tolist() == pytest.approx([1.8, 1.0])
    g_mu, g_sigma = gradient(eps, sigma, R, "vector")
    assert g_mu.tolist() == pytest.approx([(2 * (2 - 1.8) + -1 * (1 - 1.8)) / 2])  # 0.6
    assert g_sigma.tolist() == pytest.approx([0.0], abs=1e-7)


def test_pgpe_scalar_baseline_by_hand():
    eps, sigma, R = _case()
    # ||s_n||^2 = 4 and 1 + 2.25; b = (4*2 + 3.25*1) / 7.25
    b = 11.25 / 7.25
    g_mu, g_sigma = gradient(eps, sigma, R, "scalar")
    assert g_mu.tolist() == pytest.approx([(2 * (2 - b) + -1 * (1 - b)) / 2])
    assert g_sigma.tolist() == pytest.approx([-1.5 * (1 - b) / 2])


def test_pgpe_symmetric_by_hand():
    # two pairs, one dimension, sigma 0.5: eps 0.25 (R+ 3, R- 1) and 0.5 (R+ 0, R- 2)
    eps, sigma = torch.tensor([[0.25], [0.5]]), torch.tensor([0.5])
    R = torch.tensor([[3.0, 1.0], [0.0, 2.0]])
    g_mu, g_sigma = gradient(eps, sigma, R, "none", symmetric=True)
    # mu: eps / sigma^2 (R+ - R-) / 2 = 1 * 1 and 2 * -1 -> mean -0.5
    assert g_mu.tolist() == pytest.approx([-0.5])
    # sigma scores -1.5 and 0, pair means 2 and 1 -> mean (-3 + 0) / 2
    assert g_sigma.tolist() == pytest.approx([-1.5])
    # the vector baseline over the sigma scores: c = (2.25 * 2) / 2.25 = 2 -> the first pair's term vanishes
    _, g_sigma = gradient(eps, sigma, R, "vector", symmetric=True)
    assert g_sigma.tolist() == pytest.approx([0.0], abs=1e-7)


def test_vector_baseline_minimises_each_dimensions_second_moment():
    g = torch.Generator().manual_seed(0)
    s, R = torch.randn(50, 3, generator=g), torch.randn(50, generator=g) * 3 + 1
    c = baseline(s, R, "vector")
    moment = lambda c: ((s * (R[:, None] - c[None, :])) ** 2).mean(0)  # noqa: E731
    for j in range(3):
        for delta in (-0.1, 0.1):
            moved = c.clone()
            moved[j] += delta
            assert moment(moved)[j] > moment(c)[j]
    # and summed over dimensions it is at most the scalar baseline's
    assert moment(c).sum() <= moment(baseline(s, R, "scalar")).sum()


def test_pgpe_bad_input():
    eps, sigma, R = _case()
    with pytest.raises(VmavcError, match="unknown PGPE baseline"):
        gradient(eps, sigma, R, "median")
    with pytest.raises(VmavcError, match="one return per sample"):
        gradient(eps, sigma, R[:1], "none")
    with pytest.raises(VmavcError, match="symmetric PGPE needs returns of shape"):
        gradient(eps, sigma, R, "none", symmetric=True)


# ---------------------------------------------------------------------------- the population
@pytest.mark.parametrize("width", [0, 5])
def test_population_rows_act_as_their_controllers(width):
    torch.manual_seed(0)
    pop = Population(z_dim=3, hidden=4, n_actions=2, width=width)
    ctrls = [Controller(3, 4, 2, width) for _ in range(3)]
    for c in ctrls:
        for p in c.parameters():
            torch.nn.init.normal_(p)
    theta = torch.stack([torch.nn.utils.parameters_to_vector(c.parameters()) for c in ctrls]).detach()
    z, h = torch.randn(3, 6, 3), torch.randn(3, 6, 4)
    out = pop.logits(theta, z, h)
    for i, c in enumerate(ctrls):
        torch.testing.assert_close(out[i], c(z[i], h[i]).detach())
        torch.testing.assert_close(pop.controller(theta[i])(z[i], h[i]), c(z[i], h[i]).detach())


def _unsafe_zero_dream(tmp_path: Path) -> Path:
    """action_done_mdn with the roles swapped: action 0 (the zero controller's greedy choice)
    ends the episode, action 1 is safe."""
    m = action_done_mdn()
    with torch.no_grad():
        m.head.weight[done_index(m), 0] = -10.0
    return save_mdn(tmp_path / "ck", m)


def test_dream_returns_score_each_candidate_on_its_own_rows(tmp_path):
    d = _unsafe_zero_dream(tmp_path)
    mdn = DreamVecEnv(d, num_envs=1).model
    pop = Population(mdn.z_dim, mdn.hidden, mdn.n_actions)
    safe = torch.zeros(pop.dim)
    safe[-1] = 1.0  # bias of action 1: always the safe action
    env = DreamVecEnv(model=mdn, num_envs=2 * 16, as_tensors=True, seed=0)
    R, steps = dream_returns(env, pop, torch.stack([torch.zeros(pop.dim), safe]), seed=0)
    assert R.shape == (2, 16)
    assert (R[1] == MAX_STEPS).all()  # never ends before the step limit
    assert R[0].mean() < 4  # action 0 ends the episode within a few steps
    assert steps == int(R.sum())  # CartPole's constant +1: one step, one point
    with pytest.raises(VmavcError, match="do not split evenly"):
        dream_returns(env, pop, torch.zeros(3, pop.dim), seed=0)


# ---------------------------------------------------------------------------- learning
def _es(**kw) -> ESConfig:
    return dataclasses.replace(ESConfig(popsize=16, rollouts=2, generations=12, eval_every=4, eval_rollouts=32), **kw)


@pytest.mark.parametrize("method,kw", [("cma", {}), ("cma", {"cma_diagonal": True}), ("pgpe", {"lr_mu": 0.2}),
                                       ("pgpe", {"lr_mu": 0.2, "pgpe_sampling": "plain", "pgpe_baseline": "scalar"})])
def test_es_learns_the_safe_action_in_the_dream(tmp_path, method, kw):
    from vmavc.checkpoint import load_checkpoint

    d = _unsafe_zero_dream(tmp_path)
    es = _es(**kw)
    m = train_es(d, method, es, DreamConfig(), seed=0, progress=False, tensorboard=False, threads=1, device="cpu")
    assert m["skipped"] is False and m["method"] == method
    assert m["dream_return"] > MAX_STEPS - 1  # the kept centre survives to the step limit
    ck = load_checkpoint(d / f"controller_{method}.pt", "controller")
    assert ck["dataset"]["mdnrnn_sha256"]  # an ordinary controller of this M: the Agent flies it
    ctrl = Controller.load(d / f"controller_{method}.pt")
    env = DreamVecEnv(d, num_envs=64, as_tensors=True, seed=9)
    obs, _ = env.reset(seed=9)
    assert (ctrl.act(obs[:, :Z], obs[:, Z:]) == 1).all()
    assert len(m["curve"]) == es.generations and "centre_return" in m["curve"][3]
    again = train_es(d, method, es, DreamConfig(), seed=0, progress=False, tensorboard=False, threads=1, device="cpu")
    assert again["skipped"] is True  # complete for this M, settings and seed
    other = train_es(d, method, es, DreamConfig(), seed=1, progress=False, tensorboard=False, threads=1, device="cpu")
    assert other["skipped"] is False


def test_cma_diagonal_reaches_pycma_and_is_a_run_of_its_own(tmp_path, monkeypatch):
    import cma

    from vmavc.lab.es import es_identity

    d, seen, real = _unsafe_zero_dream(tmp_path), [], cma.CMAEvolutionStrategy

    def recording(x0, sigma0, opts):
        seen.append(opts["CMA_diagonal"])
        return real(x0, sigma0, opts)

    monkeypatch.setattr(cma, "CMAEvolutionStrategy", recording)
    kw = dict(seed=0, progress=False, tensorboard=False, threads=1, device="cpu")
    assert train_es(d, "cma", _es(generations=2), DreamConfig(), **kw)["skipped"] is False
    assert train_es(d, "cma", _es(generations=2, cma_diagonal=True), DreamConfig(), **kw)["skipped"] is False
    assert seen == [False, True]  # the full covariance's run is not taken for the diagonal one's
    # PGPE has no covariance: the option leaves its runs alone
    assert es_identity("pgpe", _es(cma_diagonal=True), DreamConfig(), 0) == es_identity("pgpe", _es(), DreamConfig(), 0)
    assert "cma_diagonal" not in es_identity("cma", _es(), DreamConfig(), 0)["es"]  # runs from before the option


def test_es_stops_at_the_generation_that_reaches_its_dream_step_budget(tmp_path):
    from vmavc.lab.es import es_identity

    d = _unsafe_zero_dream(tmp_path)
    kw = dict(seed=0, progress=False, tensorboard=False, threads=1, device="cpu")
    full = train_es(d, "pgpe", _es(lr_mu=0.2), DreamConfig(), out="full.pt", **kw)
    budget = full["curve"][5]["dream_steps"]  # what the same search had spent after 6 generations
    cut = train_es(d, "pgpe", _es(lr_mu=0.2, dream_steps=budget), DreamConfig(), out=d / "cut.pt", **kw)
    assert cut["generations"] == len(cut["curve"]) == 6 < full["generations"] == 12
    assert [r["mean_fitness"] for r in cut["curve"]] == [r["mean_fitness"] for r in full["curve"][:6]]
    assert "centre_return" in cut["curve"][-1]  # the last generation's centre is scored, as at the end
    assert "dream_steps" not in es_identity("pgpe", _es(), DreamConfig(), 0)["es"]  # runs from before the option
    assert es_identity("cma", _es(dream_steps=5), DreamConfig(), 0) != es_identity("cma", _es(), DreamConfig(), 0)


def test_gradient_variance_reports_every_baseline(tmp_path):
    d = _unsafe_zero_dream(tmp_path)
    mdn = DreamVecEnv(d, num_envs=1).model
    D = Population(mdn.z_dim, mdn.hidden, mdn.n_actions).dim
    v = gradient_variance(d, torch.zeros(D), torch.full((D,), 0.5), DreamConfig(), samples=16, rollouts=2, repeats=6)
    assert v["dimensions"] == 2 * D
    tot = v["variance_total"]
    assert set(tot) == {"none", "scalar", "vector"} and all(x > 0 for x in tot.values())
    assert tot["vector"] < tot["none"] and tot["scalar"] < tot["none"]  # returns 1..20, all positive: b = 0 is poor
    with pytest.raises(VmavcError, match="controller's"):
        gradient_variance(d, torch.zeros(3), torch.ones(3), DreamConfig())


def test_es_config_checks():
    with pytest.raises(VmavcError, match="popsize must be even"):
        resolve("cartpole", overrides={"es": {"popsize": 15}}, cls=LabConfig)
    resolve("cartpole", overrides={"es": {"popsize": 15, "pgpe_sampling": "plain"}}, cls=LabConfig)
    with pytest.raises(VmavcError, match="es.sigma0 must be in"):
        resolve("cartpole", overrides={"es": {"sigma0": 0.0}}, cls=LabConfig)
    with pytest.raises(VmavcError, match=r"popsize x --es.rollouts is 2097152"):
        resolve("cartpole", overrides={"es": {"popsize": 2048, "rollouts": 1024}}, cls=LabConfig)
    with pytest.raises(VmavcError, match="unknown setting 'es'"):  # the core's config has no es section
        resolve("cartpole", overrides={"es": {"popsize": 16}})
    with pytest.raises(VmavcError, match="unknown evolution strategy"):
        train_es(Path("."), "nes", ESConfig(), DreamConfig())
