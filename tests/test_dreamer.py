"""The dreamerv3 row: sheeprl's DreamerV3 in its own venv (``make venv-dreamer``), on the pixel env's
frames at 64x64, evaluated through vmavc's real-env loop. The smoke is skipped where the extra is absent."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from vmavc import VmavcError
from vmavc.lab import dreamer
from vmavc.lab.methods import get
from vmavc.run import Run

NEEDS = pytest.mark.skipif(not dreamer.available(), reason=f"sheeprl is not installed (the optional extra): {dreamer.INSTALL}")


def test_the_row_is_registered_with_its_file_and_its_own_real_steps():
    m = get("dreamerv3")
    assert m.model_free and not m.default and m.artefact(Run("ck")).name == "dreamerv3.zip"
    assert dreamer.folder(Run("ck")).name == "dreamerv3"
    assert m.real_env_steps({"real_env_steps": 123}, 999) == 123


def test_without_the_extra_the_row_fails_in_one_line_naming_the_install(monkeypatch, tmp_path):
    monkeypatch.delenv("VMAVC_DREAMER_PYTHON", raising=False)
    monkeypatch.setattr(dreamer, "VENV", tmp_path / "none")
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None)
    with pytest.raises(VmavcError) as e:
        get("dreamerv3").check("cartpole")
    assert str(e.value) == "the dreamerv3 row needs sheeprl: make venv-dreamer"
    assert "\n" not in str(e.value)


def test_dreamer_sees_the_presets_frames_at_64x64_with_its_action_repeat():
    env = dreamer.make_env("penetration", "ego4zt", id="ignored", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    _, _, _, _, info = env.step(0)
    assert info["env_steps"] == 4  # the preset's action repeat is inside the env
    env.close()
    env = dreamer.make_env("cartpole", "strip")  # V's 48x80 strip, resized
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.std() > 0
    env.close()


def test_the_overrides_keep_the_published_config_but_the_recorded_changes(tmp_path):
    ident = dreamer.identity("cartpole", "strip", 5000, 1, "XS", 0.5, False)
    assert ident["policy_steps"] == 5000 and ident["action_repeat"] == 1
    assert dreamer.identity("penetration", "ego4zt", 5001, 1, "XS", 0.5, False)["policy_steps"] == 1251
    o = dreamer.overrides(ident, tmp_path, 2, 250, None)
    assert o[:2] == ["exp=dreamer_v3", "algo=dreamer_v3_XS"]
    keys = {x.split("=")[0].lstrip("+") for x in o[2:]}
    changed = {k for k in keys if not any(k == c or k.startswith(c + ".") for c in dreamer.CHANGES)}
    # the rest only names where the run lives, the keys, the seed and the logging
    assert changed <= {"algo.cnn_keys.encoder", "algo.mlp_keys.encoder", "seed", "fabric.accelerator", "log_root",
                       "root_dir", "run_name", "hydra.run.dir", "metric.log_every", "buffer.checkpoint", "checkpoint.save_last"}
    assert "algo.total_steps=5000" in o and "algo.replay_ratio=0.5" in o and "env.action_repeat=1" in o


@NEEDS
def test_a_tiny_dreamer_trains_a_handful_of_steps_resumes_and_plays_our_episodes(tmp_path):
    """A tiny DreamerV3 (:data:`vmavc.lab.dreamer.TINY`) for 48 policy steps of pixel CartPole,
    training from step 24 at replay ratio 0.5; then the same command again (complete: skipped), resumed
    after a kill, and greedy on 2 held-out episodes through the real-env loop."""
    out, work = tmp_path / "dreamerv3.zip", tmp_path / "dreamerv3"
    t0 = time.perf_counter()
    rec = dreamer.train("cartpole", "strip", 48, out, work, seed=0, threads=1, tiny=True, checkpoint_every=16,
                        replay_ratio=0.5)
    seconds = time.perf_counter() - t0
    assert rec["skipped"] is False and out.exists()
    assert rec["policy_steps"] == 48 and rec["real_env_steps"] == 48 and rec["gradient_steps"] > 0
    assert rec["identity"]["tiny"] is True and "tiny" in rec["changes"]
    ckpts = dreamer._checkpoints(next(work.iterdir()))
    assert ckpts and ckpts[-1][0] == 48  # sheeprl's own checkpoints, the last at the budget
    again = dreamer.train("cartpole", "strip", 48, out, work, seed=0, threads=1, tiny=True, checkpoint_every=16,
                        replay_ratio=0.5)
    assert again["skipped"] is True
    # a run killed after its checkpoint at 32 steps: the same command resumes from sheeprl's checkpoint
    ckpts[-1][1].unlink()
    out.unlink()
    resumed = dreamer.train("cartpole", "strip", 48, out, work, seed=0, threads=1, tiny=True, checkpoint_every=16,
                        replay_ratio=0.5)
    assert resumed["skipped"] is False and resumed["resumes"] == 1 and resumed["policy_steps"] == 48
    assert "version_1" in resumed["checkpoint"]
    ev = dreamer.evaluate(out, "cartpole", "strip", episodes=2, base_seed=7, batch=2)
    assert ev["episodes"] == 2 and len(ev["returns"]) == 2 and all(r >= 1 for r in ev["returns"])
    print(f"dreamer smoke: trained in {seconds:.0f} s; {json.dumps(ev['returns'])}")


def test_the_row_trains_on_the_world_models_real_steps_and_evaluates_on_the_runs_episodes(monkeypatch, tmp_path):
    """The row's wiring (sheeprl stubbed): the budget and preset from the run's episode store, its
    files in the run, the evaluation on the run's episodes."""
    from types import SimpleNamespace

    import vmavc.data.store as store_mod

    class Store:
        n_env_steps, n_steps, attrs = 1234, 999, {"obs_preset": "strip"}

        def __init__(self, path):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

    seen = {}
    monkeypatch.setattr(store_mod, "EpisodeStore", Store)
    monkeypatch.setattr(dreamer, "train", lambda *a, **k: seen.update(train=(a, k)) or {"real_env_steps": a[2]})
    monkeypatch.setattr(dreamer, "evaluate", lambda *a, **k: seen.update(evaluate=(a, k)) or {"mean_return": 1.0})
    run = Run.of(tmp_path, "cartpole")
    run.episodes.parent.mkdir(parents=True)
    run.episodes.touch()  # the store is stubbed; a run without rounds reads its data's budget from it
    cfg = SimpleNamespace(run=run, env="cartpole", seed=3, threads=2, eval=SimpleNamespace(episodes=5, split="test"),
                          rounds=SimpleNamespace(rounds=0))
    m = get("dreamerv3")
    assert m.train(cfg) == {"real_env_steps": 1234}
    a, k = seen["train"]
    assert a == ("cartpole", "strip", 1234, run.agent_file("dreamerv3"), run.ckpt / "dreamerv3")
    assert k == {"seed": 3, "threads": 2, "size": "XS", "replay_ratio": 1 / 32}  # a 10,000-step cell in about 1.5 h on one core
    monkeypatch.setattr("vmavc.config.eval_base_seed", lambda c: 777)
    assert m.evaluate(cfg, "strip") == {"mean_return": 1.0}
    assert seen["evaluate"][0] == (run.agent_file("dreamerv3"), "cartpole", "strip", 5, 777)


