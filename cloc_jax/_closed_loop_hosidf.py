"""Closed-loop HOSIDFs: higher-order sinusoidal-input sensitivity functions of a reset loop.

Source: van Eijk, Kostic, HosseinNia, "Frequency response analysis of general zero-crossing
reset control systems", IEEE Control Systems Letters 2025 (the Lur'e form below, cited without
equation numbers: every line is re-derived below for this library's conventions), and the closed-loop
HOSIDFs of Zhang, Kaczmarek, HosseinNia (arXiv:2206.00523, arXiv:2412.13086), whose form
``S_n = -L_n S_bl(j n omega) |S_1| e^{j n angle S_1}`` (``L_n`` the open-loop HOSIDF, ``S_bl`` the
base linear sensitivity) follows from the one below and is checked in the tests.

Loop (:class:`cloc_jax.Loop`)::

    r -> (+) e -> pre -> v -> [R: reset when SF(v) = 0] -> u_r -> post -> kp -> (+) -> plant -> y
          ^-                                                                  ^ d
          +------------------------------------------------------------------------------- y

(with an optional linear branch ``C_par`` from ``v`` to ``u_r``, parallel to ``R``: below.)

Lur'e form. The exogenous input ``w`` (reference ``r``, or an input disturbance ``d`` added to
the plant input), the reset element's input ``v`` and output ``u_r``, the performance output
``z``. With ``La = kp post P`` (everything after the reset element):

    reference:   v = pre r - pre La u_r,       z = e = r - La u_r
                 G_wy = pre,  G_uy = -pre La,  G_wz = 1,  G_uz = -La
    disturbance: v = -pre P d - pre La u_r,    z = y = P d + La u_r
                 G_wy = -pre P, G_uy = -pre La, G_wz = P, G_uz = La

Formulas (van Eijk et al. 2025; each line is re-derived below for this library's conventions):

    S1_wy = G_wy / (1 - G_uy H_1)                                   first harmonic of v
    S1_wz = G_wz + G_uz H_1 S1_wy  = G_wz / (1 - G_uy H_1)          first harmonic of z
    D_n   = H_n S1_wy e^{j (n - 1) angle S1_wy} / (1 - G_uy(n w) R_bl(n w))   odd n >= 3
    Sn_wy = G_uy(n w) D_n,   Sn_wz = G_uz(n w) D_n,                 even n: 0

with ``H_n = hosidf(R, omega, n, phi)`` at ``phi = angle SF(j omega)`` (the closed form of
:mod:`cloc_jax._hosidf`, evaluated for all n at once), ``R_bl`` the reset element's base linear
system, ``G(n w)`` short for ``G(j n omega)``. The input disturbance acts as the reference
``r' = -P d`` (homogeneity, time invariance): ``PS_n = -S_n |P| e^{j n angle(-P)}`` exactly, for
the prediction and for the true steady state alike. ``S1_wz`` is computed in its second form,
equal to the first because ``G_uz G_wy = G_uy G_wz`` for both inputs: the first subtracts two
terms of size ~1 where ``|L_1| >> 1`` and loses ``log10 |L_1|`` digits (5 at 1 Hz for the paper's
CLOC).

Convention (that of :func:`cloc_jax.hosidf`): the input is ``w = sin(omega t)``; a harmonic
written ``|X| sin(n omega t + angle X)`` has phasor ``X``. A linear block maps phasors by
multiplication. The reset element is homogeneous and time-invariant: for input
``a sin(omega t + theta)`` (a > 0) with resets at the zero crossings of
``SF(v) = a |SF| sin(omega t + theta + angle SF)``, its n-th output harmonic is
``a H_n(omega, angle SF) e^{j n theta}`` = ``H_n V e^{j (n-1) angle V}`` for the phasor ``V``.

Derivation. Write ``u_r = R_bl v + q`` where ``q`` is the response of the reset element's
output map to the impulses of the resets (``x_r`` jumps by ``(A_rho - I) x_r(t_k)``). Each
harmonic of the loop then satisfies ``V_n = G_wy W [n = 1] + G_uy (R_bl V_n + Q_n)``. The
approximation (A1) is that ``q`` is the one the reset element would produce for the pure
sinusoid ``V_1``: its reset instants are the zero crossings of the first harmonic of the reset
signal, ``SF(j omega) V_1`` (so ``phi = angle SF(j omega)`` relative to ``V_1``), and its jumps are
those of the open-loop steady state under ``V_1``. Then ``R_bl V_1 + Q_1 = H_1 V_1`` gives the
first line (the describing-function loop ``1 + L_1``, ``L_1`` = :func:`cloc_jax.open_loop_hosidf`),
and for ``n >= 3`` (``R_bl`` adds nothing at ``n omega`` to a pure sinusoid) ``Q_n = H_n V_1
e^{j (n-1) angle V_1}`` circulates through the base linear loop: ``U_n = Q_n / (1 - G_uy R_bl)``,
which is ``D_n``. The error's first harmonic is the DF sensitivity ``1/(1 + L_1)``.

Generalized structure (Zhang, Kaczmarek, HosseinNia, arXiv:2412.13086): a linear branch
``C_par`` from ``v`` to ``u_r`` in parallel with ``R`` (``Loop.parallel``), ``u_r = R v + C_par v``.
The Lur'e element is then ``N = R + C_par`` (input ``v``, output ``u_r``; the G's above are
unchanged). The branch never resets, so ``u_r = (R_bl + C_par) v + q`` with the same impulse
response ``q`` and the derivation holds with ``N``'s HOSIDFs, ``H_1 + C_par(j w)`` and ``H_n``
(n >= 3: a linear branch adds no harmonic to a sinusoid), and ``N``'s base linear system
``R_bl + C_par``:

    S1_wy = G_wy / (1 - G_uy (H_1 + C_par))
    D_n   = H_n S1_wy e^{j (n - 1) angle S1_wy} / (1 - G_uy(n w) (R_bl + C_par)(n w))   odd n >= 3

The TU Delft toolbox's form (``convertToLure_SF``: ``R`` alone is the nonlinearity, the branch
sits in the base linear loop, ``G'_wz = 1/(1 + pre La C_par)``, ``G'_uz = -La G'_wz``,
``G'_wy = pre G'_wz``, ``G'_uy = pre G'_uz`` for the reference) is the same: multiplying
numerator and denominator by ``1 + pre La C_par`` gives ``S1_wy = pre / (1 + pre La (H_1 +
C_par))`` and ``Sn_wy = -pre La D_n`` in both. (A branch with an integrator is fine here: only
``C_par(j n w)`` enters, and the closed loop, not the branch, must have a periodic orbit.)

Assumptions (where the prediction can be trusted):
- (A1) above; in particular exactly two resets per period, half a period apart. The
  reconstructed reset signal ``sum_n SF(j n w) Sn_wy`` is counted on ``n_grid`` samples:
  ``two_resets`` where it crosses zero exactly twice. The count is that of the truncated
  prediction: it resolves crossings about ``T / (2 n_max)`` apart, not the reset-triggered
  re-crossings that the exact judge finds within 1e-6 .. 1e-3 T of a reset for the paper's
  CLOC (they change ||e||_2 by ~0.2 %, measured at 0.7 .. 0.95 f_c). Where the exact signal
  crosses four times, the reconstructed one can still cross twice (measured: CLOC at 0.095
  and 0.3 f_c, FORE at 0.4 .. 0.53 f_c); there ``rl_distortion`` exceeded 0.1, hence
  ``trusted = two_resets & (rl_distortion <= 0.1)``.
- A periodic steady state with the input's period exists and is unique (the loop is
  stable/convergent, see :func:`cloc_jax.hbeta_test`).
- The plant's input delay enters through ``P(j n omega)`` (the Lur'e form holds with it).

How far to trust it (measured against the exact periodic steady state of
``tests/closed_loop_reference.py`` on the paper's CLOC and on its CgLp without shaping filter
(FORE, gamma = 0) in the PID loop, crossover f_c = 100 Hz, n_max = 15; error = largest
``| |S_n| - |S_n,exact| | / |S_1,exact|`` over n = 1..15; ||e||_2 and the peak behave alike):

- above 3 f_c: <= 3.4e-3, falling like the square of ``rl_distortion`` (<= 5e-4 above 5 f_c);
- 1.7 .. 3 f_c: <= 2.6e-2;
- crossover, 0.5 .. 1.7 f_c: up to 0.14 (CLOC at 0.95 f_c, where |S_1| = 2.3 amplifies the error
  of the describing function) and 0.067 (FORE, two resets); FORE at 0.4 .. 0.7 f_c: 0.3 (the
  exact reset signal crosses four times, the prediction's twice: ``trusted`` is False there);
- below: 3e-5 .. 6e-3 where ``trusted``; up to 0.2 (CLOC) and 1.3 (FORE) in the multi-reset
  band 0.1 .. 0.4 f_c, where ``trusted`` is False.
For a linear loop the prediction is exact (1e-10 against the judge).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import closed_loop
from ._expm import expm
from ._frd import FRDPlant, check_frd_range, evaluate_blocks, highest_odd
from ._hosidf import OMEGA_MAX
from ._linalg import solve as _solve
from ._loop import Loop
from ._lti import evaluate_many
from ._nonlinearity import nonlinearity_measure
from ._pytree import pytree_dataclass, static, strong_leaves
from ._reset_element import base_linear_system
from ._validate import as_float_array, check_int, check_positive, check_type, is_concrete, require_x64

#: ``trusted`` needs ``rl_distortion`` at most this (measured: the exact reset signal had four
#: crossings where the prediction's had two only at distortions 0.104 .. 0.57; the largest
#: distortion among the correctly predicted two-reset cases was 0.30).
DISTORTION_LIMIT = 0.1

__all__ = ["ClosedLoopHOSIDF", "closed_loop_hosidf", "closed_loop_hosidf_unchecked", "pseudo_sensitivity",
           "pseudo_sensitivity_unchecked"]


@pytree_dataclass
class ClosedLoopHOSIDF:
    """Predicted closed-loop harmonics at each input frequency (closed-loop HOSIDFs).

    Arrays have shape ``omega.shape + (n_max,)`` where a harmonic index is involved; index
    ``n - 1`` holds harmonic ``n`` (even harmonics are exactly zero).

    Attributes
    ----------
    omega : jax.Array
        Input frequencies in rad/s (float64, the shape of the ``omega`` given).
    S : jax.Array
        complex128, shape ``omega.shape + (n_max,)``: reference-to-error harmonics ``S_n(omega)``
        (phasor of harmonic ``n`` of ``e`` per unit ``r = sin(omega t)``); ``S[..., 0]`` is the
        DF sensitivity ``1/(1 + L_1)``.
    PS : jax.Array
        complex128, same shape: harmonics of ``y`` per unit input disturbance
        ``d = sin(omega t)`` added at the plant input.
    V : jax.Array
        complex128, same shape: reference-to-``v`` harmonics (the reset element's input,
        ``Sn_wy`` of the module docstring).
    RL : jax.Array
        complex128, same shape: reference-to-reset-signal harmonics ``SF(j n omega) V_n``
        (equal to ``V`` when the loop has no shaping filter).
    resets_per_period : jax.Array
        Integer, shape ``omega.shape``: zero crossings per period of the reconstructed reset
        signal ``sum_n Im(RL_n e^{j n theta})`` (reference input), counted on ``n_grid`` samples;
        0 for a linear loop.
    resets_per_period_ps : jax.Array
        The same for the disturbance input (reconstructed from ``SF(j n omega)`` times the
        d -> v harmonics).
    n_max : int
        Number of harmonics held, ``1..n_max`` (static pytree field; default 1).
    is_reset : bool
        False for a linear loop, where the prediction is exact and no reset happens (static;
        default True).
    bls_stable : bool or None
        The base linear closed loop is asymptotically stable (static; computed by
        :func:`closed_loop_hosidf` for concrete loops, None where unknown, e.g. under a trace).

    Notes
    -----
    ``S, PS, omega = result`` unpacks like python-control's response objects.
    """

    omega: jax.Array
    S: jax.Array
    PS: jax.Array
    V: jax.Array
    RL: jax.Array
    resets_per_period: jax.Array
    resets_per_period_ps: jax.Array
    n_max: int = static(default=1)
    is_reset: bool = static(default=True)
    bls_stable: bool | None = static(default=None)

    def __iter__(self):
        return iter((self.S, self.PS, self.omega))

    @property
    def two_resets(self):
        """True where the reconstructed reset signal crosses zero exactly twice per period."""
        return self.resets_per_period == 2

    @property
    def two_resets_ps(self):
        """``two_resets`` for the input-disturbance response (``resets_per_period_ps == 2``)."""
        return self.resets_per_period_ps == 2

    @property
    def rl_distortion(self):
        """RMS of the reconstructed reset signal's harmonics above the first, relative to the
        first: how far the reset signal is from the sinusoid whose zero crossings (A1) uses."""
        a = jnp.abs(self.RL) ** 2
        return jnp.sqrt(jnp.sum(a[..., 1:], -1) / jnp.where(a[..., 0] > 0, a[..., 0], 1.0))

    @property
    def trusted(self):
        """Where the prediction can be used: a base linear closed loop shown to be stable
        (``bls_stable``: a periodic steady state exists and attracts, assumption (A2) of the module
        docstring; nowhere when unknown), ``two_resets`` and ``rl_distortion <= DISTORTION_LIMIT``
        (every frequency of a stable linear loop, where it is exact). The distortion limit catches
        the measured cases where the reconstructed signal crosses twice but the exact one four
        times (tests/test_closed_loop_hosidf.py)."""
        if self.bls_stable is not True:
            return jnp.zeros(jnp.shape(self.omega), bool)
        if not self.is_reset:
            return jnp.ones(jnp.shape(self.omega), bool)
        return self.two_resets & (self.rl_distortion <= DISTORTION_LIMIT)

    @property
    def df(self):
        """The DF-only sensitivity ``S_1 = 1/(1 + L_1)`` (complex)."""
        return self.S[..., 0]

    @property
    def e_rms_ratio(self):
        """Predicted ``||e||_2 / ||r||_2`` over a period: ``sqrt(sum_n |S_n|^2)`` (Parseval)."""
        return jnp.sqrt(jnp.sum(jnp.abs(self.S) ** 2, axis=-1))

    @property
    def y_rms_ratio(self):
        """Predicted ``||y||_2 / ||d||_2``: ``sqrt(sum_n |PS_n|^2)``."""
        return jnp.sqrt(jnp.sum(jnp.abs(self.PS) ** 2, axis=-1))

    @property
    def nonlinearity(self):
        """Predicted share of the error's energy above the first harmonic (0: linear)."""
        return nonlinearity_measure(self.S)

    def __repr__(self) -> str:
        return f"ClosedLoopHOSIDF(n_omega={int(np.size(self.omega))}, n_max={self.n_max})"


