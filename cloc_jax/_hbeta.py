"""The H_beta stability test for a loop with one reset state, in frequency-domain form.

Source: Beker, Hollot, Chait, Han, "Fundamental properties of reset control systems",
Automatica 40 (2004), Thm. 1 (H_beta condition); frequency-domain reformulation in the
spirit of Dastjerdi, Astolfi, HosseinNia, "Frequency domain stability method for reset
systems" (2021), derived here for our loop structure.

Statement. Let the base linear closed loop be asymptotically stable and |gamma| <= 1. Inject
a signal ``w`` into the derivative of the reset state ``x_k`` (r = 0). With ``N_x = x_k / w``
and ``N_y = rl / w`` (``rl`` the reset signal, the shaping filter included), if there are
``beta`` in R and ``p > 0`` with ``H_beta = p N_x + beta N_y`` strictly positive real, the
reset loop is (quadratically) stable. Because ``N_x`` and ``N_y`` are closed-loop transfers
the test needs only frequency responses:

    v = -G C Phi e_k w / (1 + G R),   x_k = e_k' Phi (B v + e_k w),   rl = SF v,

with ``G = pre post kp P`` (delay included), ``Phi = (sI - A_r)^{-1}``, ``R = C Phi B + D``.
``Re H_beta(j w) > 0`` for all w means the points ``(Re N_x, Re N_y)`` lie in the open
half-plane with normal ``(p, beta)``, ``p > 0`` (the theta_N-angle test): the feasible beta
form an interval, computed exactly on the grid.

The jump part of the Lyapunov argument needs the reset signal to vanish at resets, which
holds for the shaped signal since the filter's states are part of the closed-loop state.

What it does not prove: it is sufficient, not necessary (a fail says nothing); it is decided
on a finite frequency grid (dense, log-spaced, 1e-3 to 1e3 times the loop's corner range by
default) plus the high-frequency limit of ``w^2 Re H``; and it says nothing about
performance or Zeno behaviour.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import closed_loop
from ._frd import FRDPlant, check_frd_range, evaluate_blocks, require_state_space
from ._linalg import solve as _solve
from ._loop import Loop
from ._lti import evaluate_many, gain, series
from ._validate import as_float_array, check_int, check_positive, check_type, is_concrete, require_x64

__all__ = ["HBetaResult", "hbeta_test", "hbeta_curves"]


class HBetaResult(NamedTuple):
    """Result of :func:`hbeta_test` (true when the test passed).

    Attributes
    ----------
    passed : bool
        H_beta holds (with a stable base linear system and the high-frequency condition).
    beta : float
        The chosen beta/p (middle of the feasible interval); nan when there is none.
    beta_interval : tuple
        ``(lo, hi)``, the feasible beta/p on the grid; empty when ``lo >= hi``.
    omega : numpy.ndarray
        The grid, rad/s.
    theta_n_deg : numpy.ndarray
        Angle of ``(Re N_x, Re N_y)`` in degrees.
    re_h : numpy.ndarray
        ``Re H_beta`` on the grid for the chosen beta (p = 1).
    worst_omega : float
        The binding frequency, rad/s.
    bls_stable : bool
        The base linear closed loop is asymptotically stable.
    reason : str
        Why it passed or failed.
    """
    passed: bool
    beta: float  # chosen beta/p (mid of the feasible interval), nan when none
    beta_interval: tuple  # (lo, hi) feasible beta/p; empty when lo >= hi
    omega: np.ndarray  # rad/s
    theta_n_deg: np.ndarray  # angle of (Re N_x, Re N_y)
    re_h: np.ndarray  # Re H_beta on the grid for the chosen beta (p = 1)
    worst_omega: float  # the binding frequency (rad/s)
    bls_stable: bool
    reason: str

    def __bool__(self) -> bool:
        return bool(self.passed)


def _reset_index(loop: Loop) -> int:
    ar = np.asarray(loop.reset.A_rho)
    n = ar.shape[0]
    if not np.allclose(ar, np.diag(np.diag(ar))):
        raise ValueError("hbeta_test needs a diagonal A_rho")
    idx = [i for i in range(n) if abs(ar[i, i] - 1.0) > 1e-12]
    if len(idx) != 1:
        raise ValueError(f"hbeta_test covers one reset state; A_rho has {len(idx)} (diagonal entries != 1)")
    return idx[0]


def hbeta_curves(loop: Loop, omega, k: int | None = None):
    """``(N_x, N_y)`` at ``omega`` (rad/s), complex128 (see module docstring).

    Parameters
    ----------
    loop : Loop
        A loop with a reset element; its plant may be frequency-response data
        (:class:`cloc_jax.FRDPlant`, read at ``omega``, a ValueError outside its grid).
    omega : array_like
        Frequency in rad/s, > 0.
    k : int, optional
        Index of the reset state (static; found from ``A_rho`` when not given).

    Returns
    -------
    N_x, N_y : jax.Array
        The reset state and the reset signal per unit injection into the reset state's derivative.
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    if not loop.is_reset:
        raise ValueError("hbeta_curves needs a loop with a reset element (reset= or cglp= in make_loop)")
    if loop.parallel is not None:  # its Lur'e system differs (Hosseini & HosseinNia, arXiv:2502.09309)
        raise ValueError("hbeta_curves: a loop with a parallel branch (parallel= in make_loop) is not supported; "
                         "check the base linear loop's stability with cloc_jax.closed_loop_hosidf(...).bls_stable")
    if k is None:
        k = _reset_index(loop)
    k = check_int("k", k, minimum=0)
    if k >= loop.reset.n_states:
        raise ValueError(f"k must index a state of the reset element (0 <= k < {loop.reset.n_states}), got {k}")
    check_positive("omega", omega, unit="rad/s")
    omega = as_float_array("omega", omega)
    if not is_concrete((loop, omega)) or omega.size == 0:
        nx, ny = _hbeta_curves_compiled(loop, omega.reshape(-1), k)
        return nx.reshape(omega.shape), ny.reshape(omega.shape)
    # concrete: padded to a multiple of _CHUNK points, so grids of any length share one program
    w = np.asarray(omega).reshape(-1)
    check_frd_range("hbeta_curves", loop.plant, w)
    total = -(-w.size // _CHUNK) * _CHUNK
    nx, ny = _hbeta_curves_compiled(loop, jnp.asarray(np.concatenate([w, np.full(total - w.size, w[-1])])), k)
    nx, ny = (np.asarray(a)[:w.size].reshape(omega.shape) for a in (nx, ny))
    return jnp.asarray(nx, jnp.complex128), jnp.asarray(ny, jnp.complex128)


def _hbeta_curves(loop: Loop, omega, k: int):
    el = loop.reset
    if isinstance(loop.plant, FRDPlant):  # frequency-response data: the linear part times the data
        blocks = [series(loop.pre, loop.post, gain(loop.kp)), loop.plant] + ([] if loop.shaping is None else [loop.shaping])
        g_lin, p, *rest = evaluate_blocks([(b, 1j * omega) for b in blocks])
        g = g_lin * p
    else:
        G = series(loop.pre, loop.post, gain(loop.kp), loop.plant)
        blocks = [G] if loop.shaping is None else [G, loop.shaping]
        g, *rest = evaluate_many([(b, 1j * omega) for b in blocks])  # one solve for both (compile time)
    sf = rest[0] if rest else 1.0
    n = el.n_states
    ek = jnp.zeros((n,)).at[k].set(1.0)

    def one(w, gw):
        # v = -G u_r, u_r = C x + D v  =>  v = -g C x with g = G/(1 + G D); then
        # x' = A x + B v + e_k w gives x = (j w I - A + g B C)^{-1} e_k w. (The equivalent
        # x_k = e_k' Phi (B v + e_k) cancels two terms ~1/(j w) when |G| >> 1 and loses all
        # digits of N_x at low frequency: 1e-19 vs 1e-18 garbage for the paper's CLOC.)
        g = gw / (1.0 + gw * el.D[0, 0])
        M = 1j * w * jnp.eye(n) - el.A + g * (el.B @ el.C)
        x = _solve(M, ek.astype(jnp.complex128))  # plain jnp: see cloc_jax._linalg
        return x[k], -g * (el.C[0] @ x)

    nx, v = jax.vmap(one)(omega, g)
    return nx, sf * v


_CHUNK = 64
# one compiled program per (loop structure, shape, k); inlined when called inside a trace
_hbeta_curves_compiled = jax.jit(_hbeta_curves, static_argnames="k")


def _freqresp_numpy(sys, omega):
    """``G(j omega)`` of an :class:`LTI` in numpy (batched solves), delay included."""
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        val = np.full(omega.shape, complex(D[0, 0]))
    else:
        M = 1j * omega[:, None, None] * np.eye(n) - A
        val = (C @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (omega.size, n, 1))))[:, 0, 0] + D[0, 0]
    return val * np.exp(-1j * omega * float(sys.delay))


