"""Exact periodic steady state of a closed reset loop under a sine input: the judge of issue 7.

Independent of :mod:`cloc_jax._closed_loop_hosidf` (no describing functions, no harmonic
balance, no half-period symmetry assumed). numpy/scipy only; the loop's blocks are read from
the :class:`cloc_jax.Loop` pytree and assembled here (a second, independent assembly, checked
state by state against :func:`cloc_jax.closed_loop` in the tests).

Model. States ``x = [pre, reset element, post, plant, shaping]``; two exogenous inputs, the
reference ``r`` and an input disturbance ``d`` added to the plant input:

    e = r - y,  v = pre(e),  u_r = R(v),  u = kp post(u_r),  y = P(u + d),  rl = SF(v).

A parallel branch (``Loop.parallel``) adds ``C_par(v)`` to ``u_r``; its states (last in ``x``) never reset.

One input is ``sin(omega t)``, the other zero. The generator ``g = [sin, cos]`` is appended
(``g' = omega [[0, 1], [-1, 0]] g``), so ``z = [x, g]`` flows exactly as ``z(t) = expm(M t) z(0)``
between resets; at every zero crossing of ``rl`` the reset element's block of ``x`` is
multiplied by ``A_rho``.

Shaping filter. The printed SF has corners from 200 rad/s to 3e8 rad/s and a high-frequency
gain ~1e10; in its cascade realisation ``expm`` loses ~1e-7 relative accuracy in ``rl``. The
judge therefore takes SF in modal form (:func:`modal_shaping`, residues in product form; the
tests check it against the loop's SF) and flows the modal states in closed form over the
(non-stiff) loop's exponential (see :class:`_Flow`).

Reset-triggered re-crossings. A reset makes the plant input jump; the shaping filter's large
high-frequency gain turns that into a fast swing of ``rl`` that can cross zero again within
nanoseconds to 1e-3 T (the paper's CLOC: two extra resets after every crossing near
crossover). After each reset ``rl`` is scanned at geometric offsets 1e-10 T .. T/n_grid and each
sign change is located by ``brentq`` on the exact flow (one below round-off: a second reset at
the same instant). A sample of ``rl`` decides a sign only above its round-off level.

Periodic orbit. (1) start from the periodic orbit of the base linear loop (no resets),
(2) simulate whole periods event-exactly (exact steps of T/n_grid, every sign change located
by ``brentq``, then the re-crossings it triggers) until the reset pattern repeats, (3) with the
number of resets fixed, solve ``rl(t_k-) = 0`` for all reset instants by Newton's method (for
given instants the orbit is the solution of the linear fixed-point equation of the period
map; instants closer than a grid step are parametrised by their gaps), (4) verify on a dense
grid and on geometric offsets before and after every reset that ``rl`` keeps its sign between
resets and flips it at each, and replay two periods with the event-exact simulator from the
orbit's state (the reset instants must repeat to 1e-6 T).

Outputs. Harmonics ``2j c_n`` with ``c_n = (1/T) int_0^T s(t) e^{-j n omega t} dt`` (the phasor of
``|S_n| sin(n omega t + angle S_n)``, the cloc_jax convention), integrated exactly per
inter-reset segment with Van Loan's block exponential; the exact mean square
``(1/T) int s^2 dt`` (Kronecker-sum exponential; it loses relative accuracy ~(|z|/|s|)^2 eps
where the signal is much smaller than the states, e.g. 1e-6 for the PID's error at 1 Hz);
the peak ``max |s(t)|`` (dense sampling, then a bounded scalar search on the exact flow).

Accuracy (tests): the linear loop's harmonics agree with ``1/(1 + L)`` to ~1e-10; in the
open-loop limit (kp -> 0) the reset element's harmonics agree with :func:`cloc_jax.hosidf`
to 1e-7; residuals ``|rl(t_k)|`` and the replay drift are at round-off (~1e-11 relative); the
fixed-step simulator :func:`cloc_jax.sensitivity_sweep` (512 steps/period) agrees to 1e-6..1e-9
on the FORE loop. Limits: the paper's CLOC below ~2 Hz (the reset-triggered swings of ``rl``
are then ~1e-10 and drown in round-off; the orbit is not found), grazing crossings, and
reset signals with direct feedthrough from the reset state (rejected).

Run as a script for the accuracy sweep of the report: ``python tests/closed_loop_reference.py``.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so

SIGNALS = ("e", "v", "u_r", "u", "y", "rl")
#: a sample of rl decides a sign only where |rl| > TRUST * sum_i |row_i z_i| (+ 10x the value of rl
#: at the located crossing, a direct sample of the evaluation noise, when scanning after a reset)
TRUST = 1e-15


def _openblas_handles():
    """(get, set) pairs of the OpenBLAS builds bundled with numpy and scipy (pip wheels)."""
    import scipy

    out = []
    for pkg, suffix in ((np, "64_"), (scipy, "")):
        libdir = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), pkg.__name__ + ".libs")
        for path in glob.glob(os.path.join(libdir, "libscipy_openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
                get = getattr(lib, "scipy_openblas_get_num_threads" + suffix)
                set_ = getattr(lib, "scipy_openblas_set_num_threads" + suffix)
            except (OSError, AttributeError):
                continue
            set_.argtypes = [ctypes.c_int]
            out.append((get, set_))
    return out


@contextlib.contextmanager
def single_threaded_blas():
    """Run OpenBLAS on one thread inside the block, then restore. The judge does thousands of
    8x8..16x16 exponentials and solves; on a loaded machine OpenBLAS's threads make each one
    take milliseconds instead of tens of microseconds (measured: 15 ms vs 35 us)."""
    handles = _openblas_handles()
    before = [get() for get, _ in handles]
    for _, set_ in handles:
        set_(1)
    try:
        yield
    finally:
        for (_, set_), n in zip(handles, before):
            set_(n)


def _blk(sys):
    """(A, B, C, D) of an LTI (or None -> empty) as numpy."""
    if sys is None:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1))
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


@dataclass
class LoopModel:
    """``x' = A x + B[:, 0] r + B[:, 1] d``; signal ``s = C_s x + D_s [r, d]``; reset ``x+ = J x``."""

    A: np.ndarray
    B: np.ndarray  # (n, 2): columns r, d
    rows: dict  # name -> (c (n,), d (2,))
    J: np.ndarray
    reset_slice: tuple
    is_reset: bool
    shaping_slice: tuple = (0, 0)


