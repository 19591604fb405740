"""The last world model, refitted: fine-tune a finished pipeline's last-but-one round's MDN-RNN
on the run's final data as its last round did (the run's seed, ``mdn.round_epochs``), under other
``--mdn`` settings, and score it beside the run's own final model on the held-out split: mixture
NLL, done AUC and, where the env's spec marks steps of danger (the penetration mission: inside an
engagement circle), the done head on those steps (BCE, mean p(done), done rate).
-> <out>/checkpoints/<env>/refit.json

Only M is trained (the data, V and the run are untouched); with the run's own settings the
refit reproduces the run's final model.
    python tools/refit_world_model.py --root runs/penetration/seed26 --seed 26 --out runs/refit/seed26_dw8 --mdn.danger-weight 8
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig
from vmavc.data.latents import LatentEpisodes
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json
from vmavc.models.mdnrnn import MDNRNN
from vmavc.run import Run
from vmavc.train.common import setup_torch
from vmavc.train.mdnrnn import baseline_sigma, evaluate


@dataclass(frozen=True, kw_only=True)
class Config(RunConfig):
    env: str = "penetration"
    """environment of the finished run under --root"""
    out: Path = Path("runs/refit/run")
    """new root for the refitted model (must not exist yet)"""


def main(cfg: Config) -> dict:
    src = Run(pipeline.finished_run(cfg, cfg.out))
    r = src.last_round()
    if r is None or not src.model("mdnrnn", round=r).exists():
        raise VmavcError(f"{src.ckpt} holds no rounds (no controller_round<r>.pt and mdnrnn_round<r>.pt): "
                         "the refit starts from the last-but-one round's MDN-RNN")
    init = src.model("mdnrnn", round=r)
    dst = Run(pipeline.replay_root(cfg.out, cfg.env, cfg.run.data))
    run = dataclasses.replace(cfg, root=cfg.out)
    pipeline.train_m(run, fresh=True, init_from=init, epochs=cfg.mdn.round_epochs)
    device = setup_torch(cfg.threads, cfg.device, cfg.seed)
    data = LatentEpisodes(cfg.run.latents, cfg.run.episodes, cfg.mdn.reward)
    split = "test" if len(data.episode_ids("test")) else "train"
    sigma = baseline_sigma(data)
    scores = {}
    for name, path in (("run", src.mdnrnn), ("refit", dst.mdnrnn)):
        model = MDNRNN.load(path, device)
        scores[name] = evaluate(model, data, split, cfg.mdn.seq_len, device, sigma, model.predict_reward)
    report = {"root": str(cfg.root), "from": str(init), "split": split,
              "epochs": cfg.mdn.round_epochs, "mdn": dataclasses.asdict(cfg.mdn), **scores}
    path = atomic_write_json(dst.record("refit"), report, indent=1)
    for name, s in scores.items():
        danger = (f"; {s['danger_steps']} steps of danger: p(done) {s['danger_done_p']:.3f} against "
                  f"{s['danger_done_rate']:.3f} done, bce {s['danger_done_bce']:.4f}") if s.get("danger_steps") else ""
        print(f"refit: {name:>5} model: held-out nll {s['nll']:.3f}, done auc {s['done_auc']:.4f}{danger}")
    print(f"report: {path}")
    return report


if __name__ == "__main__":
    run_stage(main, Config)
