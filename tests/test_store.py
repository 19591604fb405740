"""The episode store: schema readable with plain h5py, crash safety, refusal to mix data."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from conftest import REPO, collect

from vmavc import VmavcError
from vmavc.data import Episode, EpisodeStore, EpisodeWriter, split_assignment


def test_plain_h5py_read(tiny_cartpole):
    """Everything a later stage needs is readable without importing vmavc."""
    path = tiny_cartpole / "data" / "cartpole" / "episodes.h5"
    code = f"""
import h5py, numpy as np, sys
assert 'vmavc' not in sys.modules
with h5py.File({str(path)!r}) as f:
    assert f.attrs['format'] == 'vmavc-episodes' and f.attrs['schema_version'] == 1
    assert f.attrs['env_id'] == 'CartPole-v0'
    fs, ss, ln = f['episodes/frame_start'][:], f['episodes/step_start'][:], f['episodes/length'][:]
    assert len(ln) == 24 and f['frames'].shape[0] == ln.sum() + len(ln)
    assert tuple(f.attrs['obs_shape']) == f['frames'].shape[1:] and f['frames'].dtype == np.uint8
    assert f['frames'].compression == 'gzip' and f['frames'].chunks is not None
    for e in range(len(ln)):
        a = f['actions'][ss[e]:ss[e]+ln[e]]; term = f['terminated'][ss[e]:ss[e]+ln[e]]
        assert len(f['frames'][fs[e]:fs[e]+ln[e]+1]) == ln[e] + 1
        assert set(np.unique(a)) <= {{0, 1}}
        assert term[-1] or f['truncated'][ss[e]+ln[e]-1]   # every stored episode is complete
        assert not term[:-1].any()
        assert np.isclose(f['rewards'][ss[e]:ss[e]+ln[e]].sum(), f['episodes/return'][e])
    assert (f['episodes/split'][:] == 1).sum() == 6   # 25% of 24 held out
print('ok')
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_reader_api(tiny_cartpole):
    with EpisodeStore(tiny_cartpole / "data" / "cartpole" / "episodes.h5") as s:
        assert s.n_episodes == 24 and s.n_actions == 2
        train, test = s.episode_ids("train"), s.episode_ids("test")
        assert len(train) == 18 and len(test) == 6 and not set(train) & set(test)
        ep = s.episode(3)
        assert len(ep["frames"]) == len(ep["actions"]) + 1 == len(ep["state"])
        rng = np.random.default_rng(0)
        seen = sum(len(b) for b in s.iter_frames(50, "train", rng, buffer_frames=64))
        assert seen == s.frame_mask("train").sum()  # each train frame exactly once per epoch
        seq = s.sample_sequences(64, 16, "test", rng)
        assert seq["frames"].shape == (64, 17, *s.obs_shape) and seq["mask"].shape == (64, 16)
        # padding after an episode's end is masked; the last real step of an ending window is a done
        ended = 0
        for i in range(64):
            m = seq["mask"][i].sum()
            assert seq["mask"][i, :m].all() and not seq["mask"][i, m:].any()
            assert not seq["terminated"][i, m:].any()  # padding is never a done
            if m < 16:  # an episode shorter than the window: its last real step ends it (CartPole terminates)
                assert seq["terminated"][i, m - 1] and not seq["terminated"][i, : m - 1].any()
                ended += 1
        assert ended > 0  # some random CartPole episodes are shorter than 16 steps
        with pytest.raises(VmavcError, match="split"):
            s.episode_ids("validation")


def test_split_is_seeded_and_exact():
    a, b = split_assignment(2000, 0.25, 7), split_assignment(2000, 0.25, 7)
    assert (a == b).all() and a.sum() == 500
    assert (split_assignment(2000, 0.25, 8) != a).any()


def _episode(n, shape=(8, 8, 3)):
    return Episode(
        frames=np.zeros((n + 1, *shape), np.uint8), state=np.zeros((n + 1, 4), np.float32),
        actions=np.zeros(n, np.int64), rewards=np.ones(n, np.float32), terminated=np.eye(n, dtype=bool)[-1],
        truncated=np.zeros(n, bool), seed=0, extras={},
    )


WRITER = dict(env="cartpole", env_id="CartPole-v0", obs_preset="strip", obs_shape=(8, 8, 3), state_dim=4,
              n_actions=2, policy="random", seed=0, test_fraction=0.25)


def test_refuses_to_mix_datasets(tmp_path):
    path = tmp_path / "e.h5"
    with EpisodeWriter(path, **WRITER) as w:
        w.add(_episode(5))
    before = path.read_bytes()
    for change in (dict(env="acrobot", env_id="Acrobot-v1"), dict(obs_preset="paper"), dict(obs_shape=(8, 9, 3))):
        with pytest.raises(VmavcError, match="refusing to mix"):
            EpisodeWriter(path, **{**WRITER, **change})
    assert path.read_bytes() == before  # nothing overwritten


def test_refuses_foreign_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(VmavcError, match="not a readable HDF5"):
        EpisodeWriter(junk, **WRITER)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(VmavcError, match="not a vmavc episode file"):
        EpisodeStore(other)
    assert junk.read_bytes() == b"not hdf5 at all"


def test_commit_is_atomic_and_writes_whole_episodes(tmp_path):
    path = tmp_path / "e.h5"
    w = EpisodeWriter(path, **WRITER, commit_interval=3600)
    w.add(_episode(4))
    w.add(_episode(6))
    with EpisodeStore(path) as s:
        assert s.n_episodes == 0  # buffered, not yet committed
    w.commit()
    with EpisodeStore(path) as s:
        assert s.n_episodes == 2 and list(s.lengths) == [4, 6]
        assert json.loads(s.attrs["policies"]) == ["random"]
    assert [p.name for p in tmp_path.iterdir()] == ["e.h5"]  # no temporary file left


def _count(path):
    try:
        with h5py.File(path, "r") as f:
            return len(f["episodes/length"])
    except (OSError, KeyError):
        return 0


def test_sigkill_then_resume(tmp_path):
    """Kill -9 a collector mid-run: the file holds complete episodes only, and rerunning the
    same command continues to the target, giving the same data as an uninterrupted run."""
    # the writer commits about once a second: the run must outlast its first commit by a margin
    # on a fast CPU (400 episodes: about 3 s with the stage's 2 workers at 3,000 frames/s)
    n, path = 400, tmp_path / "root" / "data" / "cartpole" / "episodes.h5"
    cmd = [sys.executable, str(REPO / "stages" / "01_collect.py"), "--env", "cartpole", "--data.episodes", str(n),
           "--root", str(tmp_path / "root"), "--seed", "5"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while _count(path) < 10 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_killed = _count(path)
    assert 10 <= n_killed < n, n_killed
    with EpisodeStore(path) as s:
        for e in range(s.n_episodes):
            ep = s.episode(e)
            assert len(ep["frames"]) == len(ep["actions"]) + 1
            assert ep["terminated"][-1] or ep["truncated"][-1]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    ref = tmp_path / "ref.h5"
    collect("cartpole", ref, episodes=n, seed=5, workers=2)
    with EpisodeStore(path) as a, EpisodeStore(ref) as b:
        assert a.n_episodes == b.n_episodes == n
        assert (a.lengths == b.lengths).all() and (a.seeds == b.seeds).all()
        assert np.array_equal(a.frames[:], b.frames[:])
        assert np.array_equal(a.read("actions"), b.read("actions"))


def test_row_reads_match_h5py(tiny_cartpole):
    """Index-array reads go chunk by chunk: the same rows as h5py's own selection, in the order
    asked for (repeats and negative indices included), and a clear error out of range."""
    path = tiny_cartpole / "data" / "cartpole" / "episodes.h5"
    with EpisodeStore(path) as s, h5py.File(path) as f:
        n = s.n_frames
        rng = np.random.default_rng(3)
        idx = np.sort(rng.choice(n, size=n // 3, replace=False))
        assert np.array_equal(s.read("frames", idx), f["frames"][idx])
        shuffled = rng.permutation(idx)
        assert np.array_equal(s.read("frames", shuffled), f["frames"][:][shuffled])
        assert np.array_equal(s.read("state", [5, 5, -1, 0]), f["state"][:][[5, 5, n - 1, 0]])
        mask = np.zeros(n, bool)
        mask[[1, 7, n - 2]] = True
        assert np.array_equal(s.read("frames", mask), f["frames"][[1, 7, n - 2]])
        assert s.read("frames", np.array([], np.int64)).shape == (0, *s.obs_shape)
        with pytest.raises(IndexError, match="out of range"):
            s.read("frames", [0, n])


def test_epochs_from_the_kept_frames_match_a_fresh_read(tiny_cartpole):
    """When the split fits in one shuffle buffer its frames are read once and kept: a later
    epoch draws exactly the batches a newly opened store draws for that epoch's generator."""
    path = tiny_cartpole / "data" / "cartpole" / "episodes.h5"
    with EpisodeStore(path) as kept, EpisodeStore(path) as fresh:
        first = list(kept.iter_frames(32, "train", np.random.default_rng([0, 0])))
        assert "train" in kept._epoch_frames  # the frames were kept
        again = list(kept.iter_frames(32, "train", np.random.default_rng([0, 1])))
        anew = list(fresh.iter_frames(32, "train", np.random.default_rng([0, 1])))
        assert len(again) == len(anew) and all(np.array_equal(a, b) for a, b in zip(again, anew))
        assert sum(map(len, first)) == kept.frame_mask("train").sum()
        # a buffer smaller than the split keeps nothing and still yields every frame once
        small = list(fresh.iter_frames(32, "test", np.random.default_rng(0), buffer_frames=64))
        assert "test" not in fresh._epoch_frames and sum(map(len, small)) == fresh.frame_mask("test").sum()