def _blocks(loop: Loop, s):
    """pre, La = kp post P, P, R_bl, SF at complex frequencies ``s`` (any shape), in one solve."""
    blocks = [loop.pre, loop.post, loop.plant]
    if loop.is_reset:
        blocks.append(base_linear_system(loop.reset))
        if loop.shaping is not None:
            blocks.append(loop.shaping)
    pairs = [(b, s) for b in blocks]
    if isinstance(loop.plant, FRDPlant):  # data read only where used: n = 1, and odd n of a reset loop
        n = np.arange(1, s.shape[-1] + 1)
        pairs[2] = (loop.plant, jnp.where((n == 1) | ((n % 2 == 1) & loop.is_reset), s, s[..., :1]))
    values = evaluate_blocks(pairs) + [jnp.ones_like(s)] * (5 - len(blocks))
    pre, post, plant, rbl, sf = values
    return pre, loop.kp * post * plant, plant, rbl, sf


def _hosidf_odd(element, omega, phi, n_max: int):
    """``H_n(omega, phi)`` for n = 1..n_max (even n: 0), shape ``omega.shape + (n_max,)``.

    The closed form of :mod:`cloc_jax._hosidf` (module docstring there), evaluated for all n
    at once: one matrix exponential per frequency instead of one per harmonic, which keeps the
    compiled program small. Checked against :func:`cloc_jax.hosidf` in the tests."""
    A, B, C, D, Ar = element.A, element.B, element.C, element.D, element.A_rho
    k = A.shape[0]
    eye = jnp.eye(k)
    ns = jnp.arange(1, n_max + 1, dtype=jnp.float64)

    def one(w, p):  # plain-jnp solves: batched LAPACK calls can deadlock XLA:CPU (cloc_jax._linalg)
        P1 = _solve(1j * w * eye - A, B.astype(jnp.complex128))  # particular solution
        xp0 = jnp.imag(P1 * jnp.exp(-1j * p))
        E = expm(A * (jnp.pi / w))
        z0 = -_solve(eye + Ar @ E, (eye - Ar) @ xp0)  # z(t0+), Delta_rho^{-1}
        rhs = ((eye + E) @ z0).astype(jnp.complex128)[:, 0]
        Pn = _solve(1j * ns[:, None, None] * w * eye - A, jnp.broadcast_to(rhs, (n_max, k)))  # (n_max, k)
        h = 2j * (w / jnp.pi) * jnp.exp(1j * ns * p) * (Pn @ C[0])
        h = h.at[0].add((C @ P1)[0, 0] + D[0, 0])
        return jnp.where(ns % 2 == 1, h, 0.0)

    return jax.vmap(one)(omega, phi)


