"""Writing generated/ and checking it for staleness (the only disk I/O of modelgen)."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .codegen import emit
from ..spec import ModelSpec

PACKAGE_DATA = ("__init__.py",)


def default_generated_dir() -> Path:
    """``generated/`` beside the modelgen package (the source tree, or site-packages)."""
    env = os.environ.get("EHAFDD_GENERATED_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "generated"


def file_mode() -> int:
    """0666 less the process umask (``mkstemp`` creates files 0600; outputs should not be)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file beside it, then ``os.replace``),
    with the umask's permissions: modelgen's one writer of reports and generated files."""
    import tempfile
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(tmp, file_mode())
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def emit_all(specs: list[ModelSpec]) -> dict[str, str]:
    """Every file of every spec in ``specs`` (:func:`emit`), path -> text, in sorted order."""
    files: dict[str, str] = {}
    for spec in specs:
        files.update(emit(spec))
    return dict(sorted(files.items()))


def write(files: dict[str, str], out_dir: Path) -> list[Path]:
    """Write files atomically (temporary file + rename); return the paths written."""
    written = []
    for rel, text in sorted(files.items()):
        path = out_dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists() and path.read_bytes() == text.encode("utf-8"):
            continue
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.chmod(tmp, file_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode("utf-8"))
        os.replace(tmp, path)
        written.append(path)
    return written


@dataclass(frozen=True)
class CheckResult:
    """What ``generate --check`` found: files missing from, differing in (stale) or extra in the
    folder."""

    missing: tuple[str, ...]
    stale: tuple[str, ...]
    extra: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Whether the folder is current (nothing missing, stale or extra)."""
        return not (self.missing or self.stale or self.extra)


def check(files: dict[str, str], out_dir: Path, models: list[str]) -> CheckResult:
    """Compare emitted files with what is on disk, byte for byte, for the given model folders."""
    missing, stale = [], []
    for rel, text in sorted(files.items()):
        path = out_dir / rel
        if not path.is_file():
            missing.append(rel)
        elif path.read_bytes() != text.encode("utf-8"):
            stale.append(rel)
    extra = []
    for model in sorted(models):
        folder = out_dir / model
        if folder.is_dir():
            for p in sorted(folder.rglob("*")):
                rel = p.relative_to(out_dir).as_posix()
                if p.is_file() and rel not in files and "__pycache__" not in rel:
                    extra.append(rel)
    if out_dir.is_dir():
        known = set(models)
        for p in sorted(out_dir.iterdir()):
            if p.is_dir() and p.name not in known and p.name != "__pycache__":
                extra.append(p.name + "/")
    return CheckResult(tuple(missing), tuple(stale), tuple(extra))