def modal_shaping(zeros, poles, gain=1.0):
    """``gain prod(1 + s/z) / prod(1 + s/p)`` in modal form ``(A, B, C, D)``, ``A = -diag(p)``, ``B = 1``.

    Coinciding zero/pole pairs are cancelled first; the remaining poles must be distinct.
    Residues are evaluated in product form, so every factor is accurate to round-off.
    This realisation keeps the state matrix diagonal: the cascade realisation of a shaping
    filter whose corners span six decades has couplings ~1e18 and makes ``expm`` lose
    ~1e-7 relative accuracy in the reset signal; here the large residues sit in ``C`` only.
    """
    z = list(np.asarray(zeros, float))
    p = []
    for pk in np.asarray(poles, float):
        hit = [i for i, zk in enumerate(z) if abs(zk - pk) <= 1e-12 * pk]
        if hit:
            z.pop(hit[0])
        else:
            p.append(pk)
    z, p = np.array(z), np.array(p)
    if len(z) > len(p):
        raise ValueError("shaping filter not proper")
    if len(set(np.round(np.log(p), 9))) != len(p):
        raise ValueError("modal_shaping needs distinct poles")
    r = np.array([gain * pk * np.prod(1 - pk / z) / np.prod([1 - pk / pj for j, pj in enumerate(p) if pj != pk])
                  for pk in p])
    d = gain * np.prod(p / z) if len(z) == len(p) else 0.0
    n = len(p)
    return np.diag(-p), np.ones((n, 1)), r.reshape(1, n), np.full((1, 1), d)