def _table(n_max: int, n_grid: int):
    """``e^{j n theta_i}``, n = 1..n_max, theta_i = 2 pi i / n_grid (built in the program, not
    embedded as a constant)."""
    n = jnp.arange(1, n_max + 1, dtype=jnp.float64)[:, None]
    theta = (2 * jnp.pi / n_grid) * jnp.arange(n_grid, dtype=jnp.float64)[None, :]
    return jnp.exp(1j * n * theta)


def _count_crossings(harm, n_grid: int):
    """Sign changes over one period of ``sum_n Im(harm_n e^{j n theta})``, theta on a grid."""
    sig = jnp.imag(harm @ _table(harm.shape[-1], n_grid))
    pos = sig >= 0
    return jnp.sum(pos != jnp.roll(pos, 1, axis=-1), axis=-1)


def _integer_powers(x, k):
    """``x ** k[j]`` for static non-negative integers ``k``, shape ``x.shape + (len(k),)``.

    The squarings and products of ``lax.integer_pow`` (lowest bit first), vectorised over the
    exponents: one set of array operations instead of one power per harmonic (compile time)."""
    k = np.asarray(k)
    acc = jnp.ones(x.shape + k.shape, x.dtype)
    sq = x[..., None]
    for bit in range(int(k.max()).bit_length()):
        acc = jnp.where((k >> bit) & 1 == 1, acc * sq, acc)
        sq = sq * sq
    return acc


