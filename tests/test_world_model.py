"""V and M trained end to end on a tiny CartPole dataset: files, checkpoints, resume, atomic
writes, bad input, and the done-AUC metric."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import collect, one_error_line, run_script

import vmavc
from vmavc import VmavcError
from vmavc.checkpoint import load_checkpoint, save_checkpoint
from vmavc.config import MDNConfig, VAEConfig
from vmavc.data.latents import encode_episodes
from vmavc.data.store import read_header
from vmavc.models.mdnrnn import MDNRNN
from vmavc.models.vae import VAE
from vmavc.train import mdnrnn as train_mdn_mod
from vmavc.train import vae as train_vae_mod
from vmavc.train.common import EpochCheckpointer, dataset_identity
from vmavc.train.mdnrnn import roc_auc, train_mdnrnn
from vmavc.train.vae import train_vae

Z = 8


def vae_cfg(**kw) -> VAEConfig:
    base = dict(z_dim=Z, channels=(8, 16, 32), epochs=1, max_frames_per_epoch=256, val_frames=64)
    return VAEConfig(**{**base, **kw})


def mdn_cfg(**kw) -> MDNConfig:
    base = dict(hidden=32, n_gaussians=3, epochs=2, batch_size=16, max_batches_per_epoch=3)
    return MDNConfig(**{**base, **kw})


CPU = dict(threads=1, device="cpu", progress=False, tensorboard=False)


def copy_root(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def paths(root: Path) -> tuple[Path, Path, Path]:
    d = root / "data" / "cartpole"
    return d / "episodes.h5", d / "latents.h5", root / "checkpoints" / "cartpole"


def states_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def run_vae(root: Path, **kw):
    ep, _, ck = paths(root)
    fresh = kw.pop("fresh", False)
    return train_vae(ep, ck, vae_cfg(**kw), seed=0, fresh=fresh, **CPU)


def run_mdn(root: Path, **kw):
    ep, lat, ck = paths(root)
    fresh = kw.pop("fresh", False)
    return train_mdnrnn(ep, lat, ck, mdn_cfg(**kw), seed=0, fresh=fresh, **CPU)


@pytest.fixture(scope="module")
def world(tiny_cartpole, tmp_path_factory):
    """VAE (1 epoch) -> latents -> MDN-RNN (2 epochs) on a private copy of the tiny dataset."""
    root = copy_root(tiny_cartpole, tmp_path_factory.mktemp("world") / "root")
    ep, lat, ck = paths(root)
    vae_metrics = run_vae(root)
    vae = VAE.load(ck / "vae.pt")
    enc = encode_episodes(ep, vae, ck / "vae.pt", lat, progress=False)
    mdn_metrics = run_mdn(root)
    return {"root": root, "vae_metrics": vae_metrics, "enc": enc, "mdn_metrics": mdn_metrics}


# ---------------------------------------------------------------------------- end to end
def test_pipeline_files_and_checkpoints(world):
    ep, lat, ck = paths(world["root"])
    for p in (ck / "vae.pt", ck / "vae_last.pt", ck / "vae_recon.png", lat, ck / "mdnrnn.pt", ck / "mdnrnn_last.pt"):
        assert p.is_file() and p.stat().st_size > 0, p
    # no temp files left behind by the atomic writers
    assert not [p.name for p in ck.iterdir() if ".tmp" in p.name]
    assert not [p.name for p in lat.parent.iterdir() if ".tmp" in p.name]
    ident = dataset_identity(ep)
    for name, kind in (("vae.pt", "vae"), ("mdnrnn.pt", "mdnrnn"), ("vae_last.pt", "vae")):
        c = load_checkpoint(ck / name)
        assert {"kind", "config", "state_dict", "versions", "dataset"} <= set(c)
        assert c["kind"] == kind
        assert c["versions"]["torch"] == torch.__version__ and c["versions"]["vmavc"] == vmavc.__version__
        assert c["dataset"]["env"] == "cartpole"
        assert c["dataset"]["obs_preset"] == ident["obs_preset"]
        assert tuple(c["dataset"]["obs_shape"]) == tuple(ident["obs_shape"])
    last = load_checkpoint(ck / "vae_last.pt")
    assert last["train_state"]["epoch"] == 0 and "optimizer" in last["train_state"]
    dream = load_checkpoint(ck / "mdnrnn.pt")["extra"]["dream"]
    assert dream["env"] == "cartpole" and dream["start_mu"].shape[1] == Z
    assert dream["constant_reward"] == 1.0


def test_models_rebuild_from_checkpoints(world):
    ep, lat, ck = paths(world["root"])
    obs_shape = tuple(dataset_identity(ep)["obs_shape"])
    vae = VAE.load(ck / "vae.pt")  # no sizes given by the caller
    assert vae.obs_shape == obs_shape and vae.z_dim == Z and not vae.training
    frames = torch.randint(0, 256, (5, *obs_shape), dtype=torch.uint8)
    mu, logstd = vae.encode(frames)
    assert mu.shape == logstd.shape == (5, Z)
    mdn = MDNRNN.load(ck / "mdnrnn.pt")
    assert (mdn.z_dim, mdn.n_actions, mdn.hidden, mdn.k) == (Z, 2, 32, 3)
    assert mdn.predict_reward is False  # CartPole's reward is the known constant
    out, (h, c) = mdn(torch.zeros(2, 3, Z), torch.zeros(2, 3, dtype=torch.long))
    assert out.mu.shape == (2, 3, 3, Z) and h.shape == (2, 32)


def test_latents_match_frames(world):
    import h5py

    from vmavc.data.store import EpisodeStore

    ep, lat, ck = paths(world["root"])
    with EpisodeStore(ep) as s:
        n_frames = s.n_frames
        first = s.frames[:4]
    assert world["enc"]["frames"] == n_frames
    with h5py.File(lat, "r") as f:
        assert f["mu"].shape == f["logstd"].shape == (n_frames, Z)
        mu0 = f["mu"][:4]
    # the stored latents are the VAE's means of the same frames, in the same order
    mu, _ = VAE.load(ck / "vae.pt").encode(first)
    np.testing.assert_allclose(mu0, mu.numpy(), rtol=1e-4, atol=1e-5)


def test_metrics(world):
    v = world["vae_metrics"]
    assert v["skipped"] is False and v["epochs"] == 1
    assert all(math.isfinite(v[k]) for k in ("loss", "recon", "kl", "mse_per_pixel"))
    m = world["mdn_metrics"]
    assert m["skipped"] is False and m["epochs"] == 2
    for k in ("nll", "baseline_nll", "done_auc"):
        assert k in m
    assert math.isfinite(m["nll"]) and math.isfinite(m["baseline_nll"])
    # every random CartPole episode ends by termination, so the held-out windows have dones: a real AUC
    assert 0.0 <= m["done_auc"] <= 1.0


# ---------------------------------------------------------------------------- resume
def test_vae_resume_equals_one_go(tiny_cartpole, tmp_path):
    a = copy_root(tiny_cartpole, tmp_path / "a")
    b = copy_root(tiny_cartpole, tmp_path / "b")
    run_vae(a, epochs=2)
    run_vae(b, epochs=1)
    after_one = load_checkpoint(paths(b)[2] / "vae_last.pt")["state_dict"]
    m = run_vae(b, epochs=2)  # resumes from vae_last.pt at epoch 1
    assert m["skipped"] is False
    for name in ("vae_last.pt", "vae.pt"):
        ca, cb = load_checkpoint(paths(a)[2] / name), load_checkpoint(paths(b)[2] / name)
        assert states_equal(ca["state_dict"], cb["state_dict"]), name
    la, lb = load_checkpoint(paths(a)[2] / "vae_last.pt"), load_checkpoint(paths(b)[2] / "vae_last.pt")
    assert not states_equal(after_one, lb["state_dict"])  # the second epoch did train
    assert la["train_state"]["epoch"] == lb["train_state"]["epoch"] == 1
    assert [h["loss"] for h in la["train_state"]["history"]] == [h["loss"] for h in lb["train_state"]["history"]]


def test_mdn_resume_equals_one_go(world, tmp_path):
    roots = []
    for name in ("a", "b"):
        r = copy_root(world["root"], tmp_path / name)
        for p in paths(r)[2].glob("mdnrnn*"):
            p.unlink()
        roots.append(r)
    a, b = roots
    run_mdn(a, epochs=2)
    run_mdn(b, epochs=1)
    after_one = load_checkpoint(paths(b)[2] / "mdnrnn_last.pt")["state_dict"]
    assert run_mdn(b, epochs=2)["skipped"] is False
    ca, cb = load_checkpoint(paths(a)[2] / "mdnrnn_last.pt"), load_checkpoint(paths(b)[2] / "mdnrnn_last.pt")
    assert ca["train_state"]["epoch"] == cb["train_state"]["epoch"] == 1
    assert states_equal(ca["state_dict"], cb["state_dict"])
    assert not states_equal(after_one, cb["state_dict"])
    assert [h["nll"] for h in ca["train_state"]["history"]] == [h["nll"] for h in cb["train_state"]["history"]]


def test_finished_run_skipped_and_fresh_restarts(world, tmp_path):
    root = copy_root(world["root"], tmp_path / "r")
    ck = paths(root)[2]
    mtime = (ck / "vae_last.pt").stat().st_mtime_ns
    m = run_vae(root, epochs=1)
    assert m["skipped"] is True and m["epochs"] == 1
    assert (ck / "vae_last.pt").stat().st_mtime_ns == mtime  # nothing rewritten
    assert run_mdn(root, epochs=2)["skipped"] is True
    # fresh: trained again from scratch (history starts over), not resumed
    m = run_vae(root, epochs=1, fresh=True, z_dim=4)  # another architecture is fine when fresh
    assert m["skipped"] is False
    last = load_checkpoint(ck / "vae_last.pt")
    assert last["train_state"]["epoch"] == 0 and len(last["train_state"]["history"]) == 1
    assert last["config"]["z_dim"] == 4
    assert load_checkpoint(ck / "vae.pt")["config"]["z_dim"] == 4


# ---------------------------------------------------------------------------- atomic writes
def test_save_checkpoint_leaves_no_temp_file(tmp_path):
    p = tmp_path / "m.pt"
    save_checkpoint(p, "vae", {"a": 1}, {"w": torch.ones(3)})
    save_checkpoint(p, "vae", {"a": 2}, {"w": torch.zeros(3)})  # overwrite
    assert sorted(os.listdir(tmp_path)) == ["m.pt"]
    c = load_checkpoint(p, "vae")
    assert c["config"] == {"a": 2} and torch.equal(c["state_dict"]["w"], torch.zeros(3))


def _failing_save(target: Path, seen: list):
    real_save = torch.save

    def fake_save(obj, f, *a, **kw):
        f.write(b"PARTIAL-GARBAGE" * 100)  # half a file on disk...
        f.flush()
        # ... while a reader of the target still sees the old, complete checkpoint
        seen.append(load_checkpoint(target)["config"])
        raise OSError("disk full")

    return fake_save, real_save


def test_failed_write_keeps_old_checkpoint(tmp_path, monkeypatch):
    p = tmp_path / "m.pt"
    save_checkpoint(p, "vae", {"a": 1}, {"w": torch.ones(3)})
    seen: list = []
    fake, _ = _failing_save(p, seen)
    monkeypatch.setattr(torch, "save", fake)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(p, "vae", {"a": 2}, {"w": torch.zeros(3)})
    monkeypatch.undo()
    assert seen == [{"a": 1}]
    c = load_checkpoint(p, "vae")
    assert c["config"] == {"a": 1} and torch.equal(c["state_dict"]["w"], torch.ones(3))


def test_failed_write_leaves_no_temp_file(tmp_path, monkeypatch):
    p = tmp_path / "m.pt"
    save_checkpoint(p, "vae", {"a": 1}, {"w": torch.ones(3)})
    fake, _ = _failing_save(p, [])
    monkeypatch.setattr(torch, "save", fake)
    with pytest.raises(OSError):
        save_checkpoint(p, "vae", {"a": 2}, {"w": torch.zeros(3)})
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["m.pt"], "a failed save left its temporary file behind"


# ---------------------------------------------------------------------------- bad input
def test_missing_dataset(tmp_path):
    with pytest.raises(VmavcError, match="no dataset at .*01_collect"):
        run_vae(tmp_path)
    with pytest.raises(VmavcError, match="no dataset at"):
        run_mdn(tmp_path)


def test_missing_latents(tiny_cartpole, tmp_path):
    root = copy_root(tiny_cartpole, tmp_path / "r")
    with pytest.raises(VmavcError, match="no latents at .*03_encode"):
        run_mdn(root)


@pytest.mark.parametrize("key,value,msg", [
    ("env", "acrobot", "trained on env='acrobot'"),
    ("obs_preset", "other", "trained on obs_preset='other'"),
    ("obs_shape", (10, 20, 3), r"frames of \(10, 20, 3\)"),
])
def test_resume_on_other_data_refused(world, tmp_path, key, value, msg):
    root = copy_root(world["root"], tmp_path / "r")
    ck = paths(root)[2]
    for name in ("vae_last.pt", "mdnrnn_last.pt"):
        c = load_checkpoint(ck / name)
        c["dataset"][key] = value
        torch.save(c, ck / name)
    with pytest.raises(VmavcError, match=msg) as e:
        run_vae(root, epochs=2)
    assert "--fresh" in str(e.value)
    with pytest.raises(VmavcError, match=msg):
        run_mdn(root, epochs=3)
    # --fresh ignores the old checkpoint
    assert run_vae(root, epochs=1, fresh=True)["skipped"] is False


def test_epoch_checkpointer_checks_data(tmp_path):
    ds = {"env": "cartpole", "obs_preset": "strip", "obs_shape": (48, 80, 3)}
    save_checkpoint(tmp_path / "x_last.pt", "vae", {}, {}, dataset=ds,
                    train_state={"epoch": 3, "best_metric": 1.0, "history": []})
    ck = EpochCheckpointer(tmp_path, "x", "vae", dict(ds), fresh=False)
    assert ck.start_epoch == 4 and ck.best_metric == 1.0
    with pytest.raises(VmavcError, match="obs_preset"):
        EpochCheckpointer(tmp_path, "x", "vae", {**ds, "obs_preset": "paper"}, fresh=False)
    with pytest.raises(VmavcError, match="frames of"):
        EpochCheckpointer(tmp_path, "x", "vae", {**ds, "obs_shape": (64, 64, 3)}, fresh=False)
    with pytest.raises(VmavcError, match="holds a vae checkpoint, not a mdnrnn"):
        EpochCheckpointer(tmp_path, "x", "mdnrnn", dict(ds), fresh=False)
    ck = EpochCheckpointer(tmp_path, "x", "vae", {**ds, "env": "acrobot"}, fresh=True)  # fresh: deleted
    assert ck.start_epoch == 0 and not (tmp_path / "x_last.pt").exists()


def test_resume_with_other_architecture_refused(world, tmp_path):
    root = copy_root(world["root"], tmp_path / "r")
    with pytest.raises(VmavcError, match="another architecture"):
        run_vae(root, epochs=2, z_dim=4)
    with pytest.raises(VmavcError, match="another architecture"):
        run_mdn(root, epochs=3, hidden=16)


def test_mdn_refuses_to_skip_on_grown_data(world, tmp_path):
    """More episodes in the file (an iterative round) must not leave a finished MDN-RNN
    silently trained on the old data."""
    root = copy_root(world["root"], tmp_path / "r")
    ep, lat, ck = paths(root)
    collect("cartpole", ep, episodes=25, seed=0)
    encode_episodes(ep, VAE.load(ck / "vae.pt"), ck / "vae.pt", lat, progress=False)
    with pytest.raises(VmavcError, match="has changed since"):
        run_mdn(root)
    m = run_mdn(root, fresh=True)
    assert not m["skipped"]
    assert torch.load(ck / "mdnrnn.pt", weights_only=False)["dataset"]["updated"] == read_header(ep)["updated"]


def test_dream_fidelity(world, tmp_path):
    """Held-out real action sequences replayed in the dream. With the done head forced to a
    constant p, a CartPole replay of an L-step episode pays +1 a step until the dream ends it,
    so its expected dream return is sum_{k<L} (1-p)^k = (1 - (1-p)^L) / p, computed here by hand."""
    from vmavc.data.latents import LatentEpisodes
    from vmavc.lab.fidelity import dream_fidelity, replay_in_dream
    from vmavc.run import Run

    ep, lat, ck = paths(world["root"])
    r = dream_fidelity(Run(ck, ep.parent), repeats=4)
    row = r["policies"]["random"]
    data = LatentEpisodes(lat, ep)
    test = np.asarray(data.episode_ids("test"))
    assert row["episodes"] == len(test) > 0
    assert row["real_return"] == pytest.approx(float(data.lengths[test].mean()))  # +1 a step, real
    assert 1 <= row["dream_return"] <= row["real_return"]
    mdn = MDNRNN.load(ck / "mdnrnn.pt")
    p = 0.1
    with torch.no_grad():
        i = mdn.k + 2 * mdn.k * mdn.z_dim  # the done logit's row of the linear head
        mdn.head.weight[i] = 0.0
        mdn.head.bias[i] = math.log(p / (1 - p))
    d = replay_in_dream(mdn, data, test, repeats=2000, seed=1)
    L = data.lengths[test].astype(np.float64)
    np.testing.assert_allclose(d["dream_return"], (1 - (1 - p) ** L) / p, rtol=0.08)
    np.testing.assert_allclose(d["ended_early"], 1 - (1 - p) ** (L - 1), atol=0.05)


def test_mdn_init_from(world, tmp_path):
    """A fresh run with init_from starts from those weights (checked with a negligible lr)."""
    root = copy_root(world["root"], tmp_path / "r")
    ep, lat, ck = paths(root)
    init = tmp_path / "init.pt"
    shutil.copyfile(ck / "mdnrnn.pt", init)
    train_mdnrnn(ep, lat, ck, mdn_cfg(epochs=1, lr=1e-12, max_batches_per_epoch=1), seed=3, fresh=True, init_from=init, **CPU)
    a, b = (torch.load(x, weights_only=False)["state_dict"] for x in (init, ck / "mdnrnn.pt"))
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    with pytest.raises(VmavcError, match="another architecture"):
        train_mdnrnn(ep, lat, ck, mdn_cfg(epochs=1, hidden=8, max_batches_per_epoch=1), fresh=True, init_from=init, **CPU)


def test_vae_colour_weight_recorded_and_resume_checked(world, tmp_path):
    root = copy_root(world["root"], tmp_path / "r")
    ep, _, ck = paths(root)
    assert torch.load(ck / "vae.pt", weights_only=False)["extra"]["colour_weight"] == 0.0  # cartpole's default
    with pytest.raises(VmavcError, match="--vae.colour-weight 0.0, not 0.5"):
        run_vae(root, epochs=2, colour_weight=0.5)
    m = run_vae(root, epochs=1, colour_weight=0.5, fresh=True)
    extra = torch.load(ck / "vae.pt", weights_only=False)["extra"]
    assert extra["colour_weight"] == 0.5 and extra["colour_weights"].shape == (512,)
    assert m["loss"] > 0 and extra["colour_weights"].max() > 1.0


def _nan_loss(real):
    def wrapped(*a, **kw):
        parts = real(*a, **kw)
        parts["loss"] = parts["loss"] * float("nan")
        return parts

    return wrapped


def test_vae_non_finite_loss_keeps_last_good(world, tmp_path, monkeypatch):
    root = copy_root(world["root"], tmp_path / "r")
    ck = paths(root)[2]
    good = load_checkpoint(ck / "vae.pt")["state_dict"]
    monkeypatch.setattr(train_vae_mod, "vae_loss", _nan_loss(train_vae_mod.vae_loss))
    with pytest.raises(VmavcError, match="non-finite VAE loss") as e:
        run_vae(root, epochs=2)
    assert str(ck / "vae.pt") in str(e.value) and "learning rate" in str(e.value)
    assert states_equal(load_checkpoint(ck / "vae.pt")["state_dict"], good)
    assert load_checkpoint(ck / "vae_last.pt")["train_state"]["epoch"] == 0  # the resume point is untouched


def test_vae_absurd_lr_is_non_finite(tiny_cartpole, tmp_path):
    root = copy_root(tiny_cartpole, tmp_path / "r")
    with pytest.raises(VmavcError, match="non-finite VAE loss"):
        run_vae(root, lr=1e30)
    assert not (paths(root)[2] / "vae_last.pt").exists()


def test_mdn_non_finite_loss_keeps_last_good(world, tmp_path, monkeypatch):
    root = copy_root(world["root"], tmp_path / "r")
    ck = paths(root)[2]
    good = load_checkpoint(ck / "mdnrnn.pt")["state_dict"]
    monkeypatch.setattr(train_mdn_mod, "mdn_loss", _nan_loss(train_mdn_mod.mdn_loss))
    with pytest.raises(VmavcError, match="non-finite MDN-RNN loss") as e:
        run_mdn(root, epochs=3)
    assert str(ck / "mdnrnn.pt") in str(e.value)
    assert states_equal(load_checkpoint(ck / "mdnrnn.pt")["state_dict"], good)


def test_load_checkpoint_errors(tmp_path):
    with pytest.raises(VmavcError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "absent.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(VmavcError, match="not a readable checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save([1, 2, 3], other)
    with pytest.raises(VmavcError, match="not a vmavc checkpoint"):
        load_checkpoint(other)
    torch.save({"weights": 1}, other)
    with pytest.raises(VmavcError, match="not a vmavc checkpoint"):
        load_checkpoint(other)
    save_checkpoint(tmp_path / "v.pt", "vae", {}, {})
    with pytest.raises(VmavcError, match="holds a vae checkpoint, not a mdnrnn"):
        MDNRNN.load(tmp_path / "v.pt")


@pytest.mark.parametrize("script", ["02_train_vae.py", "03_encode.py", "04_train_mdnrnn.py"])
def test_stage_cli_on_empty_root(tmp_path, script):
    assert "no dataset at" in one_error_line(run_script(script, "--root", str(tmp_path), "--preset", "smoke"))


# ---------------------------------------------------------------------------- roc_auc
def _auc_by_pairs(s, y):
    pos, neg = s[y], s[~y]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return wins / (len(pos) * len(neg))


def test_roc_auc_by_hand():
    assert roc_auc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1])) == pytest.approx(0.75)
    assert roc_auc(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0, 0, 1, 1])) == 1.0
    assert roc_auc(np.array([0.1, 0.2, 0.3, 0.4]), np.array([1, 1, 0, 0])) == 0.0
    # ties count one half: pos {0.5, 0.9} vs neg {0.2, 0.5} -> (1 + 0.5 + 1 + 1) / 4
    assert roc_auc(np.array([0.2, 0.5, 0.5, 0.9]), np.array([0, 1, 0, 1])) == pytest.approx(0.875)
    assert roc_auc(np.full(6, 0.3), np.array([0, 1, 0, 1, 1, 0])) == pytest.approx(0.5)
    assert roc_auc(np.array([0.3, 0.3, 0.1]), np.array([True, False, False])) == pytest.approx(0.75)
    assert math.isnan(roc_auc(np.array([0.1, 0.9]), np.array([0, 0])))
    assert math.isnan(roc_auc(np.array([0.1, 0.9]), np.array([1, 1])))


def test_roc_auc_matches_pairwise_count():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(2, 40))
        s = rng.integers(0, 5, n).astype(np.float32)  # many ties
        y = rng.random(n) < 0.3
        if y.all() or not y.any():
            continue
        assert roc_auc(s, y) == pytest.approx(_auc_by_pairs(s, y))


def test_penetration_dream_steps_are_decisions(tmp_path):
    """On the penetration mission's default view (a decision every 4 env steps) the store
    holds one frame per decision and the dream's episode cap is 400 / 4 decisions."""
    from vmavc.agents.evaluate import record_episodes
    from vmavc.agents.ppo import train_controller
    from vmavc.config import AVFConfig, DreamConfig, PPOConfig
    from vmavc.lab.hazard import hazard_calibration
    from vmavc.seeding import episode_seed

    ep, lat, ck = tmp_path / "episodes.h5", tmp_path / "latents.h5", tmp_path / "ck"
    collect("penetration", ep, episodes=5, seed=0)
    with vmavc.data.store.EpisodeStore(ep) as store:
        assert store.attrs["obs_preset"] == "ego4zt"
        assert store.n_steps < 5 * 400 / 4  # far fewer than one frame per env step
    train_vae(ep, ck, vae_cfg(), seed=0, **CPU)
    encode_episodes(ep, VAE.load(ck / "vae.pt"), ck / "vae.pt", lat, progress=False)
    train_mdnrnn(ep, lat, ck, mdn_cfg(epochs=1, max_batches_per_epoch=1), seed=0, **CPU)
    dream = load_checkpoint(ck / "mdnrnn.pt", "mdnrnn")["extra"]["dream"]
    assert dream["action_repeat"] == 4 and dream["max_episode_steps"] == 100
    # a (barely trained) controller's real routes over the true maps, as the evaluation flies them
    train_controller(ck, PPOConfig(num_envs=16, num_steps=8), DreamConfig(), window=AVFConfig().window, total_steps=128,
                     env="penetration", **CPU)
    flown = record_episodes(ck, "penetration", episodes=2, seed=1000)
    env = vmavc.envs.make_pixel_env("penetration")
    for i, r in enumerate(flown):
        _, info = env.reset(seed=episode_seed(1000, i))
        first = r["infos"][0]
        assert (first["x"], first["y"], first["target"]) == (info["x"], info["y"], info["target"])
        assert len(r["infos"]) == len(r["actions"]) + 1 and r["outcome"] in ("success", "shot_down", "fuel_empty", "off_map")
        x, y = np.array([i["x"] for i in r["infos"]]), np.array([i["y"] for i in r["infos"]])
        steps = np.hypot(np.diff(x), np.diff(y))
        assert (steps[:-1] > 25).all() and (steps <= 40 + 1e-6).all()  # a decision flies 4 x 10 m (turns cut chords)
    name, draw = vmavc.envs.get_spec("penetration").episode_figure
    assert draw(flown, tmp_path / name).stat().st_size > 5000
    with pytest.raises(VmavcError, match="episodes"):
        record_episodes(ck, "penetration", episodes=0)
    # the dream's p(done) against the true hazard, decision by decision, on the same episodes
    cal = hazard_calibration(ck, "penetration", episodes=2, seed=1000, draws=3)
    assert cal["decisions"] == sum(len(r["actions"]) for r in flown)  # the same greedy flights
    assert sum(cal["outcomes"].values()) == 2
    for key in ("true_hazard", "p_done_teacher", "p_done_dream"):
        assert len(cal[key]) == cal["decisions"] and all(0.0 <= v <= 1.0 for v in cal[key])
    assert sum(b["decisions"] for b in cal["bins"]) == cal["decisions"] - sum(cal["ended_otherwise"])
    failure = vmavc.envs.get_spec("penetration").failure
    assert cal["failure"] == failure and cal["observed_failures"] == cal["outcomes"].get(failure, 0)
    with pytest.raises(VmavcError, match="positive"):
        hazard_calibration(ck, "penetration", episodes=0)
    with pytest.raises(VmavcError, match="trained for 'penetration', not 'cartpole'"):
        record_episodes(ck, "cartpole", episodes=1)