def loop_model(loop, shaping=None) -> LoopModel:
    """Assemble the closed loop from the blocks of ``loop`` (numpy, two inputs r and d).

    ``shaping``: optional ``(A, B, C, D)`` replacing ``loop.shaping``'s realisation (same
    transfer function, e.g. from :func:`modal_shaping`; the tests check the match).
    """
    if float(np.asarray(loop.plant.delay)) != 0.0:
        raise NotImplementedError("the reference model has no plant input delay")
    Ape, Bpe, Cpe, Dpe = _blk(loop.pre)
    if loop.reset is not None:
        Ar, Br, Cr, Dr = (np.asarray(m, dtype=float) for m in (loop.reset.A, loop.reset.B, loop.reset.C, loop.reset.D))
        Arho = np.asarray(loop.reset.A_rho, dtype=float)
    else:
        Ar, Br, Cr, Dr = _blk(None)
        Dr = np.ones((1, 1))
        Arho = np.zeros((0, 0))
    Apo, Bpo, Cpo, Dpo = _blk(loop.post)
    Ap, Bp, Cp, Dp = _blk(loop.plant)
    Asf, Bsf, Csf, Dsf = _blk(loop.shaping if loop.reset is not None else None)
    if shaping is not None:
        Asf, Bsf, Csf, Dsf = (np.atleast_2d(np.asarray(m, float)) for m in shaping)
    kp = float(np.asarray(loop.kp))
    # a parallel branch v -> u_r (Loop.parallel, never reset): its states last, after the shaping filter's
    Apa, Bpa, Cpa, Dpa = _blk(getattr(loop, "parallel", None))
    sizes = [Ape.shape[0], Ar.shape[0], Apo.shape[0], Ap.shape[0], Asf.shape[0], Apa.shape[0]]
    off = np.concatenate([[0], np.cumsum(sizes)])
    n = int(off[-1])
    sl = [slice(off[i], off[i + 1]) for i in range(6)]
    # Linear functions of w = [x, r, d, e] as row vectors of length n + 3.
    W = n + 3
    ir, id_, ie = n, n + 1, n + 2

    def unit(i):
        v = np.zeros(W)
        v[i] = 1.0
        return v

    def xrow(s, c):
        v = np.zeros(W)
        v[s] = c
        return v

    e_sym = unit(ie)
    v = xrow(sl[0], Cpe[0]) + Dpe[0, 0] * e_sym
    ur = xrow(sl[1], Cr[0]) + Dr[0, 0] * v + xrow(sl[5], Cpa[0]) + Dpa[0, 0] * v
    upost = xrow(sl[2], Cpo[0]) + Dpo[0, 0] * ur
    u = kp * upost
    y = xrow(sl[3], Cp[0]) + Dp[0, 0] * (u + unit(id_))
    # e = r - y(x, r, d, e): solve the algebraic loop for e.
    g = y[ie]
    e_expr = (unit(ir) - y) / (1.0 + g)
    e_expr[ie] = 0.0

    def close(row):
        return row[:ie] + row[ie] * e_expr[:ie]

    sig = {"e": e_expr[:ie], "v": close(v), "u_r": close(ur), "u": close(u), "y": close(y)}
    rl = xrow(sl[4], Csf[0])[:ie] + Dsf[0, 0] * sig["v"] if sizes[4] else sig["v"]
    sig["rl"] = rl
    # State equations.
    F = np.zeros((n, n + 2))
    blocks = [(Ape, Bpe, sig["e"]), (Ar, Br, sig["v"]), (Apo, Bpo, sig["u_r"]),
              (Ap, Bp, sig["u"] + np.eye(n + 2)[id_]), (Asf, Bsf, sig["v"]), (Apa, Bpa, sig["v"])]
    for s, (Ab, Bb, inp) in zip(sl, blocks):
        k = s.stop - s.start
        if k == 0:
            continue
        F[s, s] += Ab
        F[s, :] += np.outer(Bb[:, 0], inp)
    J = np.eye(n)
    if loop.reset is not None:
        J[sl[1], sl[1]] = Arho
    rows = {k: (r_[:n].copy(), r_[n:n + 2].copy()) for k, r_ in sig.items()}
    return LoopModel(F[:, :n], F[:, n:], rows, J, (sl[1].start, sl[1].stop), loop.reset is not None,
                     (sl[4].start, sl[4].stop))


@dataclass
class SteadyState:
    """Exact periodic steady state under ``sin(omega t)`` at one input."""

    omega: float
    resets: np.ndarray  # reset instants in [0, T)
    harmonics: dict  # signal -> complex (n_max,), phasor 2j c_n for n = 1..n_max
    mean_square: dict  # signal -> (1/T) int s^2 dt
    peak: dict  # signal -> max_t |s(t)|
    replay: float  # max |reset instant drift| / T over 2 periods simulated from the orbit (event-exact)
    rl_residual: float  # max |rl(t_k)|, relative to max |rl|
    n_periods_simulated: int
    extra: dict = field(default_factory=dict)

    @property
    def n_resets(self) -> int:
        return len(self.resets)

    def rms_ratio(self, name: str = "e") -> float:
        """``||s||_2 / ||w||_2`` over one period (input amplitude 1, so ``||w||_rms = 1/sqrt 2``)."""
        return float(np.sqrt(2.0 * self.mean_square[name]))


def _expm(A):
    """``scipy.linalg.expm``, except for ``||A||_1 < 1``: there the Taylor series (to a term
    below 1e-18 of the sum) is both exact to round-off and ~100x faster than scipy's path for
    small norms, which dominates the cost of root finding on short intervals."""
    nrm = np.abs(A).sum(0).max()
    if nrm >= 1.0:
        return sla.expm(A)
    E = np.eye(A.shape[0]) + A
    term = A
    k = 1
    while np.abs(term).max() > 1e-18 and k < 40:
        k += 1
        term = term @ A / k
        E = E + term
    return E