def _hbeta_curves_numpy(loop: Loop, omega, k: int):
    """:func:`hbeta_curves` in numpy, for the decision in :func:`hbeta_test`.

    The decision needs no gradients, so it does not run through XLA at all: no program to
    compile for each loop structure, and no batched LAPACK solves in one XLA program, which can
    deadlock XLA:CPU's intra-op pool (main thread waiting for the result, every worker idle;
    :mod:`cloc_jax._linalg`). The formulas are those of :func:`hbeta_curves` (tests check the
    two agree to 1e-9).
    """
    el = loop.reset
    A, B, C, D = (np.asarray(m) for m in (el.A, el.B, el.C, el.D))
    n = A.shape[0]
    g = _freqresp_numpy(series(loop.pre, loop.post, gain(loop.kp), loop.plant), omega)
    sf = 1.0 if loop.shaping is None else _freqresp_numpy(loop.shaping, omega)
    geff = g / (1.0 + g * D[0, 0])
    M = 1j * omega[:, None, None] * np.eye(n) - A + geff[:, None, None] * (B @ C)
    ek = np.zeros((omega.size, n, 1), complex)
    ek[:, k, 0] = 1.0
    x = np.linalg.solve(M, ek)[:, :, 0]
    return x[:, k], sf * (-geff * (x @ C[0]))


