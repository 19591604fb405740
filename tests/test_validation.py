"""What can be known before the work is checked before it: a data budget without a held-out or
a training split, sizes that cannot be allocated, CUDA where there is none; and what a stage
reads is checked before it is used: latents of another VAE, a damaged store before it is
appended to, a saved config's shield settings."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
from conftest import SMOKE, one_error_line
from conftest import run_inproc as run_script

from vmavc import VmavcError
from vmavc import config as config_module
from vmavc.config import resolve, saved_shield_settings, shield_settings, to_dict
from vmavc.envs.registry import env_names, get_spec

GiB = 2**30


def _nothing_written(root) -> bool:
    return not (root / "data").exists() and not (root / "checkpoints").exists()


@pytest.fixture
def run(smoke_run, tmp_path):
    root = tmp_path / "run"
    shutil.copytree(smoke_run, root)
    return root


# ---- A: the split, known from the config -------------------------------------------------------
@pytest.mark.parametrize("args,want", [
    (["--data.test-fraction", "0"], "--data.test-fraction 0 holds out no episodes"),
    (["--data.episodes", "1"], "--data.episodes 1 gives 1 episode, of which --data.test-fraction 0.25 holds out 0"),
    (["--data.episodes", "2"], "holds out 0 and leaves 2"),
    (["--data.test-fraction", "0.99"], "holds out 24 and leaves 0 to train on"),
    (["--data.episodes", "None", "--data.steps", "200"], "--data.steps 200 may give as few as 1 episode "),
    (["--data.episodes", "8", "--rounds.rounds", "1", "--rounds.episodes", "6"], "gives 2 episodes of the first collection"),
])
def test_a_budget_without_both_splits_is_refused_before_anything_is_written(tmp_path, args, want):
    line = one_error_line(run_script("run_pipeline.py", "--root", tmp_path, *SMOKE, *args))
    assert want in line, line
    assert _nothing_written(tmp_path)


def test_the_split_rule_by_hand():
    """round(test_fraction x n) held out, as the store assigns them; a step budget's fewest
    episodes are its steps over the env's longest episode (CartPole-v0: 200 steps)."""
    from vmavc.data.store import split_assignment

    for tf in (0.1, 1 / 6, 0.2, 0.25, 0.5, 0.7, 0.99):
        for n in range(1, 80):
            assert config_module.held_out_episodes(n, tf) == int(split_assignment(n, tf, 0).sum()), (n, tf)
    resolve("cartpole", "paper", {"data": {"episodes": 3}})  # 0.75 -> 1 held out, 2 to train on
    with pytest.raises(VmavcError, match="holds out 0"):
        resolve("cartpole", "paper", {"data": {"episodes": 2}})  # 0.5 -> 0 (half to even)
    resolve("cartpole", "paper", {"data": {"episodes": None, "steps": 600}})  # >= 3 episodes
    with pytest.raises(VmavcError, match="may give as few as 2 episodes"):
        resolve("cartpole", "paper", {"data": {"episodes": None, "steps": 400}})
    with pytest.raises(VmavcError, match="holds out no episodes"):
        resolve("cartpole", "paper", {"data": {"test_fraction": 0.0}})
    # rounds: the first collection's budget is what must hold both splits
    resolve("cartpole", "paper", {"data": {"episodes": 9}, "rounds": {"rounds": 1, "episodes": 6}})
    with pytest.raises(VmavcError, match="of the first collection"):
        resolve("cartpole", "paper", {"data": {"episodes": 8}, "rounds": {"rounds": 1, "episodes": 6}})
    # acrobot: 29,500 steps of episodes of up to 500 give at least 59 episodes, 10 held out
    resolve("acrobot")


def test_cuda_where_there_is_none():
    import torch

    if torch.cuda.is_available():
        resolve("cartpole", "smoke", {"device": "cuda"})
        return
    with pytest.raises(VmavcError, match="no CUDA device"):
        resolve("cartpole", "smoke", {"device": "cuda"})
    with pytest.raises(VmavcError, match="no CUDA device"):
        resolve("cartpole", "smoke", {"device": "cuda:0"})


