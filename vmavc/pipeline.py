"""The pipeline: every stage of VMAV-C for one env, in order, as package code.

=====  =====================  =================================  ==========================================
stage  function               reads                              writes
=====  =====================  =================================  ==========================================
1      :func:`collect`        the real env                       ``data/<env>/episodes.h5``
2      :func:`train_v`        episodes                           ``checkpoints/<env>/vae.pt``, ``vae_recon.png``
3      :func:`encode`         episodes, V                        ``data/<env>/latents.h5``
-      :func:`probe`          latents, true states, V            ``probe.json``, ``probe.png``
4      :func:`train_m`        latents                            ``mdnrnn.pt``
5      :func:`train_avf`      latents, M                         ``avf.pt``
6      :func:`train_c`        M, AVF                             ``controller.pt``, ``critic_<kind>.pt``
7      :func:`evaluate`       V, M, C, the real env              ``eval.json``, ``eval_real.gif``, ``attention.png``
-      :func:`dream_video`    episodes, V, M                     ``dream_compare.gif`` + ``.png``
-      :func:`episode_figure` V, M, C, the real env              the env's figure (penetration: ``routes.png``)
=====  =====================  =================================  ==========================================

:func:`main` runs them in order, then the iterative rounds the config asks for (collect real
episodes with the latest controller, fine-tune V where ``vae.round_epochs`` asks, re-encode,
fine-tune M, retrain the AVF, train C on from the previous round's controller, evaluate:
``eval_round<r>.json``). Every stage skips work
whose output is complete and valid and resumes work that was interrupted, so a rerun after a
kill picks up where it stopped. Each stage reads the resolved config and what the previous
stage wrote, and checks that it belongs to this env and run.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from vmavc.agents.evaluate import evaluate as evaluate_agent
from vmavc.agents.evaluate import outcome_counts, record_episodes
from vmavc.agents.policies import make_policy
from vmavc.agents.ppo import train_controller
from vmavc.checkpoint import check_env, load_checkpoint, resolve_device, versions
from vmavc.config import (
    RunConfig,
    budget_cap,
    dream_chance,
    eval_base_seed,
    first_collection_budget,
    first_collection_episodes,
    round_budget,
    shield_settings,
    to_dict,
)
from vmavc.data.collect import collect as collect_episodes
from vmavc.data.latents import encode_episodes, latents_valid
from vmavc.data.store import EpisodeStore, read_header
from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_copy, atomic_write_json, clean_stale_temps, require_writable
from vmavc.models.vae import VAE
from vmavc.run import Run
from vmavc.train.avf import avf_complete, pretrain_avf
from vmavc.train.common import check_same_data, dataset_identity, set_threads, setup_torch
from vmavc.train.mdnrnn import train_mdnrnn
from vmavc.train.probe import probe_figure, state_probe
from vmavc.train.vae import train_vae
from vmavc.views.figures import attention_figure, compare, write_outputs


def prepare(cfg: RunConfig, command: str, *, episodes: Path | None = None) -> None:
    """Before any work: what can be known is checked before anything is written
    (:func:`preflight`); the run's lock is taken for the life of the command (a second writer
    of the same run is refused: :meth:`vmavc.run.Run.lock`); the run's folders must be writable
    (checked by a real write), stale temporary files of killed writers are removed, and the
    resolved config is saved as ``checkpoints/<env>/config.json`` where it is absent or the
    run's config changed (:func:`save_config`). ``episodes``: the episode file the command
    works on, where not the run's (``01_collect.py --out``)."""
    preflight(cfg, episodes=episodes)
    cfg.run.lock(command)
    require_writable(cfg.run.data)
    require_writable(cfg.run.ckpt)
    clean_stale_temps(cfg.run.data)
    clean_stale_temps(cfg.run.ckpt)
    save_config(cfg, command)


