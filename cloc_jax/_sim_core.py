"""The simulator's step and scan, for a batch of members at once (explicit batch axis, no vmap).

Every array here carries a leading member axis ``B`` (one frequency, one parameter set, one
start of a tuner, ...); ``B = 1`` is a single run. A step is:

1. the plain exact step ``z_end = Phi z`` for every member (one batched matrix-vector product);
2. crossing detection: the reset signal ``rl`` changed sign against the side it was on
   (:mod:`cloc_jax._reset_timing` decides which sign changes fire: dwell time and band);
3. the reset pass, only in steps where some member fires (``lax.switch`` on an *unbatched*
   index). Under ``jax.vmap`` a ``lax.cond`` with a batched predicate becomes a select and every
   member would pay for the expensive crossing search at every step; here the index is the
   number of firing members of the whole batch (with ``axis_name``, summed over a named ``vmap``
   axis too), and the firing members are compacted into ``slots`` buffers (gathered, refined,
   scattered back), so the cost of a reset is paid by the members that reset. More than ``slots``
   firing members at once take a pass over the whole batch (rare; still one program).

The reset pass of one member (:func:`_reset_fn`): the crossing instant from the exact quarter-step
samples of the reset signal (regula falsi), four safeguarded Newton steps on the exact flow (no
gradient), a final differentiable step whose slope is the secant of ``rl`` over +-1 % of the step
(well conditioned, unlike ``c_rl M z``), so that the derivative is the implicit-function
derivative ``-ds/s'`` of the crossing instant; the jump (``J``, or blended for
:class:`cloc_jax.Smoothed`) and the exact flow over the rest of the step. The flow tables are the
batch's, read in place through each member's row (``_Consts.member``): neither a reset nor a group
of members copies a member's table.

Reverse mode: the reset pass is rematerialized (``jax.checkpoint``): the scan stores only its
per-step inputs, not its residuals; its loop-invariant operands are packed in one array per
member (one cotangent accumulator). Long horizons run in chunks under ``jax.checkpoint``.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from ._expm import expm
from ._sim_flow import bits_needed, flow, flow_table, flow_value, quad_step
from ._sim_system import Layout, System

__all__ = ["SimArrays", "run"]

_SLOPE_DELTA = 1e-2  # half-width (in steps) of the secant slope of rl at a reset
_MAX_BLOCKS = 8  # blocks of firing members in a reset pass before one pass over the whole batch
_REFINE_ITERS = 4  # Newton steps on the exact flow before the final (differentiable) one
_RECROSS_RATIO = 1e-3  # a re-crossing right after a jump counts when the second jump would be this large
# Reverse mode rematerializes a reset (jax.checkpoint) from its inputs; the refined instant is saved
# instead of recomputed, so the table is not among the inputs the backward pass needs: a lax.cond
# returns its branches' residuals from every branch (zeros where not taken), and a table-sized
# residual cost a (B, K + 1, N, N) buffer in every step of the backward pass
_BETA1 = "cloc_jax_reset_beta1"
_RESET_POLICY = jax.checkpoint_policies.save_only_these_names(_BETA1)


class SimArrays(NamedTuple):
    """Result of :func:`cloc_jax.simulate_arrays` / :func:`cloc_jax.simulate_batch` (jax arrays; a pytree).

    Grid ``t_k = k dt``, ``k = 0..n_steps``; a signal at an instant where a reset happens is its
    value just after the reset. From :func:`cloc_jax.simulate_batch` every field has a leading
    member axis. Steps from ``n_active`` on, and steps after a divergence, hold the last state:
    the signals repeat, ``reset`` is False and ``n_extra`` 0 there.

    Attributes
    ----------
    t : jax.Array, shape (n_steps + 1,)
        The time grid ``k dt`` (s).
    r : jax.Array, shape (n_steps + 1,)
        The reference ``r(t_k)`` (for ``sampled``: its hold at the grid).
    e : jax.Array, shape (n_steps + 1,)
        The error ``e = r - y``.
    u : jax.Array, shape (n_steps + 1,)
        The control signal (plant input before the plant's input delay).
    y : jax.Array, shape (n_steps + 1,)
        The plant output.
    reset_signal : jax.Array, shape (n_steps + 1,)
        The reset signal ``rl`` (shaping-filter output, signal ``"rl"`` of
        :func:`cloc_jax.closed_loop`): a reset happens where it changes sign.
    dy : jax.Array, shape (n_steps + 1,)
        The exact derivative ``dy/dt`` (units of y per s) from the state, ``C_y M z``.
    reset : jax.Array of bool, shape (n_steps,)
        ``reset[k]``: a reset was applied in the step ``(t_k, t_{k+1}]`` (at most one per step).
    reset_frac : jax.Array, shape (n_steps,)
        The reset instant is ``t_k + reset_frac[k] dt``, in ``[0, 1]``; 1.0 for
        :class:`cloc_jax.OnGrid` (jump at the step's end) and on steps without a reset.
    reset_weight : jax.Array, shape (n_steps,)
        The jump applied in the step: 1 for a hard reset, the blend ``lam`` of
        :class:`cloc_jax.Smoothed` (differentiable), 0 without a reset.
    n_extra : jax.Array of int32, shape (n_steps,)
        Further crossings of ``rl`` seen in the step and not acted on (an even number hidden in
        the step, or a re-crossing right after the jump); > 0 means ``dt`` is too large.
    suppressed : jax.Array of bool, shape (n_steps,)
        A sign change of ``rl`` in the step that the :class:`cloc_jax.Regularization` (dwell
        time or band) kept from resetting.
    diverged_step : jax.Array of int, shape ()
        The first grid index ``k`` whose state is out of bounds (``|y|`` or ``|e|`` above
        ``divergence_bound (1 + |r|max)``, or not finite), -1 if none. From ``k`` on the
        arrays hold the values at ``t_{k-1}``.
    states : jax.Array, shape (n_steps + 1, N), or None
        With ``return_states=True``: the augmented state in the original (unbalanced)
        coordinates. Without a plant delay ``N = n + 2``: the ``n`` states of
        :func:`cloc_jax.closed_loop` (its order), then the reference generator ``[r, w1]``
        (``w1 = r'/omega`` for ``sine``, the slope ``r'`` on the step otherwise). With a delay
        ``N = n + 4``: the controller's states (the closed-loop order without the plant), the
        plant's, the reference generator, then the delayed input ``[u_d, u_d']``. None otherwise.
    """

    t: jax.Array
    r: jax.Array
    e: jax.Array
    u: jax.Array
    y: jax.Array
    reset_signal: jax.Array
    dy: jax.Array
    reset: jax.Array
    reset_frac: jax.Array
    reset_weight: jax.Array
    n_extra: jax.Array
    suppressed: jax.Array
    diverged_step: jax.Array
    states: jax.Array | None


def _mv(A, z):
    """Batched matrix-vector product ``A[b] @ z[b]``."""
    return jnp.einsum("bij,bj->bi", A, z)


def _dot(c, z):
    return jnp.sum(c * z, axis=-1)


def _vm(c, A):
    """Batched row-vector times matrix ``c[b] @ A[b]``."""
    return jnp.einsum("bi,bij->bj", c, A)


# ----------------------------------------------------------------------------- one member's reset
def _unpack(packed):
    """``(E_kd, M, J, E_d, c_rl, c_rl M, c_rl M^2)`` from one member's packed operand (rows)."""
    n = packed.shape[1]
    return (packed[:n], packed[n:2 * n], packed[2 * n:3 * n], packed[3 * n:4 * n], packed[4 * n], packed[4 * n + 1],
            packed[4 * n + 2])


def _stencil(one, table, M, dt, kd, Ed, lo, w):
    """The flows of ``w`` to ``lo``, ``lo + d``, ``lo + 2 d`` (fractions of the step, ``d`` =
    ``_SLOPE_DELTA``): one flow, then ``E_d = exp(M d dt)`` twice (a loop invariant), instead of
    three flows of ``kd / 2 + 7`` products each."""
    w0 = one(table, M, dt, kd, lo, w)
    w1 = Ed @ w0
    return w0, w1, Ed @ w1


def _refine(z, bracket, packed, kd, dt, table, member=None):
    """The crossing instant (fraction of the step) on the exact flow, values only.

    ``bracket = (a, b, x, L)``: the sign change from side ``L`` lies in ``[a, b]`` (exact samples of
    ``rl`` at the quarters of the step), ``x`` the regula-falsi start. Safeguarded Newton: each
    iteration evaluates ``rl`` exactly at ``x`` and ``x +- d``, ``d`` = 1 % of a step (one-sided
    within ``d`` of the step's ends; :func:`_stencil`), narrows the bracket and takes the Newton
    step on the local quadratic of those values at ``x`` (well conditioned differences, unlike
    ``c_rl M z``), or bisects when that leaves the bracket. Slow or near-grazing crossings
    (``rl'`` ~ 1e-5 per step on the paper's CLOC) converge too, so the final step of
    :func:`_reset_tail` linearizes at the root. ``member``: ``table`` is the batch's (read in place)."""
    _, M, _, Ed, crl, _, _ = _unpack(packed)
    one = functools.partial(flow_value, m=member)
    d = _SLOPE_DELTA
    a0, b0, x0, L = bracket

    def it(_, st):
        x, a, b = st
        # the stencil x - d, x, x + d (x, x + d, x + 2d at the step's start, x - 2d, x - d, x at its end)
        j = jnp.where(x < d, 0, jnp.where(x > 1.0 - d, 2, 1))
        start = x - d * j
        s0, s1, s2 = (crl @ w for w in _stencil(one, table, M, dt, kd, Ed, start, z))
        for pt, sv in ((start, s0), (start + d, s1), (start + 2 * d, s2)):
            start_side = L * sv > 0
            inside = (pt > a) & (pt < b)
            a = jnp.where(start_side & inside, pt, a)
            b = jnp.where(~start_side & inside, pt, b)
        # the local quadratic at x itself: its root is x when s(x) = 0
        s_x = jnp.where(j == 0, s0, jnp.where(j == 1, s1, s2))
        d1 = jnp.where(j == 0, -3.0 * s0 + 4.0 * s1 - s2, jnp.where(j == 1, s2 - s0, s0 - 4.0 * s1 + 3.0 * s2)) / (2 * d)
        d2 = (s0 - 2.0 * s1 + s2) / (d * d)
        xn = x + quad_step(s_x, d1, d2)
        return jnp.where((xn > a) & (xn < b), xn, 0.5 * (a + b)), a, b

    beta1, _, _ = jax.lax.fori_loop(0, _REFINE_ITERS, it, (x0, a0, b0))
    return beta1


def _reset_tail(z, z_end, since, packed, kd, dt, temperature, dwell, table, beta1, *, kind: str, fast: bool,
                member=None):
    """The reset from the refined instant ``beta1``: the final step to the root, the jump, the rest
    of the step. Returns ``(z_out, beta_star, jump_ratio, fired, weight)`` (``weight`` the blend
    applied: 1 for a hard reset, ``lam`` when smoothed, 0 when not fired); a crossing within
    ``dwell`` of the previous reset (``since`` s before the step) does not fire (``z_out = z_end``).
    ``fast``: flows by :func:`cloc_jax._sim_flow.flow_value` (values only), else by the
    differentiable :func:`cloc_jax._sim_flow.flow`; ``member`` as in :func:`_refine` (fast only)."""
    base, M, J, Ed, crl, crlM, crlMM = _unpack(packed)
    JmI = J - jnp.eye(J.shape[0])
    sg = jax.lax.stop_gradient
    zs, dts, tab_s, M_s = sg(z), sg(dt), sg(table), sg(M)
    one = functools.partial(flow_value, m=member) if fast else flow
    d = _SLOPE_DELTA
    # The final step is differentiable: at the root it carries -ds/s'. s' = c_rl M w is a dot
    # product with cancellation (condition ~4e11 on the paper's CLOC: its rounding differs between
    # compiled programs), so the slope is the secant of rl (one state, well conditioned) over
    # +-d of the step; s'' only enters as a constant. The secant's end points are flowed beside
    # w1 (differentiably for the smooth blend, which needs s' and s'' with their derivatives).
    b_lo = jnp.clip(beta1 - d, 0.0, 1.0 - 2 * d)
    w1 = one(table, M, dt, kd, beta1, z)
    if kind == "smooth":
        W = _stencil(one, table, M, dt, kd, Ed, b_lo, z)
    else:
        W = _stencil(one, tab_s, M_s, dts, kd, sg(Ed), b_lo, zs)
    s_lo, s_mid, s_hi = (crl @ w for w in W)
    sb = crl @ w1
    ddb = sg(dt * dt * (crlMM @ w1))
    d_sec = sg((s_hi - s_lo) / (2 * d))
    d_sec = jnp.where(d_sec == 0, sg(dt * (crlM @ w1)), d_sec)
    beta_star = jnp.clip(beta1 + quad_step(sb, d_sec, ddb), 0.0, 1.0)
    dbeta = beta_star - beta1
    zc = w1 + dbeta * dt * (M @ w1) + 0.5 * (dbeta * dt) ** 2 * (M @ (M @ w1))
    if kind == "smooth":
        # h = |rl'| / |rl''| (steps): half the distance to the graze partner; lam -> 1 transversally
        d1 = (s_hi - s_lo) / (2 * d)
        d2 = (s_hi - 2.0 * s_mid + s_lo) / (d * d)
        ad2 = jnp.abs(d2)
        h = jnp.abs(d1) / jnp.where(ad2 == 0, 1.0, ad2 * temperature)
        lam = jnp.where(ad2 == 0, 1.0, 1.0 - jnp.exp(-h * h))
        zr = zc + lam * (JmI @ zc)
    else:
        lam = jnp.ones(())
        zr = J @ zc
    z_out = one(table, M, dt, kd, 1.0 - beta_star, zr)
    # diagnostic (no gradient): the size of an (ignored) second reset right after this one
    zr_s, zc_s = sg(zr), sg(zc)
    jump_ratio = jnp.sum(jnp.abs(JmI @ zr_s)) / jnp.maximum(jnp.sum(jnp.abs(JmI @ zc_s)), 1e-300)
    fired = since + sg(beta_star) * dts >= dwell
    return (jnp.where(fired, z_out, z_end), jnp.where(fired, beta_star, 1.0), jnp.where(fired, jump_ratio, 0.0),
            fired, jnp.where(fired, lam, 0.0))


@functools.lru_cache(maxsize=None)
def _reset_fn(K: int, kind: str, linearize_on: str = "rebuilt"):
    """One member's reset step (:func:`_refine`, then :func:`_reset_tail`), fast where no derivative
    is taken and differentiable where one is.

    Its value, in every program (forward, ``jax.jvp``, ``jax.grad``): flows by
    :func:`cloc_jax._sim_flow.flow_value` over the flow table precomputed outside the scan. The
    crossing instants of slow crossings amplify rounding (~1e-8 of a step on the paper's CLOC), so
    one set of values for all programs keeps forward and reverse mode on the same trajectory.
    Its derivative (a custom JVP): the tail on the differentiable flows, linearized at the same
    refined instant, with the table rebuilt from ``E_kd`` inside (the same squarings of the same
    operand as the precomputed table; on the paper's 3-bandwidth tuning objective the gradients
    are bitwise those of the earlier design, which linearized at the precomputed table's values),
    so the table's derivative enters through ``E_kd`` (one ``N x N`` operand per member) and
    reverse mode never accumulates a cotangent for the ``(K + 1, N, N)`` table at every step.
    Reverse mode rematerializes the reset from its inputs with the refined instant saved
    (``_RESET_POLICY``), so the precomputed table is no residual of the reset pass's ``lax.cond``
    (which returns every branch's residuals from every branch, zeros where not taken).
    ``linearize_on="precomputed"`` (with no saved instant) is the earlier design, kept as the
    same-process peer of ``python -m benchmarks.tune_step_cost --peer``."""

    def value(z, z_end, bracket, since, packed, kd, dt, temperature, dwell, table, member):
        beta1 = _refine(z, bracket, packed, kd, dt, table, member)
        return _reset_tail(z, z_end, since, packed, kd, dt, temperature, dwell, table, beta1, kind=kind, fast=True,
                           member=member)

    reset = jax.custom_jvp(value)

    @reset.defjvp
    def _jvp(primals, tangents):
        z, z_end, bracket, since, packed, kd, dt, temperature, dwell, table, member = primals
        sg = jax.lax.stop_gradient
        out = value(*primals)
        # saved by name (_RESET_POLICY): the rematerialized tangent needs the instant, not the table
        beta1 = checkpoint_name(sg(_refine(z, bracket, packed, kd, dt, table, member)), _BETA1)

        def tail(z, z_end, since, packed, dt, temperature, dwell):
            # the table rebuilt from E_kd (values and derivative), not the precomputed one
            tab = flow_table(packed[:packed.shape[1]], kd, K)
            if linearize_on == "precomputed":
                tab = table[member] + (tab - sg(tab))  # the precomputed values, the rebuilt table's derivative
            return _reset_tail(z, z_end, since, packed, kd, dt, temperature, dwell, tab, beta1, kind=kind, fast=False)

        t = (tangents[0], tangents[1], tangents[3], tangents[4], tangents[6], tangents[7], tangents[8])
        _, t_out = jax.jvp(tail, (z, z_end, since, packed, dt, temperature, dwell), t)
        return out, t_out

    return reset


# ----------------------------------------------------------------------------- the batch step
class _Consts(NamedTuple):
    Phi: jax.Array  # (B, N, N)
    quarter_rows: jax.Array  # (B, 3, N) c_rl exp(M dt k/4), k = 1, 2, 3: exact interior samples of rl
    table: jax.Array  # (B_all, K + 1, N, N) flow tables, no derivative (see _reset_fn), read in place
    member: jax.Array  # (B,) int: each member's row of ``table`` (a group of members indexes the batch's)
    packed: jax.Array  # (B, 4N + 3, N): E_kd, M, J, E_d, c_rl, c_rl M, c_rl M^2 (_unpack)
    kd: jax.Array  # (B,)
    dt: jax.Array  # (B,)
    temperature: jax.Array  # (B,)


def _reset_pass(fire, z, z_end, bracket, since, dwell, c: _Consts, *, K, kind, slots, axis_name):
    """``(z_new, frac, jump_ratio, fired, weight)`` for the batch: the reset of the firing members only.

    The firing members are compacted into blocks of ``slots`` (gathered, reset, scattered back);
    up to ``_MAX_BLOCKS`` blocks run one after the other, each only while firing members are left
    (a ``lax.cond`` on an unbatched count). More firing members than those blocks hold (e.g. the
    nearby starts of a tuner, crossing together) take one pass over the whole batch instead.
    Reverse mode stays linear in the batch: the candidates' operands are gathered (and their
    results scattered back) once for all blocks; a gather per block would transpose to a
    batch-sized scatter of cotangents per block, ``B^2`` over ``B / slots`` blocks."""
    B = z.shape[0]
    size = min(slots, B)
    n_blocks = min(-(-B // size), _MAX_BLOCKS)
    n_fire = jnp.sum(fire.astype(jnp.int32))
    # unbatched under a named vmap: the decisions are taken once for all its members
    n_all = jax.lax.psum(n_fire, axis_name) if axis_name is not None else n_fire
    count = jax.lax.pmax(n_fire, axis_name) if axis_name is not None else n_fire
    # the table unbatched: each member reads its entries in place (a gather of the member's whole
    # table per reset copied (K + 1) N^2 numbers)
    one = jax.checkpoint(jax.vmap(_reset_fn(K, kind), in_axes=(0,) * 9 + (None, 0)), policy=_RESET_POLICY)
    one1 = jax.checkpoint(_reset_fn(K, kind), policy=_RESET_POLICY)
    ops = (z, z_end, bracket, since, c.packed, c.kd, c.dt, c.temperature, dwell)
    m = n_blocks * size
    order = jnp.nonzero(fire, size=m, fill_value=B)[0]  # the firing members first
    valid = order < B
    none = (z_end, jnp.ones(B), jnp.zeros(B), jnp.zeros(B, bool), jnp.zeros(B))

    def blocks(acc):
        # one gather of the (differentiable) operands of the m candidate members and one scatter
        # back: in reverse mode each transposes to one batch-sized scatter (gather), not one per block
        g = jax.tree_util.tree_map(lambda a: a[jnp.where(valid, order, 0)], ops)
        res = jax.tree_util.tree_map(lambda a: a[jnp.where(valid, order, 0)], acc)

        def block(j, res):
            def run(res):
                sl = lambda a: jax.lax.dynamic_slice_in_dim(a, j * size, size)  # noqa: E731
                idx = sl(order)
                mem = c.member[jnp.where(idx < B, idx, 0)]
                if size == 1:  # one member: its table entries by dynamic slices (a size-1 vmap gathers)
                    out = one1(*jax.tree_util.tree_map(lambda a: sl(a)[0], g), c.table, mem[0])
                    out = jax.tree_util.tree_map(lambda a: a[None], out)
                else:
                    out = one(*jax.tree_util.tree_map(sl, g), c.table, mem)
                return tuple(jax.lax.dynamic_update_slice_in_dim(r, o, j * size, 0) for r, o in zip(res, out))

            return jax.lax.cond(j * size < count, run, lambda r: r, res)

        res = block(0, res) if n_blocks == 1 else jax.lax.fori_loop(0, n_blocks, block, res)
        put = jnp.where(valid, order, B)  # out-of-range rows are dropped
        return tuple(a.at[put].set(r, mode="drop") for a, r in zip(acc, res))

    def whole(acc):
        out = one(*ops, c.table, c.member)
        return tuple(jnp.where(fire.reshape((B,) + (1,) * (o.ndim - 1)), o, a) for a, o in zip(acc, out))

    if n_blocks * size >= B:
        passes = blocks
    else:
        def passes(acc):
            return jax.lax.cond(count > n_blocks * size, whole, blocks, acc)

    return jax.lax.cond(n_all > 0, passes, lambda acc: acc, none)


class _Events(NamedTuple):
    cross: jax.Array  # (B,) a sign change in the step
    first_fires: jax.Array  # (B,) the first one was armed (a reset, unless the dwell time forbids)
    first_index: jax.Array  # (B,) it lies between samples first_index - 1 and first_index
    first_side: jax.Array  # (B,) the side rl left there
    n_more: jax.Array  # (B,) further sign changes in the step (only one reset per step)
    side: jax.Array  # (B,) side after the samples
    armed: jax.Array  # (B,) armed after the samples


def _sample_events(S, side, armed, band):
    """The sign changes of ``rl`` along its exact samples ``S`` (B, 5) at 0, 1/4, ... 1 of the step.

    ``side``: the sign of ``rl``'s last non-zero value (0 at a start from rest: the side is then
    that of the first non-zero sample, no crossing). A sign change fires when armed; it flips the
    side and disarms; a sample farther than ``band`` from zero on its side arms. Exact samples, not
    the Hermite cubic of the derivatives ``c_rl M z`` (which cancel: condition ~4e11 on the paper's
    CLOC), so a settled loop draws no crossings and a pair hidden in a step is seen down to a
    quarter step: the CLOC leaves zero and comes back across within 5 us of a step, inside the
    first step at the tuner's dt."""
    B = S.shape[0]
    L = jnp.where(side != 0, side, jnp.sign(S[:, 0]))
    cross = jnp.zeros(B, bool)
    first_fires = jnp.zeros(B, bool)
    first_index = jnp.ones(B, jnp.int32)
    first_side = L
    n_more = jnp.zeros(B, jnp.int32)
    for k in range(1, S.shape[1]):
        sk = S[:, k]
        change = (L != 0) & (L * sk < 0)
        first = change & ~cross
        first_fires = jnp.where(first, armed, first_fires)
        first_index = jnp.where(first, k, first_index)
        first_side = jnp.where(first, L, first_side)
        n_more = n_more + (change & cross).astype(jnp.int32)
        cross = cross | change
        L = jnp.where(change, -L, jnp.where(L == 0, jnp.sign(sk), L))
        armed = jnp.where(change, False, armed) | (L * sk > band)
    return _Events(cross, first_fires, first_index, first_side, n_more, L, armed)


class _Carry(NamedTuple):
    z: jax.Array  # (B, N)
    side: jax.Array  # (B,) sign of rl's last non-zero value
    armed: jax.Array  # (B,) rl has left the band on its side since the last sign change
    since: jax.Array  # (B,) time since the last reset (s)
    peak: jax.Array  # (B,) largest |rl| so far
    buf: jax.Array  # (B, cap) ring buffer of u samples (delay), else (B, 1)
    div: jax.Array  # (B,) first diverged grid index, -1


def _make_step(sys: System, lay: Layout, c: _Consts, reg, bound, n_active, sampled: bool, delay, *, K, kind, slots,
               axis_name):
    sg = jax.lax.stop_gradient
    branch = jax.checkpoint(lambda fire, z, z_end, bracket, since, dwell, c_: _reset_pass(
        fire, z, z_end, bracket, since, dwell, c_, K=K, kind=kind, slots=slots, axis_name=axis_name))
    dt = c.dt
    T = sys.T

    def step(carry: _Carry, x):
        z, side, armed, since, peak, buf, div = carry
        k = x["k"]
        if sampled:
            z = z.at[:, lay.iw].set(x["r0"] / T[:, lay.iw]).at[:, lay.iw + 1].set(
                (x["r1"] - x["r0"]) / dt / T[:, lay.iw + 1])
        if delay is not None:
            cap, m, f = delay

            def get(j):
                return jnp.where(j >= 0, jnp.take_along_axis(buf, jnp.mod(j, cap)[:, None], axis=1)[:, 0], 0.0)

            ud0 = (1 - f) * get(k - m) + f * get(k - m - 1)
            ud1 = (1 - f) * get(k - m + 1) + f * get(k - m)
            z = z.at[:, lay.iu].set(ud0 / T[:, lay.iu]).at[:, lay.iu + 1].set((ud1 - ud0) / dt / T[:, lay.iu + 1])
        B = z.shape[0]
        z_end = _mv(c.Phi, z)
        active = (k < n_active) & (div < 0)
        zero_i = jnp.zeros(B, jnp.int32)
        if not lay.is_reset:
            z_new, fire, frac, extra, supp = z_end, jnp.zeros(B, bool), jnp.ones(B), zero_i, jnp.zeros(B, bool)
            weight = jnp.zeros(B)
            new_side, new_armed, new_since, new_peak = side, armed, since + dt, peak
        else:
            s0 = _dot(sys.crl, z)
            s1 = _dot(sys.crl, z_end)
            S = jnp.concatenate([s0[:, None], jnp.einsum("bkn,bn->bk", c.quarter_rows, z), s1[:, None]], axis=1)
            band = jnp.maximum(reg.band, reg.relative * peak)
            ev = _sample_events(S, side, armed, band)
            fire = ev.first_fires & (since + dt >= reg.dwell) & active
            cross = ev.cross
            if kind == "grid":
                z_new = jnp.where(fire[:, None], _mv(sys.J, z_end), z_end)
                frac = jnp.ones(B)
                recross = jnp.zeros(B, bool)
                weight = fire.astype(jnp.float64)
            else:
                # the sign change lies between the exact samples kc - 1 and kc (quarters of the step)
                kc = ev.first_index
                sa = jnp.take_along_axis(S, (kc - 1)[:, None], axis=1)[:, 0]
                sb = jnp.take_along_axis(S, kc[:, None], axis=1)[:, 0]
                a = 0.25 * (kc - 1).astype(jnp.float64)
                x0 = a + 0.25 * sa / jnp.where(sa == sb, 1.0, sa - sb)
                bracket = (a, a + 0.25, jnp.clip(x0, a, a + 0.25), ev.first_side)
                z_new, frac, jump_ratio, fire, weight = branch(fire, z, z_end, bracket, since, reg.dwell, c)
            supp = cross & ~fire & active
            s_end = _dot(sys.crl, z_new)
            if kind != "grid":
                # back on the old side at the step's end: a re-crossing after the jump, ignored; it
                # counts when a reset right after the first would matter (never for gamma = 0,
                # where the state is already reset)
                recross = fire & (ev.first_side * s_end > 0) & (jump_ratio > _RECROSS_RATIO)
                # one more crossing after a reset that a second reset could hardly change (gamma = 0:
                # the state is already reset and the signal near zero between the two) is not a
                # resolution problem; two or more are (the signal oscillates within the step)
                n_more = jnp.where(fire & (jump_ratio <= _RECROSS_RATIO) & (ev.n_more <= 1), 0, ev.n_more)
            else:
                n_more = ev.n_more
            extra = n_more + (recross & (n_more == 0)).astype(jnp.int32)
            new_side = jnp.where(s_end != 0, jnp.sign(s_end), ev.side)
            new_peak = jnp.maximum(peak, sg(jnp.max(jnp.abs(S), axis=1)))
            new_band = jnp.maximum(reg.band, reg.relative * new_peak)
            new_armed = jnp.where(new_side == ev.side, ev.armed, False) | (new_side * sg(s_end) > new_band)
            new_since = jnp.where(fire, (1.0 - sg(frac)) * dt, since + dt)
        out = jnp.einsum("bon,bn->bo", sys.rows, z_new)
        bad = ~jnp.all(jnp.isfinite(z_new), axis=1) | (jnp.abs(out[:, 3]) > bound) | (jnp.abs(out[:, 1]) > bound)
        hold = ~active | bad
        z_keep = jnp.where(hold[:, None], z, z_new)
        new_div = jnp.where((div < 0) & bad & (k < n_active), k + 1, div)
        out = jnp.where(hold[:, None], jnp.einsum("bon,bn->bo", sys.rows, z), out)
        fire = fire & ~hold
        keep = ~hold
        carry = _Carry(z_keep, jnp.where(keep, new_side, side), jnp.where(keep, new_armed, armed),
                       jnp.where(keep, new_since, since), jnp.where(keep, new_peak, peak), buf,
                       new_div)
        if delay is not None:
            cap = delay[0]
            u_new = _dot(sys.cu, z_keep)
            pos = jnp.mod(k + 1, cap)
            # one element written per member (a select of the whole buffer would copy cap samples a step)
            carry = carry._replace(buf=buf.at[:, pos].set(jnp.where(active, u_new, buf[:, pos])))
        ys = {"out": out, "reset": fire, "frac": jnp.where(fire, frac, 1.0), "weight": jnp.where(fire, weight, 0.0),
              "extra": jnp.where(keep, extra, 0), "supp": supp & keep, "z": z_keep}
        return carry, ys

    return step


# ----------------------------------------------------------------------------- the block path
class _BlockConsts(NamedTuple):
    R: jax.Array  # (B, 4 nb + 1, N) c_rl at 0, 1/4, .. 1 of every step of a block, from its start
    O: jax.Array  # (B, nb, 6, N) the output rows at the end of every step of a block, from its start
    P: jax.Array  # (B, nb, N, N) Phi^j, j = 1 .. nb
    # none of them carries a derivative: the block's derivative is that of nb exact steps (_block_flow)


def _block_consts(sys: System, c: _Consts, nb: int) -> _BlockConsts:
    """The maps from a block's start state to everything a reset-free block produces: the exact
    samples of ``rl`` (the quarter rows times ``Phi^j``), the outputs and the states. The powers
    ``Phi^j`` by a scan (one product kernel, not ``nb``; the same products in the same order), the
    rows from all of them at once."""
    sg = jax.lax.stop_gradient
    Phi = sg(c.Phi)
    B, n = Phi.shape[0], Phi.shape[-1]

    def power(prev, _):
        nxt = jnp.einsum("bij,bjk->bik", Phi, prev)
        return nxt, nxt

    _, higher = jax.lax.scan(power, Phi, None, length=nb - 1)  # Phi^2 .. Phi^nb
    P = jnp.concatenate([Phi[:, None], jnp.moveaxis(higher, 0, 1)], axis=1)  # (B, nb, N, N)
    starts = jnp.concatenate([jnp.broadcast_to(jnp.eye(n), (B, 1, n, n)), P[:, :-1]], axis=1)  # Phi^0 .. Phi^(nb-1)
    crl, qr = sg(sys.crl), sg(c.quarter_rows)
    # per step j of the block: c_rl Phi^j (its start), then the quarter rows times Phi^j; then c_rl Phi^nb
    per_step = jnp.concatenate([jnp.einsum("bn,bjnm->bjm", crl, starts)[:, :, None],
                                jnp.einsum("bkn,bjnm->bjkm", qr, starts)], axis=2)  # (B, nb, 4, N)
    rows = jnp.concatenate([per_step.reshape(B, 4 * nb, n), _vm(crl, P[:, -1])[:, None]], axis=1)
    return _BlockConsts(rows, jnp.einsum("bon,bjnm->bjom", sg(sys.rows), P), P)


@functools.lru_cache(maxsize=None)
def _block_flow(return_states: bool):
    """``(out, z_end, Z)`` of a reset-free block from its start state ``z``: the outputs after each
    step (B, nb, 6), the state at its end, the states after each step (B, nb, N; None unless
    ``return_states``). Values by the block maps (one product each); derivative (a custom JVP) that
    of the nb exact steps ``z_{j+1} = Phi z_j`` one after the other, as :func:`_make_step` takes it,
    so forward and reverse mode linearize the same chain as step by step (the products ``Phi^j``
    differentiated would sum their rounding in another order in each mode)."""

    def value(Phi, rows, P, O, z):
        out = jnp.einsum("bjon,bn->bjo", O, z)
        z_end = _mv(P[:, -1], z)
        Z = jnp.einsum("bjmn,bn->bjm", P, z) if return_states else None
        return out, z_end, Z

    f = jax.custom_jvp(value)

    @f.defjvp
    def _jvp(primals, tangents):
        Phi, rows, P, O, z = primals
        dPhi, drows, _, _, dz = tangents
        res = value(*primals)
        nb = P.shape[1]
        # the chain's primal: the states at the steps' starts, and after each step (z_end the value's own)
        inner = jnp.einsum("bjmn,bn->bjm", P[:, :-1], z)
        starts = jnp.concatenate([z[:, None], inner], axis=1)
        Z = jnp.concatenate([inner, res[1][:, None]], axis=1)
        d, dZ = dz, []
        for j in range(nb):
            d = _mv(dPhi, starts[:, j]) + _mv(Phi, d)
            dZ.append(d)
        dZ = jnp.stack(dZ, axis=1)
        dout = jnp.einsum("bon,bjn->bjo", drows, Z) + jnp.einsum("bon,bjn->bjo", rows, dZ)
        return res, (dout, dZ[:, -1], dZ if return_states else None)

    return f


def _make_block_step(sys: System, lay: Layout, c: _Consts, bc: _BlockConsts, reg, bound, n_active, *, nb, K, kind,
                     slots, fallback_slots, axis_name, return_states):
    """The step over a block of ``nb`` steps: every member whose reset signal stays strictly on its
    side at all the block's exact samples (and which stays in bounds and active) takes the block at
    once, by the maps of :class:`_BlockConsts` (one product each: no per-step kernels); the others
    (a sign change, a divergence, the end of ``n_active`` inside the block) run the block step by
    step (:func:`_make_step`), compacted into groups of ``fallback_slots`` members, each group only
    while such members are left (a ``lax.cond`` on an unbatched count). A member's result does not
    depend on the rest of the batch."""
    B = sys.M.shape[0]
    m = min(fallback_slots, B)
    n_groups = -(-B // m)

    def exact(carry, ks, ev, acc, sys, c, reg, bound, n_active):
        # the members ev step by step, gathered in groups of m; acc (the block results) holds the rest
        n_ev = jnp.sum(ev.astype(jnp.int32))
        count = jax.lax.pmax(n_ev, axis_name) if axis_name is not None else n_ev
        order = jnp.nonzero(ev, size=n_groups * m, fill_value=B)[0]

        def group(g, acc):
            def go(acc):
                idx = jax.lax.dynamic_slice_in_dim(order, g * m, m)
                valid = idx < B
                gi = jnp.where(valid, idx, 0)
                take = lambda a: a[gi]  # noqa: E731
                sub_sys, sub_reg = (jax.tree_util.tree_map(take, t) for t in (sys, reg))
                # the flow table stays the batch's (read in place through the members' rows): a
                # group's gather of its members' tables copied 4 (K + 1) N^2 numbers a crossing block
                sub_c = _Consts(*(f if name == "table" else take(f) for name, f in zip(_Consts._fields, c)))
                na = jnp.where(valid, n_active[gi], 0)  # padding rows stay inactive: no reset pass for them
                step = _make_step(sub_sys, lay, sub_c, sub_reg, bound[gi], na, False, None, K=K, kind=kind,
                                  slots=slots, axis_name=axis_name)
                sub_carry, sub_ys = jax.lax.scan(step, jax.tree_util.tree_map(take, carry), {"k": ks})
                if not return_states:
                    sub_ys = {k: v for k, v in sub_ys.items() if k != "z"}
                put = jnp.where(valid, idx, B)  # out-of-range rows are dropped
                a_carry, a_ys = acc
                a_carry = jax.tree_util.tree_map(lambda A, a: A.at[put].set(a, mode="drop"), a_carry, sub_carry)
                a_ys = {k: a_ys[k].at[:, put].set(sub_ys[k], mode="drop") for k in a_ys}
                return a_carry, a_ys

            return jax.lax.cond(g * m < count, go, lambda a: a, acc)

        return group(0, acc) if n_groups == 1 else jax.lax.fori_loop(0, n_groups, group, acc)

    exact = jax.checkpoint(exact)

    def step(carry: _Carry, ks):
        z, side, armed, since, peak, buf, div = carry
        k0 = ks[0]
        O, z_end, Z = _block_flow(return_states)(c.Phi, sys.rows, bc.P, bc.O, z)
        hold = (k0 >= n_active) | (div >= 0)
        ok = (k0 + nb <= n_active) & (div < 0) & jnp.all(jnp.isfinite(O), axis=(1, 2)) & jnp.all(
            jnp.isfinite(z_end), axis=1) & jnp.all(jnp.abs(O[..., 3]) <= bound[:, None], axis=1) & jnp.all(
            jnp.abs(O[..., 1]) <= bound[:, None], axis=1)
        new_armed, new_peak = armed, peak
        if lay.is_reset:
            S = jnp.einsum("bsn,bn->bs", bc.R, z)
            LS = side[:, None] * S
            ok = ok & (side != 0) & jnp.all(LS > 0, axis=1)
            # the regularization's state as step by step: peak after each step, the band before and after it
            a = jnp.abs(S)
            w = jnp.maximum(jnp.max(a[:, :-1].reshape(B, nb, 4), axis=2), a[:, 4::4])
            after = jnp.maximum(peak[:, None], jax.lax.cummax(w, axis=1))
            before = jnp.concatenate([peak[:, None], after[:, :-1]], axis=1)
            band_b = jnp.maximum(reg.band[:, None], reg.relative[:, None] * before)
            band_a = jnp.maximum(reg.band[:, None], reg.relative[:, None] * after)
            arm = jnp.any(LS[:, 1:].reshape(B, nb, 4) > band_b[..., None], axis=(1, 2)) | jnp.any(
                LS[:, 4::4] > band_a, axis=1)
            new_armed = armed | arm
            new_peak = jax.lax.stop_gradient(after[:, -1])
        new_since = since
        for _ in range(nb):  # as step by step (the dwell rule compares it)
            new_since = new_since + c.dt
        acc_carry = _Carry(jnp.where(ok[:, None], z_end, z), side, jnp.where(ok, new_armed, armed),
                           jnp.where(ok, new_since, since), jnp.where(ok, new_peak, peak), buf, div)
        out_hold = jnp.einsum("bon,bn->bo", sys.rows, z)
        out = jnp.where(hold[:, None, None], out_hold[:, None], O)
        zi = jnp.zeros((nb, B), jnp.int32)
        ys = {"out": jnp.moveaxis(out, 1, 0), "reset": zi.astype(bool), "frac": jnp.ones((nb, B)),
              "weight": jnp.zeros((nb, B)), "extra": zi, "supp": zi.astype(bool)}
        if return_states:
            ys["z"] = jnp.where(hold[None, :, None], z[None], jnp.moveaxis(Z, 1, 0))
        ev = ~ok & ~hold
        n_ev = jnp.sum(ev.astype(jnp.int32))
        n_all = jax.lax.psum(n_ev, axis_name) if axis_name is not None else n_ev
        acc = (acc_carry, ys)
        carry, ys = jax.lax.cond(n_all > 0, lambda a: exact(carry, ks, ev, a, sys, c, reg, bound, n_active),
                                 lambda a: a, acc)
        return carry, ys

    return step


def run(sys: System, lay: Layout, dt, timing, reg, bound, x0, n_active, samples, delay, *, n_steps: int, K: int,
        chunk, checkpoint: bool, return_states: bool, cap, slots: int, axis_name, block: int = 1,
        fallback_slots: int = 4) -> SimArrays:
    """The scan over ``n_steps`` steps for a batch (every leaf of ``sys`` with a leading member axis).

    ``dt``, ``bound``, ``n_active`` (B,); ``timing`` a :class:`cloc_jax.ResetTiming`, ``reg`` a
    :class:`cloc_jax.Regularization` (leaves broadcast to (B,)); ``x0`` (B, n) or None;
    ``samples`` ``(rg, r_next)`` each (B, n_steps + 1) or None; ``delay`` ``tau`` (B,) or None with
    ``cap`` the ring-buffer length (static). ``block`` (static): steps per block of the reset-free
    path (:func:`_make_block_step`; 1, and always for a sampled reference or a delay: step by step),
    ``fallback_slots`` the width of its step-by-step groups. Returns :class:`SimArrays` with a
    leading member axis.
    """
    B = sys.M.shape[0]
    kind = timing.kind
    sampled = samples is not None
    # the block path needs an autonomous flow between grid steps (no sampled reference, no delay)
    nb = int(block) if (not sampled and delay is None) else 1
    nb = max(1, min(nb, n_steps))
    if chunk is None:
        chunk = int(min(max(16, math.ceil(math.sqrt(n_steps))), n_steps))
    chunk = int(chunk)
    chunk = -(-chunk // nb) * nb  # whole blocks per chunk
    n_chunks = -(-n_steps // chunk)
    n_pad = n_chunks * chunk
    f64 = jnp.float64
    dt = jnp.broadcast_to(jnp.asarray(dt, f64), (B,))
    temperature = jnp.broadcast_to(jnp.asarray(getattr(timing, "temperature", 1.0), f64), (B,))
    reg = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a, f64), (B,)), reg)
    bound = jnp.broadcast_to(jnp.asarray(bound, f64), (B,))
    n_active = jnp.broadcast_to(jnp.asarray(n_active), (B,))

    # loop invariants, once per member: the step map by its own scaling and squaring, and the
    # flow table's base E_kd (the table is rebuilt in the reset pass: reverse mode then carries one
    # N x N cotangent per member, not (K + 1) of them)
    kd = jax.vmap(lambda M, d: bits_needed(M, d, K))(sys.M, dt)
    sub = dt * jnp.exp2(-kd.astype(f64))
    # the four exponentials as one batched expm (4B matrices): one program for the Pade solve and
    # the squarings instead of four (the simulator's programs compile ~30 % fewer kernels; the
    # values are those of four calls, bit for bit). Phi: the step map; base: the flow table's
    # E_kd; Ed: the refinement stencil's spacing (_stencil); Eq: the quarter-step samples of rl (no
    # derivative).
    steps = jnp.concatenate([dt, sub, _SLOPE_DELTA * dt, 0.25 * dt])[:, None, None]
    Phi, base, Ed, Eq = jnp.split(expm(jnp.concatenate([sys.M] * 4) * steps), 4)
    Eq = jax.lax.stop_gradient(Eq)
    packed = jnp.concatenate([base, sys.M, sys.J, Ed, jnp.stack([sys.crl, sys.crlM, sys.crlMM], axis=1)], axis=1)
    table = jax.vmap(lambda b, k: flow_table(b, k, K))(jax.lax.stop_gradient(base), kd)
    Eh = Eq @ Eq
    quarter_rows = jax.lax.stop_gradient(jnp.stack([_vm(sys.crl, Eq), _vm(sys.crl, Eh), _vm(sys.crl, Eh @ Eq)], 1))
    consts = _Consts(Phi, quarter_rows, table, jnp.arange(B), packed, kd, dt, temperature)

    z0 = sys.z0
    if x0 is not None:
        if delay is not None:
            raise ValueError("x0 is supported for loops without a plant delay only")
        x0 = jnp.asarray(x0, f64)
        n_loop = lay.iw
        if x0.shape != (B, n_loop):
            raise ValueError(f"x0 must have shape ({n_loop},) per member (the closed loop's states), got "
                             f"{x0.shape[1:] if x0.ndim == 2 else x0.shape}")
        z0 = z0.at[:, :n_loop].set(x0 / sys.T[:, :n_loop])
    xs = {"k": jnp.arange(n_pad)}
    if sampled:
        rg, r_next = samples

        def pad(a):
            return jnp.concatenate([a[:, :n_steps], jnp.broadcast_to(a[:, n_steps - 1:n_steps], (B, n_pad - n_steps))],
                                   axis=1)

        rg, r_next = pad(rg), pad(r_next)
        z0 = z0.at[:, lay.iw].set(rg[:, 0] / sys.T[:, lay.iw]).at[:, lay.iw + 1].set(
            (r_next[:, 0] - rg[:, 0]) / dt / sys.T[:, lay.iw + 1])
        xs["r0"], xs["r1"] = rg.T, r_next.T
    delay_info = None
    buf0 = jnp.zeros((B, 1))
    if delay is not None:
        ratio = delay / dt
        m = jnp.floor(ratio + 1e-9).astype(jnp.int64)
        delay_info = (cap, m, jnp.maximum(ratio - m, 0.0))
        buf0 = jnp.zeros((B, cap)).at[:, 0].set(_dot(sys.cu, z0))
    step = _make_step(sys, lay, consts, reg, bound, n_active, sampled, delay_info, K=K, kind=kind, slots=slots,
                      axis_name=axis_name)
    xs = jax.tree_util.tree_map(lambda a: a.reshape((n_chunks, chunk) + a.shape[1:]), xs)

    if nb > 1:
        bstep = _make_block_step(sys, lay, consts, _block_consts(sys, consts, nb), reg, bound, n_active, nb=nb, K=K,
                                 kind=kind, slots=slots, fallback_slots=fallback_slots, axis_name=axis_name,
                                 return_states=return_states)

        def run_chunk(carry, xc):
            carry, ys = jax.lax.scan(bstep, carry, xc["k"].reshape(chunk // nb, nb))
            return carry, {k: v.reshape((chunk,) + v.shape[2:]) for k, v in ys.items()}
    else:
        def run_chunk(carry, xc):
            carry, ys = jax.lax.scan(step, carry, xc)
            if not return_states:
                ys = {k: v for k, v in ys.items() if k != "z"}
            return carry, ys

    if checkpoint:
        run_chunk = jax.checkpoint(run_chunk)
    s_init = _dot(sys.crl, z0)
    a_init = jnp.abs(s_init)
    # a start from rest (rl = 0) is armed: its side is that of the first non-zero sample
    side0 = jnp.sign(s_init)
    armed0 = (s_init == 0) | (a_init > jnp.maximum(reg.band, reg.relative * a_init))
    carry0 = _Carry(z0, side0, armed0, jnp.full((B,), jnp.inf), a_init, buf0, jnp.full((B,), -1, jnp.int64))
    carry, ys = jax.lax.scan(run_chunk, carry0, xs)

    def flat(a):  # (n_chunks, chunk, B, ...) -> (B, n_steps, ...)
        a = a.reshape((n_pad,) + a.shape[2:])[:n_steps]
        return jnp.moveaxis(a, 0, 1)

    ys = {k: flat(v) for k, v in ys.items()}
    out0 = jnp.einsum("bon,bn->bo", sys.rows, z0)
    out = jnp.concatenate([out0[:, None], ys["out"]], axis=1)  # (B, n + 1, 6)
    t = jnp.arange(n_steps + 1)[None, :] * dt[:, None]
    states = None
    if return_states:
        states = jnp.concatenate([z0[:, None], ys["z"]], axis=1) * sys.T[:, None, :]
    return SimArrays(t, out[..., 0], out[..., 1], out[..., 2], out[..., 3], out[..., 4], out[..., 5], ys["reset"],
                     ys["frac"], ys["weight"], ys["extra"], ys["supp"], carry.div, states)
