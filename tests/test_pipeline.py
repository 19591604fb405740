"""The whole pipeline on tiny settings: every stage, eval.json against an independent replay,
the videos, rounds, the final ensemble, the experiment runner, and a rerun that skips
finished work."""

import hashlib
import json
import os
import shutil

import gymnasium as gym
import h5py
import imageio.v3 as iio
import numpy as np
import pytest
import torch
from conftest import SMOKE, one_error_line, run_inproc, run_script

from vmavc.data import EpisodeStore

EVAL_KEYS = {"env", "episodes", "mean_return", "std_return", "returns", "real_env_steps", "seed", "checkpoints",
             "dream_mean_return", "reset_seeds"}


@pytest.fixture
def smoke_root(smoke_run):
    return smoke_run


def _replay_greedy(ck, env: str, seed: int, episodes: int) -> list[tuple[float, int]]:
    """The agent flown one episode at a time by a loop written here (Algorithm 4 as the paper
    writes it): (return, length) per evaluation episode."""
    from vmavc.agents.agent import Agent
    from vmavc.envs import make_pixel_env
    from vmavc.seeding import episode_seed

    agent = Agent(ck, batch=1)
    e = make_pixel_env(env, agent.obs_preset)
    out = []
    for i in range(episodes):
        obs, _ = e.reset(seed=episode_seed(seed, i))
        agent.reset()
        total, n, done = 0.0, 0, False
        while not done:
            z, _ = agent.vae.encode(obs[None])
            a = agent.controller.act(z, agent.state[0])
            obs, r, term, trunc, _ = e.step(int(a[0]))
            _, agent.state = agent.mdn.step(z, a, agent.state)
            total, n, done = total + r, n + 1, term or trunc
        out.append((total, n))
    return out


def test_smoke_pipeline_end_to_end_and_rerun(smoke_root):
    ck = smoke_root / "checkpoints" / "cartpole"
    report = json.loads((ck / "eval.json").read_text())
    assert EVAL_KEYS <= set(report)
    assert report["env"] == "cartpole" and report["episodes"] == len(report["returns"]) == 3
    # CartPole acts on every step; the held-out (test) range by default: seed + 1,000,000
    assert report["action_repeat"] == 1 and report["seed"] == 1_000_000
    assert report["split"] == {"name": "test", "validation": "episode_seed(1000, i)", "test": "episode_seed(1000000, i)"}
    with h5py.File(smoke_root / "data" / "cartpole" / "episodes.h5") as f:
        # CartPole pays +1 a step: the real steps behind the model are the sum of the stored rewards
        assert report["real_env_steps"] == int(round(f["rewards"][:].sum())) == len(f["actions"])
    for name in ("vae.pt", "mdnrnn.pt", "controller.pt"):
        assert name in report["checkpoints"] and (ck / name).exists()
    # the evaluation's returns and lengths are those of the agent flown alone, episode by episode
    replay = _replay_greedy(ck, "cartpole", 1_000_000, 3)
    assert [(r, n) for r, n in zip(report["returns"], report["lengths"])] == replay
    assert report["returns"] == [float(n) for _, n in replay]
    # the dream video and the evaluation video are real multi-frame GIFs
    for gif in ("dream_compare.gif", "eval_real.gif"):
        frames = iio.imread(ck / gif)
        assert frames.ndim == 4 and len(frames) > 2
    for png in ("dream_compare.png", "vae_recon.png", "attention.png"):
        assert (ck / png).stat().st_size > 1000
    saved = json.loads((ck / "config.json").read_text())
    assert saved["command"] == "pipeline" and saved["config"]["preset"] == "smoke"
    assert not [p.name for p in ck.iterdir() if ".tmp" in p.name]
    # a rerun finds every training stage complete and skips it
    again = run_script("run_pipeline.py", "--root", smoke_root, *SMOKE, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for msg in ("already trained", "is up to date", "controller: complete"):
        assert msg in again.stdout, again.stdout


def test_free_dream_visualizer(smoke_root, tmp_path):
    for policy in ("random", "controller"):
        gif = tmp_path / f"free_{policy}.gif"
        res = run_script("visualize_dream.py", "--root", smoke_root, "--preset", "smoke", "--mode", "free",
                         "--policy", policy, "--steps", "20", "--out", gif)
        assert res.returncode == 0, res.stderr[-2000:]
        assert 1 <= len(iio.imread(gif)) <= 21 and gif.with_suffix(".png").exists()
        assert str(gif.with_suffix(".png")) in res.stdout  # the filmstrip's path, printed
        strip = iio.imread(gif.with_suffix(".png"))  # the dream's row alone: shorter than compare's three rows
        assert strip.shape[0] < iio.imread(smoke_root / "checkpoints" / "cartpole" / "dream_compare.png").shape[0]
    assert "--policy" in one_error_line(run_script("visualize_dream.py", "--root", smoke_root, "--mode", "free",
                                                   "--policy", "greedy"))


def test_collect_with_trained_controller(smoke_root, tmp_path, monkeypatch):
    """The collector's policy hook: a trained agent (with 10% random actions) collects real
    episodes, recorded as such in the file."""
    ck = smoke_root / "checkpoints" / "cartpole"
    out = tmp_path / "more.h5"
    res = run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "3",
                     "--data.policy", f"controller:{ck}:0.1", "--out", out)
    assert res.returncode == 0, res.stderr[-2000:]
    with h5py.File(out) as f:
        assert json.loads(f.attrs["policies"]) == [f"controller:{ck}:0.1"]
        assert len(f["episodes/length"]) == 3
    (tmp_path / "empty").mkdir()
    missing = run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4", "--data.policy",
                         f"controller:{tmp_path / 'empty'}", "--out", tmp_path / "x.h5")
    assert "no checkpoint" in one_error_line(missing)
    assert not (tmp_path / "x.h5").exists()
    unshielded = run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4", "--data.policy",
                            f"shielded:{ck}:0.1", "--out", tmp_path / "x.h5")
    assert "evaluates without a shield" in one_error_line(unshielded)
    no_config = run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4", "--data.policy",
                           f"shielded:{tmp_path / 'empty'}", "--out", tmp_path / "x.h5")
    assert "config.json is missing" in one_error_line(no_config)
    (tmp_path / "empty" / "config.json").write_text('{"config": {"eval": {}}}')
    bad_config = run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4", "--data.policy",
                            f"shielded:{tmp_path / 'empty'}", "--out", tmp_path / "x.h5")
    assert "is not a saved run config" in one_error_line(bad_config)
    assert not (tmp_path / "x.h5").exists()
    # a trained agent by spec string is flown every time (its checkpoint may have changed), not kept
    from vmavc.agents import evaluate as ev

    flown, real_loop = [], ev.run_episodes
    def counted(envs, pol, seeds, **kw):
        flown.append(len(seeds))
        return real_loop(envs, pol, seeds, **kw)

    monkeypatch.setattr(ev, "run_episodes", counted)
    from vmavc.data.store import read_header

    obs = str(read_header(smoke_root / "data" / "cartpole" / "episodes.h5")["obs_preset"])
    first = [ev.evaluate_policy("cartpole", obs, f"controller:{ck}", 2, 0) for _ in range(2)]
    assert flown == [2, 2] and first[0] == first[1]