def _lure(is_reset: bool, n_max: int, H, pre, la, plant, rbl, which: str):
    """Harmonics (v, z) for one input: the formulas of the module docstring, all n at once."""
    pre1, p1 = pre[..., 0], plant[..., 0]
    guy = -pre * la  # G_uy(j n w), all n
    if which == "r":
        gwy, gwz, guz = pre1, jnp.ones_like(pre1), -la
    else:
        gwy, gwz, guz = -pre1 * p1, p1, la
    h1 = H[..., 0]
    den = 1.0 - guy[..., 0] * h1
    s1 = gwy / den  # S1_wy (van Eijk et al. 2025)
    z1 = gwz / den  # S1_wz = G_wz + G_uz H_1 S1_wy, in the form without cancellation (docstring)
    mag = jnp.abs(s1)
    unit = s1 / jnp.where(mag > 0, mag, 1.0)  # e^{j angle S1_wy}
    n = np.arange(1, n_max + 1)
    d = H * s1[..., None] * _integer_powers(unit, n - 1) / (1.0 - guy * rbl)  # D_n
    higher = (n % 2 == 1) & (n >= 3) & is_reset  # even harmonics vanish, a linear loop has none
    v = jnp.where(higher, guy * d, 0.0).at[..., 0].set(s1)  # Sn_wy
    z = jnp.where(higher, guz * d, 0.0).at[..., 0].set(z1)  # Sn_wz
    return v, z


