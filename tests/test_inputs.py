"""Bad input at the edges a user touches first, each a clear error: the dream's seeds and actions
(gymnasium and SB3), read-only frames in V, and the tools' command lines (one ``error:`` line,
exit 2; an empty path option refused rather than read as the current folder)."""

from __future__ import annotations

import runpy
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import torch
from conftest import REPO, one_error_line, run_inproc
from test_dream import A, random_mdn, save_mdn

import vmavc  # noqa: F401  (registers vmavc/Dream-v0)
from vmavc import VmavcError
from vmavc.envs.dream import DreamVecEnv
from vmavc.models.vae import VAE


@pytest.fixture
def ckpt_dir(tmp_path):
    return save_mdn(tmp_path / "ck", random_mdn())


@pytest.fixture
def read_only_to_torch(monkeypatch) -> list:
    """The read-only numpy arrays handed to torch.as_tensor (torch warns on each, but only once
    per process: the warning alone would not show a second one)."""
    seen = []
    as_tensor = torch.as_tensor

    def spy(data, *args, **kw):
        if isinstance(data, np.ndarray) and not data.flags.writeable:
            seen.append(data.shape)
        return as_tensor(data, *args, **kw)

    monkeypatch.setattr(torch, "as_tensor", spy)
    return seen


def make(ckpt_dir, num_envs=4, **kw) -> DreamVecEnv:
    return gymnasium.make_vec("vmavc/Dream-v0", num_envs=num_envs, checkpoint_dir=ckpt_dir, **kw)


# ---------------------------------------------------------------------------- the dream's seeds
@pytest.mark.parametrize("seed", [2**70, 2**64, -1, 3.0, True, "3"])
def test_dream_reset_takes_the_constructors_seed_rule(ckpt_dir, seed):
    env = make(ckpt_dir)
    with pytest.raises(VmavcError, match="seed must be a non-negative integer") as in_reset:
        env.reset(seed=seed)
    with pytest.raises(VmavcError, match="seed must be a non-negative integer") as in_constructor:
        make(ckpt_dir, seed=seed)
    assert str(in_reset.value) == str(in_constructor.value)
    with pytest.raises(VmavcError, match="seed must be"):
        env.reset(seed=[seed, 0, 0, 0])


def test_dream_seeds_that_runs_use_still_work(ckpt_dir):
    """SB3 draws uint32 seeds and the ES lab seeds above 2**31: the dream takes any 64-bit seed,
    a numpy integer and a list of per-env seeds (the first one seeds the shared generator)."""
    env = make(ckpt_dir)
    for seed in (0, 2**31, 2**32 - 1, 2**64 - 1):
        a, _ = env.reset(seed=seed)
        b, _ = env.reset(seed=np.uint64(seed))
        c, _ = env.reset(seed=[seed, 1, 2, 3])
        g = torch.Generator().manual_seed(seed)
        assert env.generator.initial_seed() == g.initial_seed()
        assert np.array_equal(a, b) and np.array_equal(a, c)
    assert np.array_equal(make(ckpt_dir, seed=2**40).reset()[0], env.reset(seed=2**40)[0])


# ---------------------------------------------------------------------------- the dream's actions
@pytest.mark.parametrize("bad,shown", [(np.inf, "inf"), (-np.inf, "-inf"), (np.nan, "nan"), (1e30, "1e+30"),
                                       (0.5, "0.5")])
def test_a_non_finite_or_fractional_action_is_named(ckpt_dir, bad, shown):
    env = make(ckpt_dir)
    env.reset(seed=0)
    for actions in (np.array([0.0, bad, 1.0, 0.0]), torch.tensor([0.0, bad, 1.0, 0.0], dtype=torch.float64)):
        with pytest.raises(VmavcError, match=rf"actions must be finite integers in \[0, {A}\)") as e:
            env.step(actions)
        assert f"[{shown}]" in str(e.value) and "9223372036854775808" not in str(e.value)


def test_huge_unsigned_actions_are_not_wrapped(ckpt_dir):
    env = make(ckpt_dir)
    env.reset(seed=0)
    with pytest.raises(VmavcError, match=rf"in \[0, {A}\), got \[18446744073709551615\]"):
        env.step(np.array([0, 2**64 - 1, 0, 0], np.uint64))


def test_read_only_actions_without_a_warning(ckpt_dir, recwarn, read_only_to_torch):
    env, ref = make(ckpt_dir), make(ckpt_dir)
    env.reset(seed=0)
    ref.reset(seed=0)
    for t in range(5):
        a = np.array([t % 2, 1, 0, 1], np.int64)
        ro = a.copy()
        ro.flags.writeable = False
        assert all(np.array_equal(x, y) for x, y in zip(env.step(ro)[:4], ref.step(a)[:4]))
    assert not recwarn.list, [str(w.message) for w in recwarn.list]
    assert not read_only_to_torch


def test_dream_sb3_names_a_nan_action_without_a_numpy_warning(ckpt_dir, recwarn):
    from vmavc.envs.sb3 import dream_sb3

    env = dream_sb3(ckpt_dir, num_envs=4)
    env.reset()
    for bad, shown in [(np.nan, "nan"), (np.inf, "inf"), (2.5, "2.5")]:
        with pytest.raises(VmavcError, match=r"actions must be finite integers in \[0, 2\)") as e:
            env.step(np.array([0.0, bad, 1.0, 0.0]))
        assert f"[{shown}]" in str(e.value)
    with pytest.raises(VmavcError, match=r"shape \(4,\)"):
        env.step(np.zeros(3, np.int64))
    assert not recwarn.list, [str(w.message) for w in recwarn.list]