def preflight(cfg: RunConfig, *, episodes: Path | None = None) -> None:
    """The checks that need no work done, made before a command writes anything (a failing
    command writes nothing, its config included): the device resolves, an existing episode
    file is readable and of this env, and a ``controller:DIR``/``shielded:DIR`` policy's DIR
    holds a controller of this env (and, shielded, the config its shield is read from)."""
    from vmavc.config import CONTROLLER_POLICIES, parse_policy, saved_shield_settings

    if cfg.device != "auto":  # auto always resolves (and asking CUDA early would change nothing)
        resolve_device(cfg.device)
    path = cfg.run.episodes if episodes is None else Path(episodes)
    if path.exists():
        check_data(cfg, path)
    kind, folder, _ = parse_policy(cfg.data.policy, cfg.env)
    if kind in CONTROLLER_POLICIES:  # in the order the policy is built (vmavc.agents.policies.make_policy)
        if kind == "shielded":
            saved_shield_settings(folder)
        controller = Run(folder).controller()
        check_env(load_checkpoint(controller), cfg.env, controller)


def run_config(cfg: RunConfig) -> dict:
    """The run's part of ``cfg`` as saved (:func:`vmavc.config.to_dict`): the fields of the
    package's config classes (the core's, the lab's), not a command's own options (a stage's
    ``--fresh``, ``visualize_dream.py --mode``)."""
    import dataclasses

    names: set[str] = set()
    for klass in type(cfg).__mro__:
        if dataclasses.is_dataclass(klass) and klass.__module__.split(".")[0] == "vmavc":
            names.update(klass.__dict__.get("__annotations__", {}))
    return json.loads(json.dumps({k: v for k, v in to_dict(cfg).items() if k in names}))


def save_config(cfg: RunConfig, command: str) -> bool:
    """Save the resolved config as ``config.json`` (``command``, ``config``, ``versions``) where
    there is none, or where the run's config (:func:`run_config`) differs from the saved one;
    otherwise the file stays as it is, the command that made the run included (a figure drawn
    later, ``visualize_dream.py``, does not make it its own). Returns whether it was written."""
    path = cfg.run.config
    if path.exists():
        try:
            saved = json.loads(path.read_text())["config"]
            mine = run_config(cfg)
            if isinstance(saved, dict) and {k: saved.get(k) for k in mine} == mine:
                return False
        except (OSError, ValueError, KeyError, TypeError):  # unreadable: written anew
            pass
    atomic_write_json(path, {"command": command, "config": to_dict(cfg), "versions": versions()})
    return True


def check_data(cfg: RunConfig, path: Path | None = None) -> dict:
    """The header of the episode file (the run's, or ``path``), checked to be of this env."""
    path = cfg.run.episodes if path is None else path
    header = read_header(path)
    if header["env"] != cfg.env:
        raise VmavcError(f"{path} holds episodes of {header['env']!r}, not {cfg.env!r}: move it away "
                         "or point --root/--env at the matching run")
    return header


# ---- the stages ------------------------------------------------------------------------------------
def collect(cfg: RunConfig, *, episodes: int | None = None, steps: int | None = None, policy: str | None = None,
            out: Path | None = None, progress: bool = True, cap: int | None = None) -> dict:
    """Stage 1: collect real episodes until the file holds the budget (``episodes`` or
    ``steps``: another budget, e.g. the first collection's or a round's; ``cap``: env steps
    the file never passes); resumes what is there."""
    d = cfg.data
    if episodes is not None or steps is not None:
        budget = {"episodes": episodes, "steps": steps}
    else:
        budget = {"episodes": d.episodes, "steps": d.steps}
    s = collect_episodes(cfg.env, out or cfg.run.episodes, make_policy=make_policy, policy=policy or d.policy,
                         obs=d.obs, size=d.size, workers=d.workers, seed=cfg.seed, test_fraction=d.test_fraction,
                         progress=progress, cap=cap, **budget)
    steps = f"{s['steps']} steps" + (f" ({s['env_steps']} env steps)" if s["env_steps"] != s["steps"] else "")
    print(f"{s['path']}: {s['episodes']} episodes, {steps} ({s['new_episodes']} new, "
          f"{s['frames_per_s']:.0f} frames/s)")
    return s