def test_precision_resolution(monkeypatch):
    from vmavc.train.common import resolve_precision

    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu) == "bf16"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True)
    assert resolve_precision("auto", cpu) == "bf16"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    assert resolve_precision("auto", cpu) == "fp32"
    with pytest.raises(VmavcError, match="precision"):
        resolve_precision("fp16", cpu)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_precision_recorded_and_weights_float32(tiny_cartpole, tmp_path, precision):
    """Either precision trains V and M to finite losses, records which one it used, and
    saves contiguous float32 weights that load into the plain (float32) models."""
    root = copy_root(tiny_cartpole, tmp_path / "r")
    ep, lat, ck = paths(root)
    mv = train_vae(ep, ck, vae_cfg(precision=precision), seed=0, **CPU)
    assert mv["precision"] == precision and math.isfinite(mv["loss"])
    state = load_checkpoint(ck / "vae.pt")["state_dict"]
    assert all(v.dtype == torch.float32 and v.is_contiguous() for v in state.values())
    encode_episodes(ep, VAE.load(ck / "vae.pt"), ck / "vae.pt", lat, progress=False)
    from vmavc.train.common import cpu_bf16_lstm_runs

    if precision == "bf16" and not cpu_bf16_lstm_runs():  # this CPU: M's bf16 is refused, before anything is written
        with pytest.raises(VmavcError, match="cannot run the LSTM in bfloat16"):
            train_mdnrnn(ep, lat, ck, mdn_cfg(epochs=1, precision=precision), seed=0, **CPU)
        assert not (ck / "mdnrnn.pt").exists()
        return
    mm = train_mdnrnn(ep, lat, ck, mdn_cfg(epochs=1, precision=precision), seed=0, **CPU)
    assert mm["precision"] == precision and math.isfinite(mm["nll"])
    assert load_checkpoint(ck / "mdnrnn.pt")["metrics"]["precision"] == precision
    assert all(v.dtype == torch.float32 for v in load_checkpoint(ck / "mdnrnn.pt")["state_dict"].values())


