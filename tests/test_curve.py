"""The curve of real return against real env steps: points of comparisons and experiments, a
row at another budget on its row's line, the floors as lines, the figure and the table."""

from __future__ import annotations

import json

import pytest

from vmavc import VmavcError
from vmavc.lab import curve


def _comparison(env: str, steps: int, vmavc: list[float], dqn: list[float]) -> dict:
    seeds = list(range(1, len(vmavc) + 1))

    def agg(xs):
        return {"mean": sum(xs) / len(xs), "mean_ci": [min(xs), max(xs)], "per_seed": xs, "seeds": len(xs)}

    return {"env": env, "aggregate": {"mean_return": {"vmavc": agg(vmavc), "sb3_dqn": agg(dqn),
                                                      "sb3_dqn_10x": agg(dqn[:2]), "vmc_cma": agg(vmavc),
                                                      "random": agg([20.0, 22.0])}},
            "cost": {"vmavc": {"seeds": seeds, "real_env_steps": [steps] * len(seeds)},
                     "sb3_dqn": {"seeds": seeds, "real_env_steps": [steps + 2] * len(seeds)},
                     "sb3_dqn_10x": {"seeds": seeds[:2], "real_env_steps": [10 * steps] * 2},
                     "vmc_cma": {"seeds": seeds, "real_env_steps": [steps] * len(seeds)},
                     "random": {"seeds": seeds, "real_env_steps": [None] * len(seeds)}}}


def test_points_of_comparisons_and_experiments_make_one_line_per_row(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps(_comparison("cartpole", 45_000, [200.0, 200.0, 190.0], [30.0, 90.0, 60.0])))
    e = tmp_path / "experiment.json"
    e.write_text(json.dumps({"env": "cartpole", "rows": [{"seed": 41, "mean_return": 199.0, "real_env_steps": 8_000},
                                                         {"seed": 42, "mean_return": 195.0, "real_env_steps": 9_000}]}))
    d = tmp_path / "dreamer.json"
    d.write_text(json.dumps({"env": "cartpole", "method": "dreamerv3",
                             "cells": [{"seed": 1, "real_env_steps": 10_000, "mean_return": 25.0}]}))
    assert curve.build([d], "cartpole")["points"]["dreamerv3"][0]["per_seed"] == [25.0]
    c = curve.build([a, e], "cartpole")
    assert list(c["points"]) == ["vmavc", "sb3_dqn"]  # the rows in the same dream (vmc_cma) are the comparison's
    v = c["points"]["vmavc"]
    assert [p["steps"] for p in v] == [8_500.0, 45_000.0]  # by real steps, the experiment's first
    assert v[0]["per_seed"] == [199.0, 195.0] and v[0]["seeds"] == [41, 42] and v[0]["steps_range"] == [8_000, 9_000]
    assert v[0]["mean_ci"][0] <= 197.0 <= v[0]["mean_ci"][1]  # an interval of its own (rliable) round the mean
    assert v[1]["mean"] == pytest.approx(590 / 3) and v[1]["mean_ci"] == [190.0, 200.0]  # the comparison's own
    dqn = c["points"]["sb3_dqn"]
    assert [p["steps"] for p in dqn] == [45_002.0, 450_000.0]  # the 10x row: a point of DQN's line
    assert c["floors"]["random"]["mean"] == 21.0
    png = curve.figure(c, tmp_path / "curve.png", "t", curve.labels(), curve.order())
    assert png.stat().st_size > 10_000
    lines = curve.table(c, curve.labels())
    assert len(lines) == 2 + 4 and "8,000-9,000" in lines[2] and "199.0, 195.0" in lines[2]


def test_a_curve_refuses_files_of_another_env_or_kind(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps(_comparison("acrobot", 30_000, [-90.0], [-200.0])))
    with pytest.raises(VmavcError, match="of env 'acrobot', not 'cartpole'"):
        curve.build([a], "cartpole")
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"env": "cartpole", "something": 1}))
    with pytest.raises(VmavcError, match="neither a comparison, an experiment nor a row's cells"):
        curve.build([b], "cartpole")
    with pytest.raises(VmavcError, match="no such results file"):
        curve.build([tmp_path / "none.json"], "cartpole")


def test_the_curve_tool_checks_every_budget_before_running(tmp_path):
    from conftest import one_error_line, run_inproc

    out = run_inproc("curve.py", "--env", "cartpole", "--budgets", "10000", "0", "--runs", tmp_path, folder="tools")
    assert "--budgets must be positive, got 0" in one_error_line(out)
    out = run_inproc("curve.py", "--env", "cartpole", "--budgets", "3000", "--runs", tmp_path, folder="tools")
    assert "leave nothing" in one_error_line(out) or "may give as few" in one_error_line(out)
    assert not (tmp_path / "b10000").exists()


