"""Every failure a clear one, nothing lost: damaged data and latents anywhere in the file,
another env's checkpoints, checkpoints that do not belong together, unwritable folders,
absurd numbers, and the temporary files of killed writers."""

from __future__ import annotations

import json
import os
import shutil

import h5py
import numpy as np
import pytest
import torch
from conftest import SMOKE, one_error_line
from conftest import run_inproc as run_script

from vmavc import VmavcError
from vmavc.data import EpisodeStore
from vmavc.data.latents import LatentEpisodes


@pytest.fixture
def run(smoke_run, tmp_path):
    root = tmp_path / "run"
    shutil.copytree(smoke_run, root)
    return root


def _flip_chunk(path, dataset: str, which: str = "middle") -> None:
    """Overwrite bytes inside one stored chunk of ``dataset`` (not its first), as a bad disk would."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        n = ds.id.get_num_chunks()
        info = ds.id.get_chunk_info(n // 2 if which == "middle" else n - 1)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes(b ^ 0x5A for b in fh.read(8)))


def test_damaged_frames_in_the_middle(run):
    ep = run / "data" / "cartpole" / "episodes.h5"
    _flip_chunk(ep, "frames")
    with EpisodeStore(ep) as s:  # the index is intact: the file opens
        with pytest.raises(VmavcError, match="is damaged"):
            for _ in s.iter_frames(64, "train", np.random.default_rng(0)):
                pass
    line = one_error_line(run_script("02_train_vae.py", "--root", run, *SMOKE, "--fresh"))
    assert "is damaged" in line and "collect again" in line


def test_damaged_actions_at_the_end(run):
    ep = run / "data" / "cartpole" / "episodes.h5"
    _flip_chunk(ep, "actions", which="last")
    with pytest.raises(VmavcError, match="is damaged"):
        EpisodeStore(ep).read("actions")
    assert "is damaged" in one_error_line(run_script("04_train_mdnrnn.py", "--root", run, *SMOKE, "--fresh"))


def test_truncated_data_file(run):
    ep = run / "data" / "cartpole" / "episodes.h5"
    data = ep.read_bytes()
    ep.write_bytes(data[: len(data) // 2])
    assert "not a readable HDF5" in one_error_line(run_script("02_train_vae.py", "--root", run, *SMOKE, "--fresh"))
    assert len(ep.read_bytes()) == len(data) // 2  # left as it was for the user to look at


def test_damaged_latents(run):
    lat = run / "data" / "cartpole" / "latents.h5"
    _flip_chunk(lat, "mu", which="last")
    with pytest.raises(VmavcError, match="latents.h5 is damaged"):
        LatentEpisodes(lat, run / "data" / "cartpole" / "episodes.h5")
    assert "is damaged" in one_error_line(run_script("04_train_mdnrnn.py", "--root", run, *SMOKE, "--fresh"))


def _relabel(path, env: str) -> None:
    ck = torch.load(path, weights_only=False)
    ck["dataset"]["env"] = env
    if "dream" in ck.get("extra", {}):
        ck["extra"]["dream"]["env"] = env
    torch.save(ck, path)


@pytest.mark.parametrize("script,name", [
    ("06_train_controller.py", "mdnrnn.pt"), ("05_train_avf.py", "mdnrnn.pt"), ("03_encode.py", "vae.pt"),
    ("07_evaluate.py", "controller.pt"), ("07_evaluate.py", "vae.pt"),
])
def test_another_envs_checkpoint(run, script, name):
    ck = run / "checkpoints" / "cartpole"
    _relabel(ck / name, "acrobot")
    extra = ("--fresh",) if script != "07_evaluate.py" else ()
    line = one_error_line(run_script(script, "--root", run, *SMOKE, *extra))
    assert "'acrobot'" in line and "cartpole" in line


def test_another_envs_dataset(run):
    ep = run / "data" / "cartpole" / "episodes.h5"
    with h5py.File(ep, "r+") as f:
        f.attrs["env"] = "acrobot"
    assert "holds episodes of 'acrobot', not 'cartpole'" in one_error_line(
        run_script("02_train_vae.py", "--root", run, *SMOKE, "--fresh"))


def test_checkpoints_that_do_not_belong_together(run):
    ck = run / "checkpoints" / "cartpole"
    other = run.parent / "other"
    shutil.copytree(run, other)
    assert run_script("02_train_vae.py", "--root", other, *SMOKE, "--fresh", "--seed", "5").returncode == 0
    shutil.copyfile(other / "checkpoints" / "cartpole" / "vae.pt", ck / "vae.pt")  # V of another training
    assert "latents of another VAE" in one_error_line(run_script("07_evaluate.py", "--root", run, *SMOKE))
    assert "latents of another VAE" in one_error_line(run_script("visualize_dream.py", "--root", run, *SMOKE))


def test_controller_of_another_world_model(run):
    ck = run / "checkpoints" / "cartpole"
    before = (ck / "eval.json").read_bytes()
    assert run_script("04_train_mdnrnn.py", "--root", run, *SMOKE, "--fresh", "--seed", "9").returncode == 0
    assert "dream of another MDN-RNN" in one_error_line(run_script("07_evaluate.py", "--root", run, *SMOKE))
    assert (ck / "eval.json").read_bytes() == before  # the old report is not replaced by a wrong one


def test_unwritable_checkpoint_folder_is_found_before_the_work(run):
    ck = run / "checkpoints" / "cartpole"
    shutil.rmtree(ck)
    ck.write_text("a file where the checkpoints should go")
    line = one_error_line(run_script("02_train_vae.py", "--root", run, *SMOKE))
    assert "cannot write to" in line and "checkpoints/cartpole" in line
    assert ck.read_text() == "a file where the checkpoints should go"


def test_stale_temp_files_are_cleaned(run):
    ck = run / "checkpoints" / "cartpole"
    dead = ck / ".vae.pt.tmp999999999"  # a writer that was killed (no such process)
    dead.write_bytes(b"half a checkpoint")
    mine = ck / f".eval.json.tmp{os.getpid()}"  # a live writer's file is left alone
    mine.write_bytes(b"in progress")
    assert run_script("02_train_vae.py", "--root", run, *SMOKE).returncode == 0
    assert not dead.exists() and mine.exists()


@pytest.mark.parametrize("args,want", [
    (["--vae.lr", "nan"], "--vae.lr must be finite"),
    (["--dream.temperature", "inf"], "--dream.temperature must be finite"),
    (["--mdn.hidden", "100000000"], "--mdn.hidden must be in"),
    (["--ppo.num-envs", "0"], "--ppo.num-envs must be in"),
    (["--eval.episodes", "-5"], "--eval.episodes must be in"),
    (["--ppo.total-steps", "1e99"], "--ppo.total-steps"),
])
def test_absurd_numbers(run, args, want):
    before = sorted(p.name for p in (run / "checkpoints" / "cartpole").iterdir())
    assert want in one_error_line(run_script("06_train_controller.py", "--root", run, *SMOKE, *args))
    assert sorted(p.name for p in (run / "checkpoints" / "cartpole").iterdir()) == before


def test_eval_json_is_written_whole(run):
    """eval.json is replaced atomically: a reader sees the old report or the new one."""
    ck = run / "checkpoints" / "cartpole"
    old = json.loads((ck / "eval.json").read_text())
    assert run_script("07_evaluate.py", "--root", run, *SMOKE, "--eval.episodes", "2").returncode == 0
    new = json.loads((ck / "eval.json").read_text())
    assert old["episodes"] == 3 and new["episodes"] == 2 and not list(ck.glob(".eval.json.tmp*"))


def test_a_process_that_rendered_still_dies_on_sigterm(tmp_path):
    """SDL's signal handlers would turn SIGTERM into a quit event nobody reads (the process
    carried on): vmavc tells SDL to install none, so ``kill`` stops a rendering run."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "render_then_wait.py"
    script.write_text("import time\nfrom vmavc.envs import make_pixel_env\n"
                      "e = make_pixel_env('cartpole'); e.reset(seed=0)\nprint('rendered', flush=True)\ntime.sleep(60)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("SDL_NO_SIGNAL_HANDLERS", "SDL_VIDEODRIVER")}
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "rendered"
        p.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert p.returncode == -signal.SIGTERM
    finally:
        p.kill()
        p.wait()


def test_gif_writer_keeps_frames_and_colours(tmp_path):
    """One shared palette for the animation: every frame kept, each colour within a few levels
    of the original (flat tones exactly), no temporary file left; bad frames are refused."""
    import imageio.v3 as iio

    from vmavc.io import write_gif

    rng = np.random.default_rng(0)
    frames = np.zeros((12, 20, 30, 3), np.uint8)
    frames[:] = (255, 255, 255)
    for t in range(12):
        frames[t, 5:12, 2 + 2 * t : 8 + 2 * t] = (200, 30, 30)  # a moving block
        frames[t, 15:, :] = rng.integers(0, 256, (5, 30, 3))  # a noisy band
    path = write_gif(tmp_path / "a.gif", frames, fps=10)
    back = iio.imread(path, index=None)[..., :3].astype(int)
    assert back.shape == frames.shape
    assert np.array_equal(back[:, :15], frames[:, :15])  # white and the block exactly
    assert np.abs(back - frames).mean() < 6
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]
    for bad in (frames[0], frames.astype(np.float32), frames[:0]):
        with pytest.raises(ValueError, match="uint8 frames"):
            write_gif(tmp_path / "b.gif", bad, fps=10)