def train_v(cfg: RunConfig, *, fresh: bool = False, init_from: Path | None = None, epochs: int | None = None) -> dict:
    """Stage 2: train the VAE on the episodes' frames (resumes from ``vae_last.pt``)."""
    check_data(cfg)
    m = train_vae(cfg.run.episodes, cfg.run.ckpt, cfg.vae, seed=cfg.seed, fresh=fresh, threads=cfg.threads,
                  device=cfg.device, epochs=epochs, init_from=init_from)
    if m["skipped"]:
        print(f"vae: already trained for {m['epochs']} epochs in {cfg.run.ckpt} (use --fresh to retrain)")
    else:
        print(f"vae: val loss {m['loss']:.2f} (recon {m['recon']:.2f}, kl {m['kl']:.2f}, "
              f"mse/pixel {m['mse_per_pixel']:.5f}); {m['images_per_s']:.0f} img/s ({m['precision']}); {m['seconds']:.0f} s")
    return m


def encode(cfg: RunConfig, *, fresh: bool = False, batch: int = 512) -> dict:
    """Stage 3: encode every frame with the VAE (skipped when the latents are up to date)."""
    check_data(cfg)
    episodes, vae_path, out = cfg.run.episodes, cfg.run.vae, cfg.run.latents
    device = setup_torch(cfg.threads, cfg.device, cfg.seed)
    dataset = dataset_identity(episodes)
    if not fresh and vae_path.exists() and latents_valid(out, episodes, vae_path):
        print(f"encode: {out} is up to date")
        return {"skipped": True, "path": str(out)}
    vae = VAE.load(vae_path, map_location=resolve_device(cfg.device)).to(device)
    check_same_data(vae.checkpoint, dataset, vae_path)
    summary = encode_episodes(episodes, vae, vae_path, out, batch)
    print(f"encode: {summary['frames']} frames -> {out} (z={summary['z_dim']})")
    return summary


def probe(cfg: RunConfig) -> dict:
    """Does V see the state? A linear probe from the latent means to the true state (the
    spec's features) on the training frames, R^2 per feature on the held-out frames, and V's
    held-out reconstruction error beside the mean training frame's -> ``probe.json``, ``probe.png``."""
    check_data(cfg)
    set_threads(cfg.threads)
    r = state_probe(cfg.run.episodes, cfg.run.latents, cfg.run.vae, seed=cfg.seed)
    atomic_write_json(cfg.run.probe(), r)
    probe_figure(r, cfg.run.probe(suffix=".png"))
    print("probe: held-out R^2 " + ", ".join(f"{k} {v:.3f}" for k, v in r["r2"].items())
          + f"; recon mse/pixel {r['recon_mse_per_pixel']:.5f} (mean frame {r['mean_frame_mse_per_pixel']:.5f})")
    for k in r["position_like"]:
        if not r["position_like_met"].get(k, True) and r["test_outside_train_range"].get(k, 0.0) > 0:
            inside = r["r2_in_train_range"][k]
            print(f"probe: {k} misses {r['target_r2']} on the held-out frames; "
                  f"{100 * r['test_outside_train_range'][k]:.2f}% of them lie outside the training frames' range, "
                  f"R^2 {'n/a' if inside is None else f'{inside:.3f}'} on the rest")
    return r


def train_m(cfg: RunConfig, *, fresh: bool = False, init_from: Path | None = None, epochs: int | None = None) -> dict:
    """Stage 4: train the MDN-RNN on the latents (resumes from ``mdnrnn_last.pt``)."""
    check_data(cfg)
    m = train_mdnrnn(cfg.run.episodes, cfg.run.latents, cfg.run.ckpt, cfg.mdn, epochs=epochs, seed=cfg.seed,
                     fresh=fresh, init_from=init_from, threads=cfg.threads, device=cfg.device)
    if m["skipped"]:
        print(f"mdnrnn: already trained for {m['epochs']} epochs in {cfg.run.ckpt} (use --fresh to retrain)")
    else:
        print(f"mdnrnn: val nll {m['nll']:.2f} vs baseline 'next z = z' {m['baseline_nll']:.2f}; "
              f"done auc {m['done_auc']:.4f}, f1 {m['done_f1']:.3f}; {m['sequences_per_s']:.0f} seq/s ({m['precision']}); "
              f"{m['seconds']:.0f} s")
    return m