def closed_loop_hosidf_unchecked(loop: Loop, omega, n_max: int = 15, n_grid: int = 1024) -> ClosedLoopHOSIDF:
    """:func:`closed_loop_hosidf` without input checks (for jit/grad/vmap)."""
    omega = jnp.asarray(omega, jnp.float64)
    shape = omega.shape
    w = omega.reshape(-1)
    n = jnp.arange(1, n_max + 1, dtype=jnp.float64)
    s = 1j * w[:, None] * n[None, :]
    pre, la, plant, rbl, sf = _blocks(loop, s)
    if loop.is_reset:
        # phi = angle SF(j omega), eq. (varphi_sf): the first column of SF(j n omega)
        phi = jnp.angle(sf[:, 0]) if loop.shaping is not None else jnp.zeros_like(w)
        H = _hosidf_odd(loop.reset, w, phi, n_max)
    else:
        H = jnp.zeros(w.shape + (n_max,), jnp.complex128).at[:, 0].set(1.0)
    if loop.parallel is not None:  # generalized structure: R + C_par is the Lur'e element (module docstring)
        cpar = evaluate_many([(loop.parallel, s)])[0]
        H = H.at[:, 0].add(cpar[:, 0])  # H_1 -> H_1 + C_par(j w); H_n, n >= 3, unchanged
        rbl = rbl + cpar  # R_bl -> R_bl + C_par: the harmonics circulate through the branch too
    v, e = _lure(loop.is_reset, n_max, H, pre, la, plant, rbl, "r")
    vd, y = _lure(loop.is_reset, n_max, H, pre, la, plant, rbl, "d")
    rl, rld = sf * v, sf * vd
    if loop.is_reset:
        cnt, cnt_d = _count_crossings(rl, n_grid), _count_crossings(rld, n_grid)
    else:
        cnt = cnt_d = jnp.zeros(w.shape, jnp.int32)

    def rs(a):
        return a.reshape(shape + a.shape[1:])

    return ClosedLoopHOSIDF(omega, rs(e), rs(y), rs(v), rs(rl), rs(cnt), rs(cnt_d), n_max, loop.is_reset)


