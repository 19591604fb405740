"""What every training stage shares: threads and device, the dataset's identity, resumable
epoch loops over self-describing checkpoints, TensorBoard logging, the non-finite guard."""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Callable

import torch

from vmavc.checkpoint import load_checkpoint, resolve_device, rng_state, save_checkpoint, set_rng_state
from vmavc.data.store import read_header
from vmavc.errors import VmavcError
from vmavc.io import fault_point
from vmavc.run import Run


def set_threads(threads: int) -> None:
    """torch's intra-op threads: ``threads``, or one per core for ``threads <= 0`` (measured
    fastest here when the cores are free). A stage that runs beside another must keep to its
    share: an idle OpenMP thread spins, and two processes of two threads each on 2 cores made
    an evaluation 7x slower than alone."""
    torch.set_num_threads(threads if threads > 0 else (os.cpu_count() or 1))


def setup_torch(threads: int, device: str, seed: int) -> torch.device:
    """Threads (:func:`set_threads`), the seed, and the device."""
    set_threads(threads)
    torch.manual_seed(seed)
    return resolve_device(device)


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto`` -> ``bf16`` where ``device`` multiplies bfloat16 natively (a CUDA GPU with bf16,
    a CPU with AMX tiles: there mixed precision trains V about 1.5x and M about 2x faster on
    this project's sizes), else ``fp32``; ``fp32``/``bf16`` as asked."""
    if precision not in ("auto", "fp32", "bf16"):
        raise VmavcError(f"unknown --precision {precision!r}: use auto, fp32 or bf16")
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)  # private but stable since torch 2.3
    return "bf16" if device.type == "cpu" and amx is not None and amx() else "fp32"


@functools.cache
def cpu_bf16_lstm_runs() -> bool:
    """Whether this CPU runs an LSTM under bfloat16 autocast: oneDNN has no bf16 LSTM on CPUs
    without AVX-512 (it fails with 'could not create a primitive descriptor')."""
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            torch.nn.LSTM(2, 2, batch_first=True)(torch.zeros(1, 1, 2))
        return True
    except RuntimeError:
        return False


def check_lstm_precision(precision: str, device: torch.device) -> str:
    """``precision`` for an LSTM on ``device``: a clear error where bf16 cannot run there."""
    if precision == "bf16" and device.type == "cpu" and not cpu_bf16_lstm_runs():
        raise VmavcError("this CPU cannot run the LSTM in bfloat16 (oneDNN needs AVX-512 for it): "
                         "use --mdn.precision fp32 (or auto)")
    return precision