def train_avf(cfg: RunConfig, *, fresh: bool = False) -> dict:
    """Stage 5: pre-train the AVF on the real encoded sequences (skipped when complete for this M)."""
    check_data(cfg)
    mdn_path = cfg.run.mdnrnn
    check_env(load_checkpoint(mdn_path, "mdnrnn"), cfg.env, mdn_path)
    if not fresh and avf_complete(cfg.run.ckpt, cfg.avf, cfg.ppo.gamma):
        print(f"avf: {cfg.run.avf} is up to date (use --fresh to retrain)")
        return {"skipped": True}
    if fresh:
        cfg.run.last("avf").unlink(missing_ok=True)
    m = pretrain_avf(cfg.run.episodes, cfg.run.latents, cfg.run.ckpt, cfg.avf, gamma=cfg.ppo.gamma, seed=cfg.seed,
                     threads=cfg.threads, device=cfg.device)
    print(f"avf: {avf_fit_verdict(m['losses'], m.get('explained'), m.get('target_mean'), m.get('steps'))}; {m['seconds']:.0f} s")
    return m


def avf_fit_verdict(losses: list[float], explained: list[float] | None, target_mean: list[float] | None,
                    steps: int | None = None) -> str:
    """The AVF pre-training's line: its loss, the share of the targets' variance it explains
    and, where the loss rose, which of the two that is (the targets bootstrap from the AVF
    itself, vmavc.train.avf, so they grow as the values propagate back); where the share ends
    below 0 the AVF still predicts worse than its targets' mean, which the line says too."""
    ex, mean = explained or [float("nan")], target_mean or [float("nan")]
    why = ""
    if losses[-1] > losses[0]:
        why = (f"; the loss rose with the targets, their mean {mean[0]:.2f} -> {mean[-1]:.2f}: the fit improved"
               if ex[-1] >= ex[0] else "; the AVF explains less of its targets than after its first epoch: a worse fit")
    if ex[-1] < 0:
        why += ("; still below 0: the AVF ends further from its targets than their mean is, and PPO's critic "
                "updates go on from there (more gradient steps: --avf.min-steps)")
    over = f"{len(losses)} epochs" + (f", {steps} gradient steps" if steps else "")
    return (f"n-step TD loss {losses[0]:.3f} -> {losses[-1]:.3f} over {over} (the targets' "
            f"variance explained {ex[0]:.2f} -> {ex[-1]:.2f}{why})")


def train_c(cfg: RunConfig, *, fresh: bool = False, init_from: Path | None = None, total_steps: int | None = None,
            controllers: int | None = None) -> dict:
    """Stage 6: PPO in the dream (the AVF as critic by default); skipped when complete for this
    M, resumed from ``controller_last.pt`` when interrupted. Defaults: ``ppo.total_steps`` and
    ``ppo.final_controllers`` (a run's last controller)."""
    m = train_controller(cfg.run.ckpt, cfg.ppo, cfg.dream, window=cfg.avf.window,
                         total_steps=cfg.ppo.total_steps if total_steps is None else total_steps,
                         controllers=cfg.ppo.final_controllers if controllers is None else controllers,
                         seed=cfg.seed, env=cfg.env, fresh=fresh, init_from=init_from, threads=cfg.threads,
                         device=cfg.device)
    if m["skipped"]:
        print(f"controller: complete in {cfg.run.ckpt} (use --fresh to retrain)")
    else:
        print(f"controller: dream return {m['dream_return']:.1f} after {m['dream_steps']} dream steps "
              f"({m['steps_per_s']:.0f} steps/s, critic {m['critic']}); {m['seconds']:.0f} s")
    return m


def round_complete(cfg: RunConfig, r: int, env_steps: int) -> bool:
    """Whether round ``r``, not the last of the run's rounds, finished, the episode file holding
    ``env_steps`` env steps: its evaluation was kept (``eval_round<r>.json``) and the file has
    grown past the env steps it was made from (a later round's collection began, which waits
    for that). A rerun goes on from the first round that did not finish: redoing a finished
    round would train its controller in a later round's world model and overwrite its record.
    The last round needs no such test: its stages find their own work done (M, AVF and C of the
    file as it is)."""
    path = cfg.run.eval_json(round=r)
    if r >= cfg.rounds.rounds or not path.exists():
        return False
    behind = json.loads(path.read_text()).get("real_env_steps")
    return behind is not None and env_steps > behind


