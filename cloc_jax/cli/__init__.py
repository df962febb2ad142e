"""The ``cloc-jax`` command line: ``cloc-jax reproduce`` and ``cloc-jax tune``.

Each subcommand lives in its own module with ``add_arguments(parser)`` and ``run(args)``;
only the one that runs is imported. The console script enters through the front door
:mod:`cloc_jax_cli`, which answers ``cloc-jax --help`` and ``--version`` without importing jax
(outside this package: importing ``cloc_jax`` imports jax); this module's :func:`main` is the
same command line for callers that already import ``cloc_jax`` (tests, ``python -m cloc_jax``).
The command line is an edge: it enables float64 for its own process (library code only
warns), parses arguments, and calls the library.
"""

from __future__ import annotations

import importlib
import sys

from cloc_jax_cli import SUBCOMMANDS, command_of, make_parser

__all__ = ["CACHE_ENV", "SUBCOMMANDS", "cache_dir", "enable_compilation_cache", "main"]


#: Environment variable naming the persistent compilation cache's folder; ``off`` disables it.
CACHE_ENV = "CLOC_JAX_CACHE_DIR"


def cache_dir() -> str | None:
    """The command line's persistent compilation cache folder: ``$CLOC_JAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/cloc_jax/jax`` (``~/.cache/cloc_jax/jax``); None when set to ``off``."""
    import os

    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none", "false") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "cloc_jax", "jax")


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for this process (the command line is an edge:
    library code never sets it). A second ``cloc-jax tune`` or ``reproduce`` of the same shapes
    then loads its programs instead of compiling them (minutes on a 2-core CPU). Returns the
    folder, or None when disabled or not writable (then nothing is cached, with no error)."""
    import os

    import jax

    path = cache_dir()
    if path is None or jax.config.jax_compilation_cache_dir:  # off, or the user already chose one
        return jax.config.jax_compilation_cache_dir or None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def main(argv=None) -> int:
    """Run ``cloc-jax`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, subparsers = make_parser()
    command = command_of(argv)
    if command is None:
        parser.parse_args(argv)  # help, version or a usage error: argparse prints and exits
        parser.error("a subcommand is required")  # pragma: no cover - parse_args exits first
    import jax

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    module = importlib.import_module(SUBCOMMANDS[command][0])
    module.add_arguments(subparsers[command])
    args = parser.parse_args(argv)
    return int(module.run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
