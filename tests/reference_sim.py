"""Event-exact reference simulator for reset loops (numpy/scipy only), the judge of cloc_jax.simulate.

Independent of cloc_jax's simulator and of :func:`cloc_jax.closed_loop`: it reads the loop's
blocks from the :class:`cloc_jax.Loop` pytree and assembles the closed loop itself, in
descriptor form. With block states ``X = [pre, reset, post, plant, shaping]`` and the
algebraic signals ``S = [e, v, u_r, q, u, y, rl]``:

    e = r - y,  v = C_pre x + D_pre e,  u_r = C_R x + D_R v,  q = C_post x + D_post u_r,
    u = kp q,   y = C_P x + D_P u,      rl = C_SF x + D_SF v     (rl = v without a shaping filter)

(a parallel branch ``Loop.parallel`` appends its states to ``X`` and adds ``C_par x + D_par v`` to ``u_r``)

is ``(I - F) S = G X + H r``, solved once by ``numpy.linalg.solve``; then ``X' = A_blk X + B_blk S``.

The reference ``r`` is produced by a generator appended to the state (step: one state, ``r' = 0``;
sine: ``[A cos(w t + p), A sin(w t + p)]``, ``r`` the second), so between resets the state is
``expm(M t) z`` (scipy). Crossings of ``rl`` are searched on a time grid that restarts at each
reset with a geometric ladder of step lengths (``h_min, 2 h_min, ...`` up to ``h_max``), so a
recrossing right after a reset is seen. In every grid interval, a sign change of ``rl`` is located
with ``brentq`` on the exact flow; an interior extremum of ``rl`` (sign change of ``rl'``) whose
value has the other sign (a graze with two crossings inside the interval) is found with
``brentq`` on ``rl'`` and its first crossing located likewise. A crossing is a change of sign of
``rl`` relative to its last non-zero sign (a start at ``rl = 0`` is not a crossing).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq, minimize_scalar


def _blk(sys):
    A = np.asarray(sys.A, float)
    n = A.shape[0]
    return A, np.asarray(sys.B, float).reshape(n, 1), np.asarray(sys.C, float).reshape(1, n), float(
        np.asarray(sys.D).reshape(()))


def assemble(loop):
    """Closed-loop matrices: dict with A (n,n), Br (n,), rows {e,v,u_r,u,y,rl}: (c (n,), d), J, n."""
    blocks = []  # (name, A, B, C, D)
    blocks.append(("pre",) + _blk(loop.pre))
    if loop.reset is not None:
        el = loop.reset
        blocks.append(("reset",) + _blk(el))
    else:
        blocks.append(("reset", np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), 1.0))
    blocks.append(("post",) + _blk(loop.post))
    blocks.append(("plant",) + _blk(loop.plant))
    if loop.reset is not None and loop.shaping is not None:
        blocks.append(("sf",) + _blk(loop.shaping))
    else:
        blocks.append(("sf", np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), 0.0))
    par = getattr(loop, "parallel", None)  # a linear branch v -> u_r beside the reset element, never reset
    if par is not None:
        blocks.append(("par",) + _blk(par))
    has_sf = loop.reset is not None and loop.shaping is not None
    sizes = [b[1].shape[0] for b in blocks]
    off = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    n = int(off[-1])
    idx = {b[0]: slice(off[i], off[i + 1]) for i, b in enumerate(blocks)}
    get = {b[0]: b[1:] for b in blocks}
    kp = float(np.asarray(loop.kp))
    sig = ["e", "v", "u_r", "q", "u", "y", "rl"]
    si = {s: i for i, s in enumerate(sig)}
    m = len(sig)
    F = np.zeros((m, m))
    G = np.zeros((m, n))
    H = np.zeros(m)
    # e = r - y
    F[si["e"], si["y"]] = -1.0
    H[si["e"]] = 1.0
    # v = pre(e)
    _, _, C, D = get["pre"]
    G[si["v"], idx["pre"]] = C[0]
    F[si["v"], si["e"]] = D
    # u_r = R(v)
    _, _, C, D = get["reset"]
    G[si["u_r"], idx["reset"]] = C[0]
    F[si["u_r"], si["v"]] = D
    if par is not None:  # u_r += C_par x_par + D_par v
        _, _, C, D = get["par"]
        G[si["u_r"], idx["par"]] = C[0]
        F[si["u_r"], si["v"]] += D
    # q = post(u_r)
    _, _, C, D = get["post"]
    G[si["q"], idx["post"]] = C[0]
    F[si["q"], si["u_r"]] = D
    F[si["u"], si["q"]] = kp
    _, _, C, D = get["plant"]
    G[si["y"], idx["plant"]] = C[0]
    F[si["y"], si["u"]] = D
    if has_sf:
        _, _, C, D = get["sf"]
        G[si["rl"], idx["sf"]] = C[0]
        F[si["rl"], si["v"]] = D
    else:
        F[si["rl"], si["v"]] = 1.0
    W = np.linalg.solve(np.eye(m) - F, np.column_stack([G, H]))
    Sx, Sr = W[:, :n], W[:, n]
    A = np.zeros((n, n))
    Br = np.zeros(n)
    inputs = {"pre": "e", "reset": "v", "post": "u_r", "plant": "u", "sf": "v", "par": "v"}
    for name, (Ab, Bb, _, _) in get.items():
        sl = idx[name]
        if Ab.shape[0] == 0:
            continue
        A[sl, sl] += Ab
        A[sl, :] += np.outer(Bb[:, 0], Sx[si[inputs[name]]])
        Br[sl] += Bb[:, 0] * Sr[si[inputs[name]]]
    J = np.eye(n)
    if loop.reset is not None:
        J[idx["reset"], idx["reset"]] = np.asarray(loop.reset.A_rho, float)
    rows = {s: (Sx[si[s]], Sr[si[s]]) for s in sig}
    return {"A": A, "Br": Br, "rows": rows, "J": J, "n": n, "is_reset": loop.reset is not None, "reset_idx": idx["reset"]}


class ExactRun:
    """Result of :func:`simulate_exact`: events and exact evaluation of any signal at any time."""

    def __init__(self, Ma, rows, anchors_t, anchors_z, reset_times, t_end):
        self.Ma = Ma
        self.rows = rows
        self.anchors_t = np.asarray(anchors_t)
        self.anchors_z = np.asarray(anchors_z)
        self.reset_times = np.asarray(reset_times)
        self.t_end = t_end

    def signal_at(self, name, times):
        """Exact value of signal ``name`` at ``times`` (after a reset at that very instant)."""
        c = self.rows[name]
        times = np.atleast_1d(np.asarray(times, float))
        out = np.empty(times.size)
        for i, t in enumerate(times):
            j = np.searchsorted(self.anchors_t, t, side="right") - 1
            j = max(j, 0)
            out[i] = c @ (sla.expm(self.Ma * (t - self.anchors_t[j])) @ self.anchors_z[j])
        return out

    def samples(self, name):
        """Signal ``name`` at the anchor instants (the internal grid)."""
        return self.anchors_z @ self.rows[name]

    def peak(self, name="y"):
        """``(t_peak, max)`` of a signal: the best anchor, refined by bounded search on the exact flow."""
        s = self.samples(name)
        j = int(np.argmax(s))
        lo = self.anchors_t[max(j - 1, 0)]
        hi = self.anchors_t[min(j + 1, len(self.anchors_t) - 1)]
        if hi <= lo:
            return self.anchors_t[j], s[j]
        res = minimize_scalar(lambda t: -self.signal_at(name, [t])[0], bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-13 * max(hi, 1e-9)})
        if -res.fun >= s[j]:
            return float(res.x), float(-res.fun)
        return float(self.anchors_t[j]), float(s[j])


def simulate_exact(loop, reference, t_end, *, h_max, h_min=None, x0=None):
    """Event-exact simulation on [0, t_end].

    ``reference``: ``("step", amplitude)`` or ``("sine", omega_rad_s, amplitude, phase)``.
    ``h_max`` is the longest grid interval for the crossing search; after each reset the grid
    restarts at ``h_min`` (default ``h_max / 2**12``) and doubles up to ``h_max``.
    """
    sysd = assemble(loop)
    n = sysd["n"]
    kind = reference[0]
    if kind == "step":
        ng = 1
        Ma = np.zeros((n + 1, n + 1))
        Ma[:n, :n] = sysd["A"]
        Ma[:n, n] = sysd["Br"]
        g0 = np.array([float(reference[1])])
        rsel = np.array([1.0])
    elif kind == "sine":
        _, w, amp, ph = reference
        ng = 2
        Ma = np.zeros((n + 2, n + 2))
        Ma[:n, :n] = sysd["A"]
        Ma[:n, n + 1] = sysd["Br"]
        Ma[n, n + 1] = -w  # p = A cos, q = A sin: p' = -w q, q' = w p
        Ma[n + 1, n] = w
        g0 = amp * np.array([np.cos(ph), np.sin(ph)])
        rsel = np.array([0.0, 1.0])
    else:
        raise ValueError(kind)
    N = n + ng
    rows = {}
    for s, (c, d) in sysd["rows"].items():
        rows[s] = np.concatenate([c, d * rsel])
    rows["r"] = np.concatenate([np.zeros(n), rsel])
    Ja = np.eye(N)
    Ja[:n, :n] = sysd["J"]
    crl = rows["rl"]
    crlM = crl @ Ma
    z = np.zeros(N)
    if x0 is not None:
        z[:n] = x0
    z[n:] = g0
    h_min = h_max / 2**12 if h_min is None else h_min
    ladder = {}

    def E(h):
        if h not in ladder:
            ladder[h] = sla.expm(Ma * h)
        return ladder[h]

    def s_at(za, tau):
        return crl @ (sla.expm(Ma * tau) @ za)

    def ds_at(za, tau):
        return crlM @ (sla.expm(Ma * tau) @ za)

    t = 0.0
    last = np.sign(crl @ z)
    anchors_t, anchors_z, resets = [0.0], [z.copy()], []
    h = h_min if sysd["is_reset"] else h_max
    while t < t_end - 1e-15 * max(t_end, 1.0):
        hh = min(h, t_end - t)
        En = E(hh) if hh == h else sla.expm(Ma * hh)
        zn = En @ z
        s0, s1 = crl @ z, crl @ zn
        tau = None
        if sysd["is_reset"] and last != 0:
            if last * s1 < 0:
                tau = brentq(lambda x: s_at(z, x), 0.0, hh, xtol=1e-15 * max(hh, 1e-300) + 1e-300, rtol=1e-15,
                             maxiter=200) if last * s0 > 0 else 0.0
            else:
                d0, d1 = crlM @ z, crlM @ zn
                if d0 * d1 < 0:  # interior extremum: a graze may hide two crossings
                    te = brentq(lambda x: ds_at(z, x), 0.0, hh, xtol=1e-15 * hh + 1e-300, rtol=1e-15, maxiter=200)
                    if last * s_at(z, te) < 0:
                        # s0 on the other side already (a rounding-level value): the crossing is at 0
                        tau = brentq(lambda x: s_at(z, x), 0.0, te, xtol=1e-15 * hh + 1e-300, rtol=1e-15,
                                     maxiter=200) if last * s0 > 0 else 0.0
        if tau is not None:
            zc = sla.expm(Ma * tau) @ z
            # side after the crossing: the sign rl takes just after tau (before the jump)
            last = -last
            z = Ja @ zc
            t = t + tau
            resets.append(t)
            anchors_t.append(t)
            anchors_z.append(z.copy())
            h = h_min
            continue
        z = zn
        t = t + hh
        if s1 != 0:
            last = np.sign(s1)
        anchors_t.append(t)
        anchors_z.append(z.copy())
        h = min(2 * h, h_max)
    return ExactRun(Ma, rows, anchors_t, anchors_z, resets, t_end)