def _chance_text(c: dict) -> str:
    """A calibration's summed p(failure) (over the failures), Brier score and predicted success."""
    ratio = "" if c["p_failure_over_failures"] is None else f" ({c['p_failure_over_failures']:.2f} of them)"
    return (f"summed p(failure) {c['sum_p_failure']:.1f}{ratio}, Brier {c['brier']:.4f}; predicted success "
            f"{100 * c['predicted_success_rate']:.1f}%")


def evaluate(cfg: RunConfig) -> dict:
    """Stage 7: the controller in the real env (Algorithm 4) on the ``eval.split`` range of
    reset seeds (``test``, held out, by default: ``episode_seed(seed + eval.test_seed_offset, i)``;
    ``validation``: ``episode_seed(seed + eval.seed_offset, i)``) and in the dream -> ``eval.json``."""
    check_data(cfg)
    set_threads(cfg.threads)
    e = cfg.eval
    r = evaluate_agent(cfg.run.ckpt, cfg.run.episodes, env=cfg.env, episodes=e.episodes, seed=eval_base_seed(cfg),
                       video_episodes=min(e.video_episodes, e.episodes), dream_episodes=e.dream_episodes, workers=e.workers,
                       split={"name": e.split, "validation": f"episode_seed({eval_base_seed(cfg, 'validation')}, i)",
                              "test": f"episode_seed({eval_base_seed(cfg, 'test')}, i)"}, shield=shield_settings(cfg),
                       members=e.members, chance=dream_chance(cfg), rollout_temperature=e.rollout_temperature,
                       dream_temperature=cfg.dream.temperature)
    if cfg.run.attention_critic.exists():
        attention_figure(cfg.run.ckpt, cfg.run.episodes, cfg.run.attention_png, env=cfg.env)
    spec = get_spec(cfg.env)
    extra = "".join(f", {k} {r[k]:.3f}" + " [{:.3f}, {:.3f}]".format(*r[f"{k}_ci95"]) for k in spec.outcomes)
    if r.get("real_decisions") not in (None, r["real_env_steps"]):
        extra = f" in {r['real_decisions']} decisions" + extra
    print(f"evaluate: {r['env_id']} real return {r['mean_return']:.1f} +- {r['std_return']:.1f} over {r['episodes']} "
          f"{e.split} episodes (dream {r['dream_mean_return']:.1f}; {r['real_env_steps']} real steps behind the model{extra})")
    if "calibration" in r:
        c = r["calibration"]
        print(f"evaluate: the dream along these episodes: {c['failures']} failures, {_chance_text(c)} "
              f"(real {100 * c['success_rate']:.1f}%)"
              + "".join(f"; at the step of a real {what}: p {c[k]:.2f}" for what, k in
                        (("success", "chance_at_success"), ("failure", "chance_at_failure")) if c.get(k) is not None))
        if "done_head" in c:  # the same of M's done head alone, without the dream's hazard or pessimism
            print(f"evaluate: the done head alone (no failure hazard or pessimism): {_chance_text(c['done_head'])}")
        for key in ("dream_rollouts", "dream_rollouts_training"):  # the controller alone, in the dream from its starts
            if key in c:
                print(f"evaluate: the controller in the dream at temperature {c[key].get('temperature', 1.0):g}"
                      + (" (the training dream's)" if key == "dream_rollouts_training" else "") + " (no shield; " + "; ".join(
                          f"{what}: success {100 * d['success_rate']:.1f}%, failure {100 * d['failure_rate']:.1f}%"
                          for what, d in (("the dream", c[key]), ("the done head alone", c["done_head"][key])))
                      + f"; over {c[key]['episodes']} dream episodes each)")
    if "shield" in r:
        sh = r["shield"]
        print(f"evaluate: the shield ({sh['horizon']} decisions ahead, margin {sh['margin']}) "
              f"overrode the controller on {100 * sh['override_rate']:.1f}% of the decisions")
    if "members" in r:  # an ensemble controller: each member alone on the same episodes
        key = next(iter(spec.outcomes), "mean_return")
        print(f"evaluate: the ensemble's {len(r['members'])} members alone, {key}: "
              + ", ".join(f"{m[key]:.2f}" for m in r["members"]) + f" (the ensemble {r[key]:.2f})")
    return r