# ---- B: M learns the latents of the run's own V ---------------------------------------------------
def _other_v(run, *args: str):
    """A V of another training beside ``run`` (a copy of it), with its latents: (V, latents)."""
    other = run.parent / "other"
    shutil.copytree(run, other)
    assert run_script("02_train_vae.py", "--root", other, *SMOKE, "--fresh", *args).returncode == 0
    assert run_script("03_encode.py", "--root", other, *SMOKE, *args).returncode == 0
    return other / "checkpoints" / "cartpole" / "vae.pt", other / "data" / "cartpole" / "latents.h5"


def test_latents_of_another_vae_are_refused(run):
    ck, data = run / "checkpoints" / "cartpole", run / "data" / "cartpole"
    vae, latents = _other_v(run, "--vae.z-dim", "16")
    shutil.copyfile(latents, data / "latents.h5")
    for name in ("mdnrnn.pt", "mdnrnn_last.pt"):
        (ck / name).unlink(missing_ok=True)
    line = one_error_line(run_script("04_train_mdnrnn.py", "--root", run, *SMOKE))
    assert "latents of another VAE" in line and "stage 3" in line and "03_encode" in line
    assert not (ck / "mdnrnn.pt").exists() and not (ck / "mdnrnn_last.pt").exists()
    shutil.copyfile(vae, ck / "vae.pt")  # with the V that encoded them, they are trained on
    out = run_script("04_train_mdnrnn.py", "--root", run, *SMOKE)
    assert out.returncode == 0, out.stderr[-2000:]


def test_the_avf_refuses_latents_that_are_not_ms(run):
    """The AVF runs M over the latents: they must be those of the run's V, and M must have
    learnt them (a V of another training: the same latent size, another seed)."""
    ck, data = run / "checkpoints" / "cartpole", run / "data" / "cartpole"
    vae, latents = _other_v(run, "--seed", "5")
    shutil.copyfile(latents, data / "latents.h5")
    line = one_error_line(run_script("05_train_avf.py", "--root", run, *SMOKE, "--fresh"))
    assert "latents of another VAE" in line and "03_encode" in line
    shutil.copyfile(vae, ck / "vae.pt")  # V and latents together, M of the run's old V
    line = one_error_line(run_script("05_train_avf.py", "--root", run, *SMOKE, "--fresh"))
    assert "trained on the latents of another VAE" in line and "04_train_mdnrnn" in line
    assert not (ck / "avf_last.pt").exists()


# ---- C: a damaged store is never appended to ------------------------------------------------------
def _flip_frames(path, n: int = 64) -> None:
    """Flip ``n`` bytes in the middle of the frames' middle chunk (near the file's middle: the
    frames are most of it), where a collection that resumes reads nothing."""
    with h5py.File(path, "r") as f:
        ds = f["frames"]
        info = ds.id.get_chunk_info(ds.id.get_num_chunks() // 2)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2 - n // 2)
        block = fh.read(n)
        fh.seek(info.byte_offset + info.size // 2 - n // 2)
        fh.write(bytes(b ^ 0x5A for b in block))


def test_a_damaged_store_is_not_appended_to(run):
    ep = run / "data" / "cartpole" / "episodes.h5"
    _flip_frames(ep)
    before = ep.read_bytes()
    line = one_error_line(run_script("01_collect.py", *SMOKE, "--data.workers", "1", "--root", run, "--data.episodes", "30"))
    assert "is damaged" in line and "collect again" in line
    assert ep.read_bytes() == before  # left as it was for the user to look at


@pytest.mark.parametrize("dataset,which", [("frames", "middle"), ("actions", "last"), ("state", "last"),
                                           ("episodes/seed", "last")])
def test_the_whole_file_is_read_before_appending(tiny_cartpole, tmp_path, dataset, which):
    from conftest import collect
    from test_failures import _flip_chunk

    ep = tmp_path / "episodes.h5"
    shutil.copyfile(tiny_cartpole / "data" / "cartpole" / "episodes.h5", ep)
    _flip_chunk(ep, dataset, which)
    before = ep.read_bytes()
    with pytest.raises(VmavcError, match="is damaged.*collect again"):
        collect("cartpole", ep, episodes=26, seed=0)
    assert ep.read_bytes() == before

    from vmavc.data.collect import check_readable

    with pytest.raises(VmavcError, match="is damaged.*collect again"):
        check_readable(ep)
    shutil.copyfile(tiny_cartpole / "data" / "cartpole" / "episodes.h5", ep)
    check_readable(ep)  # intact


def test_an_intact_store_is_appended_to(tiny_cartpole, tmp_path):
    from conftest import collect

    ep = tmp_path / "episodes.h5"
    shutil.copyfile(tiny_cartpole / "data" / "cartpole" / "episodes.h5", ep)
    s = collect("cartpole", ep, episodes=26, seed=0)
    assert s["episodes"] == 26 and s["new_episodes"] == 2


# ---- D: a saved config's shield settings ------------------------------------------------------------
def _saved(tmp_path, config: dict, name: str = "dir"):
    d = tmp_path / name
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"command": "pipeline", "config": config}))
    return d


