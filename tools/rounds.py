"""Did the last rounds help? Every controller a finished pipeline kept (``controller_round<k>.pt``
and the last one, ``controller.pt``), each evaluated with the MDN-RNN it was trained in and that
M's V, on the same real episodes: by default the run's validation range, where choosing a round is
allowed
-> <ckpt>/rounds_<split>.json
    python tools/rounds.py --env penetration --root runs/penetration/seed3 --seed 3 --eval.episodes 300
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from vmavc.agents.agent import Agent
from vmavc.agents.evaluate import evaluate_real, returns_summary
from vmavc.checkpoint import load_checkpoint
from vmavc.cli import run_stage
from vmavc.config import RunConfig, eval_base_seed
from vmavc.envs import get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, file_sha256
from vmavc.run import Run
from vmavc.train.common import set_threads


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    split: Literal["validation", "test"] = "validation"
    """the evaluation range (--eval.split is not used)"""


def round_controllers(run: Run | Path) -> list[tuple[str, Path, Path, Path]]:
    """(round, controller, the MDN-RNN whose dream trained it, the VAE whose latents that M
    learnt) for every kept controller of the run (or of the checkpoint folder ``run``), in round
    order, the last controller last; an error where a controller's M or that M's V is gone."""
    run = run if isinstance(run, Run) else Run(run)
    ckpt, last = run.ckpt, run.controller()
    if not last.exists():
        raise VmavcError(f"no {last.name} in {ckpt}: run the pipeline first")
    # every kept copy of M and of V (<name>.pt, <name>_round<r>.pt, <name>_last*.pt)
    models = {file_sha256(p): p for p in ckpt.glob(f"{run.mdnrnn.stem}*{run.mdnrnn.suffix}")}
    vaes = {file_sha256(p): p for p in ckpt.glob(f"{run.vae.stem}*{run.vae.suffix}")}
    out = []
    for name, path in [*((str(k), p) for k, p in run.round_controllers()), ("last", last)]:
        want = load_checkpoint(path)["dataset"].get("mdnrnn_sha256")
        if want not in models:
            raise VmavcError(f"{path} was trained in the dream of an MDN-RNN that {ckpt} no longer holds")
        want_v = load_checkpoint(models[want])["dataset"].get("vae_sha256")
        if want_v not in vaes:
            raise VmavcError(f"{models[want]} learnt the latents of a VAE that {ckpt} no longer holds")
        out.append((name, path, models[want], vaes[want_v]))
    return out


def main(cfg: Config) -> dict:
    set_threads(cfg.threads)
    run, spec = cfg.run, get_spec(cfg.env)
    ckpt, seed = run.ckpt, eval_base_seed(cfg, cfg.split)
    rows = []
    for name, controller, mdn, vae in round_controllers(run):
        agent = Agent(ckpt, batch=10, env=cfg.env, controller=controller.name, mdnrnn=mdn.name, vae=vae.name)
        real = evaluate_real(agent, cfg.eval.episodes, seed=seed, progress=False, workers=cfg.eval.workers)
        s = returns_summary(spec, real["returns"], real["lengths"], real["infos"])
        rows.append({"round": name, "controller": controller.name, "mdnrnn": mdn.name, "vae": vae.name,
                     **{k: v for k, v in s.items() if k != "returns"}})
        print(f"rounds: {name:>4} ({controller.name} in {mdn.name} of {vae.name}): real return {s['mean_return']:.2f}"
              + "".join(f", {k} {s[k]:.3f}" for k in spec.outcomes if k in s), flush=True)
    report = {"env": cfg.env, "seed": cfg.seed, "split": cfg.split, "episodes": cfg.eval.episodes,
              "reset_seeds": f"episode_seed({seed}, i) for i in 0..{cfg.eval.episodes - 1}", "rounds": rows}
    out = atomic_write_json(run.record(f"rounds_{cfg.split}"), report)
    print(f"rounds: {out}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
