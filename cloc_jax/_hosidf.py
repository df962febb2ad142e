"""Higher-order sinusoidal-input describing functions (HOSIDFs) of a reset element.

Convention (used everywhere in cloc_jax): input ``e(t) = sin(omega t)``; resets at the
instants where ``sin(omega t + phi) = 0``; the n-th harmonic of the periodic steady-state
output is ``|H_n| sin(n omega t + angle(H_n))``. ``phi = 0`` is the conventional reset at
zero crossings of ``e``; a shaping filter ``SF`` on the reset signal gives
``phi = angle(SF(j omega))`` (paper eq. (varphi_sf)).

Derivation (ours; it replaces the paper's eqs. (hosidf) and (hosidf_phi), which are
checked against it in ``tests/test_paper_formulas.py``). Write ``x = x_p + z`` with the
linear particular solution ``x_p(t) = Im(P1 e^{j omega t})``, ``P1 = (j omega I - A)^{-1} B``.
Between resets ``z' = A z``. The steady state is half-period antisymmetric,
``x(t + pi/omega) = -x(t)``, so with the first reset at ``t0 = -phi/omega`` and
``E = e^{A pi/omega}``:

    z(t0+) = A_rho z(t1-) - (I - A_rho) x_p(t1) ,  z(t1-) = E z(t0+),  z(t1+) = -z(t0+)
    =>  z0 := z(t0+) = -Delta_rho^{-1} (I - A_rho) Im(P1 e^{-j phi}),  Delta_rho = I + A_rho E.

The complex Fourier coefficient of ``z`` at odd ``n`` is
``c_n = (omega/pi) e^{j n phi} (j n omega I - A)^{-1} (I + E) z0``, and a harmonic written as
``|H| sin(...)`` has phasor ``2 j c_n``. Hence

    H_n = 2j (omega/pi) e^{j n phi} C (j n omega I - A)^{-1} (I + E) z0  +  [n = 1] (C P1 + D),

and ``H_n = 0`` for even ``n``. Only the resolvent and one matrix exponential appear, so
the formula stays finite for singular ``A`` (Clegg) and for any ``phi``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ._expm import expm
from ._frd import check_frd_range, evaluate_blocks
from ._linalg import solve as _solve
from ._lti import LTI
from ._pytree import pytree_dataclass, static, strong_leaves
from ._validate import as_float_array, check_finite, check_int, check_positive, check_type, is_concrete, require_x64

if TYPE_CHECKING:
    from ._reset_element import ResetElement

__all__ = ["hosidf", "hosidf_unchecked", "HosidfChain", "chain_hosidf", "chain_hosidf_unchecked"]


def _hosidf_one(A, B, C, D, A_rho, omega, phi, n):
    """H_n at scalar omega, phi (see module docstring); ``n`` a Python int or a traced scalar."""
    k = A.shape[0]
    eye = jnp.eye(k)
    ceye = eye.astype(jnp.complex128)
    P1 = _solve(1j * omega * ceye - A, B.astype(jnp.complex128))  # plain jnp: see cloc_jax._linalg
    xp0 = jnp.imag(P1 * jnp.exp(-1j * phi))
    E = expm(A * (jnp.pi / omega))
    z0 = -_solve(eye + A_rho @ E, (eye - A_rho) @ xp0)
    Pn = _solve(1j * n * omega * ceye - A, ((eye + E) @ z0).astype(jnp.complex128))
    h = 2j * (omega / jnp.pi) * jnp.exp(1j * n * phi) * (C @ Pn)[0, 0]
    if isinstance(n, int):
        return h + (C @ P1)[0, 0] + D[0, 0] if n == 1 else h
    return jnp.where(n == 1, h + (C @ P1)[0, 0] + D[0, 0], h)


def hosidf_unchecked(element: ResetElement, omega, n=1, phi=0.0):
    """:func:`hosidf` without input checks (for use inside jit/grad/vmap by the library).

    ``n`` is a Python int (even: zeros without computing) or a traced integer-valued scalar.
    """
    omega, phi = jnp.broadcast_arrays(jnp.asarray(omega, jnp.float64), jnp.asarray(phi, jnp.float64))
    if isinstance(n, int) and n % 2 == 0:
        return jnp.zeros(omega.shape, jnp.complex128)
    shape = omega.shape
    f = jax.vmap(lambda w, p: _hosidf_one(element.A, element.B, element.C, element.D, element.A_rho, w, p, n))
    h = f(omega.reshape(-1), phi.reshape(-1)).reshape(shape)
    return h if isinstance(n, int) else jnp.where(n % 2 == 0, 0.0, h)


@pytree_dataclass
class HosidfChain:
    """A reset element between linear blocks, the form every HOSIDF in cloc_jax takes.

    ``H_n(omega) = H_n^R(omega, phi) |pre(j w)| e^{j n angle pre(j w)} gain prod_b b(j n w)``,
    with ``H_n^R`` the reset element's HOSIDF (module docstring) and ``phi = angle SF(j w)``
    (eq. (varphi_sf)) when there is a shaping filter, else the reset phase given by the caller
    (0 by default). The element is homogeneous and time-invariant, so the block before it
    scales and shifts harmonic ``n`` by ``n angle pre``; the blocks after it see ``n w``.
    Without an element the chain is linear: ``L_1 = prod_b b(j w)``, higher harmonics 0.

    Attributes
    ----------
    element : ResetElement or None
        The reset element; ``None`` for a linear system.
    shaping : LTI or None
        Filter from the element's input to its reset signal (``None``: the phase argument).
    pre : LTI or None
        Linear block before the element.
    post : tuple of LTI
        Linear blocks after the element (or the whole linear system), evaluated at ``n w``.
    gain : jax.Array or None
        Scalar gain in front of ``post``.
    takes_phase : bool
        True for a bare reset element, whose reset phase is an input; False when the system
        defines its own reset signal (static).
    parallel : LTI or None
        Linear branch in parallel with the element (same input, outputs summed). Linear and
        time-invariant, it maps ``sin(w t)`` to its first harmonic only, so it adds
        ``C_par(j w)`` to ``H_1^R`` and nothing to ``n >= 3``: ``H_n^R + [n = 1] C_par(j w)``
        replaces ``H_n^R`` above. Its states stay out of the element's periodic orbit (the
        branch may hold an integrator, whose response to a sinusoid has a free offset but the
        same first harmonic).
    """

    element: ResetElement | None
    shaping: LTI | None
    pre: LTI | None
    post: tuple
    gain: jax.Array | None
    takes_phase: bool = static(default=False)
    parallel: LTI | None = None


def chain_hosidf_unchecked(chain: HosidfChain, omega, n=1, phi=0.0):
    """The chain's ``H_n`` (see :class:`HosidfChain`), traceable; ``n`` a Python int or a traced scalar."""
    omega = jnp.asarray(omega, jnp.float64)
    static_n = isinstance(n, int)
    if static_n and (n % 2 == 0 or (chain.element is None and n != 1)):
        return jnp.zeros(omega.shape, jnp.complex128)
    wn = omega if static_n and n == 1 else n * omega
    with_par = chain.parallel is not None and not (static_n and n != 1)  # the branch adds to n = 1 only
    before = [b for b in (chain.pre, chain.shaping) if b is not None] + ([chain.parallel] if with_par else [])
    values = evaluate_blocks([(b, 1j * omega) for b in before] + [(b, 1j * wn) for b in chain.post])  # FRD plants too
    pre = values.pop(0) if chain.pre is not None else None
    sf = values.pop(0) if chain.shaping is not None else None
    par = values.pop(0) if with_par else None
    after = None
    if chain.post:
        after = values[0] if chain.gain is None else chain.gain * values[0]
        for v in values[1:]:
            after = after * v
    if chain.element is None:
        return after if static_n else jnp.where(n == 1, after, 0.0)
    if sf is not None:
        phi = jnp.angle(sf)  # the reset signal SF v leads v by angle SF(j w), eq. (varphi_sf)
    h = hosidf_unchecked(chain.element, omega, n, phi)
    if par is not None:  # the linear branch's output is C_par(j w) v: first harmonic only
        h = h + par if static_n else jnp.where(n == 1, h + par, h)
    if pre is not None:  # v = |pre| sin(w t + angle pre): harmonic n scales by |pre|, shifts by n angle pre
        h = h * jnp.abs(pre) * jnp.exp(1j * n * jnp.angle(pre))
    return h if after is None else h * after