def test_dream_sb3_steps_as_before_on_valid_actions(ckpt_dir):
    """int64, int32, (N, 1) and whole-valued float actions: the same steps as the dream's own."""
    from vmavc.envs.sb3 import dream_sb3

    rng = np.random.default_rng(0)
    acts = [rng.integers(0, A, 4) for _ in range(30)]  # long enough for auto-resets
    ref = DreamVecEnv(ckpt_dir, num_envs=4, seed=5)
    ref.reset(seed=5)
    want = [ref.step(a)[:2] for a in acts]
    for cast in (lambda a: a, lambda a: a.astype(np.int32), lambda a: a.reshape(4, 1), lambda a: a.astype(np.float32)):
        env = dream_sb3(ckpt_dir, num_envs=4, seed=5)
        env.seed(5)
        env.reset()
        for a, (obs, r) in zip(acts, want):
            o, rr, *_ = env.step(cast(a))
            assert np.array_equal(o, obs) and np.array_equal(rr, r.astype(np.float32))


# ---------------------------------------------------------------------------- V's frames
def test_vae_encodes_read_only_frames_without_a_warning(recwarn, monkeypatch, read_only_to_torch):
    torch.manual_seed(0)
    vae = VAE((16, 24, 3), 4, (8, 16)).eval()
    frames = np.random.default_rng(0).integers(0, 256, (5, 16, 24, 3), dtype=np.uint8)
    ro = frames.copy()
    ro.flags.writeable = False
    seen = []
    to_input = VAE.to_input
    monkeypatch.setattr(VAE, "to_input", staticmethod(lambda f: seen.append(f.data_ptr()) or to_input(f)))
    mu, logstd = vae.encode(frames)
    mu_ro, logstd_ro = vae.encode(ro)
    assert torch.equal(mu, mu_ro) and torch.equal(logstd, logstd_ro)
    assert not recwarn.list, [str(w.message) for w in recwarn.list]
    assert seen[0] == frames.ctypes.data  # a writable array is shared, not copied
    # a read-only strided view: the same numbers as its writable twin
    mu_v, _ = vae.encode(frames[::2])
    mu_rov, _ = vae.encode(ro[::2])
    assert torch.equal(mu_v, mu_rov) and not recwarn.list
    assert not read_only_to_torch


# ---------------------------------------------------------------------------- the tools' command lines
def _tool(name: str, *args: str, monkeypatch, capsys):
    """tools/<name>.py run as its script would be (its ``__main__`` block), in this process:
    (exit status, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", [f"tools/{name}.py", *map(str, args)])
    code = 0
    try:
        runpy.run_path(str(REPO / "tools" / f"{name}.py"), run_name="__main__")
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    out = capsys.readouterr()
    return subprocess.CompletedProcess(name, code, out.out, out.err)


@pytest.mark.parametrize("name", ["viewer", "bench_dream", "bench_penetration", "report", "same_run", "probe"])
def test_every_tool_gives_one_error_line_for_an_unknown_option(name, monkeypatch, capsys):
    line = one_error_line(_tool(name, "--bogus", "1", monkeypatch=monkeypatch, capsys=capsys))
    assert "--bogus" in line


def test_bench_penetration_reads_its_positional_counts(monkeypatch, capsys):
    line = one_error_line(_tool("bench_penetration", "0", monkeypatch=monkeypatch, capsys=capsys))
    assert line == "error: steps must be an integer in [1, 1e9], got 0"
    assert "episodes" in one_error_line(_tool("bench_penetration", "5", "x", monkeypatch=monkeypatch, capsys=capsys))


@pytest.mark.parametrize("given", ["/nonexistent", "empty"])
def test_bench_dream_refuses_a_checkpoint_folder_without_m(given, tmp_path, monkeypatch, capsys):
    folder = tmp_path if given == "empty" else given
    line = one_error_line(_tool("bench_dream", "--checkpoints", folder, "--batch", "4", "--rounds", "1",
                                monkeypatch=monkeypatch, capsys=capsys))
    assert f"--checkpoints {folder} holds no trained M" in line


def test_bench_dream_says_when_it_benchmarks_an_untrained_model(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no ./checkpoints/cartpole here
    out = _tool("bench_dream", "--batch", "4", "--rounds", "1", "--steps", "1", "--batches", "2", "--seconds", "0.01",
                "--real-steps", "2", monkeypatch=monkeypatch, capsys=capsys)
    assert out.returncode == 0, out.stderr
    assert "untrained model of the default size (no checkpoints/cartpole/mdnrnn.pt and no --checkpoints given)" in out.stdout


@pytest.mark.parametrize("args", [("--root", ""), ("--root=",), ("--root", "", "--env", "cartpole")])
def test_a_stage_refuses_an_empty_root(args):
    line = one_error_line(run_inproc("01_collect.py", *args))
    assert line == "error: --root is empty: give a folder (. for the current one)"


def test_other_empty_path_options_are_refused(monkeypatch, capsys):
    line = one_error_line(run_inproc("06_train_controller.py", "--dream.members", "a.pt", ""))
    assert line == "error: --dream.members is empty: give a path"
    line = one_error_line(_tool("viewer", "--roots", ".", "", monkeypatch=monkeypatch, capsys=capsys))
    assert line == "error: --roots is empty: give a folder (. for the current one)"
    line = one_error_line(_tool("bench_dream", "--checkpoints=", monkeypatch=monkeypatch, capsys=capsys))
    assert line == "error: --checkpoints is empty: give a folder (. for the current one)"
    line = one_error_line(_tool("viewer", "--out", "", monkeypatch=monkeypatch, capsys=capsys))
    assert line == "error: --out is empty: give a path"
