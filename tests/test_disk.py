"""A full disk: one line (``error: no space left on device (writing PATH): ...``), exit status 2,
no crash (HDF5 segfaulted at exit after a failed write), what was complete kept, and the same
command finishing once space is freed. A real small tmpfs where this test may mount one, the
fault-injection hook ``VMAVC_NOSPACE_AT=<tag>:<n>`` (vmavc.io.no_space_point) everywhere."""

from __future__ import annotations

import errno
import os
import subprocess
import uuid

import h5py
import pytest
from conftest import SMOKE, run_script

from vmavc.run import Run

NO_SPACE = "no space left on device (writing "
ADVICE = "free space and rerun the same command; what was complete is kept"


def _env(**kw) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("VMAVC_NOSPACE_AT", "VMAVC_KILL_AT")}
    return {**env, **kw}


def _error_line(out: subprocess.CompletedProcess) -> str:
    """The one ``error: ...`` line a failed command ends with, after its progress bars (exit
    status 2, no traceback)."""
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr and [x for x in lines if x.startswith("error: ")] == lines[-1:], out.stderr[-2000:]
    return lines[-1]


def _episodes(path) -> int:
    with h5py.File(path, "r") as f:
        return len(f["episodes/length"])


def test_a_checkpoint_write_on_a_full_disk(tmp_path):
    root = tmp_path / "run"
    run = Run.of(root, "cartpole")
    assert run_script("01_collect.py", "--root", root, *SMOKE, env=_env()).returncode == 0
    data = run.episodes.read_bytes()
    full = run_script("02_train_vae.py", "--root", root, *SMOKE, env=_env(VMAVC_NOSPACE_AT="checkpoint:1"))
    line = _error_line(full)
    assert line.startswith(f"error: {NO_SPACE}{run.ckpt}/vae") and line.endswith(ADVICE), line
    assert run.episodes.read_bytes() == data  # the data intact
    assert not [p.name for p in run.ckpt.iterdir() if ".tmp" in p.name]  # no half checkpoint
    again = run_script("02_train_vae.py", "--root", root, *SMOKE, env=_env())
    assert again.returncode == 0, again.stderr[-2000:]
    assert run.vae.exists()


def test_an_episode_append_on_a_full_disk(tmp_path):
    root = tmp_path / "run"
    run = Run.of(root, "cartpole")
    full = run_script("01_collect.py", "--root", root, *SMOKE, env=_env(VMAVC_NOSPACE_AT="episodes:1"))
    line = _error_line(full)
    assert line == f"error: {NO_SPACE}{run.episodes}): {ADVICE}"
    assert _episodes(run.episodes) == 0  # the file as it was: complete episodes only (none yet)
    again = run_script("01_collect.py", "--root", root, *SMOKE, env=_env())
    assert again.returncode == 0, again.stderr[-2000:]
    assert _episodes(run.episodes) > 0


def test_the_message_names_the_file():
    from vmavc.cli import no_space_message
    from vmavc.io import is_no_space, no_space_error

    e = no_space_error("/r/x.pt")
    assert is_no_space(e) and no_space_message(e) == f"{NO_SPACE}/r/x.pt): {ADVICE}"
    wrapped = RuntimeError("file write failed: ..., errno = 28, error message = 'No space left on device'")
    assert is_no_space(wrapped) and not is_no_space(RuntimeError("errno = 5"))
    assert is_no_space(OSError(errno.EDQUOT, "Disk quota exceeded"))
    assert no_space_message(OSError(errno.ENOSPC, "No space left on device")) == f"no space left on device: {ADVICE}"


@pytest.fixture
def small_disk(tmp_path):
    """A 16 MB tmpfs (skipped where this process may not mount one)."""
    where = tmp_path / "disk"
    where.mkdir()
    try:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(where)], capture_output=True,
                             timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        pytest.skip(f"cannot mount a tmpfs here ({e})")
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.decode(errors='replace').strip()})")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=30)


def _fill(folder, leave: int):
    """A file taking all but ``leave`` bytes of ``folder``'s file system."""
    filler = folder / f"filler-{uuid.uuid4().hex}"
    free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
    with open(filler, "wb") as f:
        f.truncate(0)
        f.write(b"\0" * max(0, free - leave))
    return filler


def test_a_real_full_disk(small_disk):
    """HDF5 writing into a full disk (the latents) no longer crashes the process (it segfaulted
    at exit); collecting on to a full disk is refused before HDF5 is asked to write."""
    root = small_disk / "run"
    run = Run.of(root, "cartpole")
    for stage in ("01_collect.py", "02_train_vae.py"):
        out = run_script(stage, "--root", root, *SMOKE, env=_env())
        assert out.returncode == 0, out.stderr[-2000:]
    data = run.episodes.read_bytes()
    filler = _fill(small_disk, 40_000)  # the latents need more than that
    full = run_script("03_encode.py", "--root", root, *SMOKE, env=_env())
    assert full.returncode == 2, (full.returncode, full.stderr[-3000:])  # not -11 (SIGSEGV)
    assert _error_line(full) == f"error: {NO_SPACE}{run.latents}): {ADVICE}"
    more = run_script("01_collect.py", "--root", root, *SMOKE, "--data.episodes", "60", env=_env())
    assert _error_line(more) == f"error: {NO_SPACE}{run.episodes}): {ADVICE}"
    assert run.episodes.read_bytes() == data and not run.latents.exists()
    assert not [p.name for p in run.data.iterdir() if ".tmp" in p.name]
    filler.unlink()  # space freed: the same commands finish
    for args in (("03_encode.py",), ("01_collect.py", "--data.episodes", "60")):
        out = run_script(args[0], "--root", root, *SMOKE, *args[1:], env=_env())
        assert out.returncode == 0, out.stderr[-2000:]
    assert _episodes(run.episodes) == 60
