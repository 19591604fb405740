"""The last round, replayed: from a finished pipeline's last-but-one controller (from random
weights with ``--rounds.final-from-scratch`` or in a run without rounds, as the pipeline) and
its final world model, train the last controller again (other dream settings, another PPO seed, an
ensemble dream) and evaluate it on more real episodes than the pipeline does.
-> <out>/checkpoints/<env>/eval.json

Only the controller (and, with ``--members``, extra MDN-RNNs for an ensemble dream) is
trained; the VAE, the final MDN-RNN and the data are the run's own, so that differences
between settings are the controller's, measured against the spread over PPO seeds.
    python tools/final_round.py --root runs/penetration/seed0 --seed 0 --out runs/final_round/seed0_plain --dream.failure-hazard 1
    python tools/final_round.py --root runs/penetration/seed0 --seed 0 --out runs/final_round/seed0_fh8 --dream.failure-hazard 8
    python tools/final_round.py --root runs/penetration/seed0 --seed 0 --out runs/final_round/seed0_ens3 --members 2 --ppo-seed 10
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.errors import VmavcError
from vmavc.run import Run
from vmavc.seeding import check_seed


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    env: str = "penetration"
    """environment of the finished run under --root"""
    out: Path = Path("runs/final_round/run")
    """new root for the replayed round (must not exist yet)"""
    ppo_seed: int | None = None
    """PPO's seed (default: --seed, as in the pipeline)"""
    controllers: int = 1
    """controllers of the replayed round (K > 1: an ensemble)"""
    members: int = 0
    """extra MDN-RNNs for an ensemble dream, each fine-tuned from the previous round's model
    with its own seed (100 k + seed), as the pipeline fine-tunes the main one"""
    member_epochs: int = 60
    """epochs of each member's fine-tuning (the pipeline's round fine-tuning: 60)"""
    episodes: int = 300
    """real evaluation episodes (the first 100 are the pipeline's own evaluation's)"""


def main(cfg: Config) -> dict:
    src = Run(pipeline.finished_run(cfg, cfg.out))
    if cfg.ppo_seed is not None:
        check_seed(cfg.ppo_seed, "--ppo-seed")
    r = src.last_round()
    if r is None and cfg.members:
        raise VmavcError(f"--members fine-tunes each dream member from the previous round's MDN-RNN, and {src.ckpt} "
                         "holds no rounds (no controller_round<r>.pt)")
    dst = Run(pipeline.replay_root(cfg.out, cfg.env, cfg.run.data))
    final = (src.controller().name, src.last("controller").name)
    for p in src.ckpt.iterdir():  # the run's models; not its final controller, critic or reports
        if p.suffix == ".pt" and p.name not in final and not p.name.startswith(("critic_", "controller_member")):
            shutil.copy2(p, dst.ckpt / p.name)
    members = []
    for k in range(1, cfg.members + 1):
        root = cfg.out / "members" / str(k)
        mdst = Run(pipeline.replay_root(root, cfg.env, cfg.run.data))
        shutil.copy2(src.vae, mdst.vae)
        pipeline.train_m(dataclasses.replace(cfg, root=root, seed=100 * k + cfg.seed), fresh=True,
                         init_from=src.model("mdnrnn", round=r), epochs=cfg.member_epochs)
        members.append(mdst.mdnrnn)
    run = dataclasses.replace(cfg, root=cfg.out, seed=cfg.seed if cfg.ppo_seed is None else cfg.ppo_seed,
                              dream=dataclasses.replace(cfg.dream, members=tuple(members) + tuple(cfg.dream.members)))
    # as the pipeline's last controller: from random weights for ppo.total_steps without rounds or
    # with --rounds.final-from-scratch, else on from the last-but-one round's for ppo.round_steps
    scratch = r is None or cfg.rounds.final_from_scratch
    pipeline.train_c(run, fresh=True, init_from=None if scratch else dst.model("controller", round=r),
                     total_steps=cfg.ppo.total_steps if scratch else cfg.ppo.round_steps, controllers=cfg.controllers)
    ev = pipeline.evaluate(dataclasses.replace(
        cfg, root=cfg.out, eval=dataclasses.replace(cfg.eval, episodes=cfg.episodes, video_episodes=0)))
    if "outcomes" in ev:
        o = ev["outcomes"]
        first = sum(x == "success" for x in o[:100])
        print(f"final round: success {first} of the first {min(100, len(o))} episodes, "
              f"{sum(x == 'success' for x in o)} of {len(o)} ({100 * ev['success_rate']:.1f}%)")
    return ev


if __name__ == "__main__":
    run_stage(main, Config)