# ---- a failing command writes nothing, config.json included ------------------------------------------
@pytest.fixture
def collected(tmp_path):
    """A root with the smoke collection of CartPole and its config.json."""
    root = tmp_path / "run"
    out = run_script("01_collect.py", "--root", root, *SMOKE)
    assert out.returncode == 0, out.stderr[-2000:]
    return root


def _state(path):
    return (path.read_bytes(), path.stat().st_mtime_ns) if path.exists() else None


def _controller_of(folder, env: str):
    from vmavc.checkpoint import save_checkpoint

    folder.mkdir()
    save_checkpoint(folder / "controller.pt", "controller", {}, {}, dataset={"env": env})
    return folder


@pytest.mark.parametrize("case", ["foreign episodes", "damaged episodes", "policy of another env", "cuda"])
def test_a_late_failure_leaves_config_json_as_it_was(collected, case):
    ck, ep = collected / "checkpoints" / "cartpole", collected / "data" / "cartpole" / "episodes.h5"
    before = _state(ck / "config.json")
    assert before is not None
    if case == "foreign episodes":
        with h5py.File(ep, "r+") as f:
            f.attrs["env"] = "acrobot"
        args, want = ("02_train_vae.py",), "holds episodes of 'acrobot', not 'cartpole'"
    elif case == "damaged episodes":
        ep.write_bytes(ep.read_bytes()[:1000])
        args, want = ("06_train_controller.py", "--seed", "3"), "not a readable HDF5"
    elif case == "policy of another env":
        other = _controller_of(collected.parent / "other", "acrobot")
        args, want = ("01_collect.py", "--data.policy", f"controller:{other}"), "trained for 'acrobot', not 'cartpole'"
    else:
        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA")
        args, want = ("02_train_vae.py", "--device", "cuda"), "no CUDA device"
    assert want in one_error_line(run_script(args[0], "--root", collected, *SMOKE, *args[1:]))
    assert _state(ck / "config.json") == before  # bytes and mtime: not rewritten


