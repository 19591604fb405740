"""The resolved run config: defaults, the env's overlay, a preset, overrides; validation of
every number; the command line (one-line errors, --print-config, config.json)."""

from __future__ import annotations

import json

import pytest
from conftest import one_error_line, run_inproc, run_script

from vmavc import VmavcError
from vmavc.config import RunConfig, budget_cap, first_collection_budget, first_collection_episodes, resolve, shield_settings, to_dict


def test_resolution_order():
    base = RunConfig()
    assert base.mdn.epochs == 40 and base.ppo.gamma == 0.99
    pen = resolve("penetration")
    assert pen.mdn.epochs == 200 and pen.data.policy == "mix:0.5" and pen.dream.failure_hazard == 4.0
    assert pen.data.obs == "ego4zt" and pen.rounds.rounds == 5 and pen.ppo.final_controllers == 5
    assert pen.vae.z_dim == 64 and pen.vae.colour_weight == 0.5
    assert pen.eval.shield_horizon == 8 and pen.eval.shield_margin == 0.3 and pen.eval.episodes == 200
    assert shield_settings(pen) == {"horizon": 8, "draws": 16, "margin": 0.3, "failure_hazard": 4.0}
    assert shield_settings(resolve("cartpole")) is None  # the shield is the penetration spec's, off elsewhere
    assert resolve("cartpole").ppo.gamma == 0.95 and resolve("cartpole", "paper").data.episodes == 2000
    assert resolve("cartpole").mdn.epochs == 25
    mc = resolve("mountaincar", "paper")
    assert mc.data.episodes == 200 and mc.data.steps is None and mc.data.policy == "sticky:2"
    assert mc.mdn.predict_reward and mc.mdn.reward == "shaped_timed" and mc.rounds.rounds == 2
    assert mc.data.obs == "paper4" and mc.rounds.final_from_scratch and not resolve("cartpole").rounds.final_from_scratch
    assert mc.ppo.gae_lambda == 1.0 and mc.ppo.total_steps == 2_000_000 and mc.ppo.round_steps == 500_000
    assert resolve("cartpole").ppo.gae_lambda == 0.95 and resolve("cartpole").ppo.total_steps == 1_000_000
    acro = resolve("acrobot", "paper")
    assert acro.data.steps == 29_500 and acro.data.policy == "sticky:8" and acro.vae.colour_weight == 0.5
    assert acro.vae.z_dim == 128 and resolve("cartpole").vae.z_dim == 32  # the env's own latent size, not everyone's
    smoke = resolve("penetration", "smoke")
    assert smoke.mdn.epochs == 2 and smoke.mdn.heads_see_next and smoke.data.episodes == 24  # preset over the env
    over = resolve("penetration", "smoke", {"mdn": {"epochs": 7}, "seed": 3})
    assert over.mdn.epochs == 7 and over.seed == 3  # overrides over the preset


@pytest.mark.parametrize("overrides,msg", [
    ({"seed": -1}, r"--seed must be an integer in \[0,"),
    ({"seed": 2**40}, r"--seed must be an integer"),
    ({"vae": {"lr": float("nan")}}, r"--vae.lr must be finite"),
    ({"mdn": {"hidden": 10**7}}, r"--mdn.hidden must be in \[1, 16384\]"),
    ({"mdn": {"hidden": 0}}, r"--mdn.hidden must be in"),
    ({"ppo": {"num_envs": 2**30}}, r"--ppo.num-envs must be in"),
    ({"ppo": {"gamma": 1.5}}, r"--ppo.gamma must be in \(0, 1\]"),
    ({"ppo": {"clip": 1.0}}, r"--ppo.clip must be in \(0, 1\)"),
    ({"ppo": {"total_steps": 0}}, r"--ppo.total-steps must be in"),
    ({"ppo": {"lr": float("inf")}}, r"--ppo.lr must be finite"),
    ({"ppo": {"minibatches": 10**6}}, r"--ppo.minibatches"),
    ({"dream": {"temperature": 0.0}}, r"--dream.temperature must be in \(0"),
    ({"dream": {"failure_hazard": 2.0}}, "terminal-reward head"),
    ({"mdn": {"danger_weight": 4.0}}, "marks none: leave it at 1"),
    ({"mdn": {"danger_weight": 0.0}}, r"--mdn.danger-weight must be in \(0"),
    ({"dream": {"failures": "expected"}}, "terminal-reward head"),
    ({"eval": {"episodes": 0}}, r"--eval.episodes must be in \[1"),
    ({"data": {"episodes": 5, "steps": 10}}, "exactly one of them"),
    ({"data": {"test_fraction": 1.0}}, r"--data.test-fraction must be in \[0, 1\)"),
    ({"data": {"obs": "nope"}}, "unknown observation preset"),
    ({"data": {"policy": "mix:2"}}, "no scripted reference"),
    ({"data": {"policy": "controller:.:2"}}, "outside"),
    ({"vae": {"channels": ()}}, "--vae.channels"),
    ({"rounds": {"rounds": 3, "episodes": 0}}, "--rounds.episodes must be positive"),
    ({"rounds": {"rounds": 30, "episodes": 100}}, "leave nothing"),
    ({"threads": -1}, r"--threads must be in"),
    ({"device": "tpu"}, "unknown --device"),
    ({"vae": {"epochs": 2.5}}, "--vae.epochs must be an integer"),
    ({"vae": {"nope": 1}}, "unknown setting vae.nope"),
])
def test_bad_settings(overrides, msg):
    with pytest.raises(VmavcError, match=msg):
        resolve("cartpole", "default", overrides)


