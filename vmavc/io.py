"""Files that are complete or absent: the one way this package writes its outputs.

Every output is written to a temporary name in the target's folder (``.<name>.tmp<pid><suffix>``),
flushed and fsynced, renamed over the target, and the folder is fsynced after the rename; a
failure removes the temporary file and leaves the old target as it was. A writer killed
with SIGKILL leaves its temporary file behind: :func:`clean_stale_temps` (called by every
stage before it writes) removes those whose process is gone.

:func:`require_writable` checks a folder before long work starts, so that no run ends by
losing its work at the save. :func:`fault_point` is a test hook (fault injection): with
``VMAVC_KILL_AT=<tag>:<n>`` in the environment the process SIGKILLs itself at the n-th
checkpoint of that tag, so tests can kill a training at a known point and resume it;
:func:`no_space_point` is its twin for a full disk (``VMAVC_NOSPACE_AT=<tag>:<n>``: the n-th
write of that tag fails with ENOSPC, as a full disk would).

A full disk (ENOSPC, or EDQUOT: a quota) is one error wherever it strikes: a write through
:func:`atomic_path` that runs out of space raises :func:`no_space_error` (an ``OSError``
naming the target), whatever the writer raised (torch's zip writer and HDF5 wrap it in a
``RuntimeError``); HDF5 cannot recover from it (the objects it left open crash the process
when freed), so the command line ends such a process with ``os._exit``
(:func:`hdf5_left_broken`), and :func:`require_space` checks before an HDF5 append.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import signal
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from vmavc.errors import VmavcError

_TMP = re.compile(r"^\..+\.tmp(\d+)(\.[A-Za-z0-9]+)?$")


def temp_path(path: str | Path) -> Path:
    """The temporary name of ``path`` for this process (same folder, same suffix)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix}")


def fsync_dir(folder: str | Path) -> None:
    """Make a rename inside ``folder`` durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


NO_SPACE = (errno.ENOSPC, errno.EDQUOT)
"""the errnos of a full disk (a full file system, an exhausted quota)"""
_HDF5_NO_SPACE = re.compile(r"errno = (\d+)")


def is_no_space(e: BaseException | None) -> bool:
    """Whether ``e``, or an exception it was raised from or during, is a full disk: an
    ``OSError`` with ENOSPC/EDQUOT, or HDF5's ``file write failed ... errno = 28`` (h5py raises it
    as a ``RuntimeError``)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in NO_SPACE:
            return True
        if not isinstance(e, OSError) and any(int(n) in NO_SPACE for n in _HDF5_NO_SPACE.findall(str(e))):
            return True
        e = e.__cause__ or e.__context__
    return False


def no_space_error(path: str | Path, code: int = errno.ENOSPC) -> OSError:
    """The error of a write of ``path`` that ran out of space (``filename`` is ``path``)."""
    return OSError(code, os.strerror(code), str(path))


def _no_space_code(e: BaseException | None) -> int:
    while e is not None:
        if isinstance(e, OSError) and e.errno in NO_SPACE:
            return e.errno
        e = e.__cause__ or e.__context__
    return errno.ENOSPC


def require_space(folder: str | Path, nbytes: int, *, writing: str | Path | None = None,
                  margin: int = 1 << 20) -> None:
    """Raise :func:`no_space_error` (naming ``writing``, default ``folder``) unless the file system
    of ``folder`` has ``nbytes`` plus ``margin`` bytes free: checked before a write that would
    otherwise fail half way (HDF5 must never be asked to write into a full disk)."""
    folder = Path(folder)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError:  # no answer: let the write itself find out
        return
    if free < int(nbytes) + margin:
        raise no_space_error(writing or folder)


_HDF5_LEFT: list[BaseException] = []
"""the failures of HDF5 writes that ran out of space, kept with the objects they left open"""


