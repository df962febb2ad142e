"""Does a simulated periodic response attract? The Floquet multipliers of the loop's period map.

A sine-driven reset loop that looks periodic in a simulation need not be in a steady state that
attracts: an unstable linear loop started on its periodic orbit stays there for many periods
before rounding errors grow (``||e||`` of consecutive periods then agree to 1e-9). This module
decides it from the reset instants of one simulated period alone, independently of the
simulator's states.

Orbit. With the reference generator ``g = a [sin, cos]`` appended, the closed loop of
:func:`cloc_jax.closed_loop` flows as ``z' = M z``, ``M = [[A, B e_1^T], [0, omega [[0, 1], [-1, 0]]]]``,
and a reset maps ``x -> J x``. For given reset instants ``tau_1 < ... < tau_m`` in ``[0, T)`` the
period map is affine in ``x(0)``; its fixed point is the periodic orbit through those instants
(a linear solve), which gives the states ``x_k-`` just before each reset.

Multipliers. A perturbation ``dx`` moves the reset instant (the reset signal ``rl = c x + d r``
vanishes there), so each reset contributes the saltation matrix

    S_k = J + (f_k+ - J f_k-) c^T / (c . f_k- + d r'(tau_k)),   f_k-+ = A x_k-+ + B r(tau_k)

(the standard jump-map linearisation of a state-dependent event, e.g. Leine & Nijmeijer 2004,
"Dynamics and Bifurcations of Non-Smooth Mechanical Systems", Sect. 7), and the monodromy
matrix is ``Phi = e^{A (T - tau_m)} S_m ... S_1 e^{A tau_1}``. The orbit attracts (locally) when
every eigenvalue of ``Phi`` (Floquet multiplier) lies inside the unit circle. Without resets
``Phi = e^{A T}``: the base linear loop's stability.

numpy only (a Pade-13 matrix exponential, Higham 2005), so no program is compiled for it.
"""

from __future__ import annotations

import numpy as np

from ._closed_loop import closed_loop

__all__ = ["sine_orbit_multiplier"]

_THETA13 = 5.371920351148152  # Higham (2005), Table 2.3, m = 13
# Pade [13/13] coefficients of exp, b_0..b_13 (Higham 2005, eq. 2.3)
_B = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
      129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
      40840800.0, 960960.0, 16380.0, 182.0, 1.0)


def _expm(a):
    """Scaling and squaring with the degree-13 Pade approximant (Higham 2005, Algorithm 2.3)."""
    norm = float(np.max(np.sum(np.abs(a), axis=0))) if a.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / _THETA13)))) if norm > 0 else 0
    a = a / 2.0**s
    eye = np.eye(a.shape[0])
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    b = _B
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return r


def sine_orbit_multiplier(loop, omega: float, amplitude: float, reset_times) -> float:
    """Largest ``|Floquet multiplier|`` of ``loop`` driven by ``r = amplitude sin(omega t)`` on the
    periodic orbit whose resets (one period) fall at ``reset_times`` (s, in ``[0, 2 pi/omega)``).

    Parameters
    ----------
    loop : Loop
        Concrete loop (no plant delay).
    omega : float
        Reference frequency, rad/s.
    amplitude : float
        Reference amplitude.
    reset_times : array_like
        The reset instants within one period, measured from an instant where ``r`` rises through
        0 (the start of a period of ``sin``).

    Returns
    -------
    float
        < 1: the orbit attracts; ``inf`` where it cannot be shown (the orbit through these
        instants is not unique, a reset grazes the reset signal, or the arithmetic overflows).
    """
    return orbit_multiplier(loop_matrices(loop), omega, amplitude, reset_times)


def loop_matrices(loop) -> tuple:
    """``(A, B, J, c_rl, d_rl)`` of :func:`cloc_jax.closed_loop` as numpy arrays: what
    :func:`orbit_multiplier` needs, built once for many frequencies (a sweep)."""
    cl = closed_loop(loop)
    A, B, J = (np.asarray(m, np.float64) for m in (cl.A, cl.B, cl.J))
    c_rl, d_rl = (np.asarray(v, np.float64) for v in cl.row("rl"))
    return A, B, J, c_rl, d_rl


def orbit_multiplier(matrices, omega: float, amplitude: float, reset_times) -> float:
    """:func:`sine_orbit_multiplier` from the loop's :func:`loop_matrices`."""
    A, B, J, c_rl, d_rl = matrices
    n = A.shape[0]
    T = 2 * np.pi / omega
    taus = np.sort(np.asarray(reset_times, np.float64).reshape(-1))
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A
    M[:n, n] = B
    M[n, n + 1] = omega
    M[n + 1, n] = -omega
    R = np.eye(n + 2)
    R[:n, :n] = J
    hs = np.diff(np.concatenate([[0.0], taus, [T]]))
    with np.errstate(all="ignore"):
        flows = [_expm(M * h) for h in hs]
        P = flows[0]
        for E in flows[1:]:
            P = E @ R @ P
        g0 = np.array([0.0, amplitude])  # a [sin 0, cos 0]
        G = np.eye(n) - P[:n, :n]
        if not np.all(np.isfinite(P)) or np.linalg.cond(G) > 1e14:
            return float("inf")
        x0 = np.linalg.solve(G, P[:n, n:] @ g0)
        z = np.concatenate([x0, g0])
        phi = flows[0][:n, :n]
        for k, tau in enumerate(taus):
            z = flows[k] @ z if k == 0 else flows[k] @ (R @ z)
            x_minus, (s, c) = z[:n], z[n:]
            x_plus = J @ x_minus
            f_minus, f_plus = A @ x_minus + B * s, A @ x_plus + B * s
            rate = c_rl @ f_minus + d_rl * omega * c  # d/dt of rl = c x + d r just before the reset
            scale = np.abs(c_rl) @ np.abs(f_minus) + abs(d_rl * omega * c)
            if not abs(rate) > 1e-12 * scale:
                return float("inf")  # grazing: the reset instant does not depend smoothly on the state
            S = J + np.outer(f_plus - J @ f_minus, c_rl) / rate
            phi = flows[k + 1][:n, :n] @ S @ phi
        if not np.all(np.isfinite(phi)):
            return float("inf")
        return float(np.max(np.abs(np.linalg.eigvals(phi)))) if n else 0.0
