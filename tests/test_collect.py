"""The collect stage: determinism, budgets, the CLI's errors."""

import numpy as np
import pytest
from conftest import run_script

from vmavc.data import EpisodeStore
from vmavc.data.collect import collect


def test_determinism_across_workers(tmp_path):
    collect("cartpole", tmp_path / "a.h5", episodes=6, seed=11, workers=1, progress=False)
    collect("cartpole", tmp_path / "b.h5", episodes=6, seed=11, workers=2, progress=False)
    collect("cartpole", tmp_path / "c.h5", episodes=6, seed=12, workers=1, progress=False)
    with EpisodeStore(tmp_path / "a.h5") as a, EpisodeStore(tmp_path / "b.h5") as b, EpisodeStore(tmp_path / "c.h5") as c:
        assert np.array_equal(a.frames[:], b.frames[:])
        for k in ("actions", "rewards", "terminated"):
            assert np.array_equal(a._f[k][:], b._f[k][:])
        assert a.frames.shape != c.frames.shape or not np.array_equal(a.frames[:], c.frames[:])


def test_steps_budget_and_extras(tmp_path):
    s = collect("mountaincar", tmp_path / "m.h5", steps=300, seed=0, progress=False)
    assert s["steps"] >= 300 and s["episodes"] == 2  # random MountainCar episodes last 200 steps
    with EpisodeStore(tmp_path / "m.h5") as st:
        ep = st.episode(0)
        assert ep["truncated"][-1] and not ep["terminated"].any()
        assert np.allclose(ep["dis"][:, 0], np.abs(ep["state"][:, 0] + 0.5))


def test_penetration_scripted_collect(tmp_path):
    s = collect("penetration", tmp_path / "p.h5", episodes=2, seed=0, policy="scripted", progress=False)
    assert s["episodes"] == 2
    with EpisodeStore(tmp_path / "p.h5") as st:
        assert st.obs_shape == (64, 64, 3) and st.n_actions == 3


@pytest.mark.parametrize(
    "args,match",
    [
        (["--env", "pong"], "unknown env"),
        (["--episodes", "-3"], "must be positive"),
        (["--episodes", "3", "--steps", "10"], "not both"),
        (["--size", "2", "2"], "impossible observation size"),
        (["--workers", "0"], "at least 1"),
        (["--policy", "greedy"], "unknown policy"),
    ],
)
def test_cli_bad_input(tmp_path, args, match):
    out = run_script("01_collect.py", "--root", tmp_path, *args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and match in lines[0], out.stderr
    assert not (tmp_path / "data" / "cartpole" / "episodes.h5").exists()


def test_cli_unwritable_and_foreign(tmp_path):
    foreign = tmp_path / "notes.h5"
    foreign.write_text("my thesis")
    out = run_script("01_collect.py", "--episodes", "2", "--out", foreign)
    assert out.returncode == 2 and "not a readable HDF5" in out.stderr
    assert foreign.read_text() == "my thesis"
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        out = run_script("01_collect.py", "--episodes", "2", "--out", ro / "sub" / "e.h5")
        import os
        if os.geteuid() != 0:  # root ignores permission bits
            assert out.returncode == 2 and "error:" in out.stderr
    finally:
        ro.chmod(0o700)
    out = run_script("01_collect.py", "--episodes", "2", "--out", "/proc/nope/e.h5")
    assert out.returncode == 2 and out.stderr.startswith("error:")


def test_cli_help_documents_options():
    out = run_script("01_collect.py", "--help")
    assert out.returncode == 0
    for opt in ("--env", "--episodes", "--steps", "--workers", "--seed", "--policy", "--out", "--root", "--preset"):
        assert opt in out.stdout
