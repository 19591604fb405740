"""The report (vmavc.lab.report, tools/report.py): its tables by seed, the committed report
rebuilt from the committed results, and the documents it does not write (the README, kept a
user's document of at most 200 lines)."""

from __future__ import annotations

import json
import re

import pytest
from conftest import REPO, run_script

from vmavc.lab import report

README_LINES = 200


def _agg(mean, lo, hi, n):
    return {"mean": mean, "iqm": mean, "mean_ci": [lo, hi], "iqm_ci": [lo, hi], "per_seed": [], "seeds": n}


@pytest.fixture()
def runs(tmp_path):
    """Two comparisons by hand: CartPole-v0 (seeds 1-3, rows on some seeds only) and the
    penetration mission (seeds 3-4, CMA-ES on seed 4 alone)."""
    ev = {"name": "test", "episodes": 2, "test": "episode_seed(seed + 1000000, i)"}
    cartpole = {"env": "cartpole", "seeds": [1, 2, 3], "evaluation": ev,
                "aggregate": {"mean_return": {"vmavc": _agg(200.0, 200.0, 200.0, 3), "sb3_ppo_10x": _agg(192.49, 190.0, 194.98, 2),
                                              "sb3_dqn_10x": _agg(150.0, 150.0, 150.0, 1)}},
                "per_seed": [{"seed": 1, "vmavc": {"mean_return": 200.0}, "sb3_ppo_10x": {"mean_return": 194.98}},
                             {"seed": 2, "vmavc": {"mean_return": 200.0}, "sb3_ppo_10x": {"mean_return": 190.0},
                              "sb3_dqn_10x": {"mean_return": 150.0}},
                             {"seed": 3, "vmavc": {"mean_return": 200.0}}]}
    rates = {"success_rate": (0.9, 0.8), "shot_down_rate": (0.1, 0.15), "fuel_out_rate": (0.0, 0.05)}
    pen = {"env": "penetration", "seeds": [3, 4], "evaluation": ev,
           "aggregate": {"mean_return": {"vmavc": _agg(1.0, 0.9, 1.1, 2), "vmc_cma": _agg(0.1, 0.1, 0.1, 1)},
                         **{k: {"vmavc": _agg(sum(v) / 2, min(v), max(v), 2), "vmc_cma": _agg(v[1] / 2, v[1] / 2, v[1] / 2, 1)}
                            for k, v in rates.items()}},
           "per_seed": [{"seed": 3, "vmavc": {k: v[0] for k, v in rates.items()}},
                        {"seed": 4, "vmavc": {k: v[1] for k, v in rates.items()}, "vmc_cma": {k: v[1] / 2 for k, v in rates.items()}}]}
    for c in (cartpole, pen):
        (tmp_path / c["env"]).mkdir()
        (tmp_path / c["env"] / "comparison.json").write_text(json.dumps(c))
    return tmp_path


def test_the_report_ends_with_both_tables_by_seed(runs):
    report.main(report.Config(runs=runs, out=runs / "report.md"))
    md = (runs / "report.md").read_text()
    by_seed = md[md.index("## Every seed, by seed\n"):]
    assert (
        "| method | CartPole-v0 (seeds 1-3) |\n|---|---|\n"
        "| PPO in the dream, AVF critic (VMAV-C) | **200.0 [200.0, 200.0], IQM 200.0; 200.0 on every seed** |\n"
        # 194.98 is under CartPole-v0's solved bar of 195 (its spec's): never printed as 195.0
        "| SB3 PPO from pixels, 10x the real steps | 192.5 [190.0, 194.98], IQM 192.5; 194.98 / 190.0 (2 seeds) |\n"
        "| SB3 DQN from pixels, 10x the real steps | 150.0 [150.0, 150.0], IQM 150.0; 150.0 (seed 2 only) |\n") in by_seed
    assert (
        "| method | success [95% CI] | per seed (3, 4) | shot down [95% CI] | per seed (3, 4) "
        "| fuel out [95% CI] | per seed (3, 4) |\n"
        "|---|---|---|---|---|---|---|\n"
        "| PPO in the dream, AVF critic (VMAV-C) | **85.0 [80.0, 90.0]** | 90.0 / 80.0 | 12.5 [10.0, 15.0] | 10.0 / 15.0 "
        "| 2.5 [0.0, 5.0] | 0.0 / 5.0 |\n"
        "| CMA-ES in the dream (World Models' VM-C) | 40.0 [40.0, 40.0] (seed 4) | - / 40.0 | **7.5 [7.5, 7.5] (seed 4)** | - / 7.5 "
        "| 2.5 [2.5, 2.5] (seed 4) | - / 2.5 |\n") in by_seed
    assert "| 192.5 [190.0, 194.98]<br>IQM 192.5; 2 seeds: " in md[:md.index("## Every seed, by seed")]  # Table 1's cell too


