"""Does the world model see the state that decides the task? -> checkpoints/<env>/probe.json, probe.png

A linear probe from V's latent means to the true state stored in the episode file (angles as
cos/sin) fitted on the training frames, R^2 per feature on the held-out frames, and V's
held-out reconstruction error beside that of the mean training frame (the pipeline runs it
after the encode stage).
    python tools/probe.py --env acrobot
"""

from __future__ import annotations

from vmavc import pipeline
from vmavc.cli import run_stage
from vmavc.config import RunConfig

if __name__ == "__main__":
    run_stage(pipeline.probe, RunConfig)