class _Flow:
    """Exact flow of ``z = [x, sin, cos]`` for one input column.

    When the shaping filter's block is diagonal (:func:`modal_shaping`), its states are
    flowed in closed form: with ``z_L`` the other states (loop and generator, ``z_L' = M_L z_L``)
    and ``xi_k' = -p_k xi_k + m_k z_L``,
    ``xi_k(h) = e^{-p_k h} xi_k(0) + m_k (M_L + p_k I)^{-1} (e^{M_L h} - e^{-p_k h} I) z_L(0)``,
    so only ``expm(M_L h)`` (small, non-stiff) is needed; otherwise ``expm(M h)``.
    """

    def __init__(self, model: LoopModel, omega: float, which: str, n_grid: int):
        n = model.A.shape[0]
        col = {"r": 0, "d": 1}[which]
        M = np.zeros((n + 2, n + 2))
        M[:n, :n] = model.A
        M[:n, n] = model.B[:, col]
        M[n, n + 1] = omega
        M[n + 1, n] = -omega
        self.M, self.n, self.omega = M, n, omega
        self.T = 2 * np.pi / omega
        self.h = self.T / n_grid
        self.Jz = np.eye(n + 2)
        self.Jz[:n, :n] = model.J
        self.rows = {k: np.concatenate([c, [d[col], 0.0]]) for k, (c, d) in model.rows.items()}
        self.rl = self.rows["rl"]
        self.is_reset = model.is_reset
        if model.is_reset and np.any(self.rl @ (self.Jz - np.eye(n + 2)) != 0):
            raise NotImplementedError("reset signal jumps at resets (direct feedthrough); not supported")
        self.keep = np.ones(n + 2, bool)
        self.keep[model.shaping_slice[0]:model.shaping_slice[1]] = False
        L, S = self.keep, ~self.keep
        if np.any(M[np.ix_(L, S)] != 0):
            raise ValueError("the shaping filter's states feed back into the loop")
        MS = M[np.ix_(S, S)]
        self.modal = S.any() and np.all(MS == np.diag(np.diag(MS)))
        if self.modal:
            self.ML = M[np.ix_(L, L)]
            self.p = -np.diag(MS)
            mrows = M[np.ix_(S, L)]
            eyeL = np.eye(L.sum())
            self._LL, self._SS, self._SL = np.ix_(L, L), np.ix_(S, S), np.ix_(S, L)
            self.U = np.stack([np.linalg.solve((self.ML + pk * eyeL).T, mk) for pk, mk in zip(self.p, mrows)])
        self._cache = {}
        if self.is_reset:
            self.scan_tau = self.T * np.logspace(-10, -2, 97)
            self.scan_rows = np.stack([self.rl @ self.phi(tau, cache=False) for tau in self.scan_tau])

    def Jpow(self, m):
        return self.Jz if m == 1 else np.linalg.matrix_power(self.Jz, int(m))

    def phi(self, h, cache=True):
        """Transition matrix over ``h >= 0``."""
        key = float(h)
        P = self._cache.get(key)
        if P is not None:
            return P
        if h == 0:
            P = np.eye(self.n + 2)
        elif self.modal:
            EL = _expm(self.ML * h)
            ep = np.exp(-self.p * h)
            P = np.zeros((self.n + 2, self.n + 2))
            P[self._LL] = EL
            P[self._SS] = np.diag(ep)
            P[self._SL] = self.U @ EL - ep[:, None] * self.U
        else:
            P = _expm(self.M * h)
        if cache and len(self._cache) < 256:
            self._cache[key] = P
        return P

    def rl_at(self, z, tau):
        return (self.rl @ self.phi(tau, cache=False)) @ z

    def root(self, z, a, b):
        """Zero of ``rl(phi(tau) z)`` in [a, b]. Where rounding hides the sign change that the
        caller saw (both ends within round-off of zero), the end nearer to zero is returned."""
        f = lambda tau: self.rl_at(z, tau)
        fa, fb = f(a), f(b)
        if fa == 0 or fb == 0 or np.sign(fa) == np.sign(fb):
            return a if abs(fa) <= abs(fb) else b
        return so.brentq(f, a, b, xtol=max(1e-13 * b, 1e-18 * self.T), rtol=1e-14)

    def gen(self, t):
        return np.array([np.sin(self.omega * t), np.cos(self.omega * t)])

    def trusted(self, vals, rows_abs_z, floor=0.0):
        return np.abs(vals) > TRUST * rows_abs_z + floor


def _first_recrossing(flow, zc, s, limit):
    """After a reset the reset signal can be kicked back across zero within nanoseconds (the
    shaping filter's large high-frequency gain meets the jump of the plant input). Scan rl at
    geometric offsets ``1e-10 T .. limit`` from the post-reset state ``zc``, where ``s`` is the
    sign rl takes after the crossing. Returns the offset of the first sign change, ``0.0`` when
    rl is already on the other side at the first sample above round-off (a re-crossing too
    fast to resolve: a second reset at the same instant), or None.
    (The sign is not read from ``rl' = c M z``: that sum cancels ~1e10-fold here.)"""
    vals = flow.scan_rows @ zc
    floor = 10 * abs(flow.rl @ zc)  # rl at the located root is a direct sample of the evaluation noise
    ok = flow.trusted(vals, np.abs(flow.scan_rows) @ np.abs(zc), floor) & (flow.scan_tau < limit)
    bad = np.nonzero(ok & (np.sign(vals) != s))[0]
    if len(bad) == 0:
        return None
    i = bad[0]
    good = np.nonzero(ok[:i] & (np.sign(vals[:i]) == s))[0]
    if len(good) == 0:
        return 0.0
    return flow.root(zc, flow.scan_tau[good[-1]], flow.scan_tau[i])