def test_the_solved_bar_comes_from_the_envs_spec():
    import gymnasium as gym

    from vmavc.envs import env_names, get_spec

    for env in env_names():
        spec = get_spec(env)
        if spec.solved is not None and spec.solved[0] == "mean_return":  # a gymnasium env's reward_threshold
            assert report._threshold(env) == spec.solved[1] == gym.spec(spec.gym_id).reward_threshold
        else:
            assert report._threshold(env) is None
    assert report._number(194.98, 195.0) == "194.98" and report._number(194.98, None) == "195.0"


def test_the_report_writes_no_readme(runs, tmp_path, monkeypatch):
    """The report writes the report, its figures and the page, never a README: not the repo's,
    not one beside the runs or in the current folder, and it has no option for one."""
    old = "# x\n\n<!-- report:table1 -->\nold\n<!-- /report:table1 -->\n\n<!-- report:table2 -->\n<!-- /report:table2 -->\n"
    for folder in (runs, runs.parent):
        (folder / "README.md").write_text(old)
    repo_readme = (REPO / "README.md").read_bytes()
    monkeypatch.chdir(runs.parent)
    report.main(report.Config(runs=runs, out=runs / "report.md"))
    assert (runs / "README.md").read_text() == (runs.parent / "README.md").read_text() == old
    assert (REPO / "README.md").read_bytes() == repo_readme
    assert "readme" not in {f.lower() for f in report.Config.__dataclass_fields__}
    out = run_script("report.py", "--runs", runs, "--out", runs / "again.md", "--readme", runs / "README.md", folder="tools")
    assert out.returncode != 0 and not (runs / "again.md").exists()  # an unknown option: nothing written
    assert (runs / "README.md").read_text() == old
    recipe = re.search(r"^report:.*\n((?:\t.*\n)+)", (REPO / "Makefile").read_text(), re.M)
    assert recipe and "tools/report.py" in recipe.group(1) and "readme" not in recipe.group(1).lower()


def test_the_readme_is_a_users_document_within_200_lines():
    text = (REPO / "README.md").read_text()
    n = len(text.splitlines())
    assert n <= README_LINES, f"README.md has {n} lines, over {README_LINES}: results and history go to docs/results.md"
    assert "<!-- report:" not in text  # no tables written into it
    assert "docs/report.md" in text and "docs/results.md" in text


def test_make_report_rebuilds_the_committed_report(tmp_path):
    """The committed docs/report.md is what the committed results in docs/results/ give (the
    figures drawn into a temporary folder, the committed ones left alone)."""
    committed = (REPO / "docs" / "report.md").read_text()
    assert report.build(REPO / "docs" / "results", out_dir=tmp_path) == committed, \
        "docs/report.md is not what `make report` writes from docs/results/: run `make report`"


def _point(method, mean, lo, hi, steps, n):
    return {"method": method, "steps": float(sum(steps) / 2), "steps_range": list(steps), "mean": mean,
            "mean_ci": [lo, hi], "per_seed": [mean] * n, "seeds": list(range(n)), "source": "x.json"}


