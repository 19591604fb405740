"""Self-describing, atomically written checkpoints.

A checkpoint is one ``torch.save`` file holding::

    {"kind": "vae" | "mdnrnn" | "avf" | "controller" | ...,
     "config": {...},            # the model's constructor arguments
     "state_dict": {...},        # weights
     "versions": {"vmavc", "torch", "python"},
     "dataset": {...},           # what it was trained on (path, env, obs preset, shape, size)
     "train_state": {...},       # optimizer, epoch, RNG states, best metric: for resume
     "metrics": {...},
     "extra": {...}}             # model-specific (the MDN-RNN: the dream's start latents)

It is written with :func:`vmavc.io.atomic_path` (a temporary file in the same folder, fsynced,
renamed over the target, the folder fsynced), so a reader never sees a half-written checkpoint.
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import torch

from vmavc.errors import VmavcError
from vmavc.io import atomic_path, no_space_point


def versions() -> dict[str, str]:
    from vmavc.version import __version__

    return {"vmavc": __version__, "torch": torch.__version__, "python": platform.python_version()}


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` through :func:`vmavc.io.atomic_path`: on failure the old checkpoint stays as
    it was; a full disk is :func:`vmavc.io.no_space_error` naming ``path`` (test hook:
    ``VMAVC_NOSPACE_AT=checkpoint:<n>``)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        no_space_point("checkpoint", path)
        torch.save(obj, fh)


def save_checkpoint(
    path: str | Path,
    kind: str,
    config: dict,
    state_dict: dict,
    *,
    dataset: dict | None = None,
    train_state: dict | None = None,
    metrics: dict | None = None,
    extra: dict | None = None,
) -> None:
    atomic_torch_save(
        {
            "kind": kind, "config": config, "state_dict": state_dict, "versions": versions(),
            "dataset": dataset or {}, "train_state": train_state or {}, "metrics": metrics or {},
            "extra": extra or {},
        },
        path,
    )


def load_checkpoint(path: str | Path, kind: str | None = None, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`; a clear error when it is missing,
    unreadable or of another kind."""
    path = Path(path)
    if not path.exists():
        raise VmavcError(f"no checkpoint at {path}: run the stage that trains it first")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means the same to the user
        raise VmavcError(f"{path} is not a readable checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, dict) or "kind" not in ckpt:
        raise VmavcError(f"{path} is not a vmavc checkpoint")
    if kind is not None and ckpt["kind"] != kind:
        raise VmavcError(f"{path} holds a {ckpt['kind']} checkpoint, not a {kind}")
    return ckpt


def check_env(ckpt: dict, env: str, path: str | Path) -> None:
    """A clear error when the checkpoint at ``path`` was trained for another env than ``env``."""
    have = ckpt.get("dataset", {}).get("env")
    if have != env:
        raise VmavcError(f"{path} was trained for {have!r}, not {env!r}: move it away, or point --root/--env at the "
                         "matching run")


def rng_state() -> dict:
    import random

    import numpy as np

    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    import random

    import numpy as np

    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA when present, else CPU; otherwise the named device."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise VmavcError(f"unknown --device {device!r}: use auto, cpu or cuda") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise VmavcError("--device cuda asked for, but no CUDA device is available; use --device auto or cpu")
    return dev


class Loadable:
    """Mixin for models whose constructor arguments live in ``self.config``:
    ``Model.load(path)`` rebuilds the model from its checkpoint without the caller knowing
    its sizes, checks the checkpoint's kind, and keeps the checkpoint as ``model.checkpoint``."""

    checkpoint_kind: str = ""

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device = "cpu"):
        return cls.from_checkpoint(load_checkpoint(path, cls.checkpoint_kind, map_location))

    @classmethod
    def from_checkpoint(cls, ckpt: dict):
        model = cls(**ckpt["config"])
        model.load_state_dict(ckpt["state_dict"])
        model.checkpoint = ckpt
        return model.eval()