def hbeta_test(loop: Loop, omega=None) -> HBetaResult:
    """Decide the H_beta condition for ``loop`` (one reset state); see the module docstring.

    Parameters
    ----------
    loop : Loop
        A loop whose reset element has one reset state (diagonal ``A_rho``).
    omega : array_like, optional
        Frequency grid in rad/s (> 0); default ``logspace(-3, 12, 15001)``.

    Returns
    -------
    HBetaResult

    Raises
    ------
    TypeError
        An FRD plant (:class:`cloc_jax.FRDPlant`): the decision needs the base linear loop's
        eigenvalues and the limit of ``w^2 Re H_beta`` as ``w -> inf``, which data do not give
        (:func:`hbeta_curves` computes ``N_x``, ``N_y`` from them).
    """
    require_x64("hbeta_test")
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    require_state_space(loop.plant, "hbeta_test (it needs the base linear loop's eigenvalues and the limit of "
                        "w^2 Re H_beta as w -> inf; hbeta_curves computes N_x, N_y from frequency-response data)")
    if not loop.is_reset:
        raise ValueError("hbeta_test needs a loop with a reset element (reset= or cglp= in make_loop)")
    if loop.parallel is not None:  # its Lur'e system differs (Hosseini & HosseinNia, arXiv:2502.09309)
        raise ValueError("hbeta_test: a loop with a parallel branch (parallel= in make_loop) is not supported; "
                         "check the base linear loop's stability with cloc_jax.closed_loop_hosidf(...).bls_stable")
    gam = np.diag(np.asarray(loop.reset.A_rho))
    if np.any(np.abs(gam) > 1):
        return HBetaResult(False, float("nan"), (np.nan, np.nan), np.zeros(0), np.zeros(0), np.zeros(0),
                           float("nan"), False, "|gamma| > 1")
    if omega is None:
        omega = np.logspace(-3, 12, 15001)
    omega = as_float_array("omega", omega)
    check_positive("omega", omega, unit="rad/s")
    if omega.ndim != 1 or omega.size < 2 or not np.all(np.diff(np.asarray(omega)) > 0):
        raise ValueError(f"omega must be a 1-D increasing grid of at least 2 frequencies (rad/s), got shape "
                         f"{omega.shape}")
    cl = closed_loop(loop)
    eig = np.linalg.eigvals(np.asarray(cl.A))
    bls_stable = bool(np.all(eig.real < 0))
    nx, ny = _hbeta_curves_numpy(loop, np.asarray(omega), _reset_index(loop))
    om = np.asarray(omega)
    a, b = nx.real, ny.real
    theta = np.degrees(np.arctan2(b, a))
    # Re(N_x + beta N_y) > 0  <=>  a + beta b > 0 for all grid points.
    pos, neg, zero = b > 0, b < 0, b == 0
    lo = np.max(-a[pos] / b[pos]) if pos.any() else -np.inf
    hi = np.min(-a[neg] / b[neg]) if neg.any() else np.inf
    feasible = lo < hi and (not zero.any() or np.all(a[zero] > 0))
    if feasible:
        if np.isfinite(lo) and np.isfinite(hi):
            beta = 0.5 * (lo + hi)
        elif np.isfinite(lo):
            beta = lo + max(1.0, abs(lo))
        elif np.isfinite(hi):
            beta = hi - max(1.0, abs(hi))
        else:
            beta = 0.0
    else:
        beta = 0.5 * (lo + hi) if np.isfinite(lo) and np.isfinite(hi) else 0.0
    re_h = a + beta * b
    scale = np.hypot(a, b)
    scale[scale == 0] = 1.0
    worst = int(np.argmin(re_h / scale))
    # strictly proper H: SPR also needs lim w^2 Re H(jw) > 0, checked at the top of the grid
    tail_ok = bool(re_h[-1] * om[-1] ** 2 > 0)
    passed = bool(feasible and bls_stable and tail_ok)
    if not bls_stable:
        reason = "base linear closed loop is not asymptotically stable"
    elif not feasible:
        reason = f"no beta makes Re H_beta > 0: the theta_N points do not fit in an open half-plane (binding at {om[worst]:.4g} rad/s)"
    elif not tail_ok:
        reason = "w^2 Re H_beta does not stay positive at high frequency"
    else:
        reason = f"H_beta SPR for beta/p in ({lo:.4g}, {hi:.4g})"
    return HBetaResult(passed, float(beta) if feasible else float("nan"), (float(lo), float(hi)), om, theta,
                       re_h, float(om[worst]), bls_stable, reason)
