"""A run's files: the one owner of every artefact's name and folder.

A run of one env lives under a root: its real data in ``<root>/data/<env>/`` and everything
trained from it in ``<root>/checkpoints/<env>/``. :class:`Run` names each artefact there (V, M,
the AVF, C and their resume points ``<model>_last.pt``, the copies an iterative round keeps,
the data, the latents, the evaluations, the figures), so no other module spells a file name::

    run = Run.of(root, "cartpole")
    run.mdnrnn                  # checkpoints/cartpole/mdnrnn.pt
    run.last("mdnrnn")          # checkpoints/cartpole/mdnrnn_last.pt
    run.model("mdnrnn", round=2)  # checkpoints/cartpole/mdnrnn_round2.pt, the model round 3 went on from
    run.eval_json(round=0)      # checkpoints/cartpole/eval_round0.json
    run.controller("mlp")       # checkpoints/cartpole/controller_mlp.pt (a variant's controller)

A checkpoint folder alone (``Run(ckpt)``) is a run too where no data is asked for: a folder of
models that a tool copied or a test wrote.

One command at a time writes a run: :meth:`Run.lock` takes the run's lock (``flock`` on
``checkpoints/.<env>.lock``, beside the checkpoint folder: one lock for the data and the
checkpoints of the run) and holds it for the life of the command; a second writer is refused
with the holder's pid and command. The kernel drops the lock of a process that died, so a
killed run's lock is taken over without a word.
"""

from __future__ import annotations

import fcntl
import os
import re
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from vmavc.errors import VmavcError

MODELS = ("vae", "mdnrnn", "avf", "controller")
"""the trained models of a run, in pipeline order (``<name>.pt``)"""
_NAME = re.compile(r"[a-z][a-z0-9_.]*")  # a file's stem: never a path, never hidden (the temperature sweep's controller_tau0.5)


