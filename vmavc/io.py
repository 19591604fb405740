"""Files that are complete or absent: the one way this package writes its outputs.

Every output is written to a temporary name in the target's folder (``.<name>.tmp<pid><suffix>``),
flushed and fsynced, renamed over the target, and the folder is fsynced after the rename; a
failure removes the temporary file and leaves the old target as it was. A writer killed
with SIGKILL leaves its temporary file behind: :func:`clean_stale_temps` (called by every
stage before it writes) removes those whose process is gone.

:func:`require_writable` checks a folder before long work starts, so that no run ends by
losing its work at the save. :func:`fault_point` is a test hook (fault injection): with
``VMAVC_KILL_AT=<tag>:<n>`` in the environment the process SIGKILLs itself at the n-th
checkpoint of that tag, so tests can kill a training at a known point and resume it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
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


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(out) as tmp: write(tmp)``: on success ``tmp`` is fsynced and renamed
    over ``out`` (then the folder is fsynced); on any error it is removed and ``out`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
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


_fault_counts: dict[str, int] = {}


def fault_point(tag: str) -> None:
    """Test hook: ``VMAVC_KILL_AT=<tag>:<n>`` SIGKILLs this process the n-th time ``tag`` is reached."""
    spec = os.environ.get("VMAVC_KILL_AT")
    if not spec:
        return
    want, _, n = spec.rpartition(":")
    if want != tag:
        return
    _fault_counts[tag] = _fault_counts.get(tag, 0) + 1
    if _fault_counts[tag] >= int(n):
        os.kill(os.getpid(), signal.SIGKILL)