def _after_reset(flow, z, t, side, limit, events):
    """Apply the resets triggered by a reset at ``t`` (state ``z`` already reset); returns (z, t)."""
    for _ in range(20):
        tau = _first_recrossing(flow, z, side, limit)
        if tau is None:
            return z, t
        z = flow.Jz @ (flow.phi(tau, cache=False) @ z)
        t = t + tau
        events.append(t)
        side = -side
    raise RuntimeError("more than 20 resets triggered by one reset (chattering)")


def _simulate(flow: _Flow, z, t0, t1):
    """Event-exact simulation on [t0, t1]: exact steps of T/n_grid, each sign change of rl
    located by ``brentq`` on the exact flow, then the re-crossings it triggers.
    Returns (z(t1), primary reset times, list of offsets of the triggered resets per primary)."""
    h = flow.h
    Ph = flow.phi(h)
    prim, offs = [], []
    t = t0
    s_prev = np.sign(flow.rl @ z)
    while t < t1 - 1e-15 * flow.T:
        step = min(h, t1 - t)
        P = Ph if step == h else flow.phi(step, cache=False)
        z_new = P @ z
        s_new = np.sign(flow.rl @ z_new)
        if flow.is_reset and s_new != 0 and s_prev != 0 and s_new != s_prev:
            tau = flow.root(z, 0.0, step)
            z = flow.Jz @ (flow.phi(tau, cache=False) @ z)
            t = t + tau
            ev = []
            z, t_last = _after_reset(flow, z, t, s_new, h, ev)
            prim.append(t)
            offs.append([e - t for e in ev])
            z = Ph @ z
            t = t_last + h
            s_prev = np.sign(flow.rl @ z)
            continue
        if s_new != 0:
            s_prev = s_new
        z, t = z_new, t + step
    return z, np.array(prim), offs


def _event_times(tk, offs):
    return np.array([t + o for t, os_ in zip(tk, offs) for o in [0.0] + list(os_)])


def _merge(events):
    """Sorted instants -> (distinct instants, multiplicities); equal instants are resets applied
    twice at once (a re-crossing too fast to resolve)."""
    times, mult = [], []
    for t in np.sort(events):
        if times and t == times[-1]:
            mult[-1] += 1
        else:
            times.append(t)
            mult.append(1)
    return np.array(times), np.array(mult)


def _periodic_start(flow, ts, times, mult, Ps=None):
    """z(ts) on the periodic orbit with resets at the given instants (linear fixed point)."""
    n = flow.n
    if Ps is None:
        Ps = _transitions(flow, ts, times)
    F = Ps[0]
    for P, m in zip(Ps[1:], mult):
        F = P @ (flow.Jpow(m) @ F)
    g0 = flow.gen(ts)
    x0 = np.linalg.solve(np.eye(n) - F[:n, :n], F[:n, n:] @ g0)
    return np.concatenate([x0, g0])


def _transitions(flow, ts, times):
    edges = np.concatenate([[ts], times, [ts + flow.T]])
    return [flow.phi(h, cache=False) for h in np.diff(edges)]


def _residuals(flow, ts, times, mult):
    """rl(t_k-) on the periodic orbit with resets at ``times``; and z(ts)."""
    Ps = _transitions(flow, ts, times)
    z0 = _periodic_start(flow, ts, times, mult, Ps)
    z, res = z0, []
    for P, m in zip(Ps[:-1], mult):
        zm = P @ z
        res.append(flow.rl @ zm)
        z = flow.Jpow(m) @ zm
    return np.array(res), z0


def _newton(flow, ts, times, mult, maxiter=40):
    """Newton's method on ``rl(t_k-) = 0`` for all distinct reset instants.

    Instants closer than one grid step form a cluster (a crossing and the resets it triggers);
    the unknowns are each cluster's first instant and the (positive) gaps inside it, with
    central differences (steps 1e-8 T and 1e-3 of a gap) and per-component step limits
    (0.05 T for an instant, half of a gap for a gap). Stops when the step falls below
    1e-13 T or stops shrinking (round-off floor)."""
    times = np.array(times, dtype=float)
    k = len(times)
    first = np.concatenate([[True], np.diff(times) > flow.h])  # starts of clusters

    def to_theta(tt):
        return np.where(first, tt, np.concatenate([[0.0], np.diff(tt)]))

    def from_theta(th):
        tt = th.copy()
        for i in range(1, k):
            if not first[i]:
                tt[i] = tt[i - 1] + th[i]
        return tt

    th = to_theta(times)
    last = np.inf
    for it in range(maxiter):
        res, _ = _residuals(flow, ts, from_theta(th), mult)
        d = np.where(first, 1e-8 * flow.T, 1e-3 * th)
        Jm = np.zeros((k, k))
        for j in range(k):
            tp, tm = th.copy(), th.copy()
            tp[j] += d[j]
            tm[j] -= d[j]
            Jm[:, j] = (_residuals(flow, ts, from_theta(tp), mult)[0]
                        - _residuals(flow, ts, from_theta(tm), mult)[0]) / (2 * d[j])
        step = np.linalg.solve(Jm, -res)
        lim = np.where(first, 0.05 * flow.T, 0.5 * th)
        step = np.clip(step, -lim, lim)
        th = th + step
        size = np.max(np.abs(step))
        if size < 1e-13 * flow.T or (size < 1e-9 * flow.T and size > 0.5 * last):
            break
        last = size
    times = from_theta(th)
    res, z0 = _residuals(flow, ts, times, mult)
    flow.newton_iterations = it + 1
    return times, z0, res


