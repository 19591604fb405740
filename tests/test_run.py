"""The run object: the one owner of a run's file names."""

from __future__ import annotations

from pathlib import Path

import pytest

from vmavc.config import resolve
from vmavc.errors import VmavcError
from vmavc.run import Run, seed_root


def test_a_run_names_its_folders_and_models():
    run = Run.of("/r", "cartpole")
    assert run.ckpt == Path("/r/checkpoints/cartpole") and run.data == Path("/r/data/cartpole")
    assert run.root == Path("/r")
    assert run.episodes == Path("/r/data/cartpole/episodes.h5")
    assert run.latents == Path("/r/data/cartpole/latents.h5")
    assert (run.vae.name, run.mdnrnn.name, run.avf.name, run.controller().name) == (
        "vae.pt", "mdnrnn.pt", "avf.pt", "controller.pt")
    assert run.last("mdnrnn").name == "mdnrnn_last.pt"
    assert run.model("mdnrnn", round=2).name == "mdnrnn_round2.pt"
    assert run.model("vae", last=True, round=0).name == "vae_last_round0.pt"
    assert run.controller("mlp").name == "controller_mlp.pt"
    assert run.critic("avf").name == "critic_avf.pt"
    assert run.agent_file("sb3_dqn").name == "sb3_dqn.zip"


def test_a_run_names_its_records():
    run = Run(Path("/c"))
    assert run.config == Path("/c/config.json")
    assert run.eval_json() == Path("/c/eval.json") and run.eval_json(round=3) == Path("/c/eval_round3.json")
    assert run.probe() == Path("/c/probe.json") and run.probe(round=1, suffix=".png") == Path("/c/probe_round1.png")
    assert run.compare_json == Path("/c/compare.json")
    assert run.dream_video("free") == Path("/c/dream_free.gif")
    assert run.record("hazard_calibration") == Path("/c/hazard_calibration.json")
    assert run.tb("vae") == Path("/c/tb/vae")


def test_a_config_asks_its_run():
    cfg = resolve("acrobot", "smoke", root=Path("/x"), seed=3)
    assert cfg.run == Run.of("/x", "acrobot")
    assert Run.of_seed("/runs", 4, "acrobot").ckpt == Path("/runs/seed4/checkpoints/acrobot")
    assert seed_root("/runs", 4) == Path("/runs/seed4")


def test_bad_names_are_refused():
    run = Run.of("/r", "cartpole")
    for bad in ("../x", "a/b", "", "A", ".hidden", "a..b"):
        with pytest.raises(VmavcError):
            run.model(bad)
    with pytest.raises(VmavcError, match="suffix|record"):
        run.record("x", "json")
    with pytest.raises(VmavcError, match="empty"):
        Run.of("", "cartpole")


def test_a_checkpoint_folder_alone_has_no_data():
    with pytest.raises(VmavcError, match="no data folder"):
        _ = Run(Path("/c")).episodes


def test_the_rounds_are_found_in_order(tmp_path):
    run = Run(tmp_path)
    assert run.round_controllers() == [] and run.last_round() is None
    for r in (10, 2, 0):
        run.model("controller", round=r).write_bytes(b"x")
    (tmp_path / "controller_roundx.pt").write_bytes(b"x")  # not a round's
    assert [r for r, _ in run.round_controllers()] == [0, 2, 10]
    assert run.last_round() == 10


def test_no_module_outside_the_run_spells_a_model_file_name():
    """The run object owns the artefacts' names: no other module of the package spells them."""
    import re

    pkg = Path(__file__).resolve().parents[1] / "vmavc"
    names = re.compile(r"""["'](vae|mdnrnn|avf|controller|critic_avf|critic_mlp)(_last)?\.pt["']""")
    offenders = [str(p.relative_to(pkg)) for p in pkg.rglob("*.py") if p.name != "run.py" and names.search(p.read_text())]
    assert not offenders, f"these modules spell a model's file name: {offenders}"