def test_a_shielded_policy_reads_the_runs_own_shield(collected):
    """A failing command with other --eval.shield-* settings (here: a bad device) leaves the
    shield that shielded:DIR reads from the run's config.json as it was."""
    from vmavc.config import saved_shield_settings

    ck = collected / "checkpoints" / "cartpole"
    shielded = ("--mdn.predict-reward", "--mdn.terminal-reward")
    assert run_script("01_collect.py", "--root", collected, *SMOKE, *shielded, "--eval.shield-horizon", "3").returncode == 0
    shield = saved_shield_settings(ck)
    out = run_script("07_evaluate.py", "--root", collected, *SMOKE, *shielded, "--eval.shield-horizon", "7",
                     "--device", "nope")
    assert "unknown --device" in one_error_line(out)
    assert saved_shield_settings(ck) == shield and shield["horizon"] == 3


def test_config_json_is_the_runs(collected):
    """A command of the same run config leaves config.json, the command that made it included
    (a stage's own options, --fresh, are not the run's config); another run config replaces it."""
    path = collected / "checkpoints" / "cartpole" / "config.json"
    before = _state(path)
    assert run_script("02_train_vae.py", "--root", collected, *SMOKE, "--fresh").returncode == 0
    assert _state(path) == before and json.loads(path.read_text())["command"] == "01_collect"
    assert run_script("02_train_vae.py", "--root", collected, *SMOKE, "--vae.lr", "0.002").returncode == 0
    saved = json.loads(path.read_text())
    assert saved["command"] == "02_train_vae" and saved["config"]["vae"]["lr"] == 0.002