def autocast(device: torch.device, precision: str):
    """The training step's autocast context: bfloat16 mixed precision for ``bf16``, a no-op
    context for ``fp32``."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def dataset_identity(episodes_path: str | Path) -> dict:
    """What a model records about the episode file it was trained on."""
    a = read_header(episodes_path)
    return {
        "path": str(Path(episodes_path).resolve()), "env": a["env"], "env_id": a["env_id"],
        "obs_preset": a["obs_preset"], "obs_shape": tuple(a["obs_shape"]), "n_actions": int(a["n_actions"]),
        "updated": a["updated"],
    }


def check_same_data(ckpt: dict, dataset: dict, path: Path) -> None:
    have = ckpt.get("dataset", {})
    for k in ("env", "obs_preset"):
        if have.get(k) != dataset[k]:
            raise VmavcError(
                f"{path} was trained on {k}={have.get(k)!r}, this dataset has {dataset[k]!r}; "
                "use --fresh to start over or point --root at the matching data"
            )
    if tuple(have.get("obs_shape", ())) != tuple(dataset["obs_shape"]):
        raise VmavcError(
            f"{path} is for frames of {tuple(have.get('obs_shape', ()))}, this dataset has {tuple(dataset['obs_shape'])}; "
            "use --fresh to start over"
        )


def check_finite(value: float, what: str, last_good: Path) -> None:
    if not math.isfinite(value):
        raise VmavcError(
            f"non-finite {what}; stopped. The last good checkpoint is kept at {last_good} "
            "(lower the learning rate, or rerun to resume from it)"
        )


class TBLogger:
    """TensorBoard scalars under ``log_dir``; no-op when disabled."""

    def __init__(self, log_dir: Path, enabled: bool = True):
        self.w = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            self.w = SummaryWriter(log_dir=str(log_dir))

    def scalars(self, step: int, **values: float) -> None:
        if self.w is not None:
            for k, v in values.items():
                self.w.add_scalar(k, float(v), step)

    def close(self) -> None:
        if self.w is not None:
            self.w.close()


def _load_optimizer(optimizer: torch.optim.Optimizer, state: dict) -> None:
    """A saved optimizer state, with the learning rate asked for now winning over the saved one."""
    lrs = [g["lr"] for g in optimizer.param_groups]
    optimizer.load_state_dict(state)
    for g, lr in zip(optimizer.param_groups, lrs):
        g["lr"] = lr


class EpochCheckpointer:
    """Resumable epoch loop state: ``<name>_last.pt`` after every epoch (weights, optimizer,
    RNG, epoch, best metric) and ``<name>.pt`` for the best validation metric so far."""

    def __init__(self, ckpt_dir: Path, name: str, kind: str, dataset: dict, fresh: bool, extra: dict | None = None):
        self.extra = extra or {}
        self.last = Run(ckpt_dir).last(name)
        self.best = Run(ckpt_dir).model(name)
        self.kind, self.dataset = kind, dataset
        self.start_epoch, self.best_metric, self.history = 0, math.inf, []
        self.resumed: dict | None = None
        if fresh:
            for p in (self.last, self.best):
                p.unlink(missing_ok=True)
        elif self.last.exists():
            ckpt = load_checkpoint(self.last, kind)
            check_same_data(ckpt, dataset, self.last)
            self.resumed = ckpt
            ts = ckpt["train_state"]
            self.start_epoch, self.best_metric = ts["epoch"] + 1, ts["best_metric"]
            self.history = ts.get("history", [])

    def restore(self, model: torch.nn.Module, optimizer: torch.optim.Optimizer, config: dict) -> None:
        if self.resumed is None:
            return
        if self.resumed["config"] != config:
            raise VmavcError(
                f"{self.last} was trained with another architecture {self.resumed['config']}; use --fresh to start over"
            )
        model.load_state_dict(self.resumed["state_dict"])
        _load_optimizer(optimizer, self.resumed["train_state"]["optimizer"])
        set_rng_state(self.resumed["train_state"]["rng"])

    def start_from(self, init_from: Path | None, model: torch.nn.Module,
                   optimizer: torch.optim.Optimizer | None = None) -> None:
        """A run that starts at epoch 0 takes ``init_from``'s weights instead of random ones (an
        iterative round fine-tunes the previous round's model), and its optimizer state where
        ``optimizer`` is given and the checkpoint holds one (a ``<name>_last.pt``); a resumed
        run, or none given, changes nothing."""
        if init_from is None or self.start_epoch != 0:
            return
        init = load_checkpoint(init_from, self.kind)
        if init["config"] != model.config:
            raise VmavcError(f"--init-from {init_from} has another architecture {init['config']}, not {model.config}")
        model.load_state_dict(init["state_dict"])
        if optimizer is not None and init.get("train_state"):
            _load_optimizer(optimizer, init["train_state"]["optimizer"])

    def end_epoch(self, epoch: int, model, optimizer, config: dict, metric: float, metrics: dict,
                  on_best: Callable[[], None] | None = None) -> bool:
        """Save the epoch's checkpoints; returns True if this epoch is the best so far."""
        self.history.append({"epoch": epoch, **metrics})
        is_best = metric < self.best_metric
        if is_best:
            self.best_metric = metric
        state = {k: v.detach().cpu().clone(memory_format=torch.contiguous_format) for k, v in model.state_dict().items()}
        if is_best:
            save_checkpoint(self.best, self.kind, config, state, dataset=self.dataset,
                            metrics={"epoch": epoch, **metrics}, extra=self.extra)
            if on_best:
                on_best()
        save_checkpoint(
            self.last, self.kind, config, state, dataset=self.dataset, metrics=metrics, extra=self.extra,
            train_state={"epoch": epoch, "optimizer": optimizer.state_dict(), "rng": rng_state(),
                         "best_metric": self.best_metric, "history": self.history},
        )
        fault_point(f"{self.last.stem}")  # tests: VMAVC_KILL_AT=vae_last:1 kills here after epoch 1
        return is_best
