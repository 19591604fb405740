"""The command line of every stage and tool: the resolved run config (:mod:`vmavc.config`)
parsed with tyro, ``--print-config``, and the error rule: bad input of any kind ends the
process with one ``error: ...`` line and exit status 2, before anything is written."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import sys
from typing import Callable, TypeVar

import tyro

from vmavc.config import BUDGET_UNITS, RunConfig, budgets_given, resolve, to_dict, validate
from vmavc.errors import VmavcError
from vmavc.io import NO_SPACE, hdf5_left_broken, is_no_space
from vmavc.run import held_locks, release_locks

C = TypeVar("C", bound=RunConfig)
T = TypeVar("T")
_BOX = re.compile(r"[\u2500-\u257f]")


def _one_line(text: str) -> str:
    """tyro's boxed message -> one line: the box's first paragraph (its lines joined)."""
    raw = text.splitlines()
    body: list[str] = []
    for line in raw[1:] if raw and raw[0].lstrip().startswith("\u256d") else raw:
        content = _BOX.sub("", line).strip()
        if not content:  # a separator or the box's end: the first paragraph is complete
            if body:
                break
            continue
        body.append(content)
    message = " ".join(body)
    return message or "invalid command line (see --help)"


def _given(argv: list[str], option: str) -> bool:
    names = {option, option.replace("_", "-")}
    return any(a in names or a.split("=", 1)[0] in names for a in argv)


_FOLDERS = {"root", "roots", "runs", "checkpoints", "a", "b"}  # path options that name a folder


def _path_options(cls, prefix: str = "") -> dict[str, bool]:
    """{``--option``: whether it takes several values} of every path-typed option of the
    dataclass ``cls``, its sections' included (``--dream.members``)."""
    import dataclasses
    import typing
    from pathlib import Path

    def has_path(t) -> bool:
        return t is Path or any(has_path(a) for a in typing.get_args(t))

    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve: tyro will say so
        return {}
    out: dict[str, bool] = {}
    for f in dataclasses.fields(cls):
        t = hints.get(f.name)
        if dataclasses.is_dataclass(t):
            out.update(_path_options(t, f"{prefix}{f.name}."))
        elif has_path(t):
            out[f"--{prefix}{f.name}".replace("_", "-")] = typing.get_origin(t) is tuple or any(
                typing.get_origin(a) is tuple for a in typing.get_args(t))
    return out


def _refuse_empty_paths(cls, argv: list[str]) -> None:
    """tyro reads an empty path ("") as Path("."), the current folder: refuse it, from the raw argv."""
    options = _path_options(cls)
    for i, arg in enumerate(argv):
        key, eq, value = arg.partition("=")
        option = key.replace("_", "-")
        if option not in options:
            continue
        values = [value] if eq else argv[i + 1:i + 2]
        if not eq and options[option]:  # a tuple option: its values run to the next option
            values = []
            for v in argv[i + 1:]:
                if v.startswith("--"):
                    break
                values.append(v)
        if "" in values:
            name = option.rsplit(".", 1)[-1].lstrip("-")
            what = "a folder (. for the current one)" if name in _FOLDERS else "a path"
            raise VmavcError(f"{option} is empty: give {what}")


def _tyro(cls: type[T], argv: list[str]) -> T:
    """``cls`` parsed by tyro from ``argv``; its boxed error as one :class:`VmavcError` line."""
    _refuse_empty_paths(cls, argv)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(cls, args=argv)
    except SystemExit as e:
        if e.code in (0, None):
            raise
        raise VmavcError(_one_line(err.getvalue())) from None


def parse_config(cls: type[C] = RunConfig, args: list[str] | None = None) -> tuple[C, bool]:
    """(the resolved config of type ``cls``, whether ``--print-config`` was given). The env and
    preset are read first, so that their overlays are the defaults the other options change."""
    argv = list(sys.argv[1:] if args is None else args)
    show = "--print-config" in argv
    argv = [a for a in argv if a != "--print-config"]
    pre = argparse.ArgumentParser(add_help=False)
    default = cls()
    pre.add_argument("--env", default=default.env)
    pre.add_argument("--preset", default=default.preset)
    _refuse_empty_paths(cls, argv)
    known, _ = pre.parse_known_args(argv)
    base = resolve(known.env, known.preset, cls=cls)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            cfg = tyro.cli(cls, default=base, args=argv)
    except SystemExit as e:
        if e.code in (0, None):
            raise
        raise VmavcError(_one_line(err.getvalue())) from None
    # a budget given on the command line replaces the env's, whichever unit it is in
    units = {f"{section}.{unit}" for section, pair in BUDGET_UNITS.items() for unit, _ in pair}
    cfg = budgets_given(cfg, {u for u in units if _given(argv, f"--{u}")})
    validate(cfg)
    return cfg, show


def run_stage(main: Callable[[C], object], cls: type[C] = RunConfig, args: list[str] | None = None) -> None:
    """Parse ``cls`` from the command line and run ``main(cfg)``; ``--print-config`` prints the
    resolved config as JSON instead. A :class:`VmavcError`, or a full disk, ends the process with
    one line. The run folders' locks taken by ``main`` (:meth:`vmavc.run.Run.lock`) are released
    when it ends."""
    with _error_rule():
        cfg, show = parse_config(cls, args)
        if show:
            print(json.dumps(to_dict(cfg), indent=2))
            return
        main(cfg)


@contextlib.contextmanager
def _error_rule():
    """The command line's end: a :class:`VmavcError` or a full disk is one ``error:`` line and
    exit status 2, an interrupt says how to go on (130); the run locks taken inside are released."""
    held = held_locks()
    try:
        yield
    except VmavcError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted: what was complete is saved; rerun the same command to continue", file=sys.stderr)
        sys.exit(130)
    except Exception as e:
        if not is_no_space(e):
            raise
        _no_space_exit(e)
    finally:
        release_locks(keep=held)


def no_space_message(e: BaseException) -> str:
    """The one line of a full disk: the file being written, and what to do."""
    path = None
    while e is not None and path is None:
        if isinstance(e, OSError) and e.errno in NO_SPACE:
            path = e.filename
        e = e.__cause__ or e.__context__
    where = f" (writing {path})" if path else ""
    return f"no space left on device{where}: free space and rerun the same command; what was complete is kept"


def _no_space_exit(e: BaseException) -> None:
    print(f"error: {no_space_message(e)}", file=sys.stderr)
    if hdf5_left_broken():  # HDF5 crashes the process when it cleans up after a failed write
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(2)
    sys.exit(2)


def run_tool(main: Callable[[T], object], cls: type[T]) -> None:
    """A tool whose options are not a run config (``cls``, any dataclass): parsed with tyro,
    then the same error rule as :func:`run_stage`."""
    with _error_rule():
        main(_tyro(cls, sys.argv[1:]))