def test_controller_policy_memory_follows_the_action_taken(smoke_root):
    """controller:DIR:EPS: where the random action replaces the agent's, M's memory must advance
    with the action really taken (the executed one), not with the greedy one it replaced."""
    from vmavc.agents.agent import ControllerPolicy

    ck = smoke_root / "checkpoints" / "cartpole"
    pol = ControllerPolicy(ck, epsilon=1.0, n_actions=2)  # every action random
    pol.begin(0, seed=7)
    frame = np.full((1, 48, 80, 3), 255, np.uint8)
    taken = pol.act(frame, [{}])
    agent = pol.agent
    z, _ = agent.vae.encode(frame)
    h0 = agent.mdn.initial_state(1)
    _, want = agent.mdn.step(z, torch.as_tensor(taken), h0)
    _, other = agent.mdn.step(z, torch.as_tensor(1 - taken), h0)
    assert torch.allclose(agent.state[0], want[0]) and not torch.allclose(agent.state[0], other[0])


def test_iterative_rounds(tmp_path):
    """Rounds: the first collection is shortened, each round adds controller episodes, and
    M (then AVF, C) is retrained on the grown file; every round's evaluation is kept."""
    args = ("--root", tmp_path, *SMOKE, "--rounds.rounds", "1", "--rounds.episodes", "6")
    res = run_script("run_pipeline.py", *args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck, ep = tmp_path / "checkpoints" / "cartpole", tmp_path / "data" / "cartpole" / "episodes.h5"
    with h5py.File(ep) as f:
        assert len(f["episodes/length"]) == 24  # the smoke budget: 18 random + 6 by the controller
        assert json.loads(f.attrs["policies"]) == ["random", f"controller:{ck}:0.2"]
        assert list(f["episodes/policy"][:]) == [0] * 18 + [1] * 6
        steps, updated = int(f["episodes/length"][:].sum()), f.attrs["updated"]
    assert torch.load(ck / "mdnrnn.pt", weights_only=False)["dataset"]["updated"] == updated
    r0, r1 = (json.loads((ck / f"eval_round{r}.json").read_text()) for r in (0, 1))
    assert r0["real_env_steps"] < r1["real_env_steps"] == steps
    assert json.loads((ck / "eval.json").read_text()) == r1
    assert "pipeline rounds: 0: return" in res.stdout
    assert (ck / "mdnrnn_round0.pt").exists()  # the first model, kept before the round fine-tuned it
    # the first controller, kept: the round's controller went on from it
    first_c = torch.load(ck / "controller_round0.pt", weights_only=False)
    assert first_c["dataset"]["mdnrnn_sha256"] != torch.load(ck / "controller.pt", weights_only=False)["dataset"]["mdnrnn_sha256"]
    # tools/rounds.py: each kept controller flown with the M it was trained in, on the validation range
    out = run_inproc("rounds.py", "--root", tmp_path, *SMOKE, "--eval.episodes", "2", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    rep = json.loads((ck / "rounds_validation.json").read_text())
    assert [(r["round"], r["controller"], r["mdnrnn"]) for r in rep["rounds"]] == [
        ("0", "controller_round0.pt", "mdnrnn_round0.pt"), ("last", "controller.pt", "mdnrnn.pt")]
    assert rep["reset_seeds"] == "episode_seed(1000, i) for i in 0..1" and all(r["episodes"] == 2 for r in rep["rounds"])
    from conftest import _load_tool

    bare = tmp_path / "bare"
    shutil.copytree(ck, bare)
    (bare / "mdnrnn_round0.pt").unlink()
    with pytest.raises(Exception, match="no longer holds"):
        _load_tool("rounds").round_controllers(bare)
    # a rerun collects nothing and retrains nothing
    again = run_script("run_pipeline.py", *args, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for msg in ("already trained", "is up to date", "controller: complete", "(0 new"):
        assert msg in again.stdout, again.stdout
    with h5py.File(ep) as f:
        assert f.attrs["updated"] == updated
    # killed inside round 1 after M was fine-tuned, before C: the rerun trains C on from round 0's
    # controller (it no longer belongs to M, but the round's collection is complete and needs no agent)
    (ck / "controller_round0.pt").replace(ck / "controller.pt")
    (ck / "eval_round1.json").unlink()
    resumed = run_script("run_pipeline.py", *args, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert (ck / "controller_round0.pt").exists() and (ck / "eval_round1.json").exists()
    with h5py.File(ep) as f:
        assert f.attrs["updated"] == updated
    # killed in the first epoch of round 1's M fine-tuning: its fresh start had unlinked both M
    # files. The rerun fine-tunes round 0's model again (kept once, not overwritten) to the same weights
    m_before, m0_sha = torch.load(ck / "mdnrnn.pt", weights_only=False), _sha(ck / "mdnrnn_round0.pt")
    for name in ("mdnrnn.pt", "mdnrnn_last.pt", "eval_round1.json"):
        (ck / name).unlink()
    resumed = run_script("run_pipeline.py", *args, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert _sha(ck / "mdnrnn_round0.pt") == m0_sha
    m_after = torch.load(ck / "mdnrnn.pt", weights_only=False)
    assert m_after["dataset"]["updated"] == updated
    assert m_after["state_dict"].keys() == m_before["state_dict"].keys()
    assert all(torch.equal(m_after["state_dict"][k], m_before["state_dict"][k]) for k in m_before["state_dict"])


def test_a_rerun_killed_in_a_later_round_keeps_the_finished_rounds(tmp_path):
    """Killed in round 2 of 2 before its evaluation: the rerun goes on from round 2. Round 1
    finished (round 2's episodes lie in the file), so its controller is not trained again in
    round 2's world model and its kept evaluation is not overwritten."""
    args = ("--root", tmp_path, *SMOKE, "--rounds.rounds", "2", "--rounds.episodes", "3")
    res = run_script("run_pipeline.py", *args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck = tmp_path / "checkpoints" / "cartpole"
    r1 = json.loads((ck / "eval_round1.json").read_text())
    r1_bytes, c1 = (ck / "eval_round1.json").read_bytes(), _sha(ck / "controller_round1.pt")
    with EpisodeStore(tmp_path / "data" / "cartpole" / "episodes.h5") as store:
        assert r1["real_env_steps"] < store.n_env_steps  # the premise: round 2 collected after round 1's evaluation
    (ck / "eval_round2.json").unlink()
    resumed = run_script("run_pipeline.py", *args, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert (ck / "eval_round1.json").read_bytes() == r1_bytes and _sha(ck / "controller_round1.pt") == c1
    assert "pipeline: round 1/2 is complete (eval_round1.json)" in resumed.stdout, resumed.stdout
    assert "pipeline: round 2/2: 3 real episodes" in resumed.stdout, resumed.stdout
    assert json.loads((ck / "eval_round2.json").read_text()) == json.loads((ck / "eval.json").read_text())


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _rmsprop_steps(path) -> int:
    """Optimizer steps a V resume point has taken (RMSProp's per-parameter step count)."""
    state = torch.load(path, weights_only=False)["train_state"]["optimizer"]["state"]
    return int(next(iter(state.values()))["step"])


def test_rounds_fine_tune_v(tmp_path):
    """--vae.round-epochs: each round fine-tunes V on the grown file, going on from the previous
    round's weights and RMSProp state; the previous V is kept, M learns the new V's latents, a
    kill inside the fine-tuning resumes it, and tools/rounds.py flies each controller with its
    own V and M."""
    args = ("--root", tmp_path, *SMOKE, "--rounds.rounds", "1", "--rounds.episodes", "6", "--vae.round-epochs", "2")
    ck, ep = tmp_path / "checkpoints" / "cartpole", tmp_path / "data" / "cartpole" / "episodes.h5"
    # the smoke V trains 1 epoch of 4 batches; the 2nd V epoch reached is the round's first
    killed = run_script("run_pipeline.py", *args, timeout=300, env={**os.environ, "VMAVC_KILL_AT": "vae_last:2"})
    assert killed.returncode == -9, killed.stderr[-3000:]
    assert (ck / "vae_round0.pt").exists() and (ck / "vae_last_round0.pt").exists()
    assert not (ck / "eval_round1.json").exists()
    assert _rmsprop_steps(ck / "vae_last_round0.pt") == 4 and _rmsprop_steps(ck / "vae_last.pt") == 8
    res = run_script("run_pipeline.py", *args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "vae epoch 2/2" in res.stderr and "vae epoch 1/2" not in res.stderr  # resumed, not restarted
    assert _rmsprop_steps(ck / "vae_last.pt") == 12  # 4 + 2 x 4: the optimizer went on, it did not restart
    with h5py.File(ep) as f:
        updated = f.attrs["updated"]
    v, v0 = (torch.load(ck / n, weights_only=False) for n in ("vae.pt", "vae_round0.pt"))
    assert v["dataset"]["updated"] == updated != v0["dataset"]["updated"]
    assert _sha(ck / "vae.pt") != _sha(ck / "vae_round0.pt")
    m, m0 = (torch.load(ck / n, weights_only=False) for n in ("mdnrnn.pt", "mdnrnn_round0.pt"))
    assert m["dataset"]["vae_sha256"] == _sha(ck / "vae.pt")
    assert m0["dataset"]["vae_sha256"] == _sha(ck / "vae_round0.pt")
    with h5py.File(tmp_path / "data" / "cartpole" / "latents.h5") as f:
        assert f.attrs["vae_sha256"] == _sha(ck / "vae.pt")
    assert (ck / "probe_round0.json").exists() and (ck / "probe.json").exists()
    out = run_inproc("rounds.py", "--root", tmp_path, *SMOKE, "--eval.episodes", "2", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    rep = json.loads((ck / "rounds_validation.json").read_text())
    assert [(r["round"], r["controller"], r["mdnrnn"], r["vae"]) for r in rep["rounds"]] == [
        ("0", "controller_round0.pt", "mdnrnn_round0.pt", "vae_round0.pt"),
        ("last", "controller.pt", "mdnrnn.pt", "vae.pt")]
    # a rerun trains nothing: V stays the round's
    v_sha = _sha(ck / "vae.pt")
    again = run_script("run_pipeline.py", *args, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "vae: already trained for 2 epochs" in again.stdout, again.stdout
    assert _sha(ck / "vae.pt") == v_sha
    with h5py.File(ep) as f:
        assert f.attrs["updated"] == updated


def test_last_round_from_scratch(tmp_path):
    """--rounds.final-from-scratch: the last round's controller starts from random weights and
    trains ppo.total_steps dream steps in the last world model; without it the round goes on
    from the previous round's controller for ppo.round_steps."""
    base = ("--root", tmp_path, *SMOKE, "--rounds.rounds", "1", "--rounds.episodes", "6",
            "--ppo.total-steps", "1024", "--ppo.round-steps", "512")
    ck = tmp_path / "checkpoints" / "cartpole"
    res = run_script("run_pipeline.py", *base, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    chained = torch.load(ck / "controller.pt", weights_only=False)
    assert chained["train_state"]["init_sha256"] == hashlib.sha256((ck / "controller_round0.pt").read_bytes()).hexdigest()
    assert chained["metrics"]["dream_steps"] == 512
    res = run_script("run_pipeline.py", *base, "--rounds.final-from-scratch", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    scratch = torch.load(ck / "controller.pt", weights_only=False)
    assert scratch["train_state"]["init_sha256"] is None
    assert scratch["metrics"]["dream_steps"] == 1024
    assert scratch["dataset"]["mdnrnn_sha256"] == chained["dataset"]["mdnrnn_sha256"]  # the same last world model
    # tools/final_round.py replays that last round as the pipeline ran it: from random weights,
    # ppo.total_steps, the same PPO seed -> the same controller
    out = tmp_path / "replay"
    rep = run_script("final_round.py", "--root", tmp_path, "--env", "cartpole", *SMOKE, "--out", out,
                     "--ppo.total-steps", "1024", "--ppo.round-steps", "512", "--rounds.final-from-scratch",
                     "--episodes", "2", timeout=300, folder="tools")
    assert rep.returncode == 0, rep.stderr[-3000:]
    replayed = torch.load(out / "checkpoints" / "cartpole" / "controller.pt", weights_only=False)
    assert replayed["train_state"]["init_sha256"] is None and replayed["metrics"]["dream_steps"] == 1024
    assert all(torch.equal(v, scratch["state_dict"][k]) for k, v in replayed["state_dict"].items())


def test_final_round_replays_a_run_without_rounds(smoke_root, tmp_path):
    """tools/final_round.py on a run without rounds trains its only controller again from random
    weights for ppo.total_steps in the run's world model: the same PPO seed gives the same
    controller; another PPO seed another one; an ensemble dream has no previous round to start from."""
    ck = smoke_root / "checkpoints" / "cartpole"
    ran = torch.load(ck / "controller.pt", weights_only=False)
    out = tmp_path / "replay"
    rep = run_script("final_round.py", "--root", smoke_root, "--env", "cartpole", *SMOKE, "--out", out, "--episodes", "2",
                     timeout=300, folder="tools")
    assert rep.returncode == 0, rep.stderr[-3000:]
    replayed = torch.load(out / "checkpoints" / "cartpole" / "controller.pt", weights_only=False)
    assert replayed["train_state"]["init_sha256"] is None
    assert replayed["metrics"]["dream_steps"] == ran["metrics"]["dream_steps"]
    assert replayed["dataset"]["mdnrnn_sha256"] == ran["dataset"]["mdnrnn_sha256"]
    assert all(torch.equal(v, ran["state_dict"][k]) for k, v in replayed["state_dict"].items())
    assert json.loads((out / "checkpoints" / "cartpole" / "eval.json").read_text())["episodes"] == 2
    other = run_script("final_round.py", "--root", smoke_root, "--env", "cartpole", *SMOKE, "--out", tmp_path / "other",
                       "--ppo-seed", "7", "--episodes", "2", timeout=300, folder="tools")
    assert other.returncode == 0, other.stderr[-3000:]
    seven = torch.load(tmp_path / "other" / "checkpoints" / "cartpole" / "controller.pt", weights_only=False)
    assert not all(torch.equal(v, ran["state_dict"][k]) for k, v in seven["state_dict"].items())
    ens = run_script("final_round.py", "--root", smoke_root, "--env", "cartpole", *SMOKE, "--out", tmp_path / "ens",
                     "--members", "1", timeout=60, folder="tools")
    assert "holds no rounds" in one_error_line(ens)
    refit = run_script("refit_world_model.py", "--root", smoke_root, "--env", "cartpole", *SMOKE, "--out",
                       tmp_path / "refit", timeout=60, folder="tools")
    assert "holds no rounds" in one_error_line(refit)


def test_rounds_within_a_step_budget(tmp_path):
    """A budget in steps with rounds: random episodes up to what the rounds leave, then the
    rounds' controller episodes; the file never holds more than --data.steps steps, and a rerun
    finds the first collection complete and collects nothing."""
    budget = 1300  # (1 round x 2 episodes + 1) x 200 kept back: the first collection stops at >= 700
    args = ("--root", tmp_path, *SMOKE, "--data.episodes", "None", "--data.steps", str(budget),
            "--rounds.rounds", "1", "--rounds.episodes", "2")
    res = run_script("run_pipeline.py", *args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck, ep = tmp_path / "checkpoints" / "cartpole", tmp_path / "data" / "cartpole" / "episodes.h5"
    with h5py.File(ep) as f:
        lengths, policy, updated = f["episodes/length"][:], list(f["episodes/policy"][:]), f.attrs["updated"]
    n_random = len(lengths) - 2
    assert policy == [0] * n_random + [1, 1]
    assert lengths[: n_random - 1].sum() < 700 <= lengths[:n_random].sum()
    assert lengths.sum() <= budget
    assert json.loads((ck / "eval.json").read_text())["real_env_steps"] == lengths.sum()
    again = run_script("run_pipeline.py", *args, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "(0 new" in again.stdout and "controller: complete" in again.stdout, again.stdout
    with h5py.File(ep) as f:
        assert f.attrs["updated"] == updated


def test_rounds_by_steps_use_the_whole_budget_and_never_pass_it(tmp_path):
    """--rounds.steps: the first collection gets what the rounds leave, round r collects until
    the file holds budget - (rounds - r) x steps, the last one ends exactly at the budget (its
    last episode cut there, truncated and not terminal), and every round's evaluation counts
    the real steps behind its model."""
    budget, share = 1300, 300
    args = ("--root", tmp_path, *SMOKE, "--data.episodes", "None", "--data.steps", str(budget),
            "--rounds.rounds", "2", "--rounds.steps", str(share))  # replaces the preset's --rounds.episodes
    res = run_script("run_pipeline.py", *args, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck, ep = tmp_path / "checkpoints" / "cartpole", tmp_path / "data" / "cartpole" / "episodes.h5"
    with h5py.File(ep) as f:
        lengths, policy = f["episodes/length"][:], np.asarray(f["episodes/policy"][:])
    with EpisodeStore(ep) as st:
        last = st.episode(st.n_episodes - 1)
    assert int(lengths.sum()) == budget  # the whole budget, not a step more
    assert last["truncated"][-1] and not last["terminated"].any()
    n_random = int((policy == 0).sum())
    assert lengths[: n_random - 1].sum() < budget - 2 * share <= lengths[:n_random].sum()
    steps = [json.loads((ck / f"eval_round{r}.json").read_text())["real_env_steps"] for r in range(3)]
    assert steps[0] == lengths[:n_random].sum() and budget - share <= steps[1] < budget and steps[2] == budget
    assert "real episodes up to 1000 env steps" in res.stdout and "real episodes up to 1300 env steps" in res.stdout


@pytest.mark.parametrize("args,msg", [
    (["--data.steps", "1000", "--rounds.rounds", "2", "--rounds.episodes", "0", "--rounds.steps", "500"],
     "leave nothing of the 1000-step budget"),
    (["--data.steps", "1000", "--rounds.rounds", "2", "--rounds.episodes", "3", "--rounds.steps", "100"], "not both"),
    (["--preset", "paper", "--rounds.rounds", "2", "--rounds.steps", "100"], "give --data.steps"),
    (["--data.steps", "1000", "--rounds.rounds", "0", "--rounds.episodes", "0", "--rounds.steps", "100"],
     "needs --rounds.rounds > 0"),
    (["--env", "acrobot", "--data.steps", "2000", "--rounds.rounds", "1", "--rounds.episodes", "5"],
     "leave nothing of the 2000-step budget"),
    (["--env", "penetration", "--rounds.rounds", "5", "--rounds.episodes", "200"], "leave nothing"),
    (["--rounds.rounds", "-1"], "--rounds.rounds must be in [0,"),
    (["--rounds.rounds", "2", "--rounds.episodes", "3", "--rounds.epsilon", "1.5"], "--rounds.epsilon must be in [0, 1]"),
    (["--ppo.final-controllers", "0"], "--ppo.final-controllers must be in [1,"),
    (["--rounds.rounds", "1", "--rounds.episodes", "3", "--rounds.shield"], "needs --eval.shield-horizon > 0"),
    (["--env", "penetration", "--rounds.rounds", "0", "--rounds.shield"], "needs --rounds.rounds > 0"),
])
def test_bad_rounds(tmp_path, args, msg):
    assert msg in one_error_line(run_script("run_pipeline.py", "--root", tmp_path, *args))
    assert not (tmp_path / "data").exists()


def _scripted_outcomes(seed: int, episodes: int, repeat: int) -> list[str]:
    """The scripted reference on the bare env (no pixels), its action held for ``repeat`` env
    steps, written here: the outcome of each evaluation episode."""
    from vmavc.envs.penetration import ENV_ID, scripted_policy
    from vmavc.seeding import episode_seed

    env = gym.make(ENV_ID)
    outcomes = []
    for i in range(episodes):
        _, info = env.reset(seed=episode_seed(seed, i))
        t, done = 0, False
        while not done:
            if t % repeat == 0:
                a = scripted_policy(info)
            _, _, term, trunc, info = env.step(a)
            t, done = t + 1, term or trunc
        outcomes.append(info["outcome"])
    return outcomes


def test_penetration_smoke_pipeline(tmp_path, monkeypatch):
    """The penetration mission end to end on smoke settings: its agent decides every 4 env
    steps, its evaluation adds the outcome rates and the references on the same episodes at
    that rate, each round's controller is kept (and collects with the evaluation's shield,
    --rounds.shield), and the routes figure is drawn."""
    res = run_script("run_pipeline.py", "--env", "penetration", "--root", tmp_path, *SMOKE, "--rounds.rounds", "2",
                     "--ppo.final-controllers", "3", "--rounds.shield", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    ck = tmp_path / "checkpoints" / "penetration"
    with h5py.File(tmp_path / "data" / "penetration" / "episodes.h5") as f:
        assert json.loads(f.attrs["policies"]) == ["mix:0.5", f"shielded:{ck}:0.2"]
    assert "with the shield" in res.stdout
    # shielded:DIR: the agent flies with the shield of DIR's saved config; every decision of a
    # collected episode goes through it
    from vmavc.agents.policies import make_policy
    from vmavc.envs.episodes import run_episodes
    from vmavc.envs.registry import make_pixel_env

    pol = make_policy(f"shielded:{ck}:0", "penetration", 3)
    sh = pol.agent.shield
    assert (sh.horizon, sh.draws, sh.margin, sh.failure_hazard) == (8, 16, 0.3, 4.0)
    assert make_policy(f"controller:{ck}:0", "penetration", 3).agent.shield is None
    rec = next(run_episodes([make_pixel_env("penetration")], pol, [5]))
    assert sh.decisions == rec.length > 0
    report = json.loads((ck / "eval.json").read_text())
    assert report["action_repeat"] == 4 and report["env_id"] == "vmavc/Penetration-v0"
    assert all(1 <= n <= 100 for n in report["lengths"])  # decisions: at most 400 env steps / 4
    with EpisodeStore(tmp_path / "data" / "penetration" / "episodes.h5") as st:  # the data's env steps, its decisions apart
        assert report["real_decisions"] == st.n_steps and report["real_env_steps"] == int(st.env_steps.sum()) > 3 * st.n_steps
    outcomes = report["outcomes"]
    assert len(outcomes) == 3 and report["success_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)
    assert report["success_rate"] + report["shot_down_rate"] + report["fuel_out_rate"] <= 1.0
    lo, hi = report["success_rate_ci95"]  # Wilson's interval of 3 episodes: wide, around the rate
    assert lo <= report["success_rate"] <= hi and hi - lo > 0.4
    scripted = report["references"]["scripted"]
    assert scripted["outcomes"] == _scripted_outcomes(1_000_000, 3, 4)  # the same episodes, the agent's rate
    # the dream's calibration along the agent's own episodes, with the dream's failure hazard
    cal = report["calibration"]
    assert cal["failure_hazard"] == 4.0 and cal["decisions"] == sum(report["lengths"])
    assert cal["failures"] == sum(oc not in ("success", None) for oc in outcomes)  # every ending but a success
    assert cal["success_rate"] == report["success_rate"] and 0 <= cal["predicted_success_rate"] <= 1
    assert 0 <= cal["brier"] <= 1 and cal["sum_p_failure"] >= 0
    assert "the dream along these episodes:" in res.stdout
    # beside it the done head's own chances on the same steps: a hazard of 4 only raises a failure's chance
    head = cal["done_head"]
    assert "failure_hazard" not in head and (head["decisions"], head["failures"]) == (cal["decisions"], cal["failures"])
    assert head["sum_p_failure"] <= cal["sum_p_failure"] and head["predicted_success_rate"] >= cal["predicted_success_rate"]
    assert "the done head alone (no failure hazard or pessimism)" in res.stdout
    # the dream's own rollouts of the controller: its endings' shares, read with its settings and as fitted
    # (at the env's rollout temperature, and in the training dream beside them)
    for key, temperature in (("dream_rollouts", 0.2), ("dream_rollouts_training", 1.0)):
        for d in (cal[key], head[key]):
            assert d["episodes"] == 1000 and abs(d["success_rate"] + d["failure_rate"] + d["limit_rate"] - 1) < 1e-9
            assert d["temperature"] == temperature
    assert "evaluate: the controller in the dream at temperature 0.2 (no shield; the dream: success" in res.stdout
    assert "evaluate: the controller in the dream at temperature 1 (the training dream's) (no shield;" in res.stdout
    # the temperature sweep of tools/rollout_temperature.py flies the same rollouts: at 0.2 and 1 it gives eval.json's
    sweep = run_script("rollout_temperature.py", "--env", "penetration", "--root", tmp_path, *SMOKE, "--temperatures",
                       "0.2", "1.0", "--out", tmp_path / "rt.json", folder="tools", timeout=300)
    assert sweep.returncode == 0, sweep.stderr[-3000:]
    rows = json.loads((tmp_path / "rt.json").read_text())["rows"]
    assert [r["temperature"] for r in rows] == [0.2, 1.0]
    for r, key in zip(rows, ("dream_rollouts", "dream_rollouts_training")):
        assert r["the_dream"] == cal[key] and r["done_head"] == head[key]
    assert (ck / "controller_round0.pt").exists() and (ck / "controller_round1.pt").exists()
    assert (ck / "routes.png").stat().st_size > 5000 and "routes.png:" in res.stdout
    # the last round's controller is an ensemble of 3, each member from round 1's controller with
    # its own PPO seed, each evaluated alone on the same episodes as the ensemble
    ens = torch.load(ck / "controller.pt", weights_only=False)
    assert ens["kind"] == "controller_ensemble" and ens["config"]["members"] == 3
    assert ens["train_state"]["member_seeds"] == [0, 1000, 2000]
    r1_sha = hashlib.sha256((ck / "controller_round1.pt").read_bytes()).hexdigest()
    for j in range(3):
        member = torch.load(ck / f"controller_member{j}.pt", weights_only=False)
        assert member["kind"] == "controller" and member["train_state"]["seed"] == 1000 * j
        assert member["train_state"]["init_sha256"] == r1_sha
        assert all(torch.equal(v, ens["state_dict"][f"members.{j}.{k}"]) for k, v in member["state_dict"].items())
    assert torch.load(ck / "controller_round1.pt", weights_only=False)["kind"] == "controller"  # rounds 1-2: one each
    # the members fly alone only under --eval.members, after the ensemble, whose figures stay the same
    assert "members" not in report and "members alone" not in res.stdout
    ev = run_script("07_evaluate.py", "--env", "penetration", "--root", tmp_path, *SMOKE, "--eval.members", timeout=300)
    assert ev.returncode == 0, ev.stderr[-3000:]
    with_members = json.loads((ck / "eval.json").read_text())
    assert [m["member"] for m in with_members["members"]] == [0, 1, 2]
    for m in with_members["members"]:
        assert len(m["outcomes"]) == report["episodes"]
    assert "the ensemble's 3 members alone" in ev.stdout
    for key in ("outcomes", "returns", "lengths", "dream_mean_return"):
        assert with_members[key] == report[key], key
    assert with_members["shield"]["overrides"] == report["shield"]["overrides"]
    # --mdn.danger-weight: the steps that end inside an engagement circle (the state after them)
    # weigh w in M's done loss, the others 1; M trained with it differs from M trained without
    from vmavc.config import MDNConfig
    from vmavc.data.latents import LatentEpisodes
    from vmavc.train.mdnrnn import train_mdnrnn

    data_dir = tmp_path / "data" / "penetration"
    with h5py.File(data_dir / "episodes.h5") as f:
        state, fs = f["state"][:], f["episodes/frame_start"][:]
        lengths, ss = f["episodes/length"][:], f["episodes/step_start"][:]
    inside = np.concatenate([state[a + 1 : a + n + 1, 6] < 0 for a, n in zip(fs, lengths)])
    assert 0 < inside.sum() < len(inside)  # the smoke data enters circles and flies outside them
    weighted = LatentEpisodes(data_dir / "latents.h5", data_dir / "episodes.h5", "env", 5.0)
    assert weighted.danger.tolist() == inside.tolist()
    e = int(np.flatnonzero([inside[s0 : s0 + n].any() for s0, n in zip(ss, lengths)])[0])
    b = weighted.batch(np.array([[e, 0]]), 8)
    n = min(8, int(lengths[e]))
    assert b["danger"][0, :n].tolist() == inside[ss[e] : ss[e] + n].tolist() and not b["danger"][0, n:].any()
    assert b["done_weight"][0, :n].tolist() == np.where(inside[ss[e] : ss[e] + n], 5.0, 1.0).tolist()
    plain = LatentEpisodes(data_dir / "latents.h5", data_dir / "episodes.h5").batch(np.array([[e, 0]]), 8)
    assert "done_weight" not in plain and plain["danger"].tolist() == b["danger"].tolist()
    # M's validation reports the done head on the held-out steps of danger
    m = torch.load(ck / "mdnrnn.pt", weights_only=False)["metrics"]
    test_eps = weighted.episode_ids("test")
    assert m["danger_steps"] == sum(int(inside[ss[i] : ss[i] + lengths[i]].sum()) for i in test_eps)
    # the smoke data's few in-circle steps are all in its test split: for M's training, a danger
    # that marks half the steps (west of the median x)
    import dataclasses

    from vmavc.envs import registry

    west = float(np.median(state[:, 0]))
    monkeypatch.setitem(registry._REGISTRY, "penetration",
                        dataclasses.replace(registry.get_spec("penetration"), danger=lambda s: s[:, 0] < west))
    models = []
    for j, w in enumerate((1.0, 1.0, 50.0)):
        cfg = MDNConfig(hidden=16, n_gaussians=2, epochs=1, batch_size=8, predict_reward=True, terminal_reward=True,
                        danger_weight=w)
        train_mdnrnn(data_dir / "episodes.h5", data_dir / "latents.h5", tmp_path / f"m{j}", cfg, seed=0,
                     progress=False, tensorboard=False, threads=1, device="cpu")
        models.append(torch.load(tmp_path / f"m{j}" / "mdnrnn_last.pt", weights_only=False)["state_dict"])
    assert all(torch.equal(v, models[1][k]) for k, v in models[0].items())  # reproducible
    assert any(not torch.equal(v, models[2][k]) for k, v in models[0].items())
    monkeypatch.undo()
    # the last M refitted (tools/refit_world_model.py) with the run's own settings: the run's final
    # model again (the same seed, data and start), scored beside it on the held-out steps
    refit = run_script("refit_world_model.py", "--root", tmp_path, "--preset", "smoke", "--out", tmp_path / "refit",
                       "--threads", "1", timeout=300, folder="tools")
    assert refit.returncode == 0, refit.stderr[-3000:]
    rep = json.loads((tmp_path / "refit" / "checkpoints" / "penetration" / "refit.json").read_text())
    assert rep["from"].endswith("mdnrnn_round1.pt") and rep["split"] == "test"
    assert rep["refit"]["nll"] == rep["run"]["nll"] and rep["refit"]["danger_steps"] == m["danger_steps"]
    assert rep["run"]["danger_done_bce"] == pytest.approx(m["danger_done_bce"])
    assert "steps of danger: p(done)" in refit.stdout
    again = run_script("refit_world_model.py", "--root", tmp_path, "--preset", "smoke", "--out", tmp_path / "refit",
                       timeout=60, folder="tools")
    assert "exists: choose a new folder" in one_error_line(again)
    # the last round replayed (tools/final_round.py): an ensemble dream of the run's model and
    # one member fine-tuned from round 1's, a pessimistic dream, a new root; the run is untouched
    before = (ck / "controller.pt").read_bytes()
    out = tmp_path / "replay"
    rep = run_script("final_round.py", "--root", tmp_path, "--preset", "smoke", "--out", out, "--members", "1",
                     "--dream.failure-hazard", "2", "--ppo-seed", "3", "--episodes", "4", timeout=300, folder="tools")
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "final round: success" in rep.stdout
    new = out / "checkpoints" / "penetration"
    ident = torch.load(new / "controller.pt", weights_only=False)["train_state"]["identity"]
    member_mdn = out / "members" / "1" / "checkpoints" / "penetration" / "mdnrnn.pt"
    assert ident["dream"]["failure_hazard"] == 2 and ident["dream"]["members"] == [str(member_mdn)]
    assert torch.load(new / "controller.pt", weights_only=False)["dataset"]["mdnrnn_sha256"] == \
        torch.load(ck / "controller.pt", weights_only=False)["dataset"]["mdnrnn_sha256"]  # the run's own final model
    replayed = json.loads((new / "eval.json").read_text())
    assert replayed["episodes"] == 4 and len(replayed["outcomes"]) == 4
    assert replayed["outcomes"][:3] != [None] * 3
    assert (ck / "controller.pt").read_bytes() == before
    # the shield (--eval.shield-horizon): M looks ahead before each decision. Every decision of
    # every episode is counted once, and the outcomes do not depend on the number of workers
    reports = []
    for workers in ("1", "2"):
        ev = run_script("07_evaluate.py", "--env", "penetration", "--root", tmp_path, *SMOKE, "--eval.episodes", "24",
                        "--eval.workers", workers, "--eval.video-episodes", "0", "--eval.shield-horizon", "3",
                        "--eval.shield-draws", "4", "--eval.shield-margin", "0.0", timeout=300)
        assert ev.returncode == 0, ev.stderr[-3000:]
        assert "the shield (3 decisions ahead, margin 0.0) overrode the controller on" in ev.stdout
        reports.append(json.loads((ck / "eval.json").read_text()))
    for r in reports:
        sh = r["shield"]
        assert sh["decisions"] == sum(r["lengths"]) and 0 <= sh["overrides"] <= sh["decisions"]
        assert (sh["horizon"], sh["draws"], sh["margin"]) == (3, 4, 0.0)
    assert reports[0]["outcomes"] == reports[1]["outcomes"] and reports[0]["lengths"] == reports[1]["lengths"]
    assert reports[0]["shield"]["overrides"] == reports[1]["shield"]["overrides"]
    again = run_script("final_round.py", "--root", tmp_path, "--preset", "smoke", "--out", out, timeout=60, folder="tools")
    assert "exists: choose a new folder" in one_error_line(again)


def test_experiment_runs_seeds_and_keeps_other_seeds(tmp_path):
    """tools/experiment.py: one pipeline per seed under runs/<env>/seed<k>; each row is that
    run's own eval.json; --keep-other-seeds merges calls; runs of other presets do not mix."""
    from tools_experiment import merge

    from vmavc.errors import VmavcError

    def run(*seeds, keep=True):
        res = run_script("experiment.py", "--runs", tmp_path, *SMOKE, "--seeds", *map(str, seeds),
                         *(["--keep-other-seeds"] if keep else []), timeout=300, folder="tools")
        assert res.returncode == 0, res.stderr[-3000:]
        return json.loads((tmp_path / "cartpole" / "experiment.json").read_text())["rows"]

    assert [r["seed"] for r in run(1, keep=False)] == [1]
    rows = run(0)
    assert [r["seed"] for r in rows] == [0, 1]
    for r in rows:
        ev = json.loads((tmp_path / "cartpole" / f"seed{r['seed']}" / "checkpoints" / "cartpole" / "eval.json").read_text())
        assert r["mean_return"] == pytest.approx(np.mean(ev["returns"])) and r["real_env_steps"] == ev["real_env_steps"]
    with pytest.raises(VmavcError, match="other observation presets"):
        merge([{"seed": 0, "obs_preset": "strip"}], [{"seed": 1, "obs_preset": "paper"}], tmp_path / "x.json")
    assert [r["seed"] for r in merge([{"seed": 2, "obs_preset": "a"}, {"seed": 0, "obs_preset": "a"}],
                                     [{"seed": 0, "obs_preset": "a", "new": True}], tmp_path / "x.json")] == [0, 2]


def test_evaluation_workers_play_the_same_episodes(smoke_root):
    """Episodes split over worker processes: the same returns, lengths and videos as in one
    process, each episode in its seeded place."""
    from vmavc.agents.agent import Agent
    from vmavc.agents.evaluate import evaluate_real

    ck = smoke_root / "checkpoints" / "cartpole"
    kw = dict(episodes=9, seed=11, video_episodes=2, progress=False)
    one = evaluate_real(Agent(ck, batch=2, env="cartpole"), **kw)
    two = evaluate_real(Agent(ck, batch=2, env="cartpole"), workers=2, **kw)  # 3 shares of 4, 4, 1 episodes
    assert len(set(one["returns"])) > 1  # episodes differ, so a misplaced one would show
    assert one["returns"] == two["returns"] and one["lengths"] == two["lengths"]
    assert sorted(two["videos"]) == [0, 1]
    for i in (0, 1):
        assert len(two["videos"][i]) == one["lengths"][i]
        assert all(np.array_equal(a[0], b[0]) for a, b in zip(one["videos"][i], two["videos"][i]))
    replay = _replay_greedy(ck, "cartpole", 11, 9)
    assert [(r, n) for r, n in zip(two["returns"], two["lengths"])] == replay


def test_evaluation_keeps_to_its_threads(smoke_root, tmp_path):
    """--threads applies to the stages without training too (an idle OpenMP thread spins: two
    runs side by side at two threads each slowed an evaluation 7x)."""
    import shutil

    from vmavc import pipeline
    from vmavc.config import resolve

    root = tmp_path / "run"
    shutil.copytree(smoke_root, root)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        cfg = resolve("cartpole", "smoke", {"eval": {"workers": 1}}, root=root, threads=1)
        pipeline.evaluate(cfg)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
