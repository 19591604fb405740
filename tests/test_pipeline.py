"""The whole pipeline on tiny settings: every stage, eval.json's schema, the videos, and a
rerun that skips finished work."""

import hashlib
import json

import h5py
import imageio.v3 as iio
import numpy as np
import pytest
import torch
from conftest import run_script

EVAL_KEYS = {"env", "episodes", "mean_return", "std_return", "returns", "real_env_steps", "seed", "checkpoints",
             "dream_mean_return"}


@pytest.fixture(scope="module")
def smoke_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("smoke")
    out = run_script("run_pipeline.py", "--root", root, "--preset", "smoke", "--workers", "1", timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return root


def test_smoke_pipeline_end_to_end_and_rerun(smoke_root):
    tmp_path = smoke_root
    ck = tmp_path / "checkpoints" / "cartpole"
    report = json.loads((ck / "eval.json").read_text())
    assert EVAL_KEYS <= set(report)
    assert report["env"] == "cartpole" and report["episodes"] == len(report["returns"]) == 3
    assert report["action_repeat"] == 1  # CartPole acts on every step
    with h5py.File(tmp_path / "data" / "cartpole" / "episodes.h5") as f:
        assert report["real_env_steps"] == int(f["episodes/length"][:].sum())
    for name in ("vae.pt", "mdnrnn.pt", "controller.pt"):
        assert name in report["checkpoints"] and (ck / name).exists()
    assert all(1 <= r <= 200 for r in report["returns"])
    # the dream video and the evaluation video are real multi-frame GIFs
    for gif in ("dream_compare.gif", "eval_real.gif"):
        frames = iio.imread(ck / gif)
        assert frames.ndim == 4 and len(frames) > 2
    for png in ("dream_compare.png", "vae_recon.png", "attention.png"):
        assert (ck / png).stat().st_size > 1000
    # a rerun finds every training stage complete and skips it
    again = run_script("run_pipeline.py", "--root", tmp_path, "--preset", "smoke", "--workers", "1", timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for msg in ("already trained", "is up to date", "controller: complete"):
        assert msg in again.stdout, again.stdout


def test_free_dream_visualizer(smoke_root, tmp_path):
    for policy in ("random", "controller"):
        gif = tmp_path / f"free_{policy}.gif"
        res = run_script("visualize_dream.py", "--root", smoke_root, "--preset", "smoke", "--mode", "free",
                         "--policy", policy, "--out", gif)
        assert res.returncode == 0, res.stderr[-2000:]
        assert len(iio.imread(gif)) >= 1 and gif.with_suffix(".png").exists()
    bad = run_script("visualize_dream.py", "--root", smoke_root, "--mode", "free", "--policy", "greedy")
    assert bad.returncode == 2 and bad.stderr.startswith("error:")


def test_collect_with_trained_controller(smoke_root, tmp_path):
    """The collector's policy hook: a trained agent (with 10% random actions) collects real
    episodes, recorded as such in the file."""
    ck = smoke_root / "checkpoints" / "cartpole"
    out = tmp_path / "more.h5"
    res = run_script("01_collect.py", "--episodes", "3", "--policy", f"controller:{ck}:0.1", "--out", out)
    assert res.returncode == 0, res.stderr[-2000:]
    with h5py.File(out) as f:
        assert json.loads(f.attrs["policies"]) == [f"controller:{ck}:0.1"]
        assert len(f["episodes/length"]) == 3
    missing = run_script("01_collect.py", "--episodes", "1", "--policy", f"controller:{tmp_path}", "--out", tmp_path / "x.h5")
    assert missing.returncode == 2 and "no checkpoint" in missing.stderr
    assert not (tmp_path / "x.h5").exists()


def test_iterative_rounds(tmp_path):
    """--rounds: the first collection is shortened, each round adds controller episodes, and
    M (then AVF, C) is retrained on the grown file; every round's evaluation is kept."""
    res = run_script("run_pipeline.py", "--root", tmp_path, "--preset", "smoke", "--workers", "1", "--rounds", "1",
                     "--round-episodes", "6", timeout=300)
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
    # a rerun collects nothing and retrains nothing
    again = run_script("run_pipeline.py", "--root", tmp_path, "--preset", "smoke", "--workers", "1", "--rounds", "1",
                       "--round-episodes", "6", timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for msg in ("already trained", "is up to date", "controller: complete", "(0 new"):
        assert msg in again.stdout, again.stdout
    with h5py.File(ep) as f:
        assert f.attrs["updated"] == updated


@pytest.mark.parametrize("args,msg", [
    (["--env", "mountaincar", "--rounds", "1", "--round-episodes", "5"], "needs an episode budget"),
    (["--env", "penetration", "--rounds", "5", "--round-episodes", "200"], "leave nothing"),
    (["--rounds", "-1"], "--rounds must be >= 0"),
    (["--rounds", "2", "--round-episodes", "3", "--round-epsilon", "1.5"], "--round-epsilon must be in"),
    (["--final-controllers", "0"], "--final-controllers must be positive"),
])
def test_bad_rounds(tmp_path, args, msg):
    res = run_script("run_pipeline.py", "--root", tmp_path, *args)
    assert res.returncode == 2 and msg in res.stderr, res.stderr[-2000:]
    assert not (tmp_path / "data").exists()


def test_penetration_smoke_pipeline(tmp_path):
    """The penetration mission end to end on smoke settings: its agent decides every 4 env
    steps, its evaluation adds the outcome rates and the references at that rate, each round's
    controller is kept, and the routes figure is drawn."""
    res = run_script("run_pipeline.py", "--env", "penetration", "--root", tmp_path, "--preset", "smoke",
                     "--workers", "1", "--rounds", "2", "--final-controllers", "3", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    ck = tmp_path / "checkpoints" / "penetration"
    report = json.loads((ck / "eval.json").read_text())
    assert report["action_repeat"] == 4 and report["env_id"] == "vmavc/Penetration-v0"
    assert {"success_rate", "shot_down_rate", "fuel_out_rate"} <= set(report)
    assert all(1 <= n <= 100 for n in report["lengths"])  # decisions: at most 400 env steps / 4
    scripted = report["references"]["scripted"]
    assert scripted["mean_decisions"] == pytest.approx(scripted["mean_length"] / 4, abs=1)
    assert (ck / "controller_round0.pt").exists() and (ck / "controller_round1.pt").exists()
    assert (ck / "routes.png").stat().st_size > 5000 and "routes:" in res.stdout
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
    assert [m["member"] for m in report["members"]] == [0, 1, 2]
    for m in report["members"]:
        assert len(m["outcomes"]) == report["episodes"] and 0 <= m["success_rate"] <= 1
    assert "the ensemble's 3 members alone" in res.stdout
    # the last round replayed (stages/final_round.py): an ensemble dream of the run's model and
    # one member fine-tuned from round 1's, a pessimistic dream, a new root; the run is untouched
    before = (ck / "controller.pt").read_bytes()
    out = tmp_path / "replay"
    rep = run_script("final_round.py", "--root", tmp_path, "--preset", "smoke", "--out", out, "--members", "1",
                     "--failure-hazard", "2", "--ppo-seed", "3", timeout=300)
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "final round: success" in rep.stdout
    new = out / "checkpoints" / "penetration"
    ppo = torch.load(new / "controller.pt", weights_only=False)["train_state"]["ppo_config"]
    member_mdn = out / "members" / "1" / "checkpoints" / "penetration" / "mdnrnn.pt"
    assert ppo["failure_hazard"] == 2 and ppo["dream_members"] == (str(member_mdn),)
    assert torch.load(new / "controller.pt", weights_only=False)["dataset"]["mdnrnn_sha256"] == \
        torch.load(ck / "controller.pt", weights_only=False)["dataset"]["mdnrnn_sha256"]  # the run's own final model
    replayed = json.loads((new / "eval.json").read_text())
    assert len(replayed["outcomes"]) == replayed["episodes"] and replayed["success_rate"] == pytest.approx(
        np.mean([o == "success" for o in replayed["outcomes"]]))
    assert (ck / "controller.pt").read_bytes() == before
    again = run_script("final_round.py", "--root", tmp_path, "--preset", "smoke", "--out", out, timeout=60)
    assert again.returncode == 2 and "exists: choose a new folder" in again.stderr


def test_experiment_keeps_other_seeds(tmp_path, monkeypatch):
    """An experiment run in several calls (``--keep-other-seeds``): experiment.json keeps the
    earlier calls' seeds, sorted, and refuses to mix runs of different observation presets.
    The per-seed pipeline is replaced by its result here; the merge is what is tested."""
    import importlib
    import sys

    from conftest import REPO

    from vmavc.errors import VmavcError

    monkeypatch.syspath_prepend(str(REPO / "stages"))
    experiment = importlib.import_module("experiment")
    preset = {"obs": "ego4z"}

    def fake_pipeline(cfg):
        ev = {"mean_return": float(cfg.seed), "std_return": 0.0, "returns": [float(cfg.seed)], "episodes": 1,
              "real_env_steps": 10, "dream_mean_return": 0.0, "success_rate": 0.5, "shot_down_rate": 0.2,
              "fuel_out_rate": 0.1}
        return {"eval": ev, "total_seconds": 1.0, "times": {}, "rounds": [], "obs_preset": preset["obs"]}

    monkeypatch.setattr(sys.modules["run_pipeline"], "main", fake_pipeline)
    out = tmp_path / "penetration" / "experiment.json"

    def run(*seeds, keep=True):
        experiment.main(experiment.Config(env="penetration", seeds=seeds, runs=tmp_path, keep_other_seeds=keep))
        return [(r["seed"], r["mean_return"]) for r in json.loads(out.read_text())["rows"]]

    assert run(0) == [(0, 0.0)]
    assert run(2, 1) == [(0, 0.0), (1, 1.0), (2, 2.0)]
    assert run(1) == [(0, 0.0), (1, 1.0), (2, 2.0)]  # seed 1 rerun replaces its row
    assert run(1, keep=False) == [(1, 1.0)]  # without the flag the file is this call's alone
    preset["obs"] = "ego4"
    with pytest.raises(VmavcError, match="other observation presets"):
        run(0)
