"""Linear time-invariant SISO blocks in state space, and their frequency responses.

An :class:`LTI` is a pytree ``(A, B, C, D, delay)`` for ``y = C x + D u(t - delay)``,
``x' = A x + B u(t - delay)``. Constructors mirror the blocks of the paper's loops
(first-order sections, products of corner frequencies, integrators, gains) and accept
python-control objects. Frequencies are in rad/s.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import solve as _solve
from ._pytree import pytree_dataclass
from ._validate import as_float_array, check_finite, check_positive, is_concrete

__all__ = [
    "LTI",
    "ss",
    "tf",
    "zpk",
    "gain",
    "integrator",
    "pi_block",
    "first_order",
    "corners",
    "series",
    "as_lti",
    "frequency_response",
]


@pytree_dataclass
class LTI:
    """SISO state space ``(A, B, C, D)`` with an optional input delay in seconds.

    ``y = C x + D u(t - delay)``, ``x' = A x + B u(t - delay)``. ``g1 * g2`` is the product of
    the transfer functions (the series connection; the realisation passes the signal through
    ``g2`` first, then ``g1``). Build it with :func:`ss`, :func:`tf`, :func:`zpk` and friends,
    which check their input; the constructor itself does not.

    Attributes
    ----------
    A : jax.Array
        ``(n, n)``; ``n = 0`` is a pure gain.
    B : jax.Array
        ``(n, 1)``.
    C : jax.Array
        ``(1, n)``.
    D : jax.Array
        ``(1, 1)``.
    delay : jax.Array
        Input delay in seconds, >= 0 (scalar).
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    D: jax.Array
    delay: jax.Array = 0.0

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def __call__(self, s):
        """Transfer function value at complex ``s`` (any shape)."""
        return _evaluate(self, jnp.asarray(s, dtype=jnp.complex128))

    def frequency_response(self, omega):
        """``G(j omega)`` for ``omega`` in rad/s (any shape)."""
        return frequency_response(self, omega)

    def __mul__(self, other):
        return series(as_lti(other), self)

    def __rmul__(self, other):
        return series(self, as_lti(other))

    def __repr__(self) -> str:
        return f"LTI(n_states={self.n_states}, delay={self.delay})"


def ss(A, B, C, D=0.0, delay=0.0) -> LTI:
    """State-space block; checks shapes and finiteness.

    Parameters
    ----------
    A : array_like
        ``(n, n)``, square, finite.
    B : array_like
        ``n`` entries (any shape with ``n`` elements).
    C : array_like
        ``n`` entries.
    D : float
        Feedthrough.
    delay : float
        Input delay in seconds, >= 0.

    Returns
    -------
    LTI

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> g = cloc_jax.ss([[-2.0]], [1.0], [3.0], 0.5)
    >>> complex(g.frequency_response(0.0))
    (2+0j)
    """
    A = as_float_array("A", A)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square 2-D matrix, got shape {A.shape}")
    n = A.shape[0]
    B = _reshaped("B", B, (n, 1)) if n else jnp.asarray(np.zeros((0, 1)), jnp.float64)
    C = _reshaped("C", C, (1, n)) if n else jnp.asarray(np.zeros((1, 0)), jnp.float64)
    D = _reshaped("D", D, (1, 1))
    for name, m in (("A", A), ("B", B), ("C", C), ("D", D)):
        check_finite(name, m)
    delay = as_float_array("delay", delay)
    check_finite("delay", delay)
    if is_concrete(delay) and float(delay) < 0:
        raise ValueError(f"delay must be >= 0 seconds, got {float(delay)}")
    return LTI(A, B, C, D, delay)


def _reshaped(name: str, x, shape):
    """``as_float_array(name, x)`` reshaped; in numpy when concrete (an eager jnp reshape compiles a
    kernel per shape on a first call)."""
    x = as_float_array(name, x)
    if is_concrete(x):
        return jnp.asarray(np.reshape(np.asarray(x), shape), x.dtype)
    return x.reshape(shape)


def _check_shapes(sys: LTI) -> None:
    n = sys.A.shape[0]
    if sys.A.shape != (n, n) or sys.B.shape != (n, 1) or sys.C.shape != (1, n) or sys.D.shape != (1, 1):
        raise ValueError(
            "mismatched state-space shapes: A "
            f"{sys.A.shape}, B {sys.B.shape}, C {sys.C.shape}, D {sys.D.shape}; "
            "expected (n,n), (n,1), (1,n), (1,1)"
        )