def dream_video(cfg: RunConfig, *, mode: str = "compare", episode: int | None = None, policy: str = "random",
                steps: int = 200, temperature: float = 1.0, out: Path | None = None) -> tuple[Path, Path]:
    """Real frames | VAE reconstructions | the open-loop dream (``compare``), or a policy acting
    in the dream only (``free``) -> ``dream_<mode>.gif`` and a PNG plot."""
    from vmavc.views.figures import free

    check_data(cfg)
    set_threads(cfg.threads)
    if mode == "compare":
        r = compare(cfg.run.ckpt, cfg.run.episodes, episode, temperature, cfg.seed, env=cfg.env)
    elif mode == "free":
        r = free(cfg.run.ckpt, cfg.run.episodes, policy, steps, temperature, cfg.seed, env=cfg.env)
    else:
        raise VmavcError(f"--mode must be 'compare' or 'free', got {mode!r}")
    gif, png = write_outputs(r, out or cfg.run.dream_video(mode))
    print(f"dream: {gif} and {png}")
    return gif, png


def episode_figure(cfg: RunConfig, *, episodes: int = 12, out: Path | None = None) -> Path | None:
    """The env's figure of the agent's first evaluation episodes (its spec's ``episode_figure``)."""
    spec = get_spec(cfg.env)
    if spec.episode_figure is None:
        return None
    name, draw = spec.episode_figure
    set_threads(cfg.threads)
    flown = record_episodes(cfg.run.ckpt, cfg.env, episodes, seed=eval_base_seed(cfg), shield=shield_settings(cfg))
    path = draw(flown, out or cfg.run.ckpt / name)
    print(f"{name}: {path} ({', '.join(f'{k} {v}' for k, v in outcome_counts(flown).items())})")
    return path


# ---- the whole pipeline ------------------------------------------------------------------------------
def finished_run(cfg: RunConfig, out: Path) -> Path:
    """The checkpoint folder of the finished run under ``cfg.root``, for work replayed on it into
    ``out``, which must not exist yet."""
    src = cfg.run.ckpt
    if not cfg.run.mdnrnn.exists():
        raise VmavcError(f"no finished run under {cfg.root} (no {cfg.run.mdnrnn})")
    if out.exists():
        raise VmavcError(f"--out {out} exists: choose a new folder")
    return src


def replay_root(out: Path, env: str, src_data: Path) -> Path:
    """A new root for work replayed on a finished run's data: out/checkpoints/<env> (empty) and
    out/data/<env> -> the run's data (read only there). Returns the checkpoint folder."""
    run = Run.of(out, env)
    run.ckpt.mkdir(parents=True)
    run.data.parent.mkdir()
    os.symlink(Path(src_data).resolve(), run.data)
    return run.ckpt