def _keep_hdf5_failure(e: BaseException) -> None:
    """Keep what an HDF5 write that ran out of space left open. h5py cannot close a file whose
    data it could not flush, and HDF5's state for that file is then broken: freeing the dataset
    objects the traceback holds, or the library's own cleanup at exit, crashes the process
    (SIGSEGV). So the objects are kept alive (the exception and its frames), and the command
    line ends the process without that cleanup (:func:`hdf5_left_broken`, ``os._exit``)."""
    if "h5py" in sys.modules:
        _HDF5_LEFT.append(e)


def hdf5_left_broken() -> bool:
    """Whether an HDF5 write ran out of space in this process: it must end by ``os._exit``."""
    return bool(_HDF5_LEFT)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(out) as tmp: write(tmp)``: on success ``tmp`` is fsynced and renamed
    over ``out`` (then the folder is fsynced); on any error it is removed and ``out`` is untouched.
    A write that ran out of space raises :func:`no_space_error` naming ``out``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException as e:
        full = is_no_space(e)
        if full and not (isinstance(e, OSError) and e.errno in NO_SPACE):  # HDF5's or torch's wrapped ENOSPC
            _keep_hdf5_failure(e)
        tmp.unlink(missing_ok=True)
        if full and not (isinstance(e, OSError) and e.errno in NO_SPACE and e.filename == str(path)):
            raise no_space_error(path, _no_space_code(e)) from e
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=indent) + "\n")


def atomic_copy(src: str | Path, dst: str | Path) -> Path:
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
    return Path(dst)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(folder: str | Path) -> list[Path]:
    """Remove the temporary files in ``folder`` left by writers that died; returns them."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        m = _TMP.match(p.name)
        if m and p.is_file() and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def require_writable(folder: str | Path, option: str = "--root") -> Path:
    """Create ``folder`` if needed and prove that a file can be written there (a probe file,
    removed again); a clear error otherwise. Root ignores permission bits, so only a real
    write is proof."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-probe.tmp{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        if e.errno in NO_SPACE:
            raise no_space_error(folder, e.errno) from e
        raise VmavcError(f"cannot write to {folder} ({e.strerror or e}): choose another {option} or fix its permissions") from e
    clean_stale_temps(folder)
    return folder


def write_gif(path: str | Path, frames, fps: float) -> Path:
    """An animated GIF of ``frames`` (N, H, W, 3) uint8 at ``fps``, written atomically. One
    256-colour palette serves the whole animation (fitted on every k-th frame, 16 of them) and
    each frame is mapped onto it without dithering: about 15x faster than a palette fitted to
    each frame (PIL's default when given RGB frames), which cost a quarter of an evaluation's time."""
    import numpy as np
    from PIL import Image

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or not len(frames):
        raise ValueError(f"write_gif takes uint8 frames (N >= 1, H, W, 3), got {frames.dtype} {frames.shape}")
    sample = np.concatenate(list(frames[:: max(1, len(frames) // 16)]), axis=0)
    palette = Image.fromarray(sample).quantize(256, method=Image.Quantize.FASTOCTREE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=1000 / fps, loop=0)
    return Path(path)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


_hook_counts: dict[tuple[str, str], int] = {}


def _hook_fires(variable: str, tag: str) -> bool:
    """A test hook ``<variable>=<tag>:<n>``: whether ``tag`` is now reached for the n-th time or later."""
    spec = os.environ.get(variable)
    if not spec:
        return False
    want, _, n = spec.rpartition(":")
    if want != tag:
        return False
    _hook_counts[variable, tag] = _hook_counts.get((variable, tag), 0) + 1
    return _hook_counts[variable, tag] >= int(n)


def fault_point(tag: str) -> None:
    """Test hook: ``VMAVC_KILL_AT=<tag>:<n>`` SIGKILLs this process the n-th time ``tag`` is reached."""
    if _hook_fires("VMAVC_KILL_AT", tag):
        os.kill(os.getpid(), signal.SIGKILL)


def no_space_point(tag: str, path: str | Path) -> None:
    """Test hook: ``VMAVC_NOSPACE_AT=<tag>:<n>`` fails the n-th write of ``tag`` (and every later
    one) with ENOSPC for ``path``, as a full disk would."""
    if _hook_fires("VMAVC_NOSPACE_AT", tag):
        raise no_space_error(path)
