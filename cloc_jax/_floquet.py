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

Numerics. Everything runs in balanced coordinates (a power-of-two diagonal similarity of the
flow matrix, ``scipy.linalg.matrix_balance``; the multipliers are invariant under it): on the
paper's CLOC the raw flows over a fraction of a slow period lose the reset signal (``|rl| ~
1e-6`` at the resets of the orbit instead of ~1e-11). The rate ``c . f_k-`` in the denominator is
not taken as that dot product: its terms reach 1e13 on the paper's CLOC (the shaping filter's
fast last stage) and at a few Hz the rate is 1e-4 (it came out 57 times too large, or with the
wrong sign, or exactly 0, read as a graze). It is the central secant of ``rl`` along the exact
pre-reset flow over ``+-delta`` (``delta = 2.5e-5 T``, at most a quarter of the gap to the previous
reset), which agrees with the secants at ``4 delta`` and ``delta / 2.5`` to 0.5 % there and with the
dot product to 1e-5 where the dot product is well conditioned.

numpy only (a Pade-13 matrix exponential, Higham 2005), so no program is compiled for it.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ._closed_loop import closed_loop

__all__ = ["loop_matrices", "orbit_multiplier", "orbit_multipliers", "orbit_resets", "sine_orbit_multiplier"]

_SECANT = 2.5e-5  # half-width of the secant of rl at a reset, in periods
_RATE_NOISE = 100.0  # a rate within this many times its rounding bound is a graze
_THETA13 = 5.371920351148152  # Higham (2005), Table 2.3, m = 13
# Pade [13/13] coefficients of exp, b_0..b_13 (Higham 2005, eq. 2.3)
_B = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
      129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
      40840800.0, 960960.0, 16380.0, 182.0, 1.0)


def _expm(a):
    """``exp`` of each matrix of a stack ``a`` (..., n, n): scaling and squaring with the degree-13
    Pade approximant (Higham 2005, Algorithm 2.3), each matrix with its own number of squarings
    ``s``. One vectorized pass for a whole sweep's flows: numpy's
    per-call cost (a few us) times ~10 products per matrix was 0.12 s of a 64-frequency sweep."""
    a = np.asarray(a, np.float64)
    if a.size == 0:
        return np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    norm = np.max(np.sum(np.abs(a), axis=-2), axis=-1)  # the 1-norm of each matrix
    ok = np.isfinite(norm) & (norm > 0)
    s = np.where(ok, np.ceil(np.log2(np.where(ok, norm, 1.0) / _THETA13)), 0.0)
    s = np.maximum(s, 0.0).astype(np.int64)
    a = a / (2.0 ** s)[..., None, None]
    eye = np.eye(a.shape[-1])
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    b = _B
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    # the squarings: sorted by their count, the i-th squares only the prefix of matrices with s > i
    # (sum(s) products instead of max(s) per matrix: 8,412 instead of 15,325 on a 64-frequency sweep)
    shape = r.shape
    r, s = r.reshape((-1,) + shape[-2:]), s.reshape(-1)
    order = np.argsort(-s, kind="stable")
    rs, ss = r[order], s[order]
    for i in range(int(ss.max(initial=0))):
        k = int(np.count_nonzero(ss > i))
        rs[:k] = rs[:k] @ rs[:k]
    r[order] = rs
    return r.reshape(shape)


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
    return float(orbit_multipliers(matrices, [omega], amplitude, [reset_times])[0])


def orbit_multipliers(matrices, omegas, amplitude: float, reset_times) -> np.ndarray:
    """:func:`orbit_multiplier` at many frequencies at once (a sweep): ``omegas`` (F,) rad/s,
    ``reset_times`` a sequence of F arrays (each period's instants). The matrix exponentials of
    all frequencies are one vectorized computation; returns the F multipliers."""
    return np.array([res[0] for res in _orbits(matrices, omegas, amplitude, reset_times)])


def orbit_resets(matrices, omega: float, amplitude: float, reset_times):
    """``(rl, rate)`` of the periodic orbit at each reset instant (sorted), just before the reset:
    the reset signal (~0 when the instants are those of a periodic solution) and its time
    derivative (the central secant of the module docstring); arrays, NaN past a failure."""
    _, rl, rate = _orbits(matrices, [omega], amplitude, [reset_times])[0]
    m = len(np.asarray(reset_times).reshape(-1))
    pad = [np.nan] * (m - len(rl))
    return np.array(list(rl) + pad), np.array(list(rate) + pad)