def test_the_targets_tool_prints_each_figure_beside_its_target(tmp_path):
    from conftest import run_inproc

    def experiment(path, seeds, steps, returns, seconds):
        path.write_text(json.dumps({"env": "cartpole", "rows": [
            {"seed": s, "real_env_steps": n, "mean_return": r, "pipeline_seconds": t, "stage_seconds": {"vae": t / 2}}
            for s, n, r, t in zip(seeds, steps, returns, seconds)]}))
        return path

    a = experiment(tmp_path / "a.json", [41, 42, 43], [8_000, 9_500, 10_000], [200.0, 199.0, 196.0], [600, 700, 650])
    b = experiment(tmp_path / "b.json", [44, 45], [7_000, 10_200], [200.0, 190.0], [600, 650])
    base = experiment(tmp_path / "p.json", [1], [46_181], [200.0], [1300])
    out = run_inproc("targets.py", "--env", "cartpole", "--experiments", a, b, "--baseline", base, folder="tools")
    lines = out.stdout.splitlines()
    assert "seeds [41, 42, 43, 44, 45]" in lines[0]
    assert "7,000-10,200" in lines[1] and lines[1].endswith("MISSED")  # seed 45 passed the budget
    assert "200.0, 199.0, 196.0, 200.0, 190.0" in lines[2] and lines[2].endswith("MISSED")
    assert "640 s / 1300 s = 0.49x" in lines[3] and lines[3].endswith("met")
    dup = run_inproc("targets.py", "--env", "cartpole", "--experiments", a, a, folder="tools")
    assert "seed 41 is in two experiment files" in dup.stderr


def test_the_targets_of_the_paper_budget_on_the_penetration_mission_with_the_dreams_calibration(tmp_path):
    from conftest import run_inproc

    def cal(predicted, real, ratio):
        return {"predicted_success_rate": predicted, "success_rate": real, "p_failure_over_failures": ratio}

    rows = [{"seed": s, "real_env_steps": n, "success_rate": r, "shot_down_rate": d, "pipeline_seconds": 5000,
             "stage_seconds": {"mdnrnn": 2000}, "calibration": {**cal(r + g, r, x), "done_head": cal(r - 0.1, r, 0.5),
                                                                "dream_rollouts": {"success_rate": r - 0.02}}}
            for s, n, r, d, g, x in [(41, 99_000, 0.97, 0.02, 0.01, 1.2), (42, 101_000, 0.91, 0.05, -0.04, 0.95)]]
    a = tmp_path / "a.json"
    a.write_text(json.dumps({"env": "penetration", "preset": "paper", "rows": rows}))
    out = run_inproc("targets.py", "--env", "penetration", "--experiments", a, folder="tools")
    lines = out.stdout.splitlines()
    assert "the paper preset, seeds [41, 42]" in lines[0]
    assert "99,000-101,000" in lines[1] and not lines[1].endswith(("met", "MISSED"))  # no budget at the paper's
    assert "mean success_rate >= 0.95" in lines[2] and "0.940 [" in lines[2] and lines[2].endswith("MISSED")
    assert "0.970, 0.910" in lines[3] and lines[3].endswith("MISSED")  # seed 42 below 0.92
    assert "0.035 (0.020, 0.050)" in lines[4] and lines[4].endswith("MISSED")  # shot down, mean over 0.03
    assert "+0.010, -0.040" in lines[5] and lines[5].endswith("MISSED")  # seed 42's prediction 4 points off
    assert "1.20, 0.95" in lines[6] and lines[6].endswith("met")
    assert "dream's own rollouts (temperature 1)" in lines[7] and "-0.020, -0.020" in lines[7]  # a second reading
    assert lines[7].endswith("met")
    assert "-0.100, -0.100" in lines[8] and "0.50, 0.50" in lines[9]  # the done head's own reading, no verdict
    assert lines[10].startswith("seeds >= 5") and lines[10].endswith("MISSED")
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"env": "penetration", "rows": [{**rows[0], "seed": 43}]}))  # no preset: the default
    mixed = run_inproc("targets.py", "--env", "penetration", "--experiments", a, b, folder="tools")
    assert "several presets (default, paper)" in mixed.stderr
    other = run_inproc("targets.py", "--env", "cartpole", "--experiments", a, folder="tools")
    assert "is an experiment of 'penetration', not of --env cartpole" in other.stderr
    c = tmp_path / "c.json"
    c.write_text(json.dumps({"env": "cartpole", "preset": "paper", "rows": []}))
    none = run_inproc("targets.py", "--env", "cartpole", "--experiments", c, folder="tools")
    assert "no targets for env 'cartpole' with preset 'paper'" in none.stderr