# Delta_rho = I + A_rho e^{A pi/omega} with a relative smallest singular value below this has no
# unique periodic orbit in float64 (Clegg with gamma = -1: Delta_rho = 0 up to rounding).
_RCOND_MIN = 1e-13
# The steady state attracts only when the half-period map A_rho e^{A pi/omega} is a contraction
# (its spectral radius < 1, Guo et al. 2009); at 1 (an integrator that never resets, Clegg with
# gamma = 1) the orbit exists up to an offset set by the initial state.
_RHO_MAX = 1.0 - 1e-12
#: Upper end of the frequency range of the HOSIDFs (rad/s, times the harmonic number): the complex
#: divisions of the resolvents square ``n omega`` and overflow above ~1e154, which silently drops
#: the small parts of the result (``hosidf(fore(100, 0), 1e155)`` loses its real part).
OMEGA_MAX = 1e150
#: The matrix exponential of ``A pi/omega`` is computed for ``||A||_1 pi/omega`` up to ~1e19
#: (:mod:`cloc_jax._expm`, 64 squarings); lower frequencies are refused with this bound.
_EXPM_NORM_MAX = 1e19


def _half_period_map(element: ResetElement, omega):
    """``A_rho e^{A pi/omega}`` per frequency, shape ``(F, k, k)``."""
    return jax.vmap(lambda w: element.A_rho @ expm(element.A * (jnp.pi / w)))(omega.reshape(-1))


