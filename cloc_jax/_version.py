"""The package version, read once from the installed distribution's metadata.

``pyproject.toml`` is the one place the version is written; ``cloc_jax.__version__`` and the
reproduce report both read it from here.
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("cloc-jax")
except metadata.PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "0+unknown"
