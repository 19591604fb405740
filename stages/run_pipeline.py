"""The whole pipeline for one env: collect, train V, encode, train M, pre-train the AVF,
train C in the dream, evaluate, the dream video (and the env's episode figure), then the
iterative rounds the env's config asks for (vmavc.pipeline). Each stage skips or resumes
finished work, so rerunning the same command after an interruption picks up where it stopped.
    python stages/run_pipeline.py --env cartpole --seed 0
    python stages/run_pipeline.py --env penetration --print-config
"""

from __future__ import annotations

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig

if __name__ == "__main__":
    run_stage(pipeline.main, RunConfig)
