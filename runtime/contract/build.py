"""Compiling generated C into shared libraries, cached by content hash.

The cache key is the sha256 of the sources, the compiler command line and ``cc --version``; the
library is ``lib<model>-<key12>.so`` in the per-user cache directory (``$EHAFDD_CACHE_DIR``, else
``$XDG_CACHE_HOME/ehafdd``, else ``~/.cache/ehafdd``).  It is compiled to a temporary file in
the same directory and renamed into place, so concurrent builders never expose a half-written
file, and a path is never rebuilt once loaded (``dlopen`` would hand back the stale image).  A
sidecar ``.sha256`` records the library's own hash so a corrupted entry is detected and rebuilt.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ehafdd.contract import cache_root

from ..errors import BuildError, CompilerNotFoundError

CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-fno-math-errno")


def cache_dir() -> Path:
    """The compiled-library cache: :func:`ehafdd.contract.cache_root` (``$EHAFDD_CACHE_DIR``,
    else ``$XDG_CACHE_HOME/ehafdd``, else ``~/.cache/ehafdd``), shared with generated variants."""
    return cache_root()


def find_compiler() -> str:
    """The C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    env = os.environ.get("CC")
    candidates = [env] if env else ["cc", "gcc", "clang"]
    for c in candidates:
        path = shutil.which(c)
        if path:
            return path
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {', '.join(candidates)} on PATH). The runtime compiles "
        "generated/ at first use: install one (Debian/Ubuntu: apt-get install gcc) or set CC to "
        "its path.")


@functools.lru_cache(maxsize=8)
def compiler_version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60)
    except OSError as exc:
        raise CompilerNotFoundError(f"C compiler {cc!r} cannot be run: {exc}. Set CC to a working "
                                    "compiler.") from exc
    return out.stdout + out.stderr


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def build_key(sources: list[Path], cmd: list[str], version: str) -> str:
    """The cache key of a build, as hex: sha256 of the sources, the compiler command and version.

    Parameters
    ----------
    sources : list of Path
        The C files, hashed by name and content in name order.
    cmd : list of str
        The compiler command line.
    version : str
        The compiler's ``--version`` output.
    """
    h = hashlib.sha256()
    for src in sorted(sources, key=lambda p: p.name):
        h.update(src.name.encode() + b"\0" + src.read_bytes() + b"\0")
    h.update("\0".join(cmd).encode() + b"\0" + version.encode())
    return h.hexdigest()


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def cached_library_ok(lib: Path) -> bool:
    """True when ``lib`` and its sidecar hash exist and agree (a corrupted entry is not ok)."""
    side = lib.with_name(lib.name + ".sha256")
    try:
        return side.read_text().strip() == _sha256_file(lib)
    except OSError:
        return False


def build_library(name: str, source_dir: Path, main_sources: list[str],
                  extra_flags: tuple[str, ...] = ()) -> Path:
    """Compile ``main_sources`` (relative to ``source_dir``) into a cached shared library.

    Every ``.c`` and ``.h`` file of ``source_dir`` enters the key (the main sources include
    others).  Returns the library path; raises :class:`BuildError` on failure.
    """
    cc = find_compiler()
    deps = sorted(p for p in source_dir.iterdir() if p.suffix in (".c", ".h"))
    cmd_tail = [*CFLAGS, *extra_flags, "-I", "<src>", *main_sources, "-lm"]
    key = build_key(deps, [Path(cc).name, *cmd_tail], compiler_version(cc))
    out_dir = cache_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"lib{name}-{key[:12]}.so"
    if cached_library_ok(lib):
        return lib
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=f".lib{name}-", suffix=".so.tmp")
    os.close(fd)
    cmd = [cc, *CFLAGS, *extra_flags, "-I", str(source_dir),
           *[str(source_dir / s) for s in main_sources], "-o", tmp, "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise BuildError(f"compiling {name} failed (exit {proc.returncode}).\n"
                             f"command: {' '.join(cmd)}\ncompiler output:\n{proc.stderr.strip()}")
        digest = _sha256_file(Path(tmp))
        os.replace(tmp, lib)
        _atomic_write_text(lib.with_name(lib.name + ".sha256"), digest + "\n")
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib
