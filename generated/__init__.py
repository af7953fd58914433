"""Generated C sources and manifests, one folder per model (written by ``ehafdd generate``).

This package holds data only: the runtime locates it with :mod:`importlib.resources`.
"""