def gain(k) -> LTI:
    """A static gain ``k``.

    Parameters
    ----------
    k : float
        The gain (finite).

    Returns
    -------
    LTI
        A block with no states and ``D = k``.
    """
    check_finite("k", k)
    return ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), k)


def integrator(k=1.0) -> LTI:
    """``k / s``.

    Parameters
    ----------
    k : float
        Gain.

    Returns
    -------
    LTI
    """
    return ss(np.zeros((1, 1)), np.ones((1, 1)), _reshaped("k", k, (1, 1)), 0.0)


def pi_block(omega_i) -> LTI:
    """``1 + omega_i / s``, the integrator block ``(1 + omega_i/s)`` of the paper's Fig. 3a (kp apart).

    Parameters
    ----------
    omega_i : float
        Corner in rad/s, > 0.

    Returns
    -------
    LTI
    """
    check_positive("omega_i", omega_i, unit="rad/s")
    return ss(np.zeros((1, 1)), _reshaped("omega_i", omega_i, (1, 1)), np.ones((1, 1)), 1.0)


def first_order(omega_z=None, omega_p=None) -> LTI:
    """``(1 + s/omega_z) / (1 + s/omega_p)``; ``omega_z=None`` gives the lag ``1/(1 + s/omega_p)``.

    Realisation: ``(1 + s/z)/(1 + s/p) = p/z + (1 - p/z) p/(s + p)``, so the state is the
    unit-DC-gain low-pass output (well scaled for poles up to 1e9 rad/s).

    Parameters
    ----------
    omega_z : float or None
        Zero in rad/s, > 0; ``None``: no zero.
    omega_p : float
        Pole in rad/s, > 0 (required).

    Returns
    -------
    LTI
    """
    if omega_p is None:
        raise ValueError("omega_p must be given (> 0 rad/s): a lone zero is not proper")
    check_positive("omega_p", omega_p, unit="rad/s")
    if omega_z is not None:
        check_positive("omega_z", omega_z, unit="rad/s")
    p = as_float_array("omega_p", omega_p)
    z = None if omega_z is None else as_float_array("omega_z", omega_z)
    # concrete corners: numpy arithmetic (the same IEEE operations; eager jnp would compile a
    # kernel per operation on a first call)
    xp = np if is_concrete((p, z)) else jnp
    p = xp.asarray(p)
    if z is None:
        c, d = xp.ones(()), xp.zeros(())
    else:
        z = xp.asarray(z)
        c, d = 1.0 - p / z, p / z
    A, B, C, D = (jnp.asarray(xp.reshape(m, (1, 1)), jnp.float64) for m in (-p, p, c, d))
    return LTI(A, B, C, D, jnp.asarray(xp.zeros(()), jnp.float64))


def corners(zeros: Sequence = (), poles: Sequence = (), k=1.0) -> LTI:
    """``k * prod(1 + s/omega_z) / prod(1 + s/omega_p)``, real positive corners in rad/s.

    Realised as a series of first-order sections (lower-triangular A), which keeps the
    frequency response accurate when corners span many decades.

    Parameters
    ----------
    zeros : sequence of float
        Zeros in rad/s, > 0; at most as many as poles.
    poles : sequence of float
        Poles in rad/s, > 0.
    k : float
        DC gain.

    Returns
    -------
    LTI
    """
    zeros = list(zeros)
    poles = list(poles)
    if len(zeros) > len(poles):
        raise ValueError(
            f"corners: {len(zeros)} zeros and {len(poles)} poles is not proper; "
            "the number of zeros must be <= the number of poles"
        )
    blocks = [gain(k)]
    for i, p in enumerate(poles):
        z = zeros[i] if i < len(zeros) else None
        blocks.append(first_order(z, p))
    return series(*blocks)


