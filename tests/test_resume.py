"""SIGKILL during each training stage (V, M, AVF, PPO), then the same command again: the run
goes on from its last checkpoint and ends with the same weights as an uninterrupted run.
The kill is placed by the fault-injection hook ``VMAVC_KILL_AT=<checkpoint>:<n>``
(vmavc.io.fault_point): the process SIGKILLs itself right after its n-th resume checkpoint."""

from __future__ import annotations

import os
import shutil
import signal

import pytest
import torch
from conftest import SMOKE, run_script


def _run(root, script, *args, kill: str | None = None):
    env = dict(os.environ)
    env.pop("VMAVC_KILL_AT", None)
    if kill:
        env["VMAVC_KILL_AT"] = kill
    return run_script(script, "--root", root, *SMOKE, *args, env=env, timeout=300)


def _weights(path) -> dict:
    return torch.load(path, weights_only=False)["state_dict"]


@pytest.mark.parametrize("script,args,kill,out", [
    ("02_train_vae.py", ["--vae.epochs", "3"], "vae_last:2", "vae_last.pt"),
    ("04_train_mdnrnn.py", ["--mdn.epochs", "3"], "mdnrnn_last:2", "mdnrnn_last.pt"),
    ("05_train_avf.py", ["--avf.epochs", "3"], "avf_last:2", "avf.pt"),
    ("06_train_controller.py", ["--ppo.total-steps", "2560", "--ppo.checkpoint-seconds", "0"], "controller_last:2",
     "controller.pt"),
])
def test_sigkill_then_resume_equals_uninterrupted(smoke_run, tmp_path, script, args, kill, out):
    a, b = tmp_path / "a", tmp_path / "b"
    for r in (a, b):
        shutil.copytree(smoke_run, r)
    done = _run(a, script, *args, "--fresh")
    assert done.returncode == 0, done.stderr[-3000:]
    killed = _run(b, script, *args, "--fresh", kill=kill)
    assert killed.returncode == -signal.SIGKILL, (killed.returncode, killed.stderr[-2000:])
    ck = b / "checkpoints" / "cartpole"
    resume_point = ck / f"{kill.split(':')[0]}.pt"
    assert resume_point.exists()
    before = _weights(resume_point)
    resumed = _run(b, script, *args)  # the same command, without --fresh: it goes on
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    wa, wb = _weights(a / "checkpoints" / "cartpole" / out), _weights(ck / out)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not all(torch.equal(before[k], wb[k]) for k in wb if k in before)  # the resumed part did train
    if out == "controller.pt":  # the weights kept along the run (Fig. 7) survive the kill as well
        sa, sb = (torch.load(p, weights_only=False)["train_state"]["snapshots"]
                  for p in (a / "checkpoints" / "cartpole" / out, ck / out))
        assert [s["step"] for s in sa] == [s["step"] for s in sb] == [0, 512, 1024, 1536, 2048, 2560]
        assert all(torch.equal(x["state_dict"][k], y["state_dict"][k]) for x, y in zip(sa, sb) for k in x["state_dict"])