def main(cfg: RunConfig) -> dict:
    """Every stage in order, then the rounds; returns stage times, the last evaluation and each round's."""
    prepare(cfg, "pipeline")
    times: dict[str, float] = {}
    t_all = time.perf_counter()
    rounds, k, eps = cfg.rounds.rounds, cfg.rounds.episodes, cfg.rounds.epsilon
    run = cfg.run
    round_policy = f"{'shielded' if cfg.rounds.shield else 'controller'}:{run.ckpt}:{eps}"

    def timed(name: str, fn, *args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        times[name] = times.get(name, 0.0) + time.perf_counter() - t0
        return out

    def keep(src: Path, dst: Path) -> Path:
        """Keep a copy of ``src`` (a round's model or evaluation) as ``dst``, atomically."""
        return atomic_copy(src, dst)

    def trained_before(kind: str, updated) -> bool:
        """Whether the resume point of ``kind``'s training is not of the episode file as
        ``updated``: absent (a round's fine-tuning killed in its first epoch, whose fresh start
        unlinks it) or older."""
        path = run.last(kind)
        return not path.exists() or load_checkpoint(path, kind)["dataset"].get("updated") != updated

    timed("collect", collect, cfg, **first_collection_budget(cfg), cap=budget_cap(cfg))
    with EpisodeStore(cfg.run.episodes) as store:
        first = first_collection_episodes(cfg, store.lengths if store.env_steps is None else store.env_steps)
        rounds_begun = rounds > 0 and store.n_episodes > first  # a rerun: the rounds' models stand
        # a rerun goes on from the first round that did not finish; every later one runs again
        resume_at = next((r for r in range(1, rounds + 1) if not round_complete(cfg, r, store.n_env_steps)), rounds + 1)
    result = None
    v_rounds = rounds and cfg.vae.round_epochs > 0
    if not (rounds_begun and v_rounds):  # once a round has fine-tuned V, V is that round's
        timed("vae", train_v, cfg)
    timed("encode", encode, cfg)
    timed("probe", probe, cfg)
    if not rounds_begun:
        timed("mdnrnn", train_m, cfg)
        timed("avf", train_avf, cfg)
        timed("controller", train_c, cfg, controllers=1 if rounds else None)
        result = timed("evaluate", evaluate, cfg)
    if rounds and not rounds_begun:
        keep(run.eval_json(), run.eval_json(round=0))
    for r in range(1, rounds + 1):
        if r < resume_at:  # a rerun: this round's models and evaluation stand, later rounds' data beside them
            print(f"pipeline: round {r}/{rounds} is complete ({run.eval_json(round=r).name})")
            continue
        budget = round_budget(cfg, r, first)
        what = f"{k} real episodes" if budget["steps"] is None else f"real episodes up to {budget['steps']} env steps"
        print(f"pipeline: round {r}/{rounds}: {what} by the controller (epsilon {eps}"
              f"{', with the shield' if cfg.rounds.shield else ''})")
        timed("collect", collect, cfg, **budget, policy=round_policy)
        updated = read_header(cfg.run.episodes)["updated"]
        if v_rounds:  # V goes on, weights and optimizer, on the grown file; the previous round's V is kept
            prev_v, prev_last = run.model("vae", round=r - 1), run.model("vae", last=True, round=r - 1)
            v_stale = trained_before("vae", updated)
            if v_stale and not prev_last.exists():
                keep(run.vae, prev_v)
                keep(run.last("vae"), prev_last)
            timed("vae", train_v, cfg, fresh=v_stale, init_from=prev_last, epochs=cfg.vae.round_epochs)
        timed("encode", encode, cfg)
        if v_rounds:  # probe.json describes the V beside it
            if not run.probe(round=r - 1).exists():
                keep(run.probe(), run.probe(round=r - 1))
            timed("probe", probe, cfg)
        stale = trained_before("mdnrnn", updated)
        prev = run.model("mdnrnn", round=r - 1)
        if stale and not prev.exists():  # keep the previous round's model once; fine-tune it on the grown file
            keep(run.mdnrnn, prev)
        timed("mdnrnn", train_m, cfg, fresh=stale, init_from=prev if prev.exists() else None, epochs=cfg.mdn.round_epochs)
        timed("avf", train_avf, cfg)
        prev_c = run.model("controller", round=r - 1)
        if not prev_c.exists():  # keep the previous round's controller; this round's goes on from it
            keep(run.controller(), prev_c)
        scratch = r == rounds and cfg.rounds.final_from_scratch
        timed("controller", train_c, cfg, init_from=None if scratch else prev_c,
            total_steps=cfg.ppo.total_steps if scratch else cfg.ppo.round_steps,
            controllers=cfg.ppo.final_controllers if r == rounds else 1)
        result = timed("evaluate", evaluate, cfg)
        keep(run.eval_json(), run.eval_json(round=r))
    timed("dream video", dream_video, cfg)
    timed("episode figure", episode_figure, cfg)
    evals = [json.loads(run.eval_json(round=r).read_text()) for r in range(rounds + 1)] if rounds else []
    if result is None:
        result = json.loads(run.eval_json().read_text())
    total = time.perf_counter() - t_all
    print("pipeline times: " + ", ".join(f"{key} {v:.0f}s" for key, v in times.items()) + f"; total {total:.0f}s")
    if evals:
        key = next(iter(get_spec(cfg.env).outcomes), None)
        print("pipeline rounds: " + "; ".join(
            f"{i}: return {e['mean_return']:.2f}" + (f", {key} {e[key]:.2f}" if key in e else "")
            for i, e in enumerate(evals)))
    return {"times": times, "total_seconds": total, "eval": result, "rounds": evals,
            "obs_preset": str(read_header(cfg.run.episodes)["obs_preset"])}