def _trained(folder, seed, steps=10_000, ratio=1 / 32):
    """An agent's zip and the training record beside it, as ``dreamer.train`` leaves them."""
    agent = folder / f"seed{seed}" / "dreamerv3.zip"
    agent.parent.mkdir(parents=True)
    agent.write_bytes(b"zip")
    ident = {"algo": "dreamer_v3", "sheeprl": "0.8.4", "env": "cartpole", "obs": "strip", "steps": steps, "seed": seed,
             "size": "XS", "replay_ratio": ratio, "action_repeat": 1, "policy_steps": steps, "tiny": False}
    agent.with_suffix(".json").write_text(json.dumps({
        "identity": ident, "changes": {"algo.replay_ratio": "the CPU's"}, "overrides": ["seed=%d" % seed],
        "real_env_steps": steps, "gradient_steps": 280, "seconds": 5000.0 + seed, "resumes": 0}))
    return agent


def _flown(folder, seed, returns, base_seed):
    ev = folder / f"seed{seed}" / "eval_test.json"
    ev.write_text(json.dumps({"mean_return": float(np.mean(returns)), "returns": returns, "episodes": len(returns),
                              "reset_seeds": {"base_seed": base_seed, "rule": "episode_seed(base_seed, i)"}}))
    return ev


def test_cells_gather_by_seed_replace_a_rerun_and_refuse_another_recipe(tmp_path):
    from vmavc.lab.curve import points_of_cells

    cells = tmp_path / "dreamerv3_cells.json"
    a2 = _trained(tmp_path, 2)
    dreamer.cell(a2, _flown(tmp_path, 2, [20.0, 30.0], 1_000_002), cells, machine="machine X")
    a1 = _trained(tmp_path, 1)
    dreamer.cell(a1, _flown(tmp_path, 1, [10.0, 12.0], 1_000_001), cells, machine="machine X")
    data = json.loads(cells.read_text())
    assert [c["seed"] for c in data["cells"]] == [1, 2] and data["machine"] == "machine X"
    assert data["cells"][0]["reset_seeds"] == "episode_seed(1000001, i)" and data["cells"][0]["mean_return"] == 11.0
    assert data["cells"][1]["train_seconds"] == 5002.0 and data["cells"][1]["real_env_steps"] == 10_000
    # the same seed again (a rerun) replaces its cell
    dreamer.cell(a1, _flown(tmp_path, 1, [14.0, 16.0], 1_000_001), cells, machine="machine X")
    data = json.loads(cells.read_text())
    assert [c["mean_return"] for c in data["cells"]] == [15.0, 25.0]
    (point,) = points_of_cells(data, "cells")
    assert point["method"] == "dreamerv3" and point["seeds"] == [1, 2]
    # a cell trained on another machine joins, naming its own; the file's machine stays its first cells'
    a5 = _trained(tmp_path, 5)
    dreamer.cell(a5, _flown(tmp_path, 5, [7.0], 1_000_005), cells, machine="machine Y")
    data = json.loads(cells.read_text())
    assert [c["machine"] for c in data["cells"]] == ["machine X", "machine X", "machine Y"]
    assert data["machine"] == "machine X"
    # another budget, other reset seeds, a missing record: refused, the file unchanged
    before = cells.read_text()
    other = _trained(tmp_path / "b", 3, steps=5_000)
    with pytest.raises(VmavcError, match="steps=5000"):
        dreamer.cell(other, _flown(tmp_path / "b", 3, [9.0], 1_000_003), cells)
    a4 = _trained(tmp_path, 4)
    _flown(tmp_path, 4, [9.0], 1_000_004)
    with pytest.raises(VmavcError, match="base seed 1000004, not 7"):
        dreamer.cell(a4, tmp_path / "seed4" / "eval_test.json", cells, base_seed=7)
    a4.with_suffix(".json").unlink()
    with pytest.raises(VmavcError, match="no training record"):
        dreamer.cell(a4, tmp_path / "seed4" / "eval_test.json", cells)
    assert cells.read_text() == before


def test_a_killed_runs_training_time_and_resume_are_kept_while_it_trains(tmp_path):
    """The cell's training clock (``progress.json``) is written when a run starts and while it
    trains, not only when sheeprl returns: a run killed between checkpoints still counts."""
    path = tmp_path / "progress.json"
    clock = dreamer.TrainClock(path, every=0.05)
    with clock.running(resumed=False):
        time.sleep(0.3)
        mid = json.loads(path.read_text())  # what a kill now would leave
    assert mid["resumes"] == 0 and 0.1 <= mid["seconds"] < 1.0
    first = clock.read()["seconds"]
    assert first >= 0.3
    with pytest.raises(KeyboardInterrupt), clock.running(resumed=True):  # the second run, stopped by an interrupt
        time.sleep(0.1)
        raise KeyboardInterrupt
    after = clock.read()
    assert after["resumes"] == 1 and first + 0.1 <= after["seconds"] < first + 1.0
