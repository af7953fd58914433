"""The campaign's append-only results file (``runs.jsonl``) and the lock on its folder.

One JSON line per run, written whole with one ``os.write`` and ``fsync``'ed, so a killed campaign
resumes where it stopped: a torn last line is ignored (and cut off before the next append).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import ScenarioError


def _err(msg: str) -> ScenarioError:
    return ScenarioError(msg)


def read_results(path: Path, truncate: bool = False) -> dict[int, dict]:
    """Completed runs by index.  A torn last line (a write cut short by a kill) is ignored and,
    with ``truncate``, cut off so the next append starts on a fresh line."""
    if not path.is_file():
        return {}
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if truncate and end < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(end)
            fh.flush()
            os.fsync(fh.fileno())
    done: dict[int, dict] = {}
    for line in data[:end].splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue                           # never written whole: the run is redone
        if isinstance(rec, dict) and isinstance(rec.get("run"), int):
            done.setdefault(rec["run"], rec)
    return done


class Appender:
    """Append whole lines to the results file: one ``os.write`` per batch, then ``fsync``."""

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def write(self, lines: list[bytes]) -> None:
        """Append ``lines`` (each newline-terminated) in one write, then fsync."""
        buf = memoryview(b"".join(lines))
        while buf:
            n = os.write(self.fd, buf)
            buf = buf[n:]
        os.fsync(self.fd)

    def close(self) -> None:
        """Close the results file."""
        os.close(self.fd)


class FolderLock:
    """An exclusive lock on the output folder (two campaigns must not append to one file)."""

    def __init__(self, path: Path):
        self.fh = open(path, "a+")
        try:
            import fcntl
        except ImportError:                    # pragma: no cover (no fcntl: no lock)
            return
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise ScenarioError(f"{path.parent}: another campaign is writing to this folder; wait for it "
                       "or use another folder", field="out") from None

    def close(self) -> None:
        """Release the lock (close its file)."""
        self.fh.close()