# Concrete evaluations run in chunks of this many frequencies through one compiled program per
# chain structure, with the harmonic number as an argument: every n and every grid length reuse
# it (compilation, seconds, is what a first call costs; a chunk runs in milliseconds).
CHUNK = 256


@jax.jit
def _chunk(chain, omega, n, phi):
    return chain_hosidf_unchecked(chain, omega, n, phi)


@jax.jit
def _chunk_and_map(chain, omega, n, phi):
    return chain_hosidf_unchecked(chain, omega, n, phi), _half_period_map(chain.element, omega)


def _check_orbit(where: str, element: ResetElement, omega, maps) -> None:
    """Raise unless the element has a unique, attracting periodic steady state at every ``omega``
    (``maps``: :func:`_half_period_map`); numpy, concrete values."""
    A, A_rho = np.asarray(element.A), np.asarray(element.A_rho)
    norm = float(np.max(np.sum(np.abs(A), axis=0))) if A.size else 0.0
    bad = (norm * np.pi / omega > _EXPM_NORM_MAX) if norm > 0 else np.zeros(omega.shape, bool)
    if np.any(bad):
        w_min = norm * np.pi / _EXPM_NORM_MAX
        raise ValueError(
            f"{where}: omega = {float(omega[np.argmax(bad)]):.6g} rad/s is below this element's range: "
            f"omega must be >= ||A||_1 pi / {_EXPM_NORM_MAX:.0e} = {w_min:.6g} rad/s (the matrix exponential "
            f"of A pi/omega, ||A||_1 = {norm:.6g}, is not computed beyond that)")
    eye = np.eye(maps.shape[-1])
    finite = np.all(np.isfinite(maps), axis=(-2, -1))
    rc = np.ones(omega.shape)  # a map that overflowed is refused below as not attracting
    sv = np.linalg.svd(eye + maps[finite], compute_uv=False)
    rc[finite] = sv[:, -1] / (1.0 + np.linalg.norm(maps[finite], 2, axis=(-2, -1)))
    if np.any(~(rc > _RCOND_MIN)):
        raise ValueError(
            f"{where}: the reset element has no unique periodic steady state at omega = "
            f"{float(omega[np.argmax(~(rc > _RCOND_MIN))]):.6g} rad/s (I + A_rho e^(A pi/omega) is singular, e.g. a "
            "Clegg integrator with gamma = -1); choose A_rho (gamma) with |gamma| < 1")
    rho = np.full(omega.shape, np.inf)
    rho[finite] = np.max(np.abs(np.linalg.eigvals(maps[finite])), axis=-1)
    if np.any(~(rho < _RHO_MAX)):
        i = int(np.argmax(~(rho < _RHO_MAX)))
        eig_a = np.linalg.eigvals(A)
        raise ValueError(
            f"{where}: the reset element has no attracting periodic steady state at omega = {float(omega[i]):.6g} "
            f"rad/s: the half-period map A_rho e^(A pi/omega) has spectral radius {rho[i]:.6g} >= 1 (it must be < 1, "
            f"Guo et al. 2009); the element's A has eigenvalues {np.round(eig_a, 6).tolist()} and A_rho "
            f"{np.round(np.linalg.eigvals(A_rho), 6).tolist()}: make A Hurwitz or reduce |A_rho| (gamma)")


def _check_underflow(where: str, omega, h) -> None:
    tiny = np.finfo(np.float64).tiny
    sub = (np.abs(h) > 0) & (np.abs(h) < tiny)
    if np.any(sub):
        raise ValueError(f"{where}: H_n underflows float64 at omega = {float(omega[np.argmax(sub)]):.6g} rad/s "
                         f"(|H_n| < {tiny:.3g}); that frequency is above this system's range")


