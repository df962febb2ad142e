"""Input checks shared by the public functions.

Every check names the parameter and the allowed range. Checks run only on concrete
values: under ``jit``/``grad`` tracing the values are unknown, and the caller is
responsible (the public entry points validate before they trace).
"""

from __future__ import annotations

import warnings

import jax
import numpy as np

__all__ = [
    "is_concrete",
    "as_float_array",
    "check_finite",
    "check_positive",
    "check_range",
    "check_int",
    "check_scalar",
    "check_type",
    "require_x64",
]


def is_concrete(x) -> bool:
    """True when every leaf of ``x`` is a concrete value (not a JAX tracer)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def outside_traces() -> bool:
    """True when no JAX transformation (``jit``, ``grad``, ``vmap``) is tracing the caller: values
    computed here are concrete, and an entry point may dispatch to its own compiled program."""
    try:
        from jax._src.core import trace_state_clean
    except ImportError:  # pragma: no cover - a JAX without it: probe for a tracer
        return not isinstance(jax.numpy.zeros(()), jax.core.Tracer)
    return bool(trace_state_clean())


def require_x64(where: str) -> None:
    """Warn (once per call site) when float64 is off: results would be float32."""
    if not jax.config.jax_enable_x64:
        warnings.warn(
            f"{where}: jax_enable_x64 is off, so JAX computes in float32 and reset-control "
            "results lose accuracy (HOSIDFs to ~1e-3). Enable it at the start of your program: "
            "jax.config.update('jax_enable_x64', True).",
            RuntimeWarning,
            stacklevel=3,
        )


def _numeric(name: str, x) -> np.ndarray:
    """``np.asarray(x)``, or a TypeError naming ``name`` when ``x`` is not numbers (a string, None, an object)."""
    try:
        arr = np.asarray(x)
    except Exception:  # ragged sequences, objects numpy cannot convert
        raise TypeError(f"{name} must be a number or an array of numbers, got {type(x).__name__} {x!r:.80}") from None
    if arr.dtype.kind not in "biufc":
        raise TypeError(f"{name} must be a number or an array of numbers, got {type(x).__name__} {x!r:.80}")
    return arr


def as_float_array(name: str, x, *, allow_complex: bool = False):
    """Convert ``x`` to a float64 (or complex128) jax array, warning on float32 input.

    With float64 off every array is float32 (the library's own included), so the warning then is
    the one of :func:`require_x64`, not a false "given as float32"."""
    if is_concrete(x):
        arr = _numeric(name, x)
        low = arr.dtype in (np.float32, np.complex64, np.float16)
        if low and jax.config.jax_enable_x64:
            warnings.warn(
                f"{name} was given as {arr.dtype}; it is converted to float64. Pass float64 "
                "to silence this warning.",
                RuntimeWarning,
                stacklevel=3,
            )
        if np.iscomplexobj(arr) and not allow_complex:
            raise TypeError(f"{name} must be real, got a complex array")
        if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
        dtype = np.complex128 if np.iscomplexobj(arr) else np.float64
        # canonical: float32 when float64 is off, without JAX's truncation warning on every call
        return jax.numpy.asarray(arr, dtype=jax.dtypes.canonicalize_dtype(dtype))
    dtype = jax.numpy.result_type(x)
    if jax.numpy.issubdtype(dtype, jax.numpy.complexfloating):
        return jax.numpy.asarray(x, dtype=jax.numpy.complex128)
    return jax.numpy.asarray(x, dtype=jax.numpy.float64)


def check_finite(name: str, x) -> None:
    """``x`` is numeric and finite elementwise (a TypeError for strings, None and other objects)."""
    if is_concrete(x):
        arr = _numeric(name, x)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (no NaN or inf), got {arr!r}")


def check_positive(name: str, x, *, unit: str = "") -> None:
    """``x > 0`` elementwise (and finite, real)."""
    check_finite(name, x)
    if is_concrete(x):
        arr = np.asarray(x)
        if np.iscomplexobj(arr):
            raise TypeError(f"{name} must be real, got {arr!r:.80}")
        if np.any(arr <= 0):
            u = f" {unit}" if unit else ""
            raise ValueError(f"{name} must be > 0{u}, got {arr.min()!r}")


def check_range(name: str, x, lo: float, hi: float, *, lo_open=False, hi_open=False) -> None:
    """``lo <= x <= hi`` elementwise, with open ends where asked (real)."""
    check_finite(name, x)
    if is_concrete(x):
        arr = np.asarray(x)
        if np.iscomplexobj(arr):
            raise TypeError(f"{name} must be real, got {arr!r:.80}")
        bad_lo = arr <= lo if lo_open else arr < lo
        bad_hi = arr >= hi if hi_open else arr > hi
        if np.any(bad_lo | bad_hi):
            lb = "(" if lo_open else "["
            hb = ")" if hi_open else "]"
            worst = arr[bad_lo | bad_hi].ravel()[0]
            raise ValueError(f"{name} must lie in {lb}{lo}, {hi}{hb}, got {worst!r}")


def check_int(name: str, x, *, minimum: int) -> int:
    """A static integer ``>= minimum`` (shape-deciding values are static)."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be a Python int (it decides array shapes), got {x!r}")
    if x < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {x}")
    return int(x)


def check_scalar(name: str, x) -> None:
    """``x`` is a scalar (0-d) number; shapes are static, so this also holds for tracers."""
    if is_concrete(x):
        _numeric(name, x)
    if np.ndim(x) != 0:
        raise ValueError(f"{name} must be a scalar, got shape {np.shape(x)}")


def check_type(name: str, x, cls, hint: str = "") -> None:
    """``isinstance(x, cls)``, else a TypeError naming ``name``, the expected type and ``hint``."""
    if not isinstance(x, cls):
        want = " or ".join(c.__name__ for c in (cls if isinstance(cls, tuple) else (cls,)))
        raise TypeError(f"{name} must be a cloc_jax {want}{' (' + hint + ')' if hint else ''}, "
                        f"got {type(x).__name__}")


def check_samples(t_name: str, t, e_name: str, e) -> None:
    """``t`` and ``e`` are 1-D of one length (shapes are static: also for tracers)."""
    if np.ndim(t) != 1 or np.shape(e) != np.shape(t):
        raise ValueError(f"{t_name} and {e_name} must be 1-D of the same length, got shapes {np.shape(t)} and "
                         f"{np.shape(e)}")
