"""The collect stage: determinism, budgets, the policies' memory, the CLI's errors, workers
that die with the collector."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import REPO, collect, one_error_line, run_inproc, run_script

from vmavc.data import EpisodeStore


def test_determinism_across_workers(tmp_path):
    collect("cartpole", tmp_path / "a.h5", episodes=6, seed=11, workers=1)
    collect("cartpole", tmp_path / "b.h5", episodes=6, seed=11, workers=2)
    collect("cartpole", tmp_path / "c.h5", episodes=6, seed=12, workers=1)
    with EpisodeStore(tmp_path / "a.h5") as a, EpisodeStore(tmp_path / "b.h5") as b, EpisodeStore(tmp_path / "c.h5") as c:
        assert np.array_equal(a.frames[:], b.frames[:])
        for k in ("actions", "rewards", "terminated"):
            assert np.array_equal(a.read(k), b.read(k))
        assert a.frames.shape != c.frames.shape or not np.array_equal(a.frames[:], c.frames[:])


def test_steps_budget_and_extras(tmp_path):
    """The budget counts env steps: MountainCar decides every 4 of them (its default view), so
    300 env steps take 2 random episodes of 200 env steps, 50 decisions each."""
    s = collect("mountaincar", tmp_path / "m.h5", steps=300, seed=0)
    assert s["env_steps"] == 400 and s["episodes"] == 2 and s["steps"] == 100
    again = collect("mountaincar", tmp_path / "m.h5", steps=400, seed=0)  # already holds 400 env steps
    assert again["new_episodes"] == 0 and again["env_steps"] == 400
    with EpisodeStore(tmp_path / "m.h5") as st:
        ep = st.episode(0)
        assert ep["truncated"][-1] and not ep["terminated"].any()
        # the paper's distance term, by hand from the stored positions: |x + 0.5|
        x = ep["state"][:, 0]
        assert np.allclose(ep["dis"][:, 0], np.where(x + 0.5 >= 0, x + 0.5, -(x + 0.5)))


def test_a_hard_cap_cuts_the_last_episode_at_the_budget(tmp_path):
    """``cap``: the file never holds more env steps; the episode that would pass it is kept up
    to the cap (the same frames and actions as the whole episode's first ones), ended as
    truncated. MountainCar decides every 4 env steps: a cap of 301 holds 300 (75 decisions)."""
    whole = collect("cartpole", tmp_path / "whole.h5", episodes=12, seed=5)
    with EpisodeStore(tmp_path / "whole.h5") as st:
        lengths = [len(st.episode(i)["actions"]) for i in range(st.n_episodes)]
        cap = sum(lengths[:10]) + lengths[10] // 2  # inside episode 10
        ref = st.episode(10)
    s = collect("cartpole", tmp_path / "cut.h5", steps=cap + 500, cap=cap, seed=5)
    assert s["env_steps"] == cap and s["episodes"] == 11 and whole["episodes"] == 12
    with EpisodeStore(tmp_path / "cut.h5") as st:
        ep = st.episode(10)
        n = lengths[10] // 2
        assert len(ep["actions"]) == n and np.array_equal(ep["actions"], ref["actions"][:n])
        assert np.array_equal(ep["frames"], ref["frames"][: n + 1])
        assert ep["truncated"][-1] and not ep["terminated"].any()
    again = collect("cartpole", tmp_path / "cut.h5", steps=cap + 500, cap=cap, seed=5)
    assert again["new_episodes"] == 0  # complete: the cap is reached
    m = collect("mountaincar", tmp_path / "m.h5", steps=600, cap=301, seed=0)
    assert m["env_steps"] == 300 and m["steps"] == 75


def test_penetration_scripted_collect(tmp_path):
    s = collect("penetration", tmp_path / "p.h5", episodes=2, seed=0, policy="scripted")
    assert s["episodes"] == 2
    with EpisodeStore(tmp_path / "p.h5") as st:
        assert st.obs_shape == (64, 64, 3) and st.n_actions == 3
        assert st.returns[0] > 1.0  # the scripted reference reaches the target (+1 and the progress)


def test_env_steps_are_counted_below_the_action_repeat(tmp_path):
    """The penetration mission decides every 4 env steps: the store counts each episode's env
    steps, checked by replaying its stored actions on the bare env (each held 4 steps until
    the episode ends), and its decisions apart; CartPole's are the same number."""
    import gymnasium as gym

    from vmavc.envs.penetration import ENV_ID

    collect("penetration", tmp_path / "p.h5", episodes=4, seed=3, policy="random")
    with EpisodeStore(tmp_path / "p.h5") as st:
        assert st.n_env_steps == int(st.env_steps.sum()) and st.n_steps == int(st.lengths.sum())
        for e in range(st.n_episodes):
            ep = st.episode(e)
            env = gym.make(ENV_ID)
            env.reset(seed=int(st.seeds[e]))
            n, done = 0, False
            for a in ep["actions"]:
                for _ in range(4):
                    _, _, te, tr, _ = env.step(int(a))
                    n += 1
                    if te or tr:
                        done = True
                        break
            assert done and n == st.env_steps[e]
            assert 4 * (len(ep["actions"]) - 1) < n <= 4 * len(ep["actions"])
        assert st.n_env_steps > 3 * st.n_steps
    collect("cartpole", tmp_path / "c.h5", episodes=3, seed=0)
    with EpisodeStore(tmp_path / "c.h5") as st:
        assert st.n_env_steps == st.n_steps == len(st.read("actions"))


@pytest.mark.parametrize(
    "args,match",
    [
        (["--env", "pong"], "unknown env"),
        (["--data.episodes", "-3"], "--data.episodes must be in [1,"),
        (["--data.size", "2", "2"], "impossible observation size"),
        (["--data.workers", "0"], "--data.workers must be in [1,"),
        (["--data.policy", "greedy"], "unknown policy"),
        (["--data.policy", "scripted"], "has no scripted reference"),
        (["--data.policy", "controller:/nonexistent:0.1"], "is not a folder"),
        (["--seed", "-1"], "--seed must be an integer in [0,"),
        (["--data.test-fraction", "nan"], "must be finite"),
        (["--data.episodes", "abc"], "--data.episodes"),
        (["--bogus", "1"], "--bogus"),
    ],
)
def test_cli_bad_input(tmp_path, args, match):
    out = run_inproc("01_collect.py", "--root", tmp_path, *args)
    assert match in one_error_line(out)
    assert not (tmp_path / "data" / "cartpole" / "episodes.h5").exists()
    assert not (tmp_path / "checkpoints").exists()  # nothing written before the input is checked


@pytest.mark.parametrize("eps", ["abc", "1.5", "-0.1"])
def test_controller_policy_epsilon_checked(tmp_path, eps):
    (tmp_path / "ck").mkdir()
    out = run_inproc("01_collect.py", "--root", tmp_path, "--data.policy", f"controller:{tmp_path / 'ck'}:{eps}")
    line = one_error_line(out)
    assert "bad policy" in line and ("not a number" in line or "outside [0, 1]" in line)


def test_cli_unwritable_and_foreign(tmp_path):
    foreign = tmp_path / "notes.h5"
    foreign.write_text("my thesis")
    out = run_inproc("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4", "--out", foreign)
    assert "not a readable HDF5" in one_error_line(out)
    assert foreign.read_text() == "my thesis"
    # a root whose data/ is a file cannot be written by anyone, root included
    blocked = tmp_path / "blocked"
    blocked.mkdir()
    (blocked / "data").write_text("not a folder")
    out = run_inproc("01_collect.py", "--root", blocked, "--preset", "paper", "--data.episodes", "4")
    assert "cannot write to" in one_error_line(out)
    assert (blocked / "data").read_text() == "not a folder"


def test_cli_help_documents_options():
    out = run_script("01_collect.py", "--help")
    assert out.returncode == 0
    for opt in ("--env", "--data.episodes", "--data.steps", "--data.workers", "--seed", "--data.policy", "--out",
                "--root", "--preset", "--vae.epochs", "--ppo.critic"):
        assert opt in out.stdout


def _children(pid: int) -> list[int]:
    kids = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            kids += [int(x) for x in f.read().split()]
    return kids


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_leaves_no_worker_behind(tmp_path):
    proc = subprocess.Popen([sys.executable, str(REPO / "stages" / "01_collect.py"), "--root", str(tmp_path),
                             "--data.episodes", "5000", "--data.workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        kids: list[int] = []
        while time.monotonic() < deadline:
            kids = [k for k in _children(proc.pid) if _alive(k)]
            if len(kids) >= 2 and (tmp_path / "data" / "cartpole" / "episodes.h5").exists():
                break
            time.sleep(0.1)
        assert len(kids) >= 2, "the collector did not start its workers"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.1)
        assert not any(_alive(k) for k in kids), "a worker outlived the killed collector"
    finally:
        if proc.poll() is None:
            proc.kill()
    with EpisodeStore(tmp_path / "data" / "cartpole" / "episodes.h5") as st:  # what was committed is whole
        assert st.n_episodes >= 0 and st.n_frames == st.n_steps + st.n_episodes