def _segments(flow, ts, z0, times, mult):
    """[(t_a, z(t_a+), t_b)] between consecutive reset instants over one period from ts."""
    segs = []
    z, t = z0, ts
    for te, m in list(zip(times, mult)) + [(ts + flow.T, 0)]:
        segs.append((t, z, te))
        z = flow.Jpow(m) @ (flow.phi(te - t, cache=False) @ z)
        t = te
    return segs


def _verify(flow, segs, mult, n_dense):
    """rl keeps one sign on each open inter-reset interval (dense uniform samples, geometric
    scans after and before every reset) and flips sign across each reset (across m resets at
    the same instant: by (-1)^m)."""
    signs = []
    for k, (ta, za, tb) in enumerate(segs):
        length = tb - ta
        m = max(int(np.ceil(length / flow.T * n_dense)), 4)
        P = flow.phi(length / m, cache=False)
        zs = np.empty((m - 1, len(za)))
        z = za
        for i in range(m - 1):
            z = P @ z
            zs[i] = z
        vals = zs @ flow.rl
        allv = [vals[flow.trusted(vals, np.abs(zs) @ np.abs(flow.rl))]]
        if k > 0:
            near = flow.scan_rows @ za
            ok = flow.trusted(near, np.abs(flow.scan_rows) @ np.abs(za), 10 * abs(flow.rl @ za))
            allv.append(near[ok & (flow.scan_tau < length)])
        for frac in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7):
            tau = frac * flow.T
            if tau < 0.5 * length:
                zt = flow.phi(length - tau, cache=False) @ za
                val = flow.rl @ zt
                if flow.trusted(val, np.abs(flow.rl) @ np.abs(zt)):
                    allv.append([val])
        allv = np.concatenate([np.atleast_1d(a) for a in allv])
        if len(allv) == 0 or np.any(np.sign(allv) != np.sign(allv[0])):
            return False
        signs.append(np.sign(allv[0]))
    return all(signs[k + 1] == signs[k] * (-1) ** int(m) for k, m in enumerate(mult))


def _replay(flow, ts, z0, events, periods=2):
    """Largest distance (units of T) between the reset instants of ``periods`` periods simulated
    event-exactly from the orbit's state and the orbit's (``events``, with repeats); inf when
    their number differs."""
    z = z0
    worst = 0.0
    for p in range(periods):
        z, prim, offs = _simulate(flow, z, ts + p * flow.T, ts + (p + 1) * flow.T)
        ev = np.sort(_event_times(prim, offs)) - p * flow.T
        if len(ev) != len(events):
            return np.inf
        worst = max(worst, float(np.max(np.abs(ev - events))) / flow.T if len(ev) else 0.0)
    return worst


def _fourier(flow, segments, names, n_max):
    """Phasors 2j c_n, n = 1..n_max, exact per segment (Van Loan block exponential) on the
    states that the signals depend on (the shaping filter's are left out)."""
    keep = flow.keep
    R = np.stack([flow.rows[k][keep] for k in names])
    Mk = flow.M[np.ix_(keep, keep)]
    p, m = R.shape
    out = np.zeros((p, n_max), complex)
    for n in range(1, n_max + 1):
        a = 1j * n * flow.omega
        big = np.zeros((p + m, p + m), complex)
        big[:p, :p] = a * np.eye(p)
        big[:p, p:] = R
        big[p:, p:] = Mk
        tot = np.zeros(p, complex)
        for (ta, za, tb) in segments:
            h = tb - ta
            G = sla.expm(big * h)[:p, p:] * np.exp(-a * h)  # int_0^h e^{-j n w tau} R e^{M tau} dtau
            tot += np.exp(-a * ta) * (G @ za[keep])
        out[:, n - 1] = 2j * tot / flow.T
    return {k: out[i] for i, k in enumerate(names)}