@dataclass(frozen=True)
class Run:
    """The files of one run: its checkpoint folder ``ckpt`` and its data folder ``data`` (None
    where the run is only a folder of checkpoints)."""

    ckpt: Path
    data: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "ckpt", Path(self.ckpt))
        if self.data is not None:
            object.__setattr__(self, "data", Path(self.data))

    # ---- where runs live --------------------------------------------------------------------
    @classmethod
    def of(cls, root: str | Path, env: str) -> "Run":
        """The run of ``env`` under ``root``: ``root/checkpoints/<env>`` and ``root/data/<env>``."""
        if str(root) == "":
            raise VmavcError("a run's root must be a folder, got an empty path (use . for the current folder)")
        root = Path(root)
        return cls(root / "checkpoints" / env, root / "data" / env)

    @classmethod
    def of_seed(cls, folder: str | Path, seed: int, env: str) -> "Run":
        """Seed ``seed``'s run in an experiment's folder (``folder/seed<k>``, one root per seed)."""
        return cls.of(seed_root(folder, seed), env)

    @property
    def root(self) -> Path:
        """The folder holding ``checkpoints/`` and ``data/`` (for a run made by :meth:`of`)."""
        return self.ckpt.parent.parent

    # ---- the data -----------------------------------------------------------------------------
    def _data(self) -> Path:
        if self.data is None:
            raise VmavcError(f"the run in {self.ckpt} has no data folder: give the run's root")
        return self.data

    @property
    def episodes(self) -> Path:
        """The real episodes (stage 1's HDF5 store)."""
        return self._data() / "episodes.h5"

    @property
    def latents(self) -> Path:
        """Every frame of the episodes encoded by V (stage 3)."""
        return self._data() / "latents.h5"

    # ---- the models ---------------------------------------------------------------------------
    def model(self, name: str, *, last: bool = False, round: int | None = None) -> Path:
        """``<name>.pt``; ``last``: its resume point ``<name>_last.pt``; ``round``: the copy kept
        of it as round ``round`` left it (``<name>_round<r>.pt``, ``<name>_last_round<r>.pt``)."""
        if not _NAME.fullmatch(name) or ".." in name:
            raise VmavcError(f"bad model name {name!r}")
        stem = name + ("_last" if last else "") + ("" if round is None else f"_round{int(round)}")
        return self.ckpt / f"{stem}.pt"

    def last(self, name: str) -> Path:
        """The resume point of ``name``'s training (``<name>_last.pt``)."""
        return self.model(name, last=True)

    @property
    def vae(self) -> Path:
        return self.model("vae")

    @property
    def mdnrnn(self) -> Path:
        return self.model("mdnrnn")

    @property
    def avf(self) -> Path:
        """The pre-trained AVF (stage 5)."""
        return self.model("avf")

    def controller(self, variant: str | None = None) -> Path:
        """The run's controller (``controller.pt``), or a variant's trained in the same dream
        (``controller_<variant>.pt``: the comparison's other rows)."""
        return self.model("controller" if variant is None else f"controller_{variant}")

    def critic(self, kind: str) -> Path:
        """The critic PPO trained beside the controller (``critic_<kind>.pt``: avf or mlp)."""
        return self.model(f"critic_{kind}")

    @property
    def attention_critic(self) -> Path:
        """The AVF whose attention a figure shows: the one PPO trained as its critic, else the
        pre-trained one."""
        trained = self.critic("avf")
        return trained if trained.exists() else self.avf

    def agent_file(self, name: str) -> Path:
        """A policy saved by another library (``<name>.zip``: the comparison's SB3 rows)."""
        if not _NAME.fullmatch(name) or ".." in name:
            raise VmavcError(f"bad agent name {name!r}")
        return self.ckpt / f"{name}.zip"

    def round_controllers(self) -> list[tuple[int, Path]]:
        """(round, path) of every controller a round went on from (``controller_round<r>.pt``),
        in round order."""
        return sorted((int(m.group(1)), p) for p in self.ckpt.glob("controller_round*.pt")
                      if (m := re.fullmatch(r"controller_round(\d+)\.pt", p.name)))

    def last_round(self) -> int | None:
        """The round the last controller went on from (its M was fine-tuned from that round's
        ``mdnrnn_round<r>.pt``); None for a run without iterative rounds."""
        rounds = self.round_controllers()
        return rounds[-1][0] if rounds else None

    # ---- the lock -----------------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        """The lock of the run's folders (``checkpoints/.<env>.lock``: beside the checkpoint
        folder, so that copying that folder copies no lock)."""
        return self.ckpt.parent / f".{self.ckpt.name}.lock"

    def lock(self, command: str = "") -> Path:
        """Take the run's lock for this process, until :func:`release_locks` (the command line's
        end: :func:`vmavc.cli.run_stage`) or the process's exit; re-entrant within the process.
        Another live process holding it is a :class:`VmavcError` naming its pid and command."""
        path = self.lock_path
        key = os.path.realpath(path)
        if key in _LOCKS:
            return path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            from vmavc.io import NO_SPACE, no_space_error

            if e.errno in NO_SPACE:
                raise no_space_error(path, e.errno) from e
            raise VmavcError(f"cannot write to {path.parent} ({e.strerror or e}): choose another --root or fix its "
                             "permissions") from e
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _holder(fd)
            os.close(fd)
            raise VmavcError(f"{self._name()} is in use by {holder}; wait for it or stop it") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n{_command(command)}\n".encode(), 0)
        except OSError:  # a full disk: the lock holds all the same, the message will lack the command
            pass
        _LOCKS[key] = fd
        return path

    def _name(self) -> str:
        return f"the {self.ckpt.name} run in {self.root}" if self.data is not None else str(self.ckpt)

    # ---- records and figures ------------------------------------------------------------------
    @property
    def config(self) -> Path:
        """The resolved config the run was made with (``config.json``)."""
        return self.ckpt / "config.json"

    def eval_json(self, round: int | None = None) -> Path:
        """The real evaluation (``eval.json``), or the one kept of round ``round``."""
        return self.ckpt / ("eval.json" if round is None else f"eval_round{int(round)}.json")

    def probe(self, round: int | None = None, suffix: str = ".json") -> Path:
        """V's state probe (``probe.json`` and its figure ``probe.png``), or the one kept of the
        V round ``round`` left."""
        return self.ckpt / (f"probe{'' if round is None else f'_round{int(round)}'}{suffix}")

    def record(self, name: str, suffix: str = ".json") -> Path:
        """Another named record or figure of the run (``compare.json``, ``hazard_calibration.json``,
        ``routes.png``, ...): the name with its suffix."""
        if not _NAME.fullmatch(name) or ".." in name or not re.fullmatch(r"\.[a-z0-9]+", suffix):
            raise VmavcError(f"bad record name {name + suffix!r}")
        return self.ckpt / f"{name}{suffix}"

    @property
    def compare_json(self) -> Path:
        """The comparison's methods on this run's world model (``compare.json``)."""
        return self.record("compare")

    @property
    def recon_png(self) -> Path:
        """V's reconstructions of held-out frames (``vae_recon.png``)."""
        return self.record("vae_recon", ".png")

    @property
    def attention_png(self) -> Path:
        return self.record("attention", ".png")

    @property
    def eval_gif(self) -> Path:
        """The first real evaluation episodes, real frame beside V's view (``eval_real.gif``)."""
        return self.record("eval_real", ".gif")

    def dream_video(self, mode: str = "compare") -> Path:
        """The dream's video (``dream_<mode>.gif``; its figure beside it as ``.png``)."""
        return self.record(f"dream_{mode}", ".gif")

    def tb(self, name: str) -> Path:
        """The TensorBoard log folder of one training (``tb/<name>``)."""
        return self.ckpt / "tb" / name

    def folder(self, name: str) -> Path:
        """A folder of the run's for a library that keeps its own files (``<name>/``: sheeprl's
        DreamerV3 logs, checkpoints and replay buffer)."""
        if not _NAME.fullmatch(name) or ".." in name:
            raise VmavcError(f"bad folder name {name!r}")
        return self.ckpt / name