def chain_hosidf(chain: HosidfChain, omega, n: int = 1, phi=0.0, *, check_orbit: str | None = None):
    """The chain's ``H_n``: concrete inputs in chunks through the shared program, traced ones inline.

    No input checks (the library's callers check). ``check_orbit``: the name to raise under
    when the element has no unique attracting periodic orbit at some frequency, or the result
    overflows or underflows (concrete inputs only).
    """
    if not is_concrete((chain, omega, phi)):
        return chain_hosidf_unchecked(chain, omega, n, phi)
    w, p = np.broadcast_arrays(np.asarray(omega, np.float64), np.asarray(phi, np.float64))
    shape, w, p = w.shape, w.reshape(-1), p.reshape(-1)
    size = w.size
    if size == 0:
        return jnp.zeros(shape, jnp.complex128)
    if not (n % 2 == 0 or (chain.element is None and n != 1)):  # an FRD plant is needed at n omega
        for b in chain.post:
            check_frd_range(check_orbit or "open_loop_hosidf", b, n * w, n)
    total = -(-size // CHUNK) * CHUNK
    w = np.concatenate([w, np.full(total - size, w[-1])])  # repeats a valid frequency
    p = np.concatenate([p, np.full(total - size, p[-1])])
    nn = np.float64(n)
    chain = strong_leaves(chain)
    # one program per chain structure whether or not the orbit is checked (the map's exponential is
    # the one the HOSIDF computes: XLA evaluates it once)
    with_map = chain.element is not None
    parts, maps = [], []
    for i in range(0, total, CHUNK):
        if with_map:
            h, m = _chunk_and_map(chain, w[i:i + CHUNK], nn, p[i:i + CHUNK])
            maps.append(m)
        else:
            h = _chunk(chain, w[i:i + CHUNK], nn, p[i:i + CHUNK])
        if isinstance(h, jax.core.Tracer):  # concrete arguments inside someone's trace
            return chain_hosidf_unchecked(chain, omega, n, phi)
        parts.append(np.asarray(h))
    out = np.concatenate(parts)[:size]
    if with_map and check_orbit:
        _check_orbit(check_orbit, chain.element, w[:size], np.concatenate([np.asarray(m) for m in maps])[:size])
    if check_orbit:
        if not np.all(np.isfinite(out)):
            raise ValueError(f"{check_orbit}: H_n is not finite at omega = "
                             f"{float(w[np.argmax(~np.isfinite(out))]):.6g} rad/s (overflow: that frequency is outside "
                             "this system's range)")
        _check_underflow(check_orbit, w[:size], out)
    return jnp.asarray(out.reshape(shape), jnp.complex128)  # with a dtype: a transfer, no per-shape kernel


def evaluate_hosidf(where: str, chain: HosidfChain, omega, n, phi=0.0, *, check_orbit: bool = False):
    """The checks every public HOSIDF entry point makes, then :func:`chain_hosidf`."""
    require_x64(where)
    n = check_int("n", n, minimum=1)
    omega = as_float_array("omega", omega)
    phi = as_float_array("phi", phi)
    check_positive("omega", omega, unit="rad/s")
    check_finite("phi", phi)
    if is_concrete(omega) and np.any(n * np.asarray(omega) > OMEGA_MAX):
        raise ValueError(f"omega must be <= {OMEGA_MAX:.0e} / n rad/s (n = {n}; the resolvents overflow beyond), "
                         f"got {float(np.max(np.asarray(omega))):.6g}")
    try:
        jnp.broadcast_shapes(jnp.shape(omega), jnp.shape(phi))
    except ValueError:
        raise ValueError(f"omega {jnp.shape(omega)} and phi {jnp.shape(phi)} do not broadcast") from None
    return chain_hosidf(chain, omega, n, phi, check_orbit=where if check_orbit else None)


def hosidf(element: ResetElement, omega, n: int = 1, phi=0.0):
    """n-th HOSIDF of a reset element, complex128, broadcast over ``omega`` and ``phi``.

    The same as ``element.hosidf(omega, n, phi)``.

    Parameters
    ----------
    element : ResetElement
    omega : array_like
        Input frequency in rad/s, > 0.
    n : int
        Harmonic number >= 1 (static). Even harmonics are exactly zero.
    phi : array_like
        Phase lead of the reset signal over the input, rad, finite. Resets happen where
        ``sin(omega t + phi) = 0``.

    Returns
    -------
    jax.Array
        ``H_n(omega, phi)``; the n-th output harmonic is ``|H_n| sin(n omega t + angle H_n)``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> h = cloc_jax.hosidf(cloc_jax.clegg(), 1.0)
    >>> round(float(np.degrees(np.angle(h))) + 90, 1)  # Clegg's phase lead over 1/s
    51.9
    """
    from ._reset_element import ResetElement

    check_type("element", element, ResetElement, "e.g. cloc_jax.fore or cloc_jax.clegg; for a CgLp use "
               "cloc_jax.cglp_hosidf, for a Loop cloc_jax.open_loop_hosidf")
    return element.hosidf(omega, n, phi)
