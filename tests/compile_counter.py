"""Count XLA compilations in a block of code (for tests that programs are shared, not rebuilt).

JAX reports every backend compilation as the monitoring event
``/jax/core/compile/backend_compile_duration`` with the compiled function's name; tiny eager
kernels (``jit(multiply)`` ...) count too, so a block that compiles nothing at all is the test.
"""

from __future__ import annotations

import contextlib

import jax

EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def backend_compiles():
    """Yield a list that collects the names of the functions compiled inside the block."""
    names: list[str] = []

    def listener(event, secs, **kw):
        if event == EVENT:
            names.append(str(kw.get("fun_name", "?")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