def test_first_collection_budget_by_hand():
    """Rounds take their episodes from an episode budget; from a step budget they keep back
    (rounds x episodes + 1) of the env's longest episodes (CartPole-v0: 200 steps)."""
    assert first_collection_budget(resolve("cartpole", "paper")) == {"episodes": 2000, "steps": None}
    cfg = resolve("cartpole", "default", {"data": {"episodes": 315}, "rounds": {"rounds": 1, "episodes": 15}})
    assert first_collection_budget(cfg) == {"episodes": 300, "steps": None}
    assert first_collection_episodes(cfg, [10] * 320) == 300
    cfg = resolve("cartpole", "default", {"data": {"episodes": None, "steps": 10_000},
                                          "rounds": {"rounds": 2, "episodes": 10}})
    assert first_collection_budget(cfg) == {"episodes": None, "steps": 10_000 - 21 * 200}  # 5,800
    # the first collection ends with the episode that reached 5,800 steps: 289 x 20 = 5,780, then 35
    assert first_collection_episodes(cfg, [20] * 289 + [35] + [200] * 20) == 290
    assert first_collection_episodes(cfg, [20] * 290 + [200] * 20) == 290  # exactly 5,800
    assert first_collection_episodes(cfg, [20] * 289) == 289  # not reached yet (a killed collection)
    acro = resolve("acrobot", "paper", {"rounds": {"rounds": 1, "episodes": 5}})
    assert first_collection_budget(acro) == {"episodes": None, "steps": 29_500 - 6 * 500}
    with pytest.raises(VmavcError, match="leave nothing of the 2000-step budget"):
        resolve("acrobot", "paper", {"data": {"steps": 2000}, "rounds": {"rounds": 1, "episodes": 5}})


def test_presets_the_default_is_few_real_steps_and_paper_the_papers_budgets():
    """``default`` is the env's sample-efficient recipe, ``paper`` the env's overlay alone (the
    paper's budgets), ``smoke`` tiny; the preset is part of the resolved config."""
    d, p = resolve("cartpole"), resolve("cartpole", "paper")
    assert d.preset == "default" and d.data.steps == 10_000 and d.data.episodes is None
    assert (d.rounds.rounds, d.rounds.episodes, d.vae.epochs, d.ppo.final_controllers) == (2, 10, 30, 5)
    assert p.preset == "paper" and p.data.episodes == 2000 and p.rounds.rounds == 0 and p.vae.epochs == 5
    assert d.ppo.gamma == p.ppo.gamma == 0.95 and d.mdn.epochs == p.mdn.epochs == 25  # the env's overlay under both
    assert resolve("cartpole", "smoke").data.episodes == 24  # smoke: the env's overlay and the tiny settings
    # the budget: no round of the default passes --data.steps (rounds x episodes + 1 longest episodes kept back)
    assert first_collection_budget(d)["steps"] + (2 * 10 + 1) * 200 == 10_000
    # Acrobot-v1's default: 15,000 env steps, 10,000 random then two rounds of 2,500 under a hard cap;
    # its paper preset: 29,500 random steps, no rounds
    a, ap = resolve("acrobot"), resolve("acrobot", "paper")
    assert (a.data.steps, a.data.episodes, a.rounds.rounds, a.rounds.steps, a.vae.epochs) == (15_000, None, 2, 2_500, 12)
    assert first_collection_budget(a) == {"episodes": None, "steps": 10_000} and budget_cap(a) == 15_000
    assert (ap.data.steps, ap.rounds.rounds, ap.vae.epochs, ap.vae.z_dim) == (29_500, 0, 5, 128) and budget_cap(ap) is None
    assert a.vae.z_dim == 128 and a.data.policy == ap.data.policy == "sticky:8"  # the env's overlay under both
    # MountainCar-v0's default: 20,000 env steps, 12,000 sticky random then two rounds of 4,000, V for 80
    # epochs; its paper preset: 100 random episodes then two rounds of 50, V for 30 epochs
    m, mp = resolve("mountaincar"), resolve("mountaincar", "paper")
    assert (m.data.steps, m.data.episodes, m.rounds.rounds, m.rounds.steps, m.vae.epochs) == (20_000, None, 2, 4_000, 80)
    assert first_collection_budget(m) == {"episodes": None, "steps": 12_000} and budget_cap(m) == 20_000
    assert (mp.data.episodes, mp.rounds.episodes, mp.vae.epochs) == (200, 50, 30) and budget_cap(mp) is None
    assert first_collection_budget(mp) == {"episodes": 100, "steps": None}
    assert m.data.policy == mp.data.policy == "sticky:2" and m.data.obs == mp.data.obs == "paper4"
    assert m.ppo.gae_lambda == mp.ppo.gae_lambda == 1.0 and m.rounds.final_from_scratch and mp.rounds.final_from_scratch


