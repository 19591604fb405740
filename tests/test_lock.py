"""One writer per run: a command that writes a run holds its lock (vmavc.run.Run.lock, taken by
pipeline.prepare) for its life; a second writer is refused with one line naming the holder, a
dead holder's lock is taken over, and forked workers neither hold nor release it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest
from conftest import SMOKE, one_error_line, run_inproc

from vmavc.run import Run, held_locks, release_locks

HOLD = textwrap.dedent("""
    import sys, time
    from vmavc.run import Run
    Run.of(sys.argv[1], "cartpole").lock("holder")
    print("held", flush=True)
    time.sleep(120)
""")


def _holder(root) -> subprocess.Popen:
    """A process that takes the cartpole run's lock under ``root`` and sleeps."""
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(root)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def _stop(p: subprocess.Popen) -> None:
    p.kill()
    p.wait()


def test_a_second_writer_is_refused_and_a_dead_holders_lock_is_taken_over(tmp_path):
    root = tmp_path / "run"
    mine = held_locks()
    holder = _holder(root)
    try:
        before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
        out = run_inproc("01_collect.py", "--root", root, *SMOKE, "--data.episodes", "4")
        line = one_error_line(out)
        assert f"is in use by process {holder.pid} (holder" in line and "wait for it or stop it" in line
        assert str(root) in line
        assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == before  # nothing written
    finally:
        _stop(holder)  # killed: the kernel drops its lock
    out = run_inproc("01_collect.py", "--root", root, *SMOKE, "--data.episodes", "4")
    assert out.returncode == 0, out.stderr[-2000:]
    assert Run.of(root, "cartpole").episodes.exists() and Run.of(root, "cartpole").config.exists()
    assert held_locks() == mine  # the command's end released it: another process may write now
    _stop(_holder(root))


def test_a_stage_in_a_subprocess_is_refused_too(tmp_path):
    """The refusal as a user sees it: a real second process, exit status 2, one line."""
    root = tmp_path / "run"
    holder = _holder(root)
    try:
        out = subprocess.run([sys.executable, "stages/02_train_vae.py", "--root", str(root), *SMOKE],
                             capture_output=True, text=True, timeout=120, cwd=os.path.dirname(os.path.dirname(__file__)))
        assert f"in use by process {holder.pid}" in one_error_line(out)
        assert not (root / "checkpoints" / "cartpole").exists() and not (root / "data").exists()
    finally:
        _stop(holder)


def test_the_lock_is_reentrant_and_per_run(tmp_path):
    a, b = Run.of(tmp_path / "a", "cartpole"), Run.of(tmp_path / "b", "cartpole")
    before = held_locks()
    try:
        a.lock("x")
        a.lock("y")  # the same process again: fine (pipeline.main runs the stages' functions)
        b.lock("z")  # another root: its own lock (the lab runs several seeds' pipelines in one process)
        assert len(held_locks() - before) == 2
        assert a.lock_path == tmp_path / "a" / "checkpoints" / ".cartpole.lock"
        assert a.lock_path.read_text().startswith(f"{os.getpid()}\nx: ")  # the holder, for the refusal's message
    finally:
        release_locks(keep=before)
    assert held_locks() == before
    _stop(_holder(tmp_path / "a"))  # released: another process takes it


FORK = textwrap.dedent("""
    import os, sys, time
    from vmavc.run import Run
    from vmavc.workers import context
    Run.of(sys.argv[1], "cartpole").lock("parent")
    child = context().Process(target=time.sleep, args=(120,))
    child.start()
    print(child.pid, flush=True)
    time.sleep(120)
""")


@pytest.mark.skipif(sys.platform != "linux", reason="fork and flock as on Linux")
def test_forked_workers_do_not_keep_the_lock(tmp_path):
    """A worker forked by the holder inherits the lock's file; it closes it at the fork, so the
    lock ends with the holder, whatever its workers do."""
    root = tmp_path / "run"
    parent = subprocess.Popen([sys.executable, "-c", FORK, str(root)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    try:
        out = run_inproc("01_collect.py", "--root", root, *SMOKE, "--data.episodes", "4")
        assert f"in use by process {parent.pid}" in one_error_line(out)
        _stop(parent)  # the worker lives on
        os.kill(child, 0)
        _stop(_holder(root))
    finally:
        _stop(parent)
        try:
            os.kill(child, signal.SIGKILL)
        except ProcessLookupError:
            pass