def _setup(matrices, omega, reset_times):
    """Balanced flow data of one frequency: ``(M, R, c_aug, d, taus, deltas)`` and the flow
    times whose exponentials :func:`_orbit_group` needs: per reset the secant's two, the segment
    up to ``delta`` before it and ``delta`` (their product is the segment's flow), then the last
    segment (the last reset to ``T``)."""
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
    c_aug = np.concatenate([c_rl, [d_rl, 0.0]])
    # balanced coordinates z = D zb (D a power of two per state): Mb = D^-1 M D, Rb = D^-1 R D, cb = c D
    _, (d, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    M, R, c_aug = M * d[None, :] / d[:, None], R * d[None, :] / d[:, None], c_aug * d
    hs = np.diff(np.concatenate([[0.0], taus, [T]]))
    deltas = np.minimum(_SECANT * T, 0.25 * hs[:-1])
    times = np.concatenate([hs[:-1] - deltas, deltas, hs[-1:]])
    return (M, R, c_aug, d, taus, deltas), times


def _orbits(matrices, omegas, amplitude, reset_times):
    """``(multiplier, rl values, rates)`` of the orbit through each frequency's ``reset_times``:
    the exponentials of all frequencies as one stack, the orbits of the frequencies with the same
    number of resets as one vectorized pass (:func:`_orbit_group`)."""
    setups = [_setup(matrices, float(w), rt) for w, rt in zip(omegas, reset_times)]
    with np.errstate(all="ignore"):
        stack = [su[0][0][None] * su[1][:, None, None] for su in setups]
        flows = _expm(np.concatenate(stack)) if stack else None
    starts = np.cumsum([0] + [su[1].size for su in setups])
    groups = {}
    for i, (data, _) in enumerate(setups):
        groups.setdefault(data[4].size, []).append(i)
    out = [None] * len(setups)
    n = matrices[0].shape[0]
    for m, idx in groups.items():
        datas = [setups[i][0] for i in idx]
        exps = np.stack([flows[starts[i]:starts[i + 1]] for i in idx])
        for i, res in zip(idx, _orbit_group(n, m, datas, exps, amplitude)):
            out[i] = res
    return out


def _orbit_group(n, m, datas, exps, amplitude):
    """``(multiplier, rl values, rates)`` of G orbits with ``m`` resets each, from their
    :func:`_setup` data and the exponentials of their flow times (``exps``: (G, 2 m + 1, n + 2,
    n + 2)), vectorized over the G orbits; an orbit that fails (not unique, a graze, two resets
    at one instant, overflow) gets ``inf`` and the rl values and rates up to the failure."""
    M, R, c_aug, d = (np.stack([da[j] for da in datas]) for j in range(4))
    deltas = np.stack([da[5] for da in datas]).reshape(len(datas), m)
    E_bs, E_fs, last = exps[:, :m], exps[:, m:2 * m], exps[:, 2 * m]
    # the segments' flows exp(M h_k) = exp(M delta_k) exp(M (h_k - delta_k)), then the last segment
    flows = [E_fs[:, k] @ E_bs[:, k] for k in range(m)] + [last]
    G_n = len(datas)
    Ab, Jb, cb = M[:, :n, :n], R[:, :n, :n], c_aug[:, :n]
    eps = np.finfo(np.float64).eps
    inf = float("inf")
    alive = np.ones(G_n, bool)
    kept = np.full(G_n, m)  # rl values and rates kept for each orbit (those before its failure)
    rls, rates = np.zeros((G_n, m)), np.zeros((G_n, m))

    def mv(A, v):
        return (A @ v[..., None])[..., 0]

    with np.errstate(all="ignore"):
        P = flows[0]
        for E in flows[1:]:
            P = E @ R @ P
        g0 = np.stack([np.zeros(G_n), np.full(G_n, float(amplitude))], axis=1) / d[:, n:]  # a [sin 0, cos 0]
        G = np.eye(n) - P[:, :n, :n]
        finite = np.all(np.isfinite(P), axis=(1, 2))
        cond = np.full(G_n, inf)
        if np.any(finite):
            cond[finite] = np.linalg.cond(G[finite])
        alive &= finite & (cond <= 1e14)
        kept[~alive] = 0
        G_safe = np.where(alive[:, None, None], G, np.eye(n))
        x0 = np.linalg.solve(G_safe, mv(P[:, :n, n:], g0)[..., None])[..., 0]
        z = np.concatenate([x0, g0], axis=1)
        phi = flows[0][:, :n, :n]
        for k in range(m):
            start = z if k == 0 else mv(R, z)  # just after the previous reset (or at t = 0)
            z = mv(flows[k], start)
            x_minus = z[:, :n]
            x_plus = mv(Jb, x_minus)
            u = M[:, :n, n] * z[:, n:n + 1]
            f_minus, f_plus = mv(Ab, x_minus) + u, mv(Ab, x_plus) + u
            # d/dt of rl = c x + d r just before the reset: central secant on the pre-reset flow
            delta = deltas[:, k]
            two = alive & ~(delta > 0)  # two resets at one instant
            kept[two] = k
            alive &= ~two
            E_b, E_f = E_bs[:, k], E_fs[:, k]
            z_b, z_f = mv(E_b, start), mv(E_f, z)
            rate = (np.sum(c_aug * z_f, axis=1) - np.sum(c_aug * z_b, axis=1)) / (2 * delta)
            rls[:, k] = np.sum(c_aug * z, axis=1)
            rates[:, k] = rate
            noise = eps * (np.sum(np.abs(c_aug) * mv(np.abs(E_f), np.abs(z)), axis=1)
                           + np.sum(np.abs(c_aug) * mv(np.abs(E_b), np.abs(start)), axis=1))
            graze = alive & ~(np.abs(rate) > _RATE_NOISE * noise / (2 * delta))
            kept[graze] = k + 1  # grazing: the reset instant does not depend smoothly on the state
            alive &= ~graze
            S = Jb + (f_plus - mv(Jb, f_minus))[:, :, None] * cb[:, None, :] / rate[:, None, None]
            phi = flows[k + 1][:, :n, :n] @ S @ phi
        alive &= np.all(np.isfinite(phi), axis=(1, 2))
        mult = np.full(G_n, inf)
        if n == 0:
            mult[alive] = 0.0
        elif np.any(alive):
            mult[alive] = np.max(np.abs(np.linalg.eigvals(phi[alive])), axis=1)
    return [(float(mult[g]), [float(v) for v in rls[g, :kept[g]]], [float(v) for v in rates[g, :kept[g]]])
            for g in range(G_n)]
