"""The comparison: interval estimates by hand, and every method trained and flown on one
smoke run's world model through tools/compare.py."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from conftest import SMOKE, one_error_line, run_inproc

from vmavc.lab.compare import interval_estimates, table


def test_interval_estimates_mean_and_iqm_by_hand():
    a = interval_estimates({"a": [1.0, 2.0, 3.0, 4.0, 100.0], "b": [5.0, 5.0, 5.0, 5.0, 5.0]}, reps=2000)
    assert a["a"]["mean"] == pytest.approx(22.0)
    assert a["a"]["iqm"] == pytest.approx(3.0)  # 25% trimmed at each end of 5 runs: the middle three
    lo, hi = a["a"]["mean_ci"]
    assert 1.0 <= lo < 22.0 < hi <= 100.0
    assert a["b"]["mean_ci"] == [5.0, 5.0] and a["b"]["iqm_ci"] == [5.0, 5.0]
    assert a["a"]["per_seed"] == [1.0, 2.0, 3.0, 4.0, 100.0] and a["a"]["seeds"] == 5
    md = table({"mean_return": {"vmavc": a["a"]}})
    assert "| PPO in the dream, AVF critic (VMAV-C) | 22.0 [" in md and "1.0 / 2.0 / 3.0 / 4.0 / 100.0" in md


def test_the_registry_holds_every_method_in_the_tables_order_with_its_file():
    """The methods' labels, order, defaults, files and kinds, as the comparison's results name them."""
    from vmavc.lab import compare
    from vmavc.lab.methods import REGISTRY, get
    from vmavc.run import Run

    assert dict(compare.METHODS) == {
        "vmavc": "PPO in the dream, AVF critic (VMAV-C)", "vmavc_mlp": "PPO in the dream, MLP critic",
        "vmc_cma": "CMA-ES in the dream (World Models' VM-C)", "pgpe_vob": "PGPE, optimal vector baseline",
        "pgpe_ob": "PGPE, optimal scalar baseline", "sb3_ppo": "SB3 PPO from pixels, same real steps",
        "sb3_dqn": "SB3 DQN from pixels, same real steps", "sb3_ppo_10x": "SB3 PPO from pixels, 10x the real steps",
        "sb3_dqn_10x": "SB3 DQN from pixels, 10x the real steps", "sb3_dream": "SB3 PPO in the dream, MLP on [z, h]",
        "random": "random actions (floor)", "scripted": "the env's scripted reference (ceiling)",
        "sb3_ddqn": "SB3 Double DQN from pixels, same real steps",
        "dreamerv3": "DreamerV3-XS (sheeprl) from pixels, same real steps"}
    assert list(compare.METHODS) == list(REGISTRY)
    assert compare.DEFAULT_METHODS == ("vmavc", "vmavc_mlp", "vmc_cma", "pgpe_vob", "sb3_ppo", "sb3_dqn", "random")
    assert compare.MODEL_FREE == ("sb3_ppo", "sb3_dqn", "sb3_ppo_10x", "sb3_dqn_10x", "random", "scripted", "sb3_ddqn",
                                  "dreamerv3")
    run = Run("ck")
    files = {m: get(m).artefact(run) for m in REGISTRY}
    assert {m: p.name for m, p in files.items() if p is not None} == {
        "vmavc": "controller.pt", "vmavc_mlp": "controller_mlp.pt", "vmc_cma": "controller_cma.pt",
        "pgpe_vob": "controller_pgpe.pt", "pgpe_ob": "controller_pgpe_ob.pt", "sb3_ppo": "sb3_ppo.zip",
        "sb3_dqn": "sb3_dqn.zip", "sb3_ppo_10x": "sb3_ppo_10x.zip", "sb3_dqn_10x": "sb3_dqn_10x.zip",
        "sb3_dream": "sb3_dream_ppo.zip", "sb3_ddqn": "sb3_ddqn.zip", "dreamerv3": "dreamerv3.zip"}
    assert all(p is None or p.parent == run.ckpt for p in files.values())
    assert {m: (get(m).algo, get(m).times) for m in ("sb3_ppo", "sb3_dqn", "sb3_ppo_10x", "sb3_dqn_10x")} == {
        "sb3_ppo": ("ppo", 1), "sb3_dqn": ("dqn", 1), "sb3_ppo_10x": ("ppo", 10), "sb3_dqn_10x": ("dqn", 10)}
    assert [(m, get(m).critic) for m in REGISTRY if get(m).critic] == [("vmavc", "avf"), ("vmavc_mlp", "mlp")]
    assert [m for m in REGISTRY if get(m).pgpe] == ["pgpe_vob", "pgpe_ob"]
    assert [(m, get(m).strategy, get(m).baseline) for m in ("vmc_cma", "pgpe_vob", "pgpe_ob")] == [
        ("vmc_cma", "cma", None), ("pgpe_vob", "pgpe", "vector"), ("pgpe_ob", "pgpe", "scalar")]
    # the cost table's rule: a model-based row its world model's real steps, a pixel row its own, the floor none
    train = {"real_env_steps": 7}
    assert [get(m).real_env_steps(train, 100) for m in ("vmc_cma", "sb3_dream", "sb3_dqn", "random")] == [100, 100, 7, 0]


def test_a_new_method_is_one_class_and_its_decorator(monkeypatch):
    from vmavc import VmavcError
    from vmavc.lab import compare, methods

    monkeypatch.setattr(methods, "REGISTRY", dict(methods.REGISTRY))  # the test's method leaves with it

    @methods.register("always_left")
    class AlwaysLeft(methods.Reference):
        label = "always the first action"

        def real_env_steps(self, train, world):
            return 0

    assert compare.METHODS["always_left"] == "always the first action" and list(compare.METHODS)[-1] == "always_left"
    assert compare.check_methods(("vmavc", "always_left"), "cartpole") == ("vmavc", "always_left")
    assert compare.costs([{"seed": 1, "methods": {"always_left": {"train": {}}}}], ("always_left",), {1: 50}) == {
        "always_left": {"seeds": [1], "real_env_steps": [0], "dream_steps": [None], "seconds": [None]}}
    with pytest.raises(VmavcError, match="registered twice"):
        methods.register("always_left")(AlwaysLeft)
    with pytest.raises(VmavcError, match="unknown method 'nope'"):
        compare.check_methods(("nope",), "cartpole")


def test_mean_and_iqm_are_rliables_to_the_bit():
    from rliable import metrics

    from vmavc.lab.compare import mean_and_iqm

    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 5, 8, 11):
        for _ in range(50):
            x = rng.normal(size=(n, 1)) * 100
            assert np.array_equal(mean_and_iqm(x), [metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])
    assert list(mean_and_iqm(np.array([[4.0], [1.0], [100.0], [2.0], [3.0]]))) == [22.0, 3.0]


def test_intervals_reproduce_the_committed_comparison():
    """The committed CartPole comparison's intervals, measured when they were written, recomputed
    from its per-seed values: the same to the bit (each method's bootstrap has its own stream)."""
    from pathlib import Path

    agg = json.loads((Path(__file__).parents[1] / "docs/results/cartpole/comparison.json").read_text())["aggregate"]
    stored = {m: agg["mean_return"][m] for m in ("vmavc", "vmc_cma", "sb3_ppo")}
    got = interval_estimates({m: a["per_seed"] for m, a in stored.items()})
    for m, a in stored.items():
        assert {k: got[m][k] for k in ("mean", "iqm", "mean_ci", "iqm_ci")} == {k: a[k] for k in ("mean", "iqm", "mean_ci", "iqm_ci")}


@pytest.fixture(scope="module")
def compared(smoke_run, tmp_path_factory):
    runs = tmp_path_factory.mktemp("cmp") / "runs"
    shutil.copytree(smoke_run, runs / "cartpole" / "seed0")
    args = ("--seeds", "0", "--runs", runs, *SMOKE, "--methods", "vmavc", "vmavc_mlp", "vmc_cma", "pgpe_vob", "sb3_ppo",
            "sb3_dqn", "sb3_dream", "random", "--curve-episodes", "2")
    out = run_inproc("compare.py", *args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    return runs, args, out


def test_compare_trains_and_evaluates_every_method_on_the_held_out_range(compared):
    runs, _, _ = compared
    ck = runs / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    for name in ("controller_mlp.pt", "controller_cma.pt", "controller_pgpe.pt", "critic_mlp.pt", "sb3_ppo.zip", "sb3_dqn.zip",
                 "sb3_dream_ppo.zip"):
        assert (ck / name).exists(), name
    per = json.loads((ck / "compare.json").read_text())
    assert per["evaluation"]["split"] == "test" and per["evaluation"]["base_seed"] == 1_000_000
    assert set(per["methods"]) == {"vmavc", "vmavc_mlp", "vmc_cma", "pgpe_vob", "sb3_ppo", "sb3_dqn", "sb3_dream", "random"}
    for m in ("vmavc", "vmavc_mlp", "vmc_cma", "pgpe_vob", "sb3_ppo", "sb3_dqn", "sb3_dream"):
        r = per["methods"][m]
        assert len(r["returns"]) == 3 and r["mean_return"] == pytest.approx(sum(r["returns"]) / 3)
        assert r["controller_sha256"]
    assert per["methods"]["vmavc_mlp"]["train"]["critic"] == "mlp"
    from vmavc.data.store import EpisodeStore

    with EpisodeStore(runs / "cartpole" / "seed0" / "data" / "cartpole" / "episodes.h5") as store:
        budget = store.n_steps
    dqn = per["methods"]["sb3_dqn"]["train"]
    # the world model's real steps: DQN (one env) stops on the step that reaches them
    assert dqn["identity"]["steps"] == budget and dqn["real_env_steps"] == dqn["decisions"] == budget
    ppo = per["methods"]["sb3_ppo"]["train"]  # PPO's 8 envs step together: stopped up to 7 steps under
    assert ppo["identity"]["steps"] == budget and budget - 8 < ppo["real_env_steps"] <= budget
    assert per["methods"]["sb3_dream"]["train"]["dream_steps"] >= 1024  # at least the smoke PPO's dream steps
    from vmavc.agents.ppo import SNAPSHOTS

    for m in ("vmavc", "vmavc_mlp"):  # Fig. 7's real return: every snapshot, the last one the final controller
        rc, r = per["methods"][m]["real_curve"], per["methods"][m]
        # the smoke PPO: 2 updates of 32 envs x 16 steps, fewer than SNAPSHOTS: the start and each update
        assert SNAPSHOTS > 2 and [c["step"] for c in rc] == [0, 512, 1024] and all(c["episodes"] == 2 for c in rc)
        assert rc[-1]["mean_return"] == pytest.approx(sum(r["returns"][:2]) / 2)
    v = per["gradient_variance"]
    assert set(v) == {"start", "end"} and set(v["end"]["variance_total"]) == {"none", "scalar", "vector"}
    report = json.loads((runs / "cartpole" / "comparison.json").read_text())
    agg = report["aggregate"]["mean_return"]
    assert agg["vmc_cma"]["per_seed"] == [per["methods"]["vmc_cma"]["mean_return"]]
    assert report["evaluation"]["base_seeds"] == {"0": 1_000_000}
    assert (runs / "cartpole" / "critics.png").stat().st_size > 3000
    assert "CMA-ES in the dream" in (runs / "cartpole" / "comparison.md").read_text()


def test_compare_again_evaluates_nothing_new(compared):
    runs, args, _ = compared
    ck = runs / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    before = json.loads((ck / "compare.json").read_text())["methods"]
    out = run_inproc("compare.py", *args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    after = json.loads((ck / "compare.json").read_text())["methods"]
    assert {m: r["seconds"] for m, r in after.items()} == {m: r["seconds"] for m, r in before.items()}
    assert "compare: seed 0" not in out.stdout  # nothing trained or flown again
    # --aggregate-only reads what was measured, whatever --methods says
    out = run_inproc("compare.py", "--seeds", "0", "--runs", runs, *SMOKE, "--methods", "random", "--aggregate-only",
                     "--note", "the random row from elsewhere", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((runs / "cartpole" / "comparison.json").read_text())
    assert set(report["aggregate"]["mean_return"]) == set(after)
    assert report["note"] == "the random row from elsewhere"
    line = one_error_line(run_inproc("compare.py", "--seeds", "0", "7", "--runs", runs, *SMOKE, "--aggregate-only",
                                     folder="tools"))
    assert "seed 7 has no" in line


def test_a_retrained_pgpe_controller_has_its_gradient_variance_measured_again(compared, tmp_path):
    runs, _, _ = compared
    shutil.copytree(runs / "cartpole" / "seed0", tmp_path / "cartpole" / "seed0")  # the fixture's run stays as it is
    ck = tmp_path / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    before = json.loads((ck / "compare.json").read_text())
    out = run_inproc("compare.py", "--seeds", "0", "--runs", tmp_path, *SMOKE, "--methods", "pgpe_vob", "--es.sigma0", "0.3",
                     folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    after = json.loads((ck / "compare.json").read_text())
    assert after["methods"]["pgpe_vob"]["controller_sha256"] != before["methods"]["pgpe_vob"]["controller_sha256"]
    for where in ("start", "end"):  # both at the new search's distributions (sigma0 0.3), not the old run's
        assert after["gradient_variance"][where]["variance_total"] != before["gradient_variance"][where]["variance_total"]
    assert after["methods"]["vmc_cma"] == before["methods"]["vmc_cma"]  # the other cells untouched


def test_compare_bad_method(tmp_path):
    line = one_error_line(run_inproc("compare.py", "--runs", tmp_path, "--methods", "vmavc", "dqn", folder="tools"))
    assert "unknown method 'dqn'" in line
    line = one_error_line(run_inproc("compare.py", "--runs", tmp_path, "--methods", "scripted", folder="tools"))
    assert "cartpole has no scripted reference" in line


def test_model_free_rows_on_a_fresh_seed_collect_the_real_data_and_train_no_world_model(tmp_path, monkeypatch):
    """The model-free rows read only the budget of the world model's real data: without rounds a
    fresh seed collects that data (the pipeline's first stage, the same episodes) and trains no
    V or M; with rounds (whose episodes a controller collects) the whole pipeline runs first."""
    import vmavc.pipeline
    from vmavc.config import resolve
    from vmavc.lab import compare

    out = run_inproc("compare.py", "--seeds", "0", "--runs", tmp_path, *SMOKE, "--data.episodes", "4",
                     "--methods", "random", "sb3_ppo_10x", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "cartpole" / "seed0"
    with h5py.File(run / "data" / "cartpole" / "episodes.h5") as f:
        assert len(f["episodes/length"]) == 4
        budget = int(f["episodes/length"][:].sum())
    ck = run / "checkpoints" / "cartpole"
    assert not any((ck / n).exists() for n in ("vae.pt", "mdnrnn.pt", "eval.json"))
    rep = json.loads((ck / "compare.json").read_text())
    assert list(rep["methods"]) == ["random", "sb3_ppo_10x"] and rep["methods"]["random"]["episodes"] == 3
    ppo = rep["methods"]["sb3_ppo_10x"]["train"]  # 10x the data's env steps (8 envs step together: up to 7 under)
    assert ppo["identity"]["steps"] == 10 * budget and 10 * budget - 8 < ppo["real_env_steps"] <= 10 * budget
    cost = json.loads((tmp_path / "cartpole" / "comparison.json").read_text())["cost"]["sb3_ppo_10x"]
    assert cost["real_env_steps"] == [ppo["real_env_steps"]]
    called = []
    monkeypatch.setattr(vmavc.pipeline, "main", lambda cfg: called.append(cfg.seed))
    cfg = resolve("cartpole", "smoke", root=tmp_path / "r", seed=3)
    compare.world_model(resolve("cartpole", "smoke", {"rounds": {"rounds": 1}}, root=tmp_path / "r", seed=3), ("random",))
    compare.world_model(cfg, ("random", "vmavc"))
    assert called == [3, 3]


def test_model_free_rows_on_a_budget_the_rounds_use_exactly_need_no_world_model(tmp_path):
    """Rounds that end exactly at a budget in steps (--data.steps with --rounds.steps) fix the
    model-free rows' real env steps without the world model: nothing is collected or trained but
    the rows, each on the budget; rounds of episodes (an upper bound only) need the pipeline."""
    from vmavc.config import resolve
    from vmavc.errors import VmavcError
    from vmavc.lab.methods import world_data

    out = run_inproc("compare.py", "--seeds", "0", "--runs", tmp_path, *SMOKE, "--data.episodes", "None",
                     "--data.steps", "1000", "--rounds.rounds", "1", "--rounds.episodes", "0", "--rounds.steps", "100",
                     "--methods", "random", "sb3_ppo", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "cartpole" / "seed0"
    assert not (run / "data" / "cartpole" / "episodes.h5").exists()
    ck = run / "checkpoints" / "cartpole"
    assert not any((ck / n).exists() for n in ("vae.pt", "mdnrnn.pt", "eval.json"))
    assert json.loads((ck / "config.json").read_text())["config"]["data"]["steps"] == 1000
    ppo = json.loads((ck / "compare.json").read_text())["methods"]["sb3_ppo"]["train"]
    assert ppo["identity"]["steps"] == 1000 and 1000 - 8 < ppo["real_env_steps"] <= 1000
    cfg = resolve("cartpole", "smoke", {"data": {"episodes": None, "steps": 1000}, "rounds": {"rounds": 1, "episodes": 1}},
                  root=tmp_path / "r", seed=1)
    with pytest.raises(VmavcError, match="not known yet"):
        world_data(cfg)


def _cell(ret: float, steps: int | None = None) -> dict:
    return {"mean_return": ret, "episodes": 3, "train": {} if steps is None else {"real_env_steps": steps, "seconds": 1.0}}


def test_cells_run_later_merge_into_a_comparison(tmp_path):
    """--into: a row run later on the seeds it lacked joins an existing comparison.json; the
    cells it held stand, the intervals are recomputed over all, and a conflicting cell, other
    evaluation episodes or a comparison whose stored intervals its values no longer give are refused."""
    from vmavc.lab import compare

    ev = {"name": "test", "episodes": 3, "base_seeds": {"1": 1000001, "2": 1000002}}
    old = [{"seed": 1, "methods": {"random": _cell(-500.0), "sb3_ppo": _cell(-480.0, 30)}},
           {"seed": 2, "methods": {"random": _cell(-498.0)}}]
    methods = ("sb3_ppo", "random")
    comparison = {"env": "acrobot", "seeds": [1, 2], "methods": {m: compare.METHODS[m] for m in methods},
                  "evaluation": ev, "aggregate": compare.aggregate(old, methods), "cost": compare.costs(old, methods, {}),
                  "note": "kept", "per_seed": [{"seed": r["seed"], **r["methods"]} for r in old]}
    into = tmp_path / "comparison.json"
    into.write_text(json.dumps(comparison))
    where = {"split": "test", "base_seed": 1000002, "episodes": 3}
    later = {"env": "acrobot", "seed": 2, "evaluation": where,
             "methods": {"sb3_ppo": {**_cell(-460.0, 31), "returns": [-460.0] * 3}, "random": _cell(-498.0)}}
    ck = tmp_path / "runs" / "acrobot" / "seed2" / "checkpoints" / "acrobot"
    ck.mkdir(parents=True)
    (ck / "compare.json").write_text(json.dumps(later))
    out = run_inproc("compare.py", "--env", "acrobot", "--seeds", "2", "--runs", tmp_path / "runs", "--into", into,
                     folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "merged: seed 2 sb3_ppo" in out.stdout
    got = json.loads(into.read_text())
    assert got["aggregate"]["mean_return"]["sb3_ppo"]["per_seed"] == [-480.0, -460.0]
    assert got["aggregate"]["mean_return"]["sb3_ppo"]["mean"] == -470.0
    assert got["aggregate"]["mean_return"]["random"]["per_seed"] == [-500.0, -498.0]
    assert got["cost"]["sb3_ppo"] == {"seeds": [1, 2], "real_env_steps": [30, 31], "dream_steps": [None, None],
                                      "seconds": [1.0, 1.0]}
    assert got["per_seed"][1] == {"seed": 2, "sb3_ppo": _cell(-460.0, 31), "random": _cell(-498.0)}  # no returns
    assert got["note"] == "kept" and got["evaluation"] == ev
    with pytest.raises(Exception, match="already holds another result"):
        compare.merge_cells(got, [{**later, "methods": {"random": _cell(-497.0)}}])
    with pytest.raises(Exception, match="not the comparison's episodes"):
        compare.merge_cells(got, [{**later, "evaluation": {**where, "base_seed": 1002}}])
    with pytest.raises(Exception, match="not one of the comparison's seeds"):
        compare.merge_cells(got, [{**later, "seed": 7}])
    tampered = {**got, "cost": {**got["cost"], "sb3_ppo": {**got["cost"]["sb3_ppo"], "real_env_steps": [30, 99]}}}
    with pytest.raises(Exception, match="not those of its own per-seed values"):
        compare.merge_cells(tampered, [])
    line = one_error_line(run_inproc("compare.py", "--env", "cartpole", "--seeds", "2", "--runs", tmp_path / "runs",
                                     "--into", into, folder="tools"))
    assert "is the comparison of 'acrobot', not --env 'cartpole'" in line
    # --cells: rows run again on the same world model, with the ones the comparison lacks; the shared
    # cells differ in what a rerun changes (its time), not in what they measured
    rerun = {**later, "methods": {"random": {**_cell(-498.0), "seconds": 7.0}, "pgpe_vob": _cell(-300.0)},
             "gradient_variance": {"start": {"variance_total": {"scalar": 2.0, "vector": 1.0}}}}
    with pytest.raises(Exception, match="already holds another result"):  # every cell, as before
        compare.merge_cells(got, [rerun])
    both = compare.merge_cells(got, [rerun], only=("pgpe_vob",))
    assert both["per_seed"][1]["pgpe_vob"] == _cell(-300.0) and both["per_seed"][1]["random"] == _cell(-498.0)
    assert both["gradient_variance"] == {"2": rerun["gradient_variance"]}  # the merged PGPE cell's
    other = {**rerun, "methods": {**rerun["methods"], "random": _cell(-470.0)}}  # another world model's
    with pytest.raises(Exception, match="not the comparison's world model"):
        compare.merge_cells(got, [other], only=("pgpe_vob",))
    # --new-seeds: a seed the comparison lacks joins it, flown on the episodes its rule gives
    new = {"env": "acrobot", "seed": 5, "evaluation": {"split": "test", "base_seed": 1000005, "episodes": 3},
           "methods": {"vmavc": _cell(-90.0), "random": _cell(-496.0)}}
    ck5 = tmp_path / "runs" / "acrobot" / "seed5" / "checkpoints" / "acrobot"
    ck5.mkdir(parents=True)
    (ck5 / "compare.json").write_text(json.dumps(new))
    (ck5 / "eval.json").write_text(json.dumps({"real_env_steps": 40}))
    args = ("compare.py", "--env", "acrobot", "--seeds", "5", "--runs", tmp_path / "runs", "--into", into)
    line = one_error_line(run_inproc(*args, folder="tools"))
    assert "seed 5 is not one of the comparison's seeds [1, 2] (--new-seeds adds it)" in line
    out = run_inproc(*args, "--new-seeds", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "merged: seed 5 vmavc, seed 5 random; seed 5 is new" in out.stdout
    grown = json.loads(into.read_text())
    assert grown["seeds"] == [1, 2, 5] and grown["evaluation"]["base_seeds"] == {"1": 1000001, "2": 1000002, "5": 1000005}
    assert grown["aggregate"]["mean_return"]["random"]["per_seed"] == [-500.0, -498.0, -496.0]
    assert grown["aggregate"]["mean_return"]["vmavc"]["per_seed"] == [-90.0]
    assert grown["aggregate"]["mean_return"]["sb3_ppo"] == got["aggregate"]["mean_return"]["sb3_ppo"]  # no new cell
    assert grown["cost"]["vmavc"]["real_env_steps"] == [40] and grown["cost"]["random"]["seeds"] == [1, 2, 5]
    assert grown["per_seed"][2] == {"seed": 5, "vmavc": _cell(-90.0), "random": _cell(-496.0)}
    assert grown["critic_curves"] == {"avf": [], "mlp": [], "real": {"avf": [], "mlp": []}}  # no PPO run on file
    compare.check_aggregates(grown)  # its stored aggregates are its own per-seed values'
    with pytest.raises(Exception, match="not the comparison's episodes"):  # seed 6 flown on seed 5's episodes
        compare.merge_cells(got, [{**new, "seed": 6}], new_seeds={6: 40})


def test_model_free_rows_carry_over_to_a_comparison_on_new_world_models(tmp_path):
    """--into with --carry: a comparison run again on new world models takes the model-free
    rows of the old one (same env and episodes), not its model-based ones; an edited source,
    another env's or a missing seed is refused."""
    from vmavc.lab import compare

    ev = {"name": "test", "episodes": 3, "base_seeds": {"1": 1000001, "2": 1000002}}

    def comparison(per_seed, methods, world):
        return {"env": "acrobot", "seeds": [1, 2], "methods": {m: compare.METHODS[m] for m in methods},
                "evaluation": ev, "aggregate": compare.aggregate(per_seed, methods),
                "cost": compare.costs(per_seed, methods, world),
                "per_seed": [{"seed": r["seed"], **r["methods"]} for r in per_seed]}

    old = comparison([{"seed": 1, "methods": {"vmavc": _cell(-120.0), "sb3_dqn": _cell(-500.0, 30), "random": _cell(-500.0)}},
                      {"seed": 2, "methods": {"vmavc": _cell(-110.0), "sb3_dqn": _cell(-490.0, 31), "random": _cell(-498.0)}}],
                     ("vmavc", "sb3_dqn", "random"), {1: 30, 2: 31})
    new = comparison([{"seed": 1, "methods": {"vmavc": _cell(-90.0)}}, {"seed": 2, "methods": {"vmavc": _cell(-88.0)}}],
                     ("vmavc",), {1: 30, 2: 31})
    src, into = tmp_path / "old.json", tmp_path / "comparison.json"
    src.write_text(json.dumps(old))
    into.write_text(json.dumps(new))
    args = ("--env", "acrobot", "--seeds", "1", "2", "--runs", tmp_path / "runs", "--into", into, "--carry", src)
    out = run_inproc("compare.py", *args, "--methods", "sb3_dqn", "random", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(into.read_text())
    assert list(got["methods"]) == ["vmavc", "sb3_dqn", "random"]
    assert got["aggregate"]["mean_return"]["vmavc"]["per_seed"] == [-90.0, -88.0]  # the new world models' row stands
    assert got["aggregate"]["mean_return"]["sb3_dqn"]["per_seed"] == [-500.0, -490.0]
    assert got["aggregate"]["mean_return"]["random"]["mean"] == -499.0
    assert got["cost"]["sb3_dqn"]["real_env_steps"] == [30, 31] and got["cost"]["vmavc"]["real_env_steps"] == [30, 31]
    line = one_error_line(run_inproc("compare.py", *args, "--methods", "vmavc", folder="tools"))
    assert "only the model-free rows" in line and "'vmavc'" in line
    with pytest.raises(Exception, match="not one of the source comparison's seeds"):
        compare.carried_reports(old, ("random",), (1, 7))
    edited = {**old, "per_seed": [{**old["per_seed"][0], "random": _cell(-400.0)}, old["per_seed"][1]]}
    with pytest.raises(Exception, match="not those of its own per-seed values"):
        compare.carried_reports(edited, ("random",), (1, 2))
    src.write_text(json.dumps({**old, "env": "cartpole"}))
    line = one_error_line(run_inproc("compare.py", *args, "--methods", "random", folder="tools"))
    assert "--carry" in line and "is the comparison of 'cartpole'" in line
    line = one_error_line(run_inproc("compare.py", "--env", "acrobot", "--carry", src, folder="tools"))
    assert "it needs --into" in line


def test_dreamer_cells_trained_apart_join_a_comparison_on_their_world_models_steps(tmp_path):
    """--into with --dreamer-cells: DreamerV3 cells (python -m vmavc.lab.dreamer cell) join a
    comparison as its dreamerv3 row, each on a seed it holds, with the cell's outcomes, steps and
    time; a cell on other episodes, on another budget than its seed's world model or on a seed the
    comparison lacks is refused, and the file is left as it was."""
    from vmavc.lab import compare, dreamer

    ev = {"name": "test", "episodes": 2, "base_seeds": {"3": 1000003, "4": 1000004}}
    old = [{"seed": 3, "methods": {"vmavc": {**_cell(1.3), "success_rate": 0.9}}},
           {"seed": 4, "methods": {"vmavc": {**_cell(1.2), "success_rate": 0.8}}}]
    keys = ("mean_return", "success_rate")
    comparison = {"env": "penetration", "seeds": [3, 4], "methods": {"vmavc": compare.METHODS["vmavc"]},
                  "evaluation": ev, "aggregate": compare.aggregate(old, ("vmavc",), keys),
                  "cost": compare.costs(old, ("vmavc",), {3: 95557, 4: 99846}),
                  "per_seed": [{"seed": r["seed"], **r["methods"]} for r in old]}
    into, cells = tmp_path / "comparison.json", tmp_path / "dreamerv3_cells.json"
    into.write_text(json.dumps(comparison))
    ident = {"algo": "dreamer_v3", "env": "penetration", "obs": "ego4zt", "steps": 95557, "seed": 3}
    cell = {"seed": 3, "real_env_steps": 95557, "mean_return": -0.5, "success_rate": 0.25, "episodes": 2,
            "reset_seeds": "episode_seed(1000003, i)", "gradient_steps": 715, "train_seconds": 6000.0, "resumes": 1,
            "identity": ident, "changes": {}, "overrides": [], "machine": "machine D"}
    cells.write_text(json.dumps({"env": "penetration", "method": "dreamerv3", "cells": [cell]}))
    args = ("compare.py", "--env", "penetration", "--runs", tmp_path / "runs", "--into", into, "--dreamer-cells", cells)
    out = run_inproc(*args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "merged: seed 3 dreamerv3" in out.stdout
    got = json.loads(into.read_text())
    assert list(got["methods"]) == ["vmavc", "dreamerv3"]
    assert got["aggregate"]["success_rate"]["dreamerv3"]["per_seed"] == [0.25]
    assert got["aggregate"]["success_rate"]["vmavc"]["per_seed"] == [0.9, 0.8]  # unchanged
    assert got["cost"]["dreamerv3"] == {"seeds": [3], "real_env_steps": [95557], "dream_steps": [None], "seconds": [6000.0]}
    assert got["per_seed"][0]["dreamerv3"]["train"]["gradient_steps"] == 715
    assert got["per_seed"][0]["dreamerv3"]["train"]["machine"] == "machine D"
    compare.check_aggregates(got)
    before = into.read_text()
    for bad, message in (({"reset_seeds": "episode_seed(1003, i)"}, "not the comparison's 2 episode_seed(1000003, i)"),
                         ({"episodes": 200}, "flown on 200 episodes"),
                         ({"identity": {**ident, "steps": 33000}}, "budget is 33000 real env steps, not its world model's 95557"),
                         ({"seed": 7}, "seed 7 is not one of the comparison's seeds [3, 4]")):
        cells.write_text(json.dumps({"env": "penetration", "method": "dreamerv3", "cells": [{**cell, **bad}]}))
        assert message in one_error_line(run_inproc(*args, folder="tools"))
    cells.write_text(json.dumps({"env": "cartpole", "method": "dreamerv3", "cells": [cell]}))
    assert "not dreamerv3 of 'penetration'" in one_error_line(run_inproc(*args, folder="tools"))
    with pytest.raises(Exception, match="no model-based row on seed 3"):  # no world model: no budget to hold it to
        dreamer.comparison_reports({"env": "penetration", "method": "dreamerv3", "cells": [cell]},
                                   {**comparison, "cost": {}})
    assert into.read_text() == before
    line = one_error_line(run_inproc("compare.py", "--env", "penetration", "--dreamer-cells", cells, folder="tools"))
    assert "it needs --into" in line


def test_report_tables_every_compared_env(compared):
    from vmavc.lab import report

    runs, _, _ = compared
    md = report.build(runs)
    agg = json.loads((runs / "cartpole" / "comparison.json").read_text())["aggregate"]["mean_return"]
    assert "## Table 1: classic control" in md and "| method | CartPole-v0 |" in md
    found = report.comparisons(runs)
    found["cartpole"]["note"] = "rows carried over"  # compare.py --note: printed under the env's heading
    assert "### CartPole-v0\n\nNote: rows carried over\n\nWhat each method spent" in report.build(runs, found)
    row = next(line for line in md.splitlines() if line.startswith("| CMA-ES in the dream"))
    assert f"1 seed: {agg['vmc_cma']['per_seed'][0]:.1f}" in row
    means = {m: a["mean"] for m, a in agg.items() if m != "random"}  # the best trained row in bold, unless tied
    top = [m for m, v in means.items() if v == max(means.values())]
    table1, by_seed = md.split("## Every seed, by seed\n")  # Table 1, and again by seed at the end
    for part in (table1, by_seed):
        bold = [line for line in part.splitlines() if line.startswith("| ") and "| **" in line]
        assert len(bold) == (1 if len(top) == 1 else 0)
    with pytest.raises(Exception, match="no <env>/comparison.json"):
        report.build(runs / "cartpole" / "seed0")
    # what each method spent: a model-based row its world model's real steps, a model-free row its own
    cost = json.loads((runs / "cartpole" / "comparison.json").read_text())["cost"]
    ck = runs / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    world = json.loads((ck / "eval.json").read_text())["real_env_steps"]
    sb3 = json.loads((ck / "compare.json").read_text())["methods"]["sb3_ppo"]["train"]["real_env_steps"]
    assert cost["vmc_cma"]["real_env_steps"] == [world] and cost["sb3_ppo"]["real_env_steps"] == [sb3]
    assert cost["random"]["real_env_steps"] == [0] and cost["sb3_ppo"]["dream_steps"] == [None]
    assert f"| SB3 PPO from pixels, same real steps | {sb3:,} | - |" in md
    report.main(report.Config(runs=runs))  # report.md and the page beside it
    assert (runs / "report.md").read_text() == md
    for name in ("critics_cartpole.png", "cartpole_attention.png", "cartpole_dream_compare.png", "cartpole_efficiency.png"):
        assert f"(img/{name})" in md and (runs / "img" / name).stat().st_size > 3000
    # the results alone (comparison.json and the figures beside it, no seed folders) rebuild the same report
    results = runs.parent / "results"
    (results / "cartpole").mkdir(parents=True)
    for name in ("comparison.json", "attention.png", "dream_compare.png"):
        shutil.copyfile(runs / "cartpole" / name, results / "cartpole" / name)
    report.main(report.Config(runs=results, out=runs.parent / "docs" / "report.md"))
    assert (runs.parent / "docs" / "report.md").read_text() == md
    assert (runs.parent / "docs" / "img" / "critics_cartpole.png").stat().st_size > 3000
    assert not (results / "report.html").exists()  # no trained seed there: no page
    assert "the real return on the first 2 episodes of each seed's range, 1 and 1 seeds" in md
    # Fig. 7 from a rerun of the two PPO rows, where the env's results have one beside them
    shutil.copyfile(runs / "cartpole" / "comparison.json", results / "cartpole" / "fig7.json")
    md = report.build(results, out_dir=runs.parent / "docs")
    assert "from a rerun of the two PPO rows on the same world models" in md
    page = (runs / "report.html").read_text()
    assert "CartPole-v0: real test episode" in page and "Table 1: classic control" in page


def test_compare_runs_the_seeds_as_ray_tasks(smoke_run, tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):  # two seeds' roots (the same smoke world model, each flown on its own seed's range)
        shutil.copytree(smoke_run, runs / "cartpole" / f"seed{seed}")
    out = run_inproc("compare.py", "--seeds", "0", "1", "--runs", runs, *SMOKE, "--methods", "vmavc", "random",
                     "--ray", folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((runs / "cartpole" / "comparison.json").read_text())
    assert [r["seed"] for r in report["per_seed"]] == [0, 1]
    for seed in (0, 1):
        per = json.loads((runs / "cartpole" / f"seed{seed}" / "checkpoints" / "cartpole" / "compare.json").read_text())
        assert per["evaluation"]["base_seed"] == 1_000_000 + seed
        assert report["aggregate"]["mean_return"]["vmavc"]["per_seed"][seed] == per["methods"]["vmavc"]["mean_return"]


def test_a_failing_seed_under_ray_is_reported_and_the_others_finish(smoke_run, tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        shutil.copytree(smoke_run, runs / "cartpole" / f"seed{seed}")
    broken = runs / "cartpole" / "seed1" / "checkpoints" / "cartpole" / "controller.pt"
    broken.write_bytes(b"not a checkpoint")
    args = ("--seeds", "0", "1", "--runs", runs, *SMOKE, "--methods", "vmavc", "random", "--ray")
    line = one_error_line(run_inproc("compare.py", *args, folder="tools"))
    assert "1 of 2 seeds failed (seed 1:" in line and "run the same command again" in line
    report = json.loads((runs / "cartpole" / "comparison.json").read_text())
    assert report["seeds"] == [0] and set(report["failed"]) == {"1"}
    assert set(report["aggregate"]["mean_return"]) == {"vmavc", "random"}
    shutil.copyfile(smoke_run / "checkpoints" / "cartpole" / "controller.pt", broken)  # mended: the same command
    out = run_inproc("compare.py", *args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((runs / "cartpole" / "comparison.json").read_text())
    assert report["seeds"] == [0, 1] and report["failed"] == {}


def test_a_ray_task_killed_mid_training_resumes_where_it_stopped(compared, smoke_run, tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    shutil.copytree(smoke_run, runs / "cartpole" / "seed0")
    ck = runs / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    args = ("--seeds", "0", "--runs", runs, *SMOKE, "--methods", "vmavc_mlp", "--ray", "--ray-retries", "0",
            "--ppo.checkpoint-seconds", "0", "--curve-episodes", "0")
    monkeypatch.setenv("VMAVC_KILL_AT", "controller_mlp_last:1")  # the worker dies after its first resume point
    line = one_error_line(run_inproc("compare.py", *args, folder="tools"))
    assert "seed 0" in line and "every seed failed" in line
    assert (ck / "controller_mlp_last.pt").exists() and not (ck / "controller_mlp.pt").exists()
    monkeypatch.delenv("VMAVC_KILL_AT")
    out = run_inproc("compare.py", *args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    assert not (ck / "controller_mlp_last.pt").exists()
    done = compared[0] / "cartpole" / "seed0" / "checkpoints" / "cartpole" / "controller_mlp.pt"  # never killed
    wa, wb = (torch.load(p, weights_only=False)["state_dict"] for p in (done, ck / "controller_mlp.pt"))
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_temperature_sweep_trains_one_controller_per_tau_and_the_report_tables_it(compared):
    from vmavc.checkpoint import load_checkpoint
    from vmavc.lab import report

    runs, _, _ = compared
    args = ("--env", "cartpole", "--seeds", "0", "--runs", runs, *SMOKE, "--taus", "0.5", "2.0")
    out = run_inproc("temperature.py", *args, folder="tools")
    assert out.returncode == 0, out.stderr[-3000:]
    ck = runs / "cartpole" / "seed0" / "checkpoints" / "cartpole"
    for tau in (0.5, 2.0):  # each controller trained in a dream at its own tau
        c = load_checkpoint(ck / f"controller_tau{tau:g}.pt")
        assert c["train_state"]["complete"] and c["train_state"]["identity"]["dream"]["temperature"] == tau
    per_seed = json.loads((ck / "temperature.json").read_text())
    cfg = json.loads((ck / "config.json").read_text())["config"]
    assert per_seed["evaluation"]["base_seed"] == 1000000  # the held-out range of seed 0
    assert set(per_seed["taus"]) == {"0.5", "2"}
    for t in per_seed["taus"].values():
        assert t["real"]["episodes"] == cfg["eval"]["episodes"] and t["real_return"] == t["real"]["mean_return"]
    agg = json.loads((runs / "cartpole" / "temperature.json").read_text())["aggregate"]
    assert agg["real_return"]["0.5"]["per_seed"] == [per_seed["taus"]["0.5"]["real_return"]]
    assert agg["dream_return"]["2"]["per_seed"] == [per_seed["taus"]["2"]["dream_return"]]
    # again: nothing trained or flown again
    before = (ck / "temperature.json").stat().st_mtime_ns, (ck / "controller_tau2.pt").stat().st_mtime_ns
    assert run_inproc("temperature.py", *args, folder="tools").returncode == 0
    assert ((ck / "temperature.json").stat().st_mtime_ns, (ck / "controller_tau2.pt").stat().st_mtime_ns) == before
    md = report.build(runs)
    row = next(line for line in md.splitlines() if line.startswith("| 0.5 |"))
    assert f"| {per_seed['taus']['0.5']['real_return']:.1f} [" in row
    assert (runs / "img" / "cartpole_temperature.png").stat().st_size > 3000
    assert "(img/cartpole_temperature.png)" in md
    for bad, why in ((("--taus", "0"),  "must be in (0, 100]"), (("--taus", "1", "1"), "a temperature twice")):
        line = one_error_line(run_inproc("temperature.py", "--runs", runs, "--seeds", "0", *bad, folder="tools"))
        assert why in line


def test_a_methods_interval_does_not_depend_on_the_other_rows():
    a = interval_estimates({"vmavc": [1.0, 5.0, 2.0, 9.0, 4.0]}, reps=500)
    b = interval_estimates({"random": [0.0, 3.0, 1.0, 7.0, 2.0], "vmavc": [1.0, 5.0, 2.0, 9.0, 4.0]}, reps=500)
    assert a["vmavc"] == b["vmavc"]
    assert interval_estimates({"vmavc": [1.0, 5.0, 2.0, 9.0, 4.0]}, reps=500) == a  # reproducible
    state = np.random.get_state()[1].copy()
    interval_estimates({"vmavc": [1.0, 5.0, 2.0, 9.0, 4.0]}, reps=500)
    assert (np.random.get_state()[1] == state).all()  # numpy's global generator left as it was
    assert a["vmavc"]["mean_ci"] != [3.0, 3.0]  # a real interval, not collapsed
