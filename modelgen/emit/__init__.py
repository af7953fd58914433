"""Emission: C sources, templates and the manifest; writing and checking generated/."""
