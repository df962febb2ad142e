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
from ._pytree import pytree_dataclass, static
from ._validate import as_float_array, check_finite, check_positive, check_scalar, is_concrete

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
    "FrequencyResponse",
    "parallel",
    "feedback",
]


@pytree_dataclass
class LTI:
    """SISO state space ``(A, B, C, D)`` with an optional input delay in seconds.

    ``y = C x + D u(t - delay)``, ``x' = A x + B u(t - delay)``. ``g1 * g2`` is the product of
    the transfer functions (the series connection; the realisation passes the signal through
    ``g2`` first, then ``g1``). Build it with :func:`ss`, :func:`tf`, :func:`zpk` and friends,
    which check their input; the constructor itself does not.

    As python-control's ``StateSpace``: ``+``, ``-`` (:func:`parallel`), unary ``-``, ``*``,
    ``/`` with blocks, scalars and python-control systems; ``g.feedback(h, sign=-1)``
    (:func:`feedback`); ``g.poles()``, ``g.zeros()``, ``g.dcgain()``; ``g(s)`` evaluates at
    complex ``s`` and ``g.frequency_response(omega)`` gives a :class:`FrequencyResponse`.
    Delays: products add them; a sum needs equal delays (the common input delay is kept);
    ``/`` and ``feedback`` need delay-free blocks (a delay in a loop is not an input delay),
    else a ValueError (checked when the delays are concrete: under a trace the sum keeps the
    first block's delay and the others take them as zero).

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

    # numpy scalars and arrays defer to the operators below instead of broadcasting over the block
    __array_ufunc__ = None

    def __call__(self, s):
        """Transfer function value at complex ``s`` (any shape), complex128, delay included:
        python-control's ``sys(s)``. ``g(1j * omega)`` is the frequency response as a jax array
        (jittable, differentiable; one compiled program per state count and shape)."""
        return _evaluate_compiled(self, jnp.asarray(s, dtype=jnp.complex128))

    def frequency_response(self, omega):
        """:func:`frequency_response` of this block: a :class:`FrequencyResponse` (unpacks as
        ``mag, phase, omega``, as python-control's method does); ``.complex`` holds ``G(j omega)``."""
        return frequency_response(self, omega)

    def __mul__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else series(other, self)

    def __rmul__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else series(self, other)

    def __add__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else parallel(self, other)

    def __radd__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else parallel(other, self)

    def __neg__(self) -> "LTI":
        xp, ((A, B, C, D, t),) = _matrices([self])
        return _finished(xp, (A, B, -C, -D, t), "negation")

    def __sub__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else parallel(self, -other)

    def __rsub__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else parallel(other, -self)

    def __truediv__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else series(_inverse(other), self)

    def __rtruediv__(self, other):
        other = _operand(other)
        return NotImplemented if other is None else series(_inverse(self), other)

    def feedback(self, other=1.0, sign=-1) -> "LTI":
        """This block with ``other`` in its feedback path (:func:`feedback`, python-control's method)."""
        return feedback(self, other, sign)

    def poles(self) -> np.ndarray:
        """The eigenvalues of ``A``, complex numpy array (python-control's ``poles()``: the poles of
        this realisation, hidden modes of a non-minimal one included); concrete blocks only."""
        _require_concrete(self, "poles()")
        return np.linalg.eigvals(np.asarray(self.A, dtype=float)).astype(complex)

    def zeros(self) -> np.ndarray:
        """The transmission zeros, complex numpy array (python-control's ``zeros()``): the finite
        generalized eigenvalues of the pencil ``([[A, B], [C, D]], [[I, 0], [0, 0]])``."""
        import scipy.linalg

        _require_concrete(self, "zeros()")
        n = self.n_states
        A, B, C, D = (np.asarray(m, dtype=float) for m in (self.A, self.B, self.C, self.D))
        if n == 0:
            return np.zeros(0, complex)
        pencil = np.block([[A, B], [C, D]])
        ident = np.zeros((n + 1, n + 1))
        ident[:n, :n] = np.eye(n)
        z = scipy.linalg.eigvals(pencil, ident)
        return z[np.isfinite(z)].astype(complex)

    def dcgain(self) -> float:
        """``G(0) = D - C A^{-1} B`` as a float (python-control's ``dcgain()``): ``inf`` when ``A`` is
        singular (a pole at the origin, e.g. an integrator), as python-control returns; concrete
        blocks only. The delay does not change it."""
        _require_concrete(self, "dcgain()")
        A, B, C, D = (np.asarray(m, dtype=float) for m in (self.A, self.B, self.C, self.D))
        if self.n_states == 0:
            return float(D[0, 0])
        try:
            x = np.linalg.solve(A, B)
        except np.linalg.LinAlgError:
            return float("inf")
        g = float(D[0, 0] - (C @ x)[0, 0])
        return g if np.isfinite(g) else float("inf")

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
    check_scalar("delay", delay)
    delay = as_float_array("delay", delay)
    check_finite("delay", delay)
    if is_concrete(delay) and float(delay) < 0:
        raise ValueError(f"delay must be >= 0 seconds, got {float(delay)}")
    return LTI(A, B, C, D, delay)


def _reshaped(name: str, x, shape):
    """``as_float_array(name, x)`` reshaped; in numpy when concrete (an eager jnp reshape compiles a
    kernel per shape on a first call)."""
    x = as_float_array(name, x)
    if int(np.prod(shape)) != int(np.size(x)):
        raise ValueError(f"{name} must have {int(np.prod(shape))} entr{'y' if np.prod(shape) == 1 else 'ies'} "
                         f"(shape {shape}), got shape {np.shape(x)}")
    if is_concrete(x):
        return jnp.asarray(np.reshape(np.asarray(x), shape), x.dtype)
    return x.reshape(shape)


def _check_shapes(sys: LTI) -> None:
    shapes = [np.shape(m) for m in (sys.A, sys.B, sys.C, sys.D)]
    n = shapes[0][0] if len(shapes[0]) == 2 else -1
    if shapes != [(n, n), (n, 1), (1, n), (1, 1)] or np.ndim(sys.delay) != 0:
        raise ValueError(
            "mismatched state-space shapes: A "
            f"{shapes[0]}, B {shapes[1]}, C {shapes[2]}, D {shapes[3]}, delay {np.shape(sys.delay)}; "
            "expected (n,n), (n,1), (1,n), (1,1), () (build LTI blocks with cloc_jax.ss or tf, which check)"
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
    check_scalar("k", k)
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
    check_scalar("omega_i", omega_i)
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
    check_scalar("omega_p", omega_p)
    check_positive("omega_p", omega_p, unit="rad/s")
    if omega_z is not None:
        check_scalar("omega_z", omega_z)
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
    for name, v in (("zeros", zeros), ("poles", poles)):
        if not isinstance(v, (list, tuple)) and np.ndim(v) != 1:
            raise ValueError(f"{name} must be a sequence of corner frequencies (rad/s), got {v!r:.80}")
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
    blocks = [named_lti(f"blocks[{i}]", b) for i, b in enumerate(blocks)]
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



def _operand(other):
    """``as_lti(other)``, or None for a type it does not accept (the operator returns NotImplemented)."""
    try:
        return as_lti(other)
    except TypeError:
        return None


def _require_concrete(sys: LTI, what: str) -> None:
    if not is_concrete(sys):
        raise TypeError(f"{what} needs a concrete block (numpy); call it outside jax.jit / jax.grad")


def _matrices(blocks):
    """``(xp, [(A, B, C, D, delay), ...])``: numpy arrays when every block is concrete (one conversion
    at the end, no eager kernels), jnp arrays otherwise."""
    xp = np if all(is_concrete(b) for b in blocks) else jnp
    return xp, [tuple(xp.asarray(m) for m in (b.A, b.B, b.C, b.D, b.delay)) for b in blocks]


def _finished(xp, mats, what: str) -> LTI:
    if xp is np:
        if not all(np.all(np.isfinite(m)) for m in mats):
            raise ValueError(f"{what}: the connection overflows float64 (a gain beyond ~1e308)")
        return LTI(*(jnp.asarray(m, jnp.float64) for m in mats))
    return LTI(*mats)


def _delay_value(t):
    return float(t) if is_concrete(t) else None


def parallel(*blocks) -> LTI:
    """Parallel connection: the sum of the blocks' outputs, ``G_1(s) + G_2(s) + ...``.

    python-control's ``parallel`` (``g1 + g2`` is the same). The blocks must share their input
    delay (a sum of differently delayed blocks has no input-delay realisation); that delay is
    kept. The realisation is block diagonal, ``n_1 + n_2 + ...`` states.

    Parameters
    ----------
    *blocks : LTI or anything :func:`as_lti` accepts
        At least one block.

    Returns
    -------
    LTI

    Raises
    ------
    ValueError
        No block, or concrete delays that differ.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> g = cloc_jax.parallel(cloc_jax.integrator(2.0), 1.0)   # 1 + 2/s
    >>> complex(g(1j))
    (1-2j)
    """
    if not blocks:
        raise ValueError("parallel needs at least one block")
    blocks = [as_lti(b) for b in blocks]
    delays = {_delay_value(b.delay) for b in blocks} - {None}
    if len(delays) > 1:
        raise ValueError(f"parallel/+: the blocks have different input delays {sorted(delays)} s; a sum of "
                         "differently delayed blocks is not an input-delay system (approximate the delays by "
                         "rational blocks first, e.g. control.pade)")
    xp, mats = _matrices(blocks)
    A, B, C, D, t = mats[0]
    for A2, B2, C2, D2, _ in mats[1:]:
        n1, n2 = A.shape[0], A2.shape[0]
        A = xp.block([[A, xp.zeros((n1, n2))], [xp.zeros((n2, n1)), A2]]) if n1 + n2 else xp.zeros((0, 0))
        B = xp.concatenate([B, B2], axis=0)
        C = xp.concatenate([C, C2], axis=1)
        D = D + D2
    return _finished(xp, (A, B, C, D, t), "parallel")


def _no_delay(sys: LTI, what: str) -> None:
    t = _delay_value(sys.delay)
    if t is not None and t != 0.0:
        raise ValueError(f"{what}: a block with an input delay ({t} s) is not allowed here (a delay inside a "
                         "loop or an inverse is not an input delay); approximate it by a rational block first, "
                         "e.g. cloc_jax.to_control(g, pade=N) or control.pade")


def feedback(sys1, sys2=1.0, sign=-1) -> LTI:
    """Closed loop of ``sys1`` with ``sys2`` in the feedback path: ``sys1 / (1 - sign sys1 sys2)``.

    python-control's ``feedback(sys1, sys2=1, sign=-1)``: ``sign = -1`` (default) is negative
    feedback, ``+1`` positive. Both blocks must be delay-free. State-space formula (the inputs
    of both blocks solved for with ``F = 1 / (1 - sign D1 D2)``)::

        A = [[A1 + sign F B1 D2 C1, sign F B1 C2], [F B2 C1, A2 + sign F B2 D1 C2]]
        B = [F B1; F B2 D1],  C = [F C1, sign F D1 C2],  D = F D1

    Parameters
    ----------
    sys1 : LTI or anything :func:`as_lti` accepts
        The forward path.
    sys2 : LTI or anything :func:`as_lti` accepts
        The feedback path (default the unit gain).
    sign : {-1, 1}
        Sign of the feedback.

    Returns
    -------
    LTI
        ``n_1 + n_2`` states.

    Raises
    ------
    ValueError
        ``sign`` not -1 or 1, a delay, or an algebraic loop without a solution (``sign D1 D2 = 1``).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> t = cloc_jax.feedback(cloc_jax.integrator(3.0))   # 3/(s + 3)
    >>> round(t.dcgain(), 12), [complex(p) for p in t.poles()]
    (1.0, [(-3+0j)])
    """
    if isinstance(sign, bool) or sign not in (-1, 1):
        raise ValueError(f"sign must be -1 (negative feedback) or 1 (positive feedback), got {sign!r}")
    g1, g2 = as_lti(sys1), as_lti(sys2)
    _no_delay(g1, "feedback (sys1)")
    _no_delay(g2, "feedback (sys2)")
    xp, ((A1, B1, C1, D1, _), (A2, B2, C2, D2, _)) = _matrices([g1, g2])
    den = 1.0 - sign * D1 @ D2
    if xp is np and den[0, 0] == 0.0:
        raise ValueError("feedback: algebraic loop without a solution (1 - sign D1 D2 = 0)")
    F = 1.0 / den  # (1, 1)
    n1, n2 = A1.shape[0], A2.shape[0]
    if n1 + n2:
        A = xp.block([[A1 + sign * (B1 * F) @ D2 @ C1, sign * (B1 * F) @ C2],
                      [(B2 * F) @ C1, A2 + sign * (B2 * F) @ D1 @ C2]])
    else:
        A = xp.zeros((0, 0))
    B = xp.concatenate([B1 * F, (B2 * F) @ D1], axis=0)
    C = xp.concatenate([F * C1, sign * (F * D1) @ C2], axis=1)
    D = F * D1
    return _finished(xp, (A, B, C, D, xp.zeros(())), "feedback")


def _inverse(sys: LTI) -> LTI:
    """``1 / G(s)`` for a biproper ``G`` (``D != 0``): ``A - B C / D, B / D, -C / D, 1 / D``."""
    _no_delay(sys, "division (the divisor)")
    xp, ((A, B, C, D, _),) = _matrices([sys])
    if xp is np and D[0, 0] == 0.0:
        if A.shape[0] == 0:
            raise ValueError("division by a zero gain")
        raise ValueError("division: the divisor is strictly proper (D = 0), so its inverse is improper; "
                         "write the quotient as one block (cloc_jax.tf or zpk) instead")
    Di = 1.0 / D
    return _finished(xp, (A - (B * Di) @ C, B * Di, -Di * C, Di, xp.zeros(())), "division")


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
    for name, v in (("num", num), ("den", den)):
        check_finite(name, v)
        if np.ndim(v) > 1:
            raise ValueError(f"{name} must be a 1-D sequence of polynomial coefficients (SISO), got shape {np.shape(v)}")
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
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
    check_scalar("k", k)
    check_finite("k", k)
    check_finite("zeros", zeros)
    check_finite("poles", poles)
    zeros = np.atleast_1d(np.asarray(zeros, dtype=complex)) if np.size(zeros) else np.zeros(0)
    poles = np.atleast_1d(np.asarray(poles, dtype=complex)) if np.size(poles) else np.zeros(0)
    if zeros.size > poles.size:
        raise ValueError(f"zpk is not proper: {zeros.size} zeros and {poles.size} poles (zeros must be at most as "
                         "many as poles)")
    with np.errstate(over="ignore", invalid="ignore"):
        num = np.real_if_close(k * np.poly(zeros)) if zeros.size else np.array([float(k)])
        den = np.real_if_close(np.poly(poles)) if poles.size else np.array([1.0])
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError("zpk: the polynomial of the zeros or poles overflows float64 (zeros/poles too large for "
                         "their number)")
    if np.iscomplexobj(num) or np.iscomplexobj(den):
        raise ValueError("zpk: complex zeros and poles must come in conjugate pairs")
    return tf(num, den, delay)


def named_lti(name: str, obj) -> LTI:
    """:func:`as_lti` whose errors name the argument ``name`` (for the functions that take blocks)."""
    try:
        return as_lti(obj)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"{name}: {exc}") from None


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
        check_finite("obj (a gain)", obj)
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
        "obj must be an LTI, a scalar gain, a (num, den) tuple or a python-control StateSpace/"
        f"TransferFunction (expected an LTI block), got {type(obj).__name__}"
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


@pytree_dataclass
class FrequencyResponse:
    """A frequency response ``G(j omega)``: python-control's ``FrequencyResponseData``, SISO.

    As python-control's: ``mag, phase, omega = response`` unpacks the magnitude (absolute, not
    dB), the wrapped phase in radians and the frequencies in rad/s; the attributes ``complex``,
    ``magnitude``, ``phase``, ``omega`` (alias ``frequency``) hold the same; ``response.plot()``
    draws the Bode diagram (:func:`cloc_jax.plotting.plot_bode`) and ``response.to_control()``
    gives the ``control.FrequencyResponseData`` (:func:`cloc_jax.to_frd`). Departures: the
    arrays are jax arrays in the caller's shape and order of ``omega`` (python-control sorts
    and flattens), and the object is a pytree, so it passes through ``jax.jit`` and
    ``jax.grad``. ``np.asarray(response)`` and, for one frequency, ``complex(response)`` give
    the complex values (what ``frequency_response`` used to return); in jnp code use
    ``response.complex``.

    Attributes
    ----------
    complex : jax.Array
        ``G(j omega)``, complex128, the shape of ``omega``.
    omega : jax.Array
        The frequencies, rad/s.
    name : str or None
        A name for legends and python-control (static).
    """

    complex: jax.Array
    omega: jax.Array
    name: str | None = static(default=None)

    @property
    def magnitude(self):
        """``|G(j omega)|`` (absolute, not dB)."""
        return jnp.abs(self.complex)

    @property
    def phase(self):
        """``angle G(j omega)`` in radians, wrapped to ``(-pi, pi]`` (python-control's ``phase``)."""
        return jnp.angle(self.complex)

    @property
    def frequency(self):
        """The frequencies, rad/s (python-control's alias of ``omega``)."""
        return self.omega

    def __iter__(self):
        return iter((self.magnitude, self.phase, self.omega))

    def __len__(self) -> int:
        return 3

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.complex, dtype=dtype)

    def __complex__(self) -> complex:
        if np.size(self.complex) != 1:
            raise TypeError(f"complex() needs a response at one frequency, this one has {np.size(self.complex)}")
        return complex(np.asarray(self.complex).reshape(()))

    def plot(self, **kwargs):
        """Bode diagram (:func:`cloc_jax.plotting.plot_bode` with this response); returns the figure."""
        from .plotting import plot_bode

        kwargs.setdefault("label", self.name)
        return plot_bode(self, **kwargs)

    def to_control(self, name=None):
        """This response as ``control.FrequencyResponseData`` (:func:`cloc_jax.to_frd`)."""
        from ._interop import to_frd

        return to_frd(self, name=name)

    def __repr__(self) -> str:
        return f"FrequencyResponse({np.size(self.omega)} frequencies{'' if self.name is None else ', ' + self.name})"


