"""Stage 7: evaluate the controller in the real environment (Algorithm 4) and in the dream
-> checkpoints/<env>/eval.json, eval_real.gif and attention.png.
    python stages/07_evaluate.py --env cartpole --eval.episodes 100
"""

from __future__ import annotations

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig


def main(cfg: RunConfig) -> dict:
    pipeline.prepare(cfg, "07_evaluate")
    return pipeline.evaluate(cfg)


if __name__ == "__main__":
    run_stage(main, RunConfig)
