"""Worker processes of the real-env loops (collection, evaluation): how they start, and that
they never outlive the process that started them.

Real episodes are rendered on the CPU one frame at a time, so the loops spread episodes over
processes, one per core. Workers are forked (milliseconds; spawn re-imports everything, about
1.4 s) unless CUDA is initialised, which cannot be forked. A worker runs torch on one thread
(as PyTorch's DataLoader workers do): the workers share the cores, and a forked child must not
use the parent's OpenMP pool (with one thread it never starts one). Each asks the kernel for
SIGKILL when its parent dies, so a killed collector or evaluation leaves no process behind.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys


def context():
    """The multiprocessing context for workers: fork where it is safe, else spawn."""
    torch = sys.modules.get("torch")
    fork_ok = "fork" in mp.get_all_start_methods() and not (torch is not None and torch.cuda.is_initialized())
    return mp.get_context("fork" if fork_ok else "spawn")


def die_with_parent(parent: int) -> None:
    """In a worker: be killed when process ``parent`` dies (Linux), or exit if it already has."""
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def start_worker(parent: int, torch_threads: bool = True) -> None:
    """What every worker does first: die with ``parent``; torch on one thread (when torch is
    imported, or ``torch_threads`` asks for it)."""
    die_with_parent(parent)
    if torch_threads or "torch" in sys.modules:
        import torch

        torch.set_num_threads(1)