_compiled = jax.jit(closed_loop_hosidf_unchecked, static_argnums=(2, 3))


def _bls_stable(loop: Loop) -> bool | None:
    """Every eigenvalue of the base linear closed loop in the open left half-plane (numpy); None for
    an FRD plant (frequency-response data have no eigenvalues: stability is not decided)."""
    if isinstance(loop.plant, FRDPlant):
        return None
    A = np.asarray(closed_loop(loop).A)
    return bool(A.size == 0 or np.all(np.linalg.eigvals(A).real < 0))


def _check(where, loop, omega, n_max, n_grid):
    require_x64(where)
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    n_max = check_int("n_max", n_max, minimum=1)
    n_grid = check_int("n_grid", n_grid, minimum=8 * n_max)
    omega = as_float_array("omega", omega)
    check_positive("omega", omega, unit="rad/s")
    if omega.size == 0:
        raise ValueError("omega must contain at least one frequency (rad/s, > 0)")
    if is_concrete(omega) and np.any(n_max * np.asarray(omega) > OMEGA_MAX):
        raise ValueError(f"omega must be <= {OMEGA_MAX:.0e} / n_max rad/s (n_max = {n_max}; the resolvents overflow "
                         f"beyond), got {float(np.max(np.asarray(omega))):.6g}")
    if isinstance(loop.plant, FRDPlant) and is_concrete(omega):  # the data must cover every harmonic used
        top = highest_odd(n_max) if loop.is_reset else 1
        check_frd_range(where, loop.plant, np.asarray(omega), 1)
        check_frd_range(where, loop.plant, top * np.asarray(omega), top)
    return omega, n_max, n_grid


def _check_finite_result(where, omega, *arrays):
    """A prediction with NaN/inf (overflow, a singular reset-element orbit) is refused, not returned."""
    for a in arrays:
        a = np.asarray(a)
        bad = ~np.isfinite(a.reshape(np.size(omega), -1)).all(axis=1)
        if np.any(bad):
            w = float(np.asarray(omega).reshape(-1)[np.argmax(bad)])
            raise ValueError(f"{where}: the prediction is not finite at omega = {w:.6g} rad/s (the reset element has "
                             "no unique periodic steady state there, or that frequency is outside the loop's range)")