def test_a_preset_is_saved_and_reproduces(tmp_path):
    out = run_inproc("run_pipeline.py", "--env", "cartpole", "--preset", "paper", "--root", tmp_path, "--print-config")
    cfg = json.loads(out.stdout)
    assert cfg["preset"] == "paper" and cfg["data"]["episodes"] == 2000
    assert cfg == to_dict(resolve("cartpole", "paper", root=tmp_path))
    out = run_inproc("run_pipeline.py", "--env", "cartpole", "--root", tmp_path, "--print-config")
    assert json.loads(out.stdout)["preset"] == "default" and json.loads(out.stdout)["data"]["steps"] == 10_000


def test_an_env_recipe_must_name_a_preset():
    import dataclasses

    from vmavc.envs.registry import get_spec, register_env, unregister_env

    spec = dataclasses.replace(get_spec("cartpole"), name="cartpole_recipe_typo", recipes={"papr": {}})
    register_env(spec, replace=True)
    try:
        with pytest.raises(VmavcError, match="recipe 'papr' names no preset"):
            resolve("cartpole_recipe_typo")
    finally:
        unregister_env(spec.name)


def test_rounds_by_steps_budget_by_hand():
    """--rounds.steps: the first collection gets the budget less rounds x steps, round r fills
    the file to budget - (rounds - r) x steps under a hard cap of the whole budget."""
    from vmavc.config import round_budget

    # a budget in one unit replaces the env's in the other, the data's and the rounds' alike
    cfg = resolve("penetration", "paper", {"data": {"steps": 33_000}, "rounds": {"rounds": 4, "steps": 4_000}})
    assert cfg.data.episodes is None and cfg.rounds.episodes == 0
    assert first_collection_budget(cfg) == {"episodes": None, "steps": 17_000}
    assert [round_budget(cfg, r, 170)["steps"] for r in (1, 2, 3, 4)] == [21_000, 25_000, 29_000, 33_000]
    assert {round_budget(cfg, r, 170)["cap"] for r in (1, 2, 3, 4)} == {33_000}
    assert round_budget(resolve("cartpole"), 2, 290) == {"episodes": 310, "steps": None, "cap": None}


def test_unknown_env_and_preset():
    with pytest.raises(VmavcError, match="unknown env 'pong'"):
        resolve("pong")
    with pytest.raises(VmavcError, match="unknown --preset"):
        resolve("cartpole", "huge")


def test_print_config_and_cli_overrides(tmp_path):
    out = run_script("run_pipeline.py", "--env", "penetration", "--preset", "smoke", "--mdn.epochs", "3",
                     "--root", tmp_path, "--print-config")
    assert out.returncode == 0, out.stderr
    cfg = json.loads(out.stdout)
    assert cfg["env"] == "penetration" and cfg["mdn"]["epochs"] == 3 and cfg["mdn"]["heads_see_next"] is True
    assert cfg["vae"]["channels"] == [8, 16, 32] and cfg["data"]["obs"] == "ego4zt"
    assert cfg == to_dict(resolve("penetration", "smoke", {"mdn": {"epochs": 3}}, root=tmp_path))
    assert not (tmp_path / "checkpoints").exists()  # printing writes nothing
    # a budget given in another unit replaces the env's
    out = run_inproc("run_pipeline.py", "--preset", "paper", "--data.steps", "500", "--print-config")
    cfg = json.loads(out.stdout)
    assert cfg["data"]["steps"] == 500 and cfg["data"]["episodes"] is None


