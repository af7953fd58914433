"""Locating generated/, reading and verifying manifests, and loading compiled libraries (ctypes).

This is the runtime's side of the contract with modelgen: it reads ``generated/<model>/`` as
data (C sources plus ``manifest.json``) and never imports modelgen.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
from importlib import resources
from pathlib import Path

from .build import build_library
from .manifest import Manifest
from ehafdd.contract import FORMAT_VERSION
from ..errors import ManifestError, StaleGeneratedError, UnknownModelError

REGENERATE = "run `ehafdd generate` (from a source checkout) or reinstall ehafdd"


def generated_dir() -> Path:
    """``$EHAFDD_GENERATED_DIR`` if set, else the installed ``generated`` package."""
    env = os.environ.get("EHAFDD_GENERATED_DIR")
    if env:
        return Path(env)
    return Path(str(resources.files("generated")))


def available_models(kind: str | None = None) -> list[str]:
    """The generated models (``kind``: only those whose manifest says ``estimator_bank`` or
    ``truth``)."""
    root = generated_dir()
    out = []
    for p in sorted(root.glob("*/manifest.json")):
        if kind is not None:
            try:
                if json.loads(p.read_text()).get("kind") != kind:
                    continue
            except (OSError, ValueError):
                continue
        out.append(p.parent.name)
    return out


def model_folder(model: str | Path) -> Path:
    """The folder of a generated model: ``generated/<model>``, or ``model`` itself when it is a
    path to a folder (a variant generated elsewhere, e.g. a calibrated one in the cache; its last
    component is the model's name, as in ``generated/``)."""
    text = str(model)
    if isinstance(model, Path) or os.sep in text or (os.altsep and os.altsep in text):
        return Path(model)
    return generated_dir() / text


def truth_ref(model: str | Path, manifest: Manifest | None = None) -> str | Path:
    """Where the truth model of the bank ``model`` is: beside a bank folder generated outside
    ``generated/`` (a model file's cache folder holds its truth next to it), else by name.

    Parameters
    ----------
    model : str or Path
        A generated model's name or folder.
    manifest : Manifest, optional
        Its manifest (read when not given).

    Returns
    -------
    str or Path
        The truth's folder, or its name in ``generated/``.

    Raises
    ------
    UnknownModelError
        The bank names no truth model.
    """
    manifest = manifest or load_manifest(model, verify=False)
    name = manifest.get("truth")
    if not name:
        raise UnknownModelError(f"model {manifest.get('model', model)!r} names no truth model; "
                                "a fault study needs one (declare truth= in its spec)")
    folder = model_folder(model)
    beside = folder.parent / name
    if folder.parent != generated_dir() and (beside / "manifest.json").is_file():
        return beside
    return name


def load_manifest(model: str | Path, verify: bool = True) -> Manifest:
    """Read ``<model folder>/manifest.json`` as a :class:`Manifest`; with ``verify``, check every
    file's sha256.

    A manifest is read once per process: the same instance comes back while neither it nor (with
    ``verify``) the files it lists change on disk (their size and modification time).
    """
    folder = model_folder(model)
    path = folder / "manifest.json"
    if not path.is_file():
        have = ", ".join(available_models("estimator_bank")) or "none"
        raise UnknownModelError(f"{model!r}: no {path}; generated banks available: {have}. "
                                 "For a model file of your own pass its path (PATH.py): it "
                                 "is generated into the cache on first use.", field="model")
    manifest = _read_manifest(str(path.resolve()), _stamp(path))
    if verify:
        stamps = tuple((name, _stamp(folder / name)) for name in manifest.get("files", {}))
        _verify(manifest, str(folder.resolve()), stamps,
                f"generated/{model}" if folder == generated_dir() / str(model) else str(folder))
    return manifest


def _stamp(path: Path):
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


@functools.lru_cache(maxsize=256)
def _read_manifest(path: str, stamp) -> Manifest:
    try:
        manifest = Manifest.read(path)
    except (OSError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: cannot be read as JSON ({exc}); {REGENERATE}") from exc
    if manifest.get("format_version") != FORMAT_VERSION:
        raise StaleGeneratedError(f"{path}: format_version {manifest.get('format_version')!r}, "
                                  f"this runtime reads {FORMAT_VERSION}; {REGENERATE}")
    return manifest


@functools.lru_cache(maxsize=256)
def _verify(manifest: Manifest, folder: str, stamps, where: str) -> None:
    """Check the sha256 of every file the manifest lists (once per set of file stamps: an
    error is not cached, so a fixed file is checked again)."""
    for name, digest in manifest.get("files", {}).items():
        f = Path(folder) / name
        if not f.is_file():
            raise StaleGeneratedError(f"{where}/{name} is missing; {REGENERATE}")
        if hashlib.sha256(f.read_bytes()).hexdigest() != digest:
            raise StaleGeneratedError(
                f"{where}/{name} does not match its manifest (edited or corrupted); "
                f"{REGENERATE}")


def c_ptr(a):
    """A ``void*`` for a C-contiguous numpy array (or NULL for None), without copying."""
    if a is None:
        return None
    if not a.flags.c_contiguous:
        raise ValueError("internal: array passed to C must be C-contiguous")
    return a.ctypes.data


@functools.lru_cache(maxsize=None)
def _load_cdll(path: str) -> ctypes.CDLL:
    return ctypes.CDLL(path)


def library_path(model: str | Path, manifest: Manifest | None = None) -> Path:
    """Build (or find in the cache) the shared library of ``model``; return its path."""
    manifest = manifest or load_manifest(model)
    folder = model_folder(model)
    return build_library(folder.name, folder, manifest["library"]["sources"])


def load_library(model: str | Path, path: str | Path | None = None) -> tuple[ctypes.CDLL, Manifest, Path]:
    """Load ``model``'s library (built if needed) and return ``(cdll, manifest, path)``.

    Workers in other processes pass the ``path`` they were given (ctypes handles do not pickle).
    """
    manifest = load_manifest(model)
    lib_path = Path(path) if path else library_path(model, manifest)
    return _load_cdll(str(lib_path)), manifest, lib_path


_CTYPES = {"int": ctypes.c_int, "double": ctypes.c_double, "float": ctypes.c_float}


def bind(cdll: ctypes.CDLL, signature: dict):
    """Bind a C function from its manifest signature (pointers as ``void*``)."""
    fn = getattr(cdll, signature["symbol"])
    fn.restype = _CTYPES[signature["returns"]]
    fn.argtypes = [ctypes.c_void_p if t.endswith("*") else _CTYPES[t] for _, t in signature["args"]]
    return fn