def test_vae_init_from_goes_on_and_refuses_another_architecture(tiny_cartpole, tmp_path):
    """train_vae(init_from=a vae_last.pt): a fresh run starts from its weights and its RMSProp
    state (a learning rate of 0 leaves the weights as they were and the step count goes on);
    a checkpoint of another architecture is refused before anything is written."""
    root = copy_root(tiny_cartpole, tmp_path / "r")
    ep, _, ck = paths(root)
    train_vae(ep, ck, vae_cfg(), seed=0, **CPU)
    start = tmp_path / "start.pt"
    shutil.copy2(ck / "vae_last.pt", start)
    before = load_checkpoint(start)
    train_vae(ep, ck, vae_cfg(lr=1e-30), seed=1, fresh=True, epochs=1, init_from=start, **CPU)
    after = load_checkpoint(ck / "vae_last.pt")
    assert all(torch.equal(after["state_dict"][k], v) for k, v in before["state_dict"].items())
    steps = [int(next(iter(c["train_state"]["optimizer"]["state"].values()))["step"]) for c in (before, after)]
    assert steps[0] > 0 and steps[1] == 2 * steps[0]  # one more epoch of as many batches, counted on
    other = tmp_path / "other"
    with pytest.raises(VmavcError, match="another architecture"):
        train_vae(ep, other, vae_cfg(channels=(4, 8)), seed=0, fresh=True, init_from=start, **CPU)
    assert not (other / "vae.pt").exists()