def _mean_square(flow, segments, name):
    """``(1/T) int s^2 dt`` exactly: ``s^2 = (c x c) (z x z)`` and ``z x z`` flows with the Kronecker
    sum ``M (+) M`` (shaping states left out, so the system stays small and every mode decays)."""
    keep = flow.keep
    rk = flow.rows[name][keep]
    Mk = flow.M[np.ix_(keep, keep)]
    m = len(rk)
    big = np.zeros((1 + m * m, 1 + m * m))
    big[0, 1:] = np.kron(rk, rk)
    big[1:, 1:] = np.kron(Mk, np.eye(m)) + np.kron(np.eye(m), Mk)
    tot = 0.0
    for (ta, za, tb) in segments:
        G = sla.expm(big * (tb - ta))[0, 1:]  # int_0^h (c x c) e^{K tau} dtau
        zk = za[keep]
        tot += G @ np.kron(zk, zk)
    return tot / flow.T


def _peak(flow, segments, name, n_dense):
    """max |s(t)|: dense samples, then a bounded scalar search on the exact flow."""
    row = flow.rows[name]
    best = (-1.0, None)
    for (ta, za, tb) in segments:
        m = max(int(np.ceil((tb - ta) / flow.T * n_dense)), 2)
        taus = np.linspace(0.0, tb - ta, m + 1)
        P = flow.phi((tb - ta) / m, cache=False)
        z = za
        for i, tau in enumerate(taus):
            val = abs(row @ z)
            if val > best[0]:
                best = (val, (ta, za, tb, tau, (tb - ta) / m))
            z = P @ z
    val, (ta, za, tb, tau, d) = best
    lo, hi = max(0.0, tau - d), min(tb - ta, tau + d)
    f = lambda x: -abs(row @ (flow.phi(x, cache=False) @ za))
    r = so.minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12 * flow.T})
    return max(-r.fun, val)


def steady_state(loop_or_model, omega, which="r", n_max=15, n_grid=2048, n_dense=8192,
                 max_periods=60, names=("e", "y", "v", "u_r")) -> SteadyState:
    """Exact periodic steady state under ``which`` (``"r"`` or ``"d"``) ``= sin(omega t)``.

    ``n_grid``: exact steps per period for locating primary crossings; ``n_dense``: samples
    per period for the verification and the peak."""
    with single_threaded_blas():
        return _steady_state(loop_or_model, omega, which, n_max, n_grid, n_dense, max_periods, names)


def _steady_state(loop_or_model, omega, which, n_max, n_grid, n_dense, max_periods, names):
    model = loop_or_model if isinstance(loop_or_model, LoopModel) else loop_model(loop_or_model)
    omega = float(omega)
    flow = _Flow(model, omega, which, n_grid)
    T, n = flow.T, flow.n
    # (1) the base linear loop's periodic orbit at t = 0.
    F = flow.phi(T)
    x0 = np.linalg.solve(np.eye(n) - F[:n, :n], F[:n, n:] @ flow.gen(0.0))
    z = np.concatenate([x0, flow.gen(0.0)])
    if not flow.is_reset:
        ts, z0, times, mult, replay, resid, periods = 0.0, z, np.zeros(0), np.zeros(0, int), 0.0, 0.0, 0
    else:
        periods, prev, found = 0, None, None
        while periods < max_periods:
            # (2) simulate whole periods until the reset pattern repeats.
            z, prim, offs = _simulate(flow, z, periods * T, (periods + 1) * T)
            prim = prim - periods * T
            periods += 1
            if periods >= 3 and len(prim) == 0:
                raise RuntimeError(f"no reset in a period at omega={omega}: the reset signal does not cross zero")
            same = (prev is not None and len(prim) == len(prev[0]) and len(prim) > 0
                    and np.max(np.abs(prim - prev[0])) < 0.02 * T
                    and [len(o) for o in offs] == [len(o) for o in prev[1]])
            prev = (prim, offs)
            if not same:
                continue
            # (3) Newton on all reset instants; the period starts mid-way in the longest gap.
            cand = np.concatenate([prim, prim[:1] + T])
            j = int(np.argmax(np.diff(cand)))
            ts = cand[j] + 0.5 * (cand[j + 1] - cand[j])
            ev = _event_times(prim, offs)
            ev = np.sort(np.where(ev < ts, ev + T, ev))
            times, mult = _merge(ev)
            try:
                times, z0, res = _newton(flow, ts, times, mult)
            except (np.linalg.LinAlgError, RuntimeError, ValueError):
                continue
            if np.any(np.diff(times) <= 0) or times[0] <= ts or times[-1] >= ts + T:
                continue
            # (4) verify, and replay two periods.
            segs = _segments(flow, ts, z0, times, mult)
            if not _verify(flow, segs, mult, n_dense):
                continue
            events = np.repeat(times, mult)
            replay = _replay(flow, ts, z0, events)
            if replay > 1e-6:
                continue
            rl_max = max(abs(flow.rl @ za) for (_, za, _) in segs)
            resid = float(np.max(np.abs(res))) / max(rl_max, 1e-300)
            found = True
            break
        if not found:
            raise RuntimeError(f"periodic orbit not found at omega={omega} after {periods} periods")
    segs = [sg for sg in _segments(flow, ts, z0, times, mult) if sg[2] > sg[0]]
    events = np.repeat(times, mult)
    harm = _fourier(flow, segs, names, n_max)
    ms = {k: _mean_square(flow, segs, k) for k in ("e", "y")}
    pk = {k: _peak(flow, segs, k, n_dense) for k in ("e", "y")}
    return SteadyState(omega, np.sort(np.mod(events, T)), harm, ms, pk, replay, resid, periods)