@pytest.fixture
def penetration_config() -> dict:
    return to_dict(resolve("penetration", "smoke"))


def test_a_saved_config_is_read_as_the_command_line_is(tmp_path, penetration_config):
    c = penetration_config
    assert saved_shield_settings(_saved(tmp_path, c, "good")) == shield_settings(resolve("penetration", "smoke"))
    # an older run's config: the lab's es section beside the core's, no dream.failures nor eval.members
    old = json.loads(json.dumps(c))
    old["es"] = {"popsize": 64, "rollouts": 4}
    old["fresh"] = False  # a stage's own option
    del old["dream"]["failures"], old["eval"]["members"]
    assert saved_shield_settings(_saved(tmp_path, old, "old")) == shield_settings(c)


@pytest.mark.parametrize("section,name,value,want", [
    ("eval", "shield_margin", "lots", "--eval.shield-margin must be a number, got 'lots'"),
    ("eval", "shield_margin", 2.0, r"--eval.shield-margin must be in \[0, 1\], got 2.0"),
    ("eval", "shield_horizon", 2.5, "--eval.shield-horizon must be an integer"),
    ("eval", "shield_draws", 0, r"--eval.shield-draws must be in \[1,"),
    ("eval", "shield_draws", True, "--eval.shield-draws must be an integer"),
    ("dream", "failure_hazard", None, None),  # (None: the field removed, below)
    ("dream", "failure_hazard", "4", "--dream.failure-hazard must be a number"),
    ("dream", "failure_hazard", 0.5, r"--dream.failure-hazard must be in \[1,"),
    ("eval", "shield_marginn", 0.3, "unknown setting eval.shield_marginn"),
    ("dream", "temprature", 1.0, "unknown setting dream.temprature"),
])
def test_bad_saved_shield_settings(tmp_path, penetration_config, section, name, value, want):
    c = penetration_config
    if value is None:
        del c[section][name]
        want = "is not a saved run config: it has no 'failure_hazard'"
    else:
        c[section][name] = value
    d = _saved(tmp_path, c)
    with pytest.raises(VmavcError, match=want) as e:
        saved_shield_settings(d)
    assert str(d / "config.json") in str(e.value)


def test_a_bad_saved_shield_is_one_line(tmp_path, penetration_config):
    penetration_config["eval"]["shield_margin"] = "lots"
    d = _saved(tmp_path, penetration_config)
    out = tmp_path / "x.h5"
    line = one_error_line(run_script("01_collect.py", "--root", tmp_path, "--preset", "paper", "--data.episodes", "4",
                                     "--data.policy", f"shielded:{d}", "--out", out))
    assert "--eval.shield-margin must be a number, got 'lots'" in line and "config.json" in line
    assert not out.exists()


def test_the_shield_checks_its_types():
    from vmavc.agents.shield import Shield
    from vmavc.models.mdnrnn import MDNRNN

    mdn = MDNRNN(4, 2, 8, 2, predict_reward=True, terminal_reward=True)
    for kw, want in (({"margin": "lots"}, "margin must be a finite number"), ({"horizon": 2.0}, "horizon must be an integer"),
                     ({"draws": "16"}, "draws must be an integer"), ({"failure_hazard": float("nan")}, "failure_hazard")):
        with pytest.raises(VmavcError, match=want):
            Shield(mdn, **kw)
    Shield(mdn, horizon=np.int64(3), draws=4, margin=0.3, failure_hazard=4)


# ---- E: sizes that cannot be allocated ----------------------------------------------------------------
@pytest.fixture
def small_machine(monkeypatch):
    monkeypatch.setattr(config_module, "machine_memory", lambda: int(23.5 * GiB), raising=False)