def series(*blocks) -> LTI:
    """Series connection: the signal passes the blocks in the order given.

    Delays add. ``series(g1, g2)`` has transfer ``g2(s) g1(s)``.

    Parameters
    ----------
    *blocks : LTI or anything :func:`as_lti` accepts
        The blocks, first to last; none gives the unit gain.

    Returns
    -------
    LTI

    Raises
    ------
    ValueError
        When the connection overflows float64 (e.g. a very long corner filter).
    """
    if not blocks:
        return gain(1.0)
    blocks = [as_lti(b) for b in blocks]
    if all(is_concrete(b) for b in blocks):
        # Same arithmetic in numpy (bit-identical: only placements and scalar products), then
        # one conversion: op-by-op jnp assembly compiles a kernel per new shape (seconds for
        # the 9-section shaping filter).
        out = tuple(np.asarray(m) for m in (blocks[0].A, blocks[0].B, blocks[0].C, blocks[0].D, blocks[0].delay))
        with np.errstate(over="ignore", invalid="ignore"):
            for blk in blocks[1:]:
                out = _series2(np, out, tuple(np.asarray(m) for m in (blk.A, blk.B, blk.C, blk.D, blk.delay)))
        if not all(np.all(np.isfinite(m)) for m in out):
            raise ValueError(
                "series: the connection overflows float64 (a gain or a high-frequency gain such as "
                "prod(omega_p)/prod(omega_z) of a long corner filter exceeds ~1e308); use fewer "
                "sections or corner ratios closer to one"
            )
        return LTI(*(jnp.asarray(m, jnp.float64) for m in out))
    out = tuple(jnp.asarray(m) for m in (blocks[0].A, blocks[0].B, blocks[0].C, blocks[0].D, blocks[0].delay))
    for blk in blocks[1:]:
        out = _series2(jnp, out, (blk.A, blk.B, blk.C, blk.D, jnp.asarray(blk.delay)))
    return LTI(*out)


def _series2(xp, g1, g2):
    """``(A, B, C, D, delay)`` of g1 then g2, in array module ``xp`` (numpy or jax.numpy)."""
    A1, B1, C1, D1, t1 = g1
    A2, B2, C2, D2, t2 = g2
    n1, n2 = A1.shape[0], A2.shape[0]
    A = xp.block([[A1, xp.zeros((n1, n2))], [B2 @ C1, A2]]) if n1 + n2 else xp.zeros((0, 0))
    B = xp.concatenate([B1, B2 @ D1], axis=0)
    C = xp.concatenate([D2 @ C1, C2], axis=1)
    D = D2 @ D1
    return A, B, C, D, t1 + t2


def tf(num, den, delay=0.0) -> LTI:
    """Transfer function from polynomial coefficients (highest power first).

    Realised in controllable canonical form; must be proper. Prefer :func:`corners` for
    filters whose corners span many decades (companion forms are badly conditioned there).

    Parameters
    ----------
    num : array_like
        Numerator coefficients, highest power first.
    den : array_like
        Denominator coefficients, highest power first (not all zero).
    delay : float
        Input delay in seconds, >= 0.

    Returns
    -------
    LTI
    """
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    check_finite("num", num)
    check_finite("den", den)
    den = np.trim_zeros(den, "f")
    if den.size == 0:
        raise ValueError("den must have a non-zero coefficient")
    num = np.trim_zeros(num, "f") if np.any(num) else np.zeros(1)
    if num.size > den.size:
        raise ValueError(f"tf is not proper: numerator degree {num.size - 1} > denominator degree {den.size - 1}")
    num = num / den[0]
    den = den / den[0]
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num])
    d = num[0]
    if n == 0:
        return gain(d)
    # x' = A x + B u with A the companion of den; y = (b - d a) x + d u
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - d * den[1:]).reshape(1, n)
    return ss(A, B, C, d, delay)


def zpk(zeros, poles, k, delay=0.0) -> LTI:
    """Transfer function ``k prod(s - z) / prod(s - p)`` (python-control's zpk convention).

    Parameters
    ----------
    zeros : array_like
        Zeros (complex ones in conjugate pairs).
    poles : array_like
        Poles (complex ones in conjugate pairs); at least as many as zeros.
    k : float
        Gain.
    delay : float
        Input delay in seconds, >= 0.

    Returns
    -------
    LTI
    """
    zeros = np.atleast_1d(np.asarray(zeros, dtype=complex)) if np.size(zeros) else np.zeros(0)
    poles = np.atleast_1d(np.asarray(poles, dtype=complex)) if np.size(poles) else np.zeros(0)
    num = np.real_if_close(k * np.poly(zeros)) if zeros.size else np.array([float(k)])
    den = np.real_if_close(np.poly(poles)) if poles.size else np.array([1.0])
    if np.iscomplexobj(num) or np.iscomplexobj(den):
        raise ValueError("zpk: complex zeros and poles must come in conjugate pairs")
    return tf(num, den, delay)


