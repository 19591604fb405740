"""Run every stage in order for one env: collect, train VAE, encode, train MDN-RNN,
pre-train AVF, train the controller in the dream, evaluate, write the dream video (and, for
the penetration mission, the agent's real routes: ``routes.png``); then,
where the env asks for it (``--rounds``), iterative rounds: collect real episodes with the
latest controller, re-encode, fine-tune M, retrain the AVF, go on training C from the
previous round's controller, evaluate (``eval_round<r>.json``).

Each stage is the stage script's own ``main(cfg)``; each skips work whose output is already
complete and valid, so a rerun after an interruption picks up where it stopped.
    python stages/run_pipeline.py --env cartpole --seed 0
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from vmavc.agents.ppo import PPOConfig
from vmavc.checkpoint import load_checkpoint
from vmavc.cli import StageConfig, run_stage
from vmavc.config import env_settings
from vmavc.data.store import EpisodeStore, read_header
from vmavc.errors import VmavcError
from vmavc.train.mdnrnn import MDNTrainConfig

HERE = Path(__file__).resolve().parent
STAGES = ["01_collect", "02_train_vae", "03_encode", "04_train_mdnrnn", "05_train_avf", "06_train_controller",
          "07_evaluate", "visualize_dream"]


def load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"vmavc_stage_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@dataclass
class Config(StageConfig):
    workers: int = 2
    """collector worker processes"""
    rounds: int | None = None
    """iterative rounds after the first controller: collect with it, retrain M, AVF and C
    (default: the env's; penetration 5, the others 0)"""
    round_episodes: int | None = None
    """real episodes per round (default: the env's; penetration 100); the first collection is
    shortened by rounds * round_episodes so that the total stays the env's budget"""
    round_epsilon: float | None = None
    """share of uniform-random actions of the round's controller (default: the env's, 0.2)"""
    final_controllers: int | None = None
    """controllers trained for the last controller stage: K > 1 an ensemble acting by their
    averaged action probabilities, each member evaluated alone beside it (default: the env's, 1)"""
    obs: str | None = None
    """observation preset of the collected episodes (default: the env's; see vmavc.envs.pixels);
    the later stages read it from the episode file"""


def plan_rounds(cfg: Config, smoke_episodes: int) -> tuple[int, int, float, int | None]:
    """(rounds, episodes per round, epsilon, episodes of the first collection or None = the
    collect stage's default)."""
    s = env_settings(cfg.env)
    rounds = s.rounds if cfg.rounds is None else cfg.rounds
    k = s.round_episodes if cfg.round_episodes is None else cfg.round_episodes
    if cfg.preset == "smoke" and cfg.round_episodes is None:
        k = min(k, 2)  # the smoke budget is tiny
    eps = s.round_epsilon if cfg.round_epsilon is None else cfg.round_epsilon
    if rounds < 0:
        raise VmavcError(f"--rounds must be >= 0, got {rounds}")
    if rounds == 0:
        return 0, 0, eps, None
    if k <= 0:
        raise VmavcError(f"--round-episodes must be positive with --rounds {rounds}, got {k}")
    if not 0 <= eps <= 1:
        raise VmavcError(f"--round-epsilon must be in [0, 1], got {eps}")
    budget = smoke_episodes if cfg.preset == "smoke" else s.collect_episodes
    if budget is None:
        raise VmavcError(f"{cfg.env}'s data budget is in steps; --rounds needs an episode budget")
    first = budget - rounds * k
    if first < 1:
        raise VmavcError(f"{rounds} rounds of {k} episodes leave nothing of the {budget}-episode budget for the first collection")
    return rounds, k, eps, first


def main(cfg: Config) -> dict:
    times: dict[str, float] = {}
    t_all = time.perf_counter()
    collect_mod = load_stage("01_collect")
    rounds, k, eps, first = plan_rounds(cfg, collect_mod.SMOKE["episodes"])
    final_ppo = PPOConfig(controllers=env_settings(cfg.env).final_controllers if cfg.final_controllers is None
                          else cfg.final_controllers)  # the last controller stage's
    if final_ppo.controllers < 1:
        raise VmavcError(f"--final-controllers must be positive, got {final_ppo.controllers}")

    def run(name: str, **overrides):
        mod = load_stage(name)
        stage_cfg = mod.Config(env=cfg.env, root=cfg.root, preset=cfg.preset, seed=cfg.seed)
        if hasattr(stage_cfg, "workers"):
            stage_cfg.workers = cfg.workers
        if name == "01_collect" and cfg.obs is not None:
            stage_cfg.obs = cfg.obs
        for key, v in overrides.items():
            setattr(stage_cfg, key, v)
        t0 = time.perf_counter()
        out = mod.main(stage_cfg)
        times[name] = times.get(name, 0.0) + time.perf_counter() - t0
        return out

    def keep(src: str, dst: str) -> Path:
        """Copy checkpoints/<env>/src to dst atomically (a round's model or evaluation, kept)."""
        out = cfg.ckpt_dir / dst
        tmp = out.with_name(f".{out.name}.tmp")
        shutil.copyfile(cfg.ckpt_dir / src, tmp)
        tmp.replace(out)
        return out

    run("01_collect", **({"episodes": first} if first is not None else {}))
    episodes = cfg.data_dir / "episodes.h5"
    with EpisodeStore(episodes) as store:
        rounds_begun = rounds > 0 and store.n_episodes > first  # a rerun: the rounds' models stand
        obs_preset = str(read_header(episodes)["obs_preset"])
    for name in STAGES[1:3] if rounds_begun else STAGES[1:7]:
        result = run(name, **({"ppo": final_ppo} if name == "06_train_controller" and not rounds else {}))
    if rounds and not rounds_begun:
        keep("eval.json", "eval_round0.json")
    for r in range(1, rounds + 1):
        print(f"pipeline: round {r}/{rounds}: {k} real episodes by the controller (epsilon {eps})")
        run("01_collect", episodes=first + r * k, policy=f"controller:{cfg.ckpt_dir}:{eps}")
        run("03_encode")
        trained_on = load_checkpoint(cfg.ckpt_dir / "mdnrnn_last.pt", "mdnrnn")["dataset"].get("updated")
        stale = trained_on != read_header(episodes)["updated"]
        prev = cfg.ckpt_dir / f"mdnrnn_round{r - 1}.pt"
        if stale:  # keep the previous round's model, and fine-tune it on the grown file
            keep("mdnrnn.pt", prev.name)
        run("04_train_mdnrnn", fresh=stale, init_from=prev if prev.exists() else None,
            train=MDNTrainConfig(epochs=env_settings(cfg.env).mdn_round_epochs))
        run(STAGES[4])
        prev_c = cfg.ckpt_dir / f"controller_round{r - 1}.pt"
        if not prev_c.exists():  # keep the previous round's controller; this round's goes on from it
            keep("controller.pt", prev_c.name)
        ppo = PPOConfig(total_steps=env_settings(cfg.env).ppo_round_steps,
                        controllers=final_ppo.controllers if r == rounds else 1)
        run("06_train_controller", init_from=prev_c, ppo=ppo)
        result = run("07_evaluate")
        keep("eval.json", f"eval_round{r}.json")
    run(STAGES[7])
    if cfg.env == "penetration":
        run("penetration_routes")
    evals = [json.loads((cfg.ckpt_dir / f"eval_round{r}.json").read_text()) for r in range(rounds + 1)] if rounds else []
    total = time.perf_counter() - t_all
    print("pipeline times: " + ", ".join(f"{key} {v:.0f}s" for key, v in times.items()) + f"; total {total:.0f}s")
    if evals:
        print("pipeline rounds: " + "; ".join(
            f"{i}: return {e['mean_return']:.2f}" + (f", success {e['success_rate']:.2f}" if "success_rate" in e else "")
            for i, e in enumerate(evals)))
    return {"times": times, "total_seconds": total, "eval": result, "rounds": evals, "obs_preset": obs_preset}


if __name__ == "__main__":
    run_stage(main, Config)
