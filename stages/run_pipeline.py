"""Run every stage in order for one env: collect, train VAE, encode, train MDN-RNN,
pre-train AVF, train the controller in the dream, evaluate, write the dream video.

Each stage is the stage script's own ``main(cfg)``; each skips work whose output is already
complete and valid, so a rerun after an interruption picks up where it stopped.
    python stages/run_pipeline.py --env cartpole --seed 0
"""

from __future__ import annotations

import importlib.util
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from vmavc.cli import StageConfig, run_stage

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


def main(cfg: Config) -> dict:
    times, results = {}, {}
    t_all = time.perf_counter()
    for name in STAGES:
        mod = load_stage(name)
        stage_cfg = mod.Config(env=cfg.env, root=cfg.root, preset=cfg.preset, seed=cfg.seed)
        if hasattr(stage_cfg, "workers"):
            stage_cfg.workers = cfg.workers
        t0 = time.perf_counter()
        results[name] = mod.main(stage_cfg)
        times[name] = time.perf_counter() - t0
    total = time.perf_counter() - t_all
    print("pipeline times: " + ", ".join(f"{k} {v:.0f}s" for k, v in times.items()) + f"; total {total:.0f}s")
    return {"times": times, "total_seconds": total, "eval": results["07_evaluate"]}


if __name__ == "__main__":
    run_stage(main, Config)
