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
from ._linalg import solve as _solve
from ._lti import LTI, evaluate_many
from ._pytree import pytree_dataclass, static, strong_leaves
from ._validate import as_float_array, check_finite, check_int, check_positive, is_concrete, require_x64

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
    """

    element: ResetElement | None
    shaping: LTI | None
    pre: LTI | None
    post: tuple
    gain: jax.Array | None
    takes_phase: bool = static(default=False)


def chain_hosidf_unchecked(chain: HosidfChain, omega, n=1, phi=0.0):
    """The chain's ``H_n`` (see :class:`HosidfChain`), traceable; ``n`` a Python int or a traced scalar."""
    omega = jnp.asarray(omega, jnp.float64)
    static_n = isinstance(n, int)
    if static_n and (n % 2 == 0 or (chain.element is None and n != 1)):
        return jnp.zeros(omega.shape, jnp.complex128)
    wn = omega if static_n and n == 1 else n * omega
    before = [b for b in (chain.pre, chain.shaping) if b is not None]
    values = evaluate_many([(b, 1j * omega) for b in before] + [(b, 1j * wn) for b in chain.post])
    pre = values.pop(0) if chain.pre is not None else None
    sf = values.pop(0) if chain.shaping is not None else None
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
    if pre is not None:  # v = |pre| sin(w t + angle pre): harmonic n scales by |pre|, shifts by n angle pre
        h = h * jnp.abs(pre) * jnp.exp(1j * n * jnp.angle(pre))
    return h if after is None else h * after


# Delta_rho = I + A_rho e^{A pi/omega} with a relative smallest singular value below this has no
# unique periodic orbit in float64 (Clegg with gamma = -1: Delta_rho = 0 up to rounding).
_RCOND_MIN = 1e-13


def _delta_rho_rcond(element: ResetElement, omega):
    def one(w):
        AE = element.A_rho @ expm(element.A * (jnp.pi / w))
        sv = jnp.linalg.svd(jnp.eye(AE.shape[0]) + AE, compute_uv=False)
        # Frobenius norm (>= the 2-norm, within sqrt(k)): a second batched SVD next to the first
        # could deadlock XLA:CPU (cloc_jax._linalg)
        return sv[-1] / (1.0 + jnp.linalg.norm(AE))

    return jax.vmap(one)(omega.reshape(-1))


# Concrete evaluations run in chunks of this many frequencies through one compiled program per
# chain structure, with the harmonic number as an argument: every n and every grid length reuse
# it (compilation, seconds, is what a first call costs; a chunk runs in milliseconds).
CHUNK = 256


@jax.jit
def _chunk(chain, omega, n, phi):
    return chain_hosidf_unchecked(chain, omega, n, phi)


@jax.jit
def _chunk_and_rcond(chain, omega, n, phi):
    return chain_hosidf_unchecked(chain, omega, n, phi), _delta_rho_rcond(chain.element, omega)


def _orbit_error(where: str) -> ValueError:
    return ValueError(
        f"{where}: the reset element has no unique periodic steady state at some of these "
        "frequencies (I + A_rho e^{A pi/omega} is singular, e.g. a Clegg integrator with "
        "gamma = -1, or an unstable BLS); choose A_rho with |gamma| < 1 or a Hurwitz A"
    )


def chain_hosidf(chain: HosidfChain, omega, n: int = 1, phi=0.0, *, check_orbit: str | None = None):
    """The chain's ``H_n``: concrete inputs in chunks through the shared program, traced ones inline.

    No input checks (the library's callers check). ``check_orbit``: the name to raise under
    when the element has no unique periodic orbit at some frequency (concrete inputs only).
    """
    if not is_concrete((chain, omega, phi)):
        return chain_hosidf_unchecked(chain, omega, n, phi)
    w, p = np.broadcast_arrays(np.asarray(omega, np.float64), np.asarray(phi, np.float64))
    shape, w, p = w.shape, w.reshape(-1), p.reshape(-1)
    size = w.size
    if size == 0:
        return jnp.zeros(shape, jnp.complex128)
    total = -(-size // CHUNK) * CHUNK
    w = np.concatenate([w, np.full(total - size, w[-1])])  # repeats a valid frequency
    p = np.concatenate([p, np.full(total - size, p[-1])])
    nn = np.float64(n)
    chain = strong_leaves(chain)
    parts, rcs = [], []
    for i in range(0, total, CHUNK):
        if check_orbit:
            h, rc = _chunk_and_rcond(chain, w[i:i + CHUNK], nn, p[i:i + CHUNK])
            rcs.append(rc)
        else:
            h = _chunk(chain, w[i:i + CHUNK], nn, p[i:i + CHUNK])
        if isinstance(h, jax.core.Tracer):  # concrete arguments inside someone's trace
            return chain_hosidf_unchecked(chain, omega, n, phi)
        parts.append(np.asarray(h))
    out = np.concatenate(parts)[:size].reshape(shape)
    if check_orbit:
        rc = np.concatenate([np.asarray(r) for r in rcs])
        if not (np.all(np.isfinite(out)) and np.all(rc > _RCOND_MIN)):
            raise _orbit_error(check_orbit)
    return jnp.asarray(out, jnp.complex128)  # with a dtype: a transfer, no per-shape kernel


def evaluate_hosidf(where: str, chain: HosidfChain, omega, n, phi=0.0, *, check_orbit: bool = False):
    """The checks every public HOSIDF entry point makes, then :func:`chain_hosidf`."""
    require_x64(where)
    n = check_int("n", n, minimum=1)
    omega = as_float_array("omega", omega)
    phi = as_float_array("phi", phi)
    check_positive("omega", omega, unit="rad/s")
    check_finite("phi", phi)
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
    return element.hosidf(omega, n, phi)
