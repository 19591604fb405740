import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
REPO = Path(__file__).resolve().parents[1]


def run_script(script: str, *args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """Run ``stages/<script>`` with this interpreter; returns the completed process."""
    return subprocess.run(
        [sys.executable, str(REPO / "stages" / script), *map(str, args)],
        capture_output=True, text=True, timeout=timeout, **kw,
    )


@pytest.fixture(scope="session")
def tiny_cartpole(tmp_path_factory) -> Path:
    """A tiny collected CartPole dataset (root folder), shared by the tests of later stages."""
    from vmavc.data.collect import collect

    root = tmp_path_factory.mktemp("tiny")
    collect("cartpole", root / "data" / "cartpole" / "episodes.h5", episodes=24, seed=0, progress=False)
    return root
