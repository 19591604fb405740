"""The command line of every stage and tool: the resolved run config (:mod:`vmavc.config`)
parsed with tyro, ``--print-config``, and the error rule: bad input of any kind ends the
process with one ``error: ...`` line and exit status 2, before anything is written."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from typing import Callable, TypeVar

import tyro

from vmavc.config import RunConfig, resolve, to_dict, validate
from vmavc.errors import VmavcError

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
    # the data budget given on the command line replaces the env's, whichever unit it is in
    if _given(argv, "--data.steps") and not _given(argv, "--data.episodes"):
        cfg = _replace_data(cfg, episodes=None)
    elif _given(argv, "--data.episodes") and not _given(argv, "--data.steps"):
        cfg = _replace_data(cfg, steps=None)
    validate(cfg)
    return cfg, show


def _replace_data(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, **kw))


def run_stage(main: Callable[[C], object], cls: type[C] = RunConfig, args: list[str] | None = None) -> None:
    """Parse ``cls`` from the command line and run ``main(cfg)``; ``--print-config`` prints the
    resolved config as JSON instead. A :class:`VmavcError` ends the process with one line."""
    try:
        cfg, show = parse_config(cls, args)
        if show:
            print(json.dumps(to_dict(cfg), indent=2))
            return
        main(cfg)
    except VmavcError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted: what was complete is saved; rerun the same command to continue", file=sys.stderr)
        sys.exit(130)


def run_tool(main: Callable[[T], object], cls: type[T]) -> None:
    """A tool whose options are not a run config (``cls``, any dataclass): parsed with tyro,
    then the same error rule as :func:`run_stage`."""
    try:
        main(tyro.cli(cls))
    except VmavcError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