def seed_root(folder: str | Path, seed: int) -> Path:
    """An experiment's root of seed ``seed`` (``folder/seed<k>``)."""
    return Path(folder) / f"seed{int(seed)}"


# ---- the locks this process holds -------------------------------------------------------------------
_LOCKS: dict[str, int] = {}
"""the real path of each run lock this process holds -> its file descriptor"""


def held_locks() -> frozenset[str]:
    """The locks this process holds now (for :func:`release_locks`'s ``keep``)."""
    return frozenset(_LOCKS)


def release_locks(keep: frozenset[str] | set[str] = frozenset()) -> None:
    """Release every run lock this process holds but those in ``keep``."""
    for key in [k for k in _LOCKS if k not in keep]:
        fd = _LOCKS.pop(key)
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)


def _forget_locks_in_child() -> None:
    """In a forked child (a collection or evaluation worker): close the inherited lock files
    without unlocking them (the lock belongs to the open file, which the parent keeps), so that
    the lock ends with the parent and a child cannot release it."""
    for fd in _LOCKS.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _LOCKS.clear()


os.register_at_fork(after_in_child=_forget_locks_in_child)


def _command(command: str) -> str:
    line = shlex.join(sys.argv) if sys.argv and sys.argv[0] else ""
    text = f"{command}: {line}" if command and line else (command or line)
    return text if len(text) <= 300 else text[:297] + "..."


def _holder(fd: int) -> str:
    """Who holds the lock: "process PID (COMMAND)", from what it wrote into the lock file."""
    try:
        text = os.pread(fd, 4096, 0).decode(errors="replace")
    except OSError:
        text = ""
    pid, _, command = text.partition("\n")
    command = command.strip()
    if not pid.strip().isdigit():
        return "another process"
    return f"process {pid.strip()}" + (f" ({command})" if command else "")