def frequency_response(sys, omega) -> FrequencyResponse:
    """``G(j omega)`` of a linear block at ``omega`` in rad/s, any shape (python-control's function).

    Returns a :class:`FrequencyResponse` that unpacks as python-control's result,
    ``mag, phase, omega = frequency_response(sys, omega)`` (absolute magnitude, phase in rad);
    ``.complex`` is the complex128 array (jnp code: jittable and differentiable), ``.plot()``
    the Bode diagram. ``sys(1j * omega)`` gives the complex array directly.

    Parameters
    ----------
    sys : LTI or anything :func:`as_lti` accepts, or frequency-response data
        The block (its delay included); python-control ``StateSpace``/``TransferFunction``; an
        :class:`cloc_jax.FRDPlant`, a :class:`FrequencyResponse` or a python-control ``FrequencyResponseData``
        (:meth:`cloc_jax.FRDPlant.frequency_response`: interpolated between its grid points, a
        ValueError outside them).
    omega : array_like
        Frequency in rad/s (finite), any shape.

    Returns
    -------
    FrequencyResponse

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> mag, phase, omega = cloc_jax.frequency_response(cloc_jax.tf([1.0], [1.0, 1.0]), [1.0])
    >>> round(float(mag[0]), 6), round(float(phase[0]), 6)
    (0.707107, -0.785398)
    """
    from ._frd import as_frd  # (the data module builds on this one)

    frd = as_frd(sys, "sys")
    if frd is not None:
        return frd.frequency_response(omega)
    sys = named_lti("sys", sys)
    omega = as_float_array("omega", omega)
    check_finite("omega", omega)
    return FrequencyResponse(_evaluate_compiled(sys, 1j * omega), omega)