@pytest.mark.parametrize("args,want", [
    (["--vae.epochs", "abc"], "--vae.epochs"),
    (["--ppo.critic", "transformer"], "--ppo.critic"),
    (["--ppo.gamma", "2"], "--ppo.gamma must be in"),
    (["--no-such-option"], "--no-such-option"),
])
def test_bad_option_is_one_line(tmp_path, args, want):
    assert want in one_error_line(run_inproc("02_train_vae.py", "--root", tmp_path, *args))
    assert not (tmp_path / "checkpoints").exists()


def test_stage_writes_its_resolved_config(tiny_cartpole, tmp_path):
    import shutil

    root = tmp_path / "r"
    shutil.copytree(tiny_cartpole, root)
    out = run_inproc("03_encode.py", "--root", root, "--preset", "smoke", "--seed", "4")
    assert "no checkpoint" in one_error_line(out)  # no VAE yet: the config was written before the stage failed
    saved = json.loads((root / "checkpoints" / "cartpole" / "config.json").read_text())
    assert saved["command"] == "03_encode" and saved["config"]["seed"] == 4 and saved["config"]["preset"] == "smoke"
    assert {"vmavc", "torch", "python"} <= set(saved["versions"])


def test_every_overlay_and_preset_section_is_known_to_the_lab_config():
    """An env spec's overlay and a preset may name a section the core's config lacks (the lab's
    ``es``): the core skips it, so a typo there would be skipped silently too. Every section and
    field they name must be the lab's config's."""
    import dataclasses

    from vmavc.envs.registry import env_names, get_spec
    from vmavc.lab.config import LabConfig

    default = LabConfig()
    sources = {f"env {env}": get_spec(env).config for env in env_names()}
    sources.update({f"env {env}'s {name} recipe": recipe for env in env_names()
                    for name, recipe in get_spec(env).recipes.items()})
    sources.update({f"preset {name}": sections for name, sections in LabConfig.presets().items()})
    for source, sections in sources.items():
        for section, fields in sections.items():
            assert section in {f.name for f in dataclasses.fields(LabConfig)}, f"{source}: unknown section {section!r}"
            if isinstance(fields, dict):
                known = {f.name for f in dataclasses.fields(getattr(default, section))}
                assert set(fields) <= known, f"{source}: unknown {section}.{sorted(set(fields) - known)}"
    for env in env_names():  # and each resolves under every preset, for the core and the lab
        for preset in LabConfig.presets():
            resolve(env, preset)
            resolve(env, preset, cls=LabConfig)


def test_the_lab_sections_stay_out_of_the_core_config(tmp_path):
    """The core's config has no es section: the env's overlay and the smoke preset's es parts are
    skipped there and applied to the lab's config (the env's, then the preset's, then the
    command line's), and a stage's command line has no --es options."""
    from vmavc.lab.config import ESConfig, LabConfig

    assert "es" not in to_dict(resolve("penetration", "smoke"))
    lab = resolve("penetration", "smoke", cls=LabConfig)
    assert lab.es.cma_diagonal and lab.es.dream_steps == 2_000_000  # the env's
    assert lab.es.popsize == 8 and lab.es.generations == 3  # the preset's, over the env's
    assert resolve("penetration", "smoke", {"es": {"popsize": 4}}, cls=LabConfig).es.popsize == 4  # overrides win
    assert resolve("cartpole", cls=LabConfig).es == ESConfig()
    assert to_dict(lab)["es"]["popsize"] == 8
    with pytest.raises(VmavcError, match="overrides: unknown setting 'es'"):
        resolve("cartpole", "smoke", {"es": {"popsize": 4}})
    with pytest.raises(VmavcError, match="overrides: unknown setting es.nope"):
        resolve("cartpole", "smoke", {"es": {"nope": 4}}, cls=LabConfig)
    assert "--es.popsize" in one_error_line(run_inproc("02_train_vae.py", "--root", tmp_path, "--es.popsize", "4"))
    out = run_inproc("run_pipeline.py", "--env", "penetration", "--preset", "smoke", "--print-config")
    assert out.returncode == 0 and "es" not in json.loads(out.stdout)
    out = run_inproc("compare.py", "--env", "penetration", "--preset", "smoke", "--es.popsize", "6", "--print-config",
                     folder="tools")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["es"] == {**to_dict(lab)["es"], "popsize": 6}
