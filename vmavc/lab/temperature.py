"""The temperature sweep (World Models' table for Doom): controllers trained in the dream at
several temperatures tau, each scored in the dream at its own tau (the "virtual" score) and in
the real env on the run's evaluation episodes (the "actual" score).

A cold dream (tau < 1) is easier than the real env and lets the controller exploit the model's
mistakes: the dream score rises while the real one falls; a warmer dream is harder and its
controller more robust, up to the point where the dream's noise drowns the task.

Per seed, the run's world model (V and M of ``<root>/checkpoints/<env>``) is shared by every
tau, so the controllers differ only in the dream they were trained in: PPO with the AVF critic
at the run's PPO settings, from scratch in the run's (last round's) world model,
``dream.temperature`` replaced -> ``controller_tau<tau>.pt`` and
``<ckpt>/temperature.json``; :func:`aggregate` gives the mean over seeds with 95%
stratified-bootstrap intervals (:func:`vmavc.lab.compare.interval_estimates`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from vmavc.agents.agent import Agent
from vmavc.agents.evaluate import evaluate_dream, evaluate_real, returns_summary
from vmavc.agents.ppo import train_controller
from vmavc.config import eval_base_seed
from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_path, atomic_write_json, file_sha256
from vmavc.lab.compare import interval_estimates
from vmavc.lab.config import LabConfig
from vmavc.run import Run

TAUS = (0.1, 0.5, 1.0, 1.15, 1.3)  # World Models' Doom table
DREAM_EPISODES = 256


def check_taus(taus) -> tuple[float, ...]:
    taus = tuple(float(t) for t in taus)
    if not taus:
        raise VmavcError("--taus needs at least one temperature")
    for t in taus:
        if not 0.0 < t <= 100.0:
            raise VmavcError(f"a dream temperature must be in (0, 100], got {t}")
    if len(set(taus)) != len(taus):
        raise VmavcError(f"--taus has a temperature twice: {taus}")
    return taus


def controller_name(tau: float) -> str:
    """The file name of the controller trained at ``tau`` (``controller_tau<tau>.pt``), as the
    run names a variant's controller."""
    return Run(Path(".")).controller(f"tau{tau:g}").name


def run_seed(cfg: LabConfig, taus=TAUS, *, progress: bool = True) -> dict:
    """Train (or find trained) one controller per ``tau`` in the run's dream and score it in the
    dream at that tau and on the run's evaluation episodes -> ``<ckpt>/temperature.json``; a tau
    whose controller and evaluation range are unchanged is not evaluated again."""
    taus, run = check_taus(taus), cfg.run
    ckpt = run.ckpt
    for path in (run.vae, run.mdnrnn):
        if not path.exists():
            raise VmavcError(f"no {path.name} in {ckpt}: run the pipeline for seed {cfg.seed} first")
    spec, e, base = get_spec(cfg.env), cfg.eval, eval_base_seed(cfg)
    out = run.record("temperature")
    where = {"split": e.split, "base_seed": base, "episodes": e.episodes, "dream_episodes": DREAM_EPISODES,
             "reset_seeds": f"episode_seed({base}, i) for i in 0..{e.episodes - 1}"}
    old = json.loads(out.read_text()) if out.exists() else {}
    results = dict(old.get("taus", {})) if old.get("evaluation") == where else {}
    for tau in taus:
        t0, key, name = time.perf_counter(), f"{tau:g}", controller_name(tau)
        train = train_controller(ckpt, cfg.ppo, dataclasses.replace(cfg.dream, temperature=tau), window=cfg.avf.window,
                                 total_steps=cfg.ppo.total_steps, controllers=cfg.ppo.final_controllers, seed=cfg.seed,
                                 env=cfg.env, progress=progress, threads=cfg.threads, device=cfg.device, out_name=name)
        sha = file_sha256(ckpt / name)
        if key in results and results[key]["controller_sha256"] == sha:
            continue
        agent = Agent(ckpt, batch=10, env=cfg.env, controller=name)
        dream = evaluate_dream(agent, DREAM_EPISODES, seed=cfg.seed, temperature=tau)
        real = evaluate_real(agent, e.episodes, seed=base, progress=progress, workers=e.workers)
        summary = returns_summary(spec, real["returns"], real["lengths"], real["infos"])
        results[key] = {"tau": tau, "dream_return": dream["dream_mean_return"], "real_return": summary["mean_return"],
                        "real": summary, "controller_sha256": sha, "seconds": time.perf_counter() - t0,
                        "train": {k: v for k, v in train.items() if k in ("dream_return", "dream_steps", "seconds")}}
        print(f"temperature: seed {cfg.seed} tau {key}: dream {results[key]['dream_return']:.2f}, real "
              f"{results[key]['real_return']:.2f} over {e.episodes} {e.split} episodes", flush=True)
        atomic_write_json(out, {"env": cfg.env, "seed": cfg.seed, "evaluation": where, "taus": results})
    return json.loads(out.read_text())


def aggregate(reports: list[dict], taus) -> dict:
    """The per-seed ``temperature.json`` reports -> per tau, the interval estimates of the dream
    and the real return over seeds."""
    out = {}
    for key in ("dream_return", "real_return"):
        scores = {f"{t:g}": [r["taus"][f"{t:g}"][key] for r in reports if f"{t:g}" in r["taus"]] for t in taus}
        out[key] = interval_estimates({t: v for t, v in scores.items() if v})
    return out


def table(agg: dict, digits: int = 1) -> str:
    f = lambda x: f"{x:.{digits}f}"  # noqa: E731
    lines = ["| tau | dream return (at its tau) | real return | real return per seed |", "|---|---|---|---|"]
    for t, real in agg["real_return"].items():
        d = agg["dream_return"].get(t)
        lines.append(f"| {t} | " + (f"{f(d['mean'])} [{f(d['mean_ci'][0])}, {f(d['mean_ci'][1])}]" if d else "-")
                     + f" | {f(real['mean'])} [{f(real['mean_ci'][0])}, {f(real['mean_ci'][1])}] | "
                     + " / ".join(f(x) for x in real["per_seed"]) + " |")
    return "\n".join(lines)


def figure(agg: dict, path: Path, title: str) -> Path:
    """Dream and real return against tau, mean over seeds with the 95% intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key, label, colour in (("dream_return", "in the dream, at its tau", "tab:purple"),
                               ("real_return", "in the real env (held out)", "tab:green")):
        a = agg[key]
        t = [float(k) for k in a]
        mean = [v["mean"] for v in a.values()]
        lo, hi = [v["mean_ci"][0] for v in a.values()], [v["mean_ci"][1] for v in a.values()]
        ax.plot(t, mean, "o-", color=colour, label=label)
        ax.fill_between(t, lo, hi, color=colour, alpha=0.2)
    ax.set_xlabel("dream temperature tau at training")
    ax.set_ylabel("mean return")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