def as_lti(obj) -> LTI:
    """Accept an :class:`LTI`, a scalar gain, a ``(num, den)`` tuple, or a python-control
    ``StateSpace``/``TransferFunction`` (SISO; its ``dt`` must be continuous).

    Parameters
    ----------
    obj : LTI, float, tuple or python-control system
        The block.

    Returns
    -------
    LTI
    """
    if isinstance(obj, LTI):
        _check_shapes(obj)
        return obj
    # (python-control systems have a ``shape`` too, so arrays are recognised by type)
    if isinstance(obj, (int, float, np.floating, np.integer)) or (
        isinstance(obj, (np.ndarray, jax.Array)) and np.ndim(obj) == 0
    ):
        return gain(obj)
    if isinstance(obj, tuple) and len(obj) == 2:
        return tf(*obj)
    mod = type(obj).__module__
    if mod.startswith("control"):
        import control

        if getattr(obj, "dt", 0) not in (0, None):
            raise ValueError("only continuous-time python-control systems are supported (dt = 0)")
        if obj.ninputs != 1 or obj.noutputs != 1:
            raise ValueError(f"only SISO systems are supported, got {obj.ninputs} inputs, {obj.noutputs} outputs")
        sys = control.ss(obj)
        return ss(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D))
    raise TypeError(
        "expected an LTI, a scalar gain, a (num, den) tuple or a python-control StateSpace/"
        f"TransferFunction, got {type(obj).__name__}"
    )


def evaluate_many(pairs) -> list:
    """``[G(s) for G, s in pairs]``: several blocks, each at its own complex points (any shapes).

    Every ``s I - A`` is padded to the largest state count with an identity block and all of
    them go through ONE batched elimination: a compiled program holds one solve however many
    blocks a loop has (each solve is two loops in the program, and loops dominate the compile
    time). The padded rows and columns never mix with the block (zero multipliers, identity
    pivots), so each value is that of the block's own solve up to the order of a sum.
    """
    flat = [(sys, jnp.reshape(jnp.asarray(s, jnp.complex128), (-1,))) for sys, s in pairs]
    k = max((sys.n_states for sys, _ in flat), default=0)
    mats, rhs = [], []
    for sys, s in flat:
        n = sys.n_states
        if n == 0:
            continue
        a = jnp.pad(sys.A, ((0, k - n), (0, k - n)))
        m = s[:, None, None] * jnp.eye(k, dtype=jnp.complex128) - a
        if n < k:  # identity in the padded block (a select: no scatter to compile)
            m = jnp.where(np.arange(k) >= n, jnp.asarray(np.eye(k), m.dtype), m)
        mats.append(m)
        rhs.append(jnp.broadcast_to(jnp.pad(sys.B.astype(jnp.complex128), ((0, k - n), (0, 0))), (s.size, k, 1)))
    # plain-jnp solve: batched LAPACK calls can deadlock XLA:CPU (see cloc_jax._linalg)
    x = _solve(jnp.concatenate(mats), jnp.concatenate(rhs)) if mats else None
    out, start = [], 0
    for (sys, s), (_, s_in) in zip(flat, pairs):
        n = sys.n_states
        d = sys.D[0, 0].astype(jnp.complex128)
        if n == 0:
            val = jnp.broadcast_to(d, s.shape)
        else:
            xs = x[start:start + s.size, :n, 0]
            start += s.size
            val = xs @ sys.C[0].astype(jnp.complex128) + d
        val = val * jnp.exp(-s * sys.delay)
        out.append(jnp.reshape(val, jnp.shape(s_in)))
    return out


def _evaluate(sys: LTI, s):
    return evaluate_many([(sys, s)])[0]


_evaluate_compiled = jax.jit(_evaluate)  # one program per (n_states, shape); inlined under a trace


def frequency_response(sys, omega):
    """``G(j omega)``, complex128, ``omega`` in rad/s of any shape (python-control's name).

    Parameters
    ----------
    sys : LTI or anything :func:`as_lti` accepts
        The block (its delay included).
    omega : array_like
        Frequency in rad/s (finite).

    Returns
    -------
    jax.Array
        complex128, the shape of ``omega``.
    """
    sys = as_lti(sys)
    omega = as_float_array("omega", omega)
    check_finite("omega", omega)
    return _evaluate_compiled(sys, 1j * omega)
