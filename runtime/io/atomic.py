"""Atomic file output: write to a temporary file in the same folder, then rename into place."""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


def umask_mode(mode: int = 0o666) -> int:
    """``mode`` less the process umask (mkstemp creates files 0600; outputs should not be)."""
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file in the same folder, fsync, rename.

    The folder is created if needed and the file gets the umask's mode; a reader sees the old file
    or the whole new one, never part of it. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(tmp, umask_mode())
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` as UTF-8 to ``path`` atomically (:func:`write_bytes`). Returns ``path``."""
    return write_bytes(path, text.encode("utf-8"))


def json_safe(obj):
    """Replace non-finite floats by None (JSON has no NaN), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: str | Path, obj) -> Path:
    """Write JSON atomically; non-finite numbers become null."""
    return write_text(path, json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")


def savefig(fig, path: str | Path) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return write_bytes(path, buf.getvalue())


@contextmanager
def staged_directory(out: str | Path, last: str = "result.json"):
    """Build an output folder in a staging folder beside it, then publish it.

    A new ``out`` appears by one rename (complete or absent).  An existing ``out`` (a rerun) first
    loses its ``last`` file, then receives the new files one rename each and ``last`` at the end:
    a folder with ``last`` in it is complete.  On an exception the staging folder is removed and
    ``out`` is left as it was.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(out)
    stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-{os.getpid()}-"))
    os.chmod(stage, umask_mode(0o777))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if not out.exists():
        os.replace(stage, out)
        return
    (out / last).unlink(missing_ok=True)
    names = sorted(p.name for p in stage.iterdir())
    for name in [n for n in names if n != last] + ([last] if last in names else []):
        src, dst = stage / name, out / name
        if dst.is_dir() and not dst.is_symlink():
            shutil.rmtree(dst)
        os.replace(src, dst)
    shutil.rmtree(stage, ignore_errors=True)


def _remove_orphans(out: Path) -> None:
    """Remove staging folders of ``out`` left by killed processes (their pid no longer runs)."""
    for p in out.parent.glob(f".{out.name}.partial-*"):
        try:
            pid = int(p.name.rsplit(".partial-", 1)[1].split("-", 1)[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except (ValueError, IndexError, PermissionError, OSError):
            continue
