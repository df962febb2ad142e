"""Exact-flow numerics of the simulator: one member, pure jnp (vmapped over a batch by :mod:`._sim_core`).

The closed loop augmented with the reference generator is ``z' = M z`` between resets. With
``Phi = exp(M dt)`` (:func:`cloc_jax.expm`) a step without a reset is one matrix-vector
product. The flow over a fraction ``beta`` of a step is the product of ``E_i = exp(M dt 2^-i)``,
``i = 0..kd``, over the binary digits of ``beta`` times a degree-7 Taylor polynomial for the
remainder ``< dt 2^-kd``, with the least ``kd`` such that ``||M|| dt 2^-kd <= 1/16`` (``E_kd`` by
:func:`cloc_jax.expm`, the others by squaring it): an interior instant costs ``kd + 8``
matrix-vector products and is exact to rounding (~``2^kd eps``). ``M`` is first balanced by a
power-of-two diagonal similarity (a change of state coordinates, exact in floating point).

Crossing search inside a step: :func:`hermite_root` (first root of the cubic Hermite interpolant
of the reset signal, and the number of its sign changes outside a band) and :func:`quad_step`
(one step to the nearest root of the local quadratic of the exact flow).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["THETA", "TAYLOR", "balance", "bits_for", "bits_needed", "flow", "flow_table", "flow_value", "hermite_count",
           "hermite_root", "quad_step"]

THETA = 1.0 / 16.0  # ||M|| dt 2^-kd bound for the Taylor remainder
TAYLOR = 7
_HERMITE_ITERS = 8


def balance(M, sweeps: int = 8):
    """Power-of-two diagonal ``d`` with ``diag(d)^-1 M diag(d)`` balanced (row/column 1-norms)."""
    A = jnp.abs(jax.lax.stop_gradient(M))
    n = A.shape[0]
    A = A * (1.0 - jnp.eye(n))

    def one(i, d):
        i = i % n
        B = A * d[None, :] / d[:, None]
        c = jnp.sum(B[:, i])
        r = jnp.sum(B[i, :])
        ok = (c > 0) & (r > 0)
        f = jnp.where(ok, jnp.exp2(jnp.round(0.5 * jnp.log2(jnp.where(ok, r / jnp.where(ok, c, 1.0), 1.0)))), 1.0)
        # a state nothing else drives (zero row, e.g. a constant reference) or that drives nothing
        # (zero column): its units are free, bring the other norm to ~1
        f = jnp.where((r == 0) & (c > 0), jnp.exp2(-jnp.round(jnp.log2(jnp.where(c > 0, c, 1.0)))), f)
        f = jnp.where((c == 0) & (r > 0), jnp.exp2(jnp.round(jnp.log2(jnp.where(r > 0, r, 1.0)))), f)
        return d.at[i].multiply(f)

    return jax.lax.fori_loop(0, sweeps * n, one, jnp.ones(n))



def bits_for(norm_dt) -> int:
    """Static bit count ``max(0, ceil(log2(||M dt|| / THETA)))`` for a concrete ``||M||_1 dt``."""
    return int(max(0, math.ceil(math.log2(max(float(norm_dt), 1e-300) / THETA))))


def bits_needed(M, dt, K):
    """Binary digits actually used, ``min(K, ceil(log2(||M dt||_1 / theta)))`` (traced)."""
    nrm = jnp.max(jnp.sum(jnp.abs(jax.lax.stop_gradient(M)), axis=0)) * jax.lax.stop_gradient(dt)
    kd = jnp.ceil(jnp.log2(jnp.maximum(nrm, 1e-300) / THETA))
    return jnp.clip(kd, 0, K).astype(jnp.int64)


def flow_table(base, kd, K):
    """``[E_0, ..., E_K]`` with ``E_i = exp(M dt 2^-i)`` for ``i <= kd`` from ``base = E_kd`` by
    squaring (identity above ``kd``, unused). Squaring from ``kd`` (the least that makes the
    Taylor remainder accurate) keeps the rounding near ``2^kd eps``; the step map itself is a
    separate :func:`cloc_jax.expm`."""
    eye = jnp.eye(base.shape[0])

    def up(prev, i):
        cur = jnp.where(i == kd, base, jnp.where(i < kd, prev @ prev, eye))
        return cur, cur

    _, rows = jax.lax.scan(up, eye, jnp.arange(K, -1, -1))
    return rows[::-1]


def _taylor(M, w, delta):
    """``exp(M delta) w`` by the degree-``TAYLOR`` Taylor polynomial (``||M delta|| <= THETA``)."""
    v = w
    term = w
    for j in range(1, TAYLOR + 1):
        term = (M @ term) * (delta / j)
        v = v + term
    return v


def flow(table, M, dt, kd, beta, w):
    """exp(M beta dt) w for beta in [0, 1] (kd binary digits of beta, Taylor remainder)."""
    K = table.shape[0] - 1
    b = jnp.clip(jax.lax.stop_gradient(beta), 0.0, 1.0)
    scale = jnp.exp2(kd.astype(jnp.float64))
    q = jnp.floor(b * scale)
    qi = q.astype(jnp.int64)
    delta = (beta - q / scale) * dt
    v = _taylor(M, w, delta)
    idx = jnp.arange(K + 1)
    bits = (idx <= kd) & (((qi >> jnp.maximum(kd - idx, 0)) & 1) == 1)

    def apply(v, xb):
        E, bit = xb
        return jnp.where(bit, E @ v, v), None

    v, _ = jax.lax.scan(apply, v, (table, bits))
    return v


def flow_value(table, M, dt, kd, beta, w, m=None):
    """The value of :func:`flow` (not differentiable: a ``while_loop``), applying only the table
    entries of the set binary digits of ``beta`` (the ``E_i`` commute: they are powers of one
    matrix), about ``kd / 2 + 7`` matrix-vector products instead of ``K + 8``. ``m``: the member,
    when ``table`` holds a batch's tables ``(B, K + 1, N, N)``: each product reads its entry
    ``table[m, i]`` in place (the member's table is never copied)."""
    b = jnp.clip(beta, 0.0, 1.0)
    scale = jnp.exp2(kd.astype(jnp.float64))
    q = jnp.floor(b * scale)
    delta = (b - q / scale) * dt
    v = _taylor(M, w, delta)

    def body(state):
        v, q = state
        low = q & -q  # lowest set bit 2^j: the factor exp(M dt 2^(j - kd)) = E_(kd - j)
        j = 63 - jax.lax.clz(low)
        return (table[kd - j] if m is None else table[m, kd - j]) @ v, q ^ low

    v, _ = jax.lax.while_loop(lambda st: st[1] != 0, body, (v, q.astype(jnp.int64)))
    return v


def _hermite_cubic(s0, d0, s1, d1, L):
    """Coefficients of the cubic Hermite interpolant ``p`` on [0, 1], its critical points in [0, 1]
    (sorted) and the values ``L p`` at ``[0, c1, c2, 1]``."""
    a = 2 * s0 + d0 - 2 * s1 + d1
    b = -3 * s0 - 2 * d0 + 3 * s1 - d1
    c = d0
    # critical points: 3a x^2 + 2b x + c = 0 (stable quadratic formula)
    disc = b * b - 3 * a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    qq = -(b + jnp.where(b >= 0, sq, -sq))
    safe_q = jnp.where(qq == 0, 1.0, qq)
    safe_a = jnp.where(a == 0, 1.0, a)
    r1 = jnp.where(a == 0, jnp.where(b == 0, 0.0, -c / jnp.where(b == 0, 1.0, 2 * b)), qq / (3 * safe_a))
    r2 = jnp.where(qq == 0, r1, c / safe_q)
    has = disc > 0
    r1 = jnp.where(has | (a == 0), jnp.clip(r1, 0.0, 1.0), 0.0)
    r2 = jnp.where(has, jnp.clip(r2, 0.0, 1.0), 0.0)
    lo_c, hi_c = jnp.minimum(r1, r2), jnp.maximum(r1, r2)

    def p(x):
        return ((a * x + b) * x + c) * x + s0

    xs = jnp.stack([jnp.zeros(()), lo_c, hi_c, jnp.ones(())])
    g = L * jnp.stack([s0, p(lo_c), p(hi_c), s1])
    return (a, b, c), xs, g


def hermite_count(s0, d0, s1, d1, L, band=0.0):
    """Number of sign changes of the cubic Hermite interpolant on [0, 1] (values ``s0, s1``,
    derivatives in units of the step ``d0, d1``; ``L`` the sign it starts from), counted outside
    ``[-band, band]``: a value inside the band keeps the previous sign, so rounding-level wiggles
    of a settled signal are not crossings. Closed form (critical points of the cubic): cheap
    enough for every member at every step."""
    _, _, g = _hermite_cubic(s0, d0, s1, d1, L)
    sg = jnp.where(g > band, 1, jnp.where(g < -band, -1, 0))
    n_changes = jnp.zeros((), jnp.int32)
    last = sg[0]
    for i in range(1, 4):
        n_changes = n_changes + ((sg[i] != 0) & (last != 0) & (sg[i] != last)).astype(jnp.int32)
        last = jnp.where(sg[i] != 0, sg[i], last)
    return n_changes


def hermite_root(s0, d0, s1, d1, L):
    """First root (crossing from the side of sign ``L``) of the cubic Hermite interpolant on [0, 1]
    (values ``s0, s1``, derivatives in units of the step ``d0, d1``): safeguarded Newton-bisection
    on the first monotone segment that crosses; 0 when already across at the start."""
    (a, b, c), xs, g = _hermite_cubic(s0, d0, s1, d1, L)

    def p(x):
        return ((a * x + b) * x + c) * x + s0

    def dp(x):
        return (3 * a * x + 2 * b) * x + c

    seg_hit = (g[:-1] >= 0) & (g[1:] < 0)
    first = jnp.argmax(seg_hit)
    lo = xs[first]
    hi = xs[first + 1]

    def it(_, state):  # g(lo) >= 0 > g(hi)
        x, lo, hi = state
        px = p(x)
        gx = L * px
        lo = jnp.where(gx >= 0, x, lo)
        hi = jnp.where(gx >= 0, hi, x)
        dpx = dp(x)
        xn = x - px / jnp.where(dpx == 0, 1.0, dpx)
        inside = (xn > lo) & (xn < hi) & (dpx != 0)
        return jnp.where(inside, xn, 0.5 * (lo + hi)), lo, hi

    x, lo, hi = jax.lax.fori_loop(0, _HERMITE_ITERS, it, (0.5 * (lo + hi), lo, hi))
    return jnp.where(g[0] < 0, 0.0, x)


def quad_step(s, d, dd):
    """Step (in units of the step) to the nearest root of ``s + d x + dd x^2 / 2`` (Newton when
    ``dd`` is negligible; to the vertex when the parabola has no real root: a near-graze)."""
    disc = d * d - 2.0 * s * dd
    # guarded root: sqrt(max(disc, 0)) has an infinite derivative at 0, and reverse mode then
    # multiplies it by the zero cotangent of the unused branch -> NaN gradients at near-grazes
    pos = disc > 0
    sq = jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1.0)), 0.0)
    den = d + jnp.where(d >= 0, sq, -sq)
    root = -2.0 * s / jnp.where(den == 0, 1.0, den)
    vertex = -d / jnp.where(dd == 0, 1.0, dd)
    newton = -s / jnp.where(d == 0, 1.0, d)
    out = jnp.where(disc >= 0, jnp.where(den == 0, newton, root), vertex)
    return jnp.where((d == 0) & (dd == 0), 0.0, out)