# Concrete inputs run in chunks of this many frequencies through one compiled program per
# (loop structure, n_max, n_grid), so any number of frequencies reuses it (compilation takes
# seconds, a chunk milliseconds). The last chunk repeats its last frequency.
CHUNK = 128


def _chunks(omega):
    """Flat float64 numpy frequencies padded to a multiple of :data:`CHUNK`, and the count."""
    flat = np.asarray(omega, np.float64).reshape(-1)
    total = -(-flat.size // CHUNK) * CHUNK
    return np.concatenate([flat, np.full(total - flat.size, flat[-1])]), flat.size


def _run_chunks(fn, flat, count, shape):
    """``fn(chunk)`` over the chunks, each leaf cut to ``count`` and shaped ``shape + ...`` (numpy
    assembly: eager jnp slicing would compile a kernel per grid length)."""
    parts = [fn(flat[i:i + CHUNK]) for i in range(0, flat.size, CHUNK)]

    def join(*xs):
        if any(isinstance(x, jax.core.Tracer) for x in xs):  # concrete arguments inside someone's trace
            return jnp.concatenate(xs)[:count].reshape(shape + xs[0].shape[1:])
        out = np.concatenate([np.asarray(x) for x in xs])[:count].reshape(shape + xs[0].shape[1:])
        return jnp.asarray(out, out.dtype)  # with a dtype: a transfer, no per-shape kernel

    return jax.tree_util.tree_map(join, *parts)


def closed_loop_hosidf(loop: Loop, omega, n_max: int = 15, n_grid: int = 1024) -> ClosedLoopHOSIDF:
    """Predicted closed-loop harmonics (higher-order sinusoidal-input sensitivity functions).

    Parameters
    ----------
    loop : Loop
        A loop with at most one reset element (a linear loop gives ``S = 1/(1 + L)`` exactly).
    omega : array_like
        Input frequencies in rad/s, > 0 (any shape).
    n_max : int
        Highest harmonic (static), >= 1. 15 keeps the truncation of ``||e||_2`` below ~1e-4
        relative for the paper's loops (measured in the tests).
    n_grid : int
        Samples per period for counting the reconstructed reset signal's zero crossings
        (static), >= 8 n_max.

    Returns
    -------
    ClosedLoopHOSIDF
        ``S`` (r -> e), ``PS`` (d -> y), ``V``, ``RL``, resets per period and the flags
        ``two_resets`` / ``trusted``; ``e_rms_ratio``, ``nonlinearity``.

    Notes
    -----
    Differentiable in every parameter of ``loop`` (``closed_loop_hosidf_unchecked`` inside a
    trace); the reset count is piecewise constant. Formulas, conventions and assumptions are
    in the module docstring. An FRD plant (:class:`cloc_jax.FRDPlant`) is read at ``n omega`` for
    ``n = 1`` and every odd ``n <= n_max`` (exact where its grid holds them, interpolated between
    its points, a ValueError above it); its base linear loop's stability is not decided from
    data, so ``bls_stable`` is None and ``trusted`` False.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> res = cloc_jax.closed_loop_hosidf(cloc_jax.paper_example("cloc"), 2 * np.pi * 1000.0)
    >>> bool(res.two_resets), round(float(res.e_rms_ratio), 3)
    (True, 1.008)
    """
    omega, n_max, n_grid = _check("closed_loop_hosidf", loop, omega, n_max, n_grid)
    if not is_concrete((loop, omega)):
        return closed_loop_hosidf_unchecked(loop, omega, n_max, n_grid)
    flat, count = _chunks(omega)
    loop = strong_leaves(loop)
    res = _run_chunks(lambda w: _compiled(loop, w, n_max, n_grid), flat, count, jnp.shape(omega))
    if not isinstance(res.S, jax.core.Tracer):
        _check_finite_result("closed_loop_hosidf", omega, res.S, res.PS, res.V)
    return dataclasses.replace(res, bls_stable=_bls_stable(loop))


def _peak(harm, n_grid: int):
    """max_t |sum_n Im(harm_n e^{j n w t})|: grid argmax, then Newton steps on the derivative."""
    n_max = harm.shape[-1]
    k = jnp.arange(1, n_max + 1, dtype=jnp.float64)
    sig = jnp.imag(harm @ _table(n_max, n_grid))
    i = jnp.argmax(jnp.abs(sig), axis=-1)
    th = jax.lax.stop_gradient(2 * jnp.pi * i / n_grid)
    for _ in range(3):  # Newton on d/dtheta sum Im(c e^{j k th}) = sum k Re(c e^{j k th})
        ph = jnp.exp(1j * k * th[..., None])
        d1 = jnp.sum(jnp.real(k * harm * ph), -1)
        d2 = -jnp.sum(jnp.imag(k**2 * harm * ph), -1)
        step = jnp.where(d2 != 0, d1 / jnp.where(d2 != 0, d2, 1.0), 0.0)
        step = jnp.clip(step, -np.pi / n_grid, np.pi / n_grid)
        th = jax.lax.stop_gradient(th - step)
    val = jnp.abs(jnp.sum(jnp.imag(harm * jnp.exp(1j * k * th[..., None])), -1))
    return jnp.maximum(val, jnp.max(jnp.abs(sig), -1))


def pseudo_sensitivity_unchecked(loop: Loop, omega, n_max: int = 15, n_grid: int = 1024, which: str = "S"):
    """:func:`pseudo_sensitivity` without input checks (for jit/grad/vmap)."""
    res = closed_loop_hosidf_unchecked(loop, omega, n_max, n_grid)
    harm = res.S if which == "S" else res.PS
    return _peak(harm, n_grid)


_peak_compiled = jax.jit(_peak, static_argnums=1)


def pseudo_sensitivity(loop: Loop, omega, n_max: int = 15, n_grid: int = 1024, which: str = "S"):
    """Peak over one period of the predicted steady-state output, per unit input amplitude.

    ``which="S"``: ``max_t |e(t)|`` for ``r = sin(omega t)`` (the pseudo-sensitivity);
    ``which="PS"``: ``max_t |y(t)|`` for an input disturbance ``d = sin(omega t)``. The signal is
    the sum of the predicted harmonics ``1..n_max`` of :func:`closed_loop_hosidf`; the peak is
    found on ``n_grid`` samples per period and refined by Newton's method on its derivative
    (accurate to round-off for the truncated sum). Trust it where ``trusted`` holds.

    Parameters
    ----------
    loop : Loop
        A loop with at most one reset element (as for :func:`closed_loop_hosidf`).
    omega : array_like
        Input frequencies in rad/s, > 0 (any shape).
    n_max : int
        Highest harmonic summed (static), >= 1; default 15.
    n_grid : int
        Samples per period for the coarse peak search (static), >= 8 n_max; default 1024.
    which : {"S", "PS"}
        ``"S"`` (default): reference to error; ``"PS"``: input disturbance to output.

    Returns
    -------
    jax.Array
        float64, shape of ``omega``: ``max_t |e(t)|`` (or ``max_t |y(t)|``) over one period of
        the predicted steady state, per unit input amplitude (dimensionless for ``"S"``).

    Raises
    ------
    ValueError
        ``which`` not ``"S"``/``"PS"``, ``omega`` not > 0 and finite or empty, ``n_max < 1``
        or ``n_grid < 8 n_max``.
    TypeError
        ``n_max`` or ``n_grid`` not a Python int.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> peak = cloc_jax.pseudo_sensitivity(cloc_jax.paper_example("cloc"), 2 * np.pi * 1000.0)
    >>> round(float(peak), 3)
    1.009
    """
    if which not in ("S", "PS"):
        raise ValueError(f"which must be 'S' (reference to error) or 'PS' (input disturbance to output), got {which!r}")
    omega, n_max, n_grid = _check("pseudo_sensitivity", loop, omega, n_max, n_grid)
    if not is_concrete((loop, omega)):
        return pseudo_sensitivity_unchecked(loop, omega, n_max, n_grid, which)

    loop = strong_leaves(loop)

    def chunk(w):
        res = _compiled(loop, w, n_max, n_grid)
        return _peak_compiled(res.S if which == "S" else res.PS, n_grid)

    flat, count = _chunks(omega)
    out = _run_chunks(chunk, flat, count, jnp.shape(omega))
    if not isinstance(out, jax.core.Tracer):
        _check_finite_result("pseudo_sensitivity", omega, out)
    return out