@pytest.mark.parametrize("overrides,want", [
    ({"vae": {"channels": (4096,) * 4, "z_dim": 4096}},
     r"--vae.channels 4096,4096,4096,4096 with --vae.z-dim 4096 needs about \d+ GiB for V's weights and optimizer"),
    ({"mdn": {"hidden": 16384}}, r"^--mdn.hidden 16384 needs about 1\d GiB for M's weights and optimizer, more than "
                                 r"this machine's 23 GiB of memory allows"),
    ({"ppo": {"num_envs": 2**20, "num_steps": 2**16}},
     r"--ppo.num-envs 1048576 x --ppo.num-steps 65536 needs about [\d,]+ GiB for PPO's rollout buffer and the AVF's window"),
    ({"ppo": {"num_envs": 2**20}}, r"--ppo.num-envs 1048576 x --ppo.num-steps 32 needs about"),
    ({"vae": {"batch_size": 65536}}, r"--vae.batch-size 65536 .* for V's activations of one batch"),
    ({"mdn": {"seq_len": 10**5}}, r"--mdn.batch-size 64 x --mdn.seq-len 100000 .* for M's activations of one batch"),
])
def test_sizes_that_cannot_be_allocated(small_machine, overrides, want):
    with pytest.raises(VmavcError, match=want):
        resolve("cartpole", "default", overrides)


def test_sizes_that_cannot_be_allocated_are_one_line(small_machine, tmp_path):
    # (only a size whose first allocation fails outright: were it accepted, M's 16 GiB or V's
    # 50 GiB would be allocated bit by bit here until the kernel killed the process)
    args = ["--ppo.num-envs", "1048576", "--ppo.num-steps", "65536"]
    line = one_error_line(run_script("run_pipeline.py", "--root", tmp_path, *SMOKE, *args))
    assert "--ppo.num-envs 1048576 x --ppo.num-steps 65536 needs about" in line
    assert "more than this machine's 23 GiB of memory allows" in line
    assert _nothing_written(tmp_path)


def test_every_envs_defaults_fit_with_a_large_margin(monkeypatch):
    """Every env's default and smoke config (the core's and the lab's) needs under 1 GiB at each
    stage, and resolves on a machine of 4 GiB."""
    from vmavc.lab.config import LabConfig

    monkeypatch.setattr(config_module, "machine_memory", lambda: 4 * GiB, raising=False)
    for env in env_names():
        for preset in LabConfig.presets():
            for cls in (config_module.RunConfig, LabConfig):
                cfg = resolve(env, preset, cls=cls)
                size = get_spec(env).preset(cfg.data.obs or None, cfg.data.size).size
                for stage, parts in config_module.memory_estimates(cfg, size).items():
                    need = sum(b for _, b, _ in parts)
                    assert need < GiB / 2, (env, preset, stage, need / GiB)


def test_the_estimates_count_the_models_parameters():
    """The parameter counts behind the estimates are the models' own (counted without torch)."""
    from vmavc.models.avf import AVF, MLPCritic
    from vmavc.models.controller import Controller
    from vmavc.models.mdnrnn import MDNRNN
    from vmavc.models.vae import VAE, conv_plan

    def count(m):
        return sum(p.numel() for p in m.parameters())

    for shape, z, channels in (((48, 80, 3), 32, (16, 32, 64, 128)), ((64, 64, 3), 64, (8, 16, 32)),
                               ((80, 120, 3), 128, (16, 32, 64, 128, 256)), ((8, 8, 3), 3, (5, 7, 9))):
        assert config_module.conv_sizes(shape[0], shape[1], len(channels)) == conv_plan(shape[0], shape[1], len(channels))
        assert config_module.vae_parameters(shape, z, channels) == count(VAE(shape, z, channels))
    for kw in ({}, {"predict_reward": True}, {"predict_reward": True, "terminal_reward": True},
               {"predict_reward": True, "terminal_reward": True, "head_hidden": 16},
               {"predict_reward": True, "heads_see_next": True}, {"head_hidden": 8, "heads_see_next": True}):
        assert sum(config_module.mdn_parameters(6, 3, 20, 4, **kw).values()) == count(MDNRNN(6, 3, 20, 4, **kw)), kw
    for width in (0, 12):
        assert config_module.controller_parameters(6, 20, 3, width) == count(Controller(6, 20, 3, width))
    assert config_module.critic_parameters("avf", 6, 20) == count(AVF(6, 20, 16))
    assert config_module.critic_parameters("mlp", 6, 20) == count(MLPCritic(6, 20))