def sweep(loop, omega, which="r", shaping=None, **kw):
    """:func:`steady_state` at each frequency of ``omega``."""
    model = loop_model(loop, shaping)
    return [steady_state(model, w, which, **kw) for w in np.atleast_1d(omega)]


def _main(argv=None):
    """``python tests/closed_loop_reference.py [--loops cloc fore pid] [--n 25] [--input r|d]``:
    the accuracy sweep of the report (judge vs closed_loop_hosidf), one line per frequency."""
    import argparse
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    import cloc_jax as cj

    ap = argparse.ArgumentParser()
    ap.add_argument("--loops", nargs="+", default=["cloc", "fore", "pid"])
    ap.add_argument("--n", type=int, default=25)
    ap.add_argument("--fmin", type=float, default=3.0)
    ap.add_argument("--fmax", type=float, default=3000.0)
    ap.add_argument("--input", default="r", choices=["r", "d"])
    ap.add_argument("--n-max", type=int, default=15)
    args = ap.parse_args(argv)
    wc = 2 * np.pi * 100.0
    p = cj.PAPER
    wl = p["cloc"]["l"] * wc
    zs, ps = cj.filter_corners(wl, p["zeta"], p["eta"], p["M"], p["N"])
    shaping = modal_shaping(list(np.asarray(zs)), list(np.asarray(ps)) + [wl])
    fore = cj.make_loop(cj.mass_plant(), pre=cj.first_order(wc / 1.5, 1.5 * wc),
                        cglp=cj.cglp(wl, 0.0, 10 * p["cloc"]["h"] * wc), post=cj.pi_block(wc / 10))
    loops = {"cloc": (cj.paper_example("cloc"), shaping), "pid": (cj.paper_example("pid"), None),
             "fore": (cj.set_bandwidth(fore, 100.0), None)}
    freqs = np.logspace(np.log10(args.fmin), np.log10(args.fmax), args.n)
    out_name = "e" if args.input == "r" else "y"
    for name in args.loops:
        loop, shp = loops[name]
        model = loop_model(loop, shp)
        res = cj.closed_loop_hosidf(loop, 2 * np.pi * freqs, n_max=args.n_max)
        which = "S" if args.input == "r" else "PS"
        peak = np.asarray(cj.pseudo_sensitivity(loop, 2 * np.pi * freqs, n_max=args.n_max, which=which))
        harm = np.asarray(res.S if args.input == "r" else res.PS)
        count = np.asarray(res.resets_per_period if args.input == "r" else res.resets_per_period_ps)
        print(f"# {name}, input {args.input}: f [Hz], exact resets, resolved (T/{2 * args.n_max}), predicted, "
              "trusted, rl_distortion, max harmonic err / |S1|, rms err, peak err, nonlinearity exact/pred, judge s")
        for i, f in enumerate(freqs):
            t0 = time.time()
            try:
                ss = steady_state(model, 2 * np.pi * f, which=args.input, n_max=args.n_max)
            except RuntimeError as exc:
                print(f"{f:9.2f}  judge failed: {exc}")
                continue
            tt = np.sort(ss.resets * f)
            resolved = int(np.sum(np.diff(np.concatenate([tt, tt[:1] + 1.0])) > 1 / (2 * args.n_max))) if tt.size else 0
            ex = ss.harmonics[out_name]
            err = np.max(np.abs(np.abs(harm[i]) - np.abs(ex))) / abs(ex[0])
            rms = float(np.sqrt(np.sum(np.abs(harm[i]) ** 2))) / ss.rms_ratio(out_name) - 1
            pk = peak[i] / ss.peak[out_name] - 1
            nu_e = float(np.sum(np.abs(ex[1:]) ** 2) / np.sum(np.abs(ex) ** 2))
            nu_p = float(np.sum(np.abs(harm[i, 1:]) ** 2) / np.sum(np.abs(harm[i]) ** 2))
            print(f"{f:9.2f} {ss.n_resets:3d} {resolved:3d} {int(count[i]):3d} {bool(res.trusted[i])!s:5s} "
                  f"{float(res.rl_distortion[i]):8.3f} {err:9.1e} {rms:+9.1e} {pk:+9.1e} {nu_e:7.4f} {nu_p:7.4f}"
                  f" {time.time() - t0:5.2f}")


if __name__ == "__main__":
    _main()