def test_table_1_at_the_default_budget_takes_each_rows_point_within_it(tmp_path):
    """CartPole-v0's default budget is 10,000 real env steps (its spec): a row's point with the
    most steps within it, a point past it never (VMAV-C's 45,000); a row with none within it (DQN)
    is left out; Acrobot-v1 without a curve too."""
    (tmp_path / "cartpole").mkdir()
    cv = {"env": "cartpole", "key": "mean_return", "floors": {"random": {"mean": 22.69, "mean_ci": [21.92, 23.18]}},
          "points": {"vmavc": [_point("vmavc", 150.0, 140.0, 160.0, (4000, 5000), 3),
                               _point("vmavc", 194.98, 190.0, 200.0, (7352, 8027), 5),
                               _point("vmavc", 200.0, 200.0, 200.0, (44766, 46181), 5)],
                     "sb3_dqn": [_point("sb3_dqn", 83.1, 34.0, 144.5, (44768, 46184), 5)],
                     "dreamerv3": [_point("dreamerv3", 10.2, 9.5, 11.4, (10000, 10000), 3)]}}
    (tmp_path / "cartpole" / "curve.json").write_text(json.dumps(cv))
    assert report.default_budget("cartpole") == 10_000
    lines = report.default_budget_table(tmp_path, ["cartpole", "acrobot"])
    table = "\n".join(lines)
    assert ("| method | CartPole-v0 (<= 10,000 steps) |\n|---|---|\n"
            "| PPO in the dream, AVF critic (VMAV-C) | **194.98 [190.0, 200.0]**; 5 seeds, 7,352-8,027 steps |\n"
            "| DreamerV3-XS (sheeprl) from pixels | 10.2 [9.5, 11.4]; 3 seeds, 10,000 steps |\n"
            "| random actions (floor) | 22.7 [21.9, 23.2] |\n") in table
    assert "Acrobot" not in table and "DQN" not in table
    assert report.default_budget_table(tmp_path, ["acrobot"]) == []


def test_dreamers_cells_are_listed_with_their_config_ratio_steps_and_time(tmp_path):
    """Each DreamerV3 cell of RUNS/<env>/dreamerv3_cells.json on a line of its own: its real env
    steps, replay ratio, gradient steps, training time, machine and result (the penetration
    mission's success rate in %); the settings changed from sheeprl's config named once."""
    ident = {"sheeprl": "0.8.4", "size": "XS", "replay_ratio": 0.03125}
    common = {"gradient_steps": 715, "train_seconds": 6012.4, "resumes": 1, "machine": "machine D",
              "changes": {"algo.replay_ratio": "the CPU's", "env.num_envs": "1"}, "identity": ident}
    for env, cell in (("penetration", {"seed": 3, "real_env_steps": 95557, "success_rate": 0.125, "episodes": 200}),
                      ("acrobot", {"seed": 41, "real_env_steps": 15000, "mean_return": -454.16, "episodes": 100})):
        (tmp_path / env).mkdir()
        (tmp_path / env / "dreamerv3_cells.json").write_text(json.dumps(
            {"env": env, "method": "dreamerv3", "cells": [{**cell, **common}]}))
    lines = report.dreamer_cells(tmp_path)
    assert lines[0] == "## DreamerV3's cells"
    assert "`exp=dreamer_v3 algo=dreamer_v3_XS`" in lines[2] and "`algo.replay_ratio`, `env.num_envs`" in lines[2]
    rows = [line for line in lines if line.startswith("| ") and "---" not in line][1:]
    assert rows == ["| Acrobot-v1 | 41 | 15,000 | 0.03125 | 715 | 6,012 | 1 | machine D | -454.2 return (100 episodes) |",
                    "| vmavc/Penetration-v0 | 3 | 95,557 | 0.03125 | 715 | 6,012 | 1 | machine D | 12.5% success (200 episodes) |"]
    assert report.dreamer_cells(tmp_path / "acrobot") == []  # no cells: no section
