import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
# Ray starts its workers at nice 15, so that a local cluster yields to the rest of the machine;
# under `pytest -n 2` the Ray tasks would then wait on the other test worker's process. In the
# tests they are equals (read by the raylet that ray.init() starts).
os.environ.setdefault("RAY_worker_niceness", "0")
REPO = Path(__file__).resolve().parents[1]


def _load_tool(name: str):
    """tools/<name>.py as a module (tools are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"tools_{name}", REPO / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


_load_tool("experiment")


def run_script(script: str, *args: str, timeout: float = 180, folder: str = "stages", **kw) -> subprocess.CompletedProcess:
    """Run ``stages/<script>`` (or ``tools/<script>``) with this interpreter; returns the completed process."""
    return subprocess.run(
        [sys.executable, str(REPO / folder / script), *map(str, args)],
        capture_output=True, text=True, timeout=timeout, **kw,
    )


def run_inproc(script: str, *args, folder: str = "stages") -> subprocess.CompletedProcess:
    """``stages/<script>`` run inside this process (its ``main`` through the same command-line
    code as the script), for tests that only read its exit status and output: no interpreter
    start-up per call. Returns what :func:`run_script` returns."""
    import contextlib
    import io

    from vmavc import pipeline
    from vmavc.cli import run_stage
    from vmavc.config import RunConfig

    name = f"{folder}_{Path(script).stem}"
    if name not in sys.modules:
        import importlib.util

        spec = importlib.util.spec_from_file_location(name, REPO / folder / script)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    mod = sys.modules[name]
    main, cls = getattr(mod, "main", pipeline.main), getattr(mod, "Config", RunConfig)
    out, err, code = io.StringIO(), io.StringIO(), 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            run_stage(main, cls, [str(a) for a in args])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return subprocess.CompletedProcess([script, *map(str, args)], code, out.getvalue(), err.getvalue())


def collect(env: str, out, **kw) -> dict:
    """The collector with the package's policy factory, the env's test split and quiet progress."""
    from vmavc.agents.policies import make_policy
    from vmavc.config import resolve
    from vmavc.data.collect import collect as collect_episodes

    kw.setdefault("progress", False)
    kw.setdefault("test_fraction", resolve(env).data.test_fraction)
    if "episodes" not in kw and "steps" not in kw:
        kw["episodes"] = 4
    return collect_episodes(env, out, make_policy=make_policy, **kw)


def action_latch(m) -> None:
    """Zero every weight of MDN-RNN ``m`` and make its LSTM unit 0 a latch on its cell input: input
    and output gates open (bias +10), forget gate shut (bias -10), so h_0 follows tanh of the
    cell input ``g`` of the step just taken; the caller wires ``g`` (row 2H of weight_ih) to the
    actions' one-hots."""
    import torch

    h = m.hidden
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        m.lstm.bias_ih_l0[0] = 10.0  # i
        m.lstm.bias_ih_l0[h] = -10.0  # f
        m.lstm.bias_ih_l0[3 * h] = 10.0  # o


def one_error_line(out: subprocess.CompletedProcess) -> str:
    """The single ``error: ...`` line of a failed command (asserts exit status 2 and one line)."""
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr[-2000:]
    return lines[0]


@pytest.fixture(scope="session")
def tiny_cartpole(tmp_path_factory) -> Path:
    """A tiny collected CartPole dataset (root folder), shared by the tests of later stages."""
    root = tmp_path_factory.mktemp("tiny")
    collect("cartpole", root / "data" / "cartpole" / "episodes.h5", episodes=24, seed=0)
    return root


SMOKE = ("--preset", "smoke", "--data.workers", "1", "--threads", "1")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """The whole CartPole pipeline on smoke settings (a root folder), shared by the tests that
    read a finished run; tests that change a run work on a copy."""
    root = tmp_path_factory.mktemp("smoke") / "run"
    out = run_script("run_pipeline.py", "--root", root, *SMOKE, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return root
