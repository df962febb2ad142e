"""State-space form of a closed :class:`~cloc_jax.Loop` (the base linear system plus resets).

States are stacked as ``[pre, reset element, post, plant, shaping filter]``, with a parallel
branch's states right after the reset element's (``[pre, reset element, parallel, post, ...]``:
the branch and the element form one block from ``v`` to ``u_r = R v + C_par v``, of which only the
element's states reset). With the reference ``r`` as input:

    x' = A x + B r            between resets,
    x+ = J x                  when the reset signal ``rl = C_rl x + D_rl r`` crosses zero,

where ``J`` is the identity except for the reset element's block ``A_rho``. Every signal of
the loop is a row ``(C_s, D_s)``: ``s = C_s x + D_s r``. The plant's input delay is not part
of this form (the simulator handles it); frequency-domain users see it in ``plant``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import solve
from ._loop import Loop
from ._lti import LTI
from ._pytree import pytree_dataclass, static
from ._validate import is_concrete

__all__ = ["ClosedLoop", "closed_loop", "sine_steady_state"]

SIGNALS = ("e", "v", "u_r", "u", "y", "rl")


@pytree_dataclass
class ClosedLoop:
    """The closed loop in state space (module docstring).

    Attributes
    ----------
    A : jax.Array
        ``(n, n)``, the base linear closed loop.
    B : jax.Array
        ``(n,)``, from the reference.
    C : jax.Array
        ``(6, n)``, one row per signal of ``SIGNALS`` = (e, v, u_r, u, y, rl); see :meth:`row`.
        ``u_r`` is the input of ``post``: the reset element's output plus the parallel branch's.
    D : jax.Array
        ``(6,)``, the reference's direct part of each signal.
    J : jax.Array
        ``(n, n)``, the reset map ``x+ = J x``.
    reset_slice : tuple
        ``(start, stop)`` of the reset element's states (static).
    plant_slice : tuple
        ``(start, stop)`` of the plant's states (static).
    """
    A: jax.Array
    B: jax.Array  # (n,)
    C: jax.Array  # (len(SIGNALS), n): rows in the order of SIGNALS
    D: jax.Array  # (len(SIGNALS),)
    J: jax.Array  # reset map (n, n)
    reset_slice: tuple = static(default=(0, 0))
    plant_slice: tuple = static(default=(0, 0))

    def row(self, name: str):
        i = SIGNALS.index(name)
        return self.C[i], self.D[i]

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def closed_loop(loop: Loop) -> ClosedLoop:
    """Assemble :class:`ClosedLoop` for ``loop`` (pure jnp: differentiable in every parameter).

    Parameters
    ----------
    loop : Loop
        The loop (linear or with one reset element).

    Returns
    -------
    ClosedLoop
        ``A, B, C, D, J`` and the state slices of the reset element and the plant.
    """
    if not isinstance(loop, Loop):
        raise TypeError(f"loop must be a cloc_jax Loop (build it with cloc_jax.make_loop), got {type(loop).__name__}")
    if is_concrete(loop):
        # The same arithmetic in numpy (placements, products and sums only: bit-identical), then
        # one conversion: a concrete loop costs no compilation (the jnp assembly compiles for
        # seconds per loop structure); traced loops keep the differentiable jnp assembly.
        cl = _closed_loop(jax.tree_util.tree_map(np.asarray, loop), np)
        return ClosedLoop(*(jnp.asarray(m, jnp.float64) for m in (cl.A, cl.B, cl.C, cl.D, cl.J)),
                          cl.reset_slice, cl.plant_slice)
    return _closed_loop(loop, jnp)


def sine_steady_state(loop: Loop, omega):
    """The base linear closed loop's state on its periodic orbit under ``r = sin(omega t)``, at ``t = 0``.

    ``x' = A x + B sin(omega t)`` has the steady solution ``x(t) = Im(X e^{j omega t})`` with
    ``X = (j omega I - A)^-1 B``, so ``x(0) = Im(X)``: the warm start of sine-tracking runs (the
    reset loop's orbit, where the reset element resets twice a period, starts near it). The solve
    is plain-jnp elimination (:func:`cloc_jax._linalg.solve`), not a batched LAPACK call, which can
    hang XLA:CPU beside another (module docstring of ``cloc_jax._linalg``). ``omega`` (rad/s) may be
    traced; vmap it for a batch. Only a stable ``A`` makes this the state the runs converge to.
    """
    cl = closed_loop(loop)
    n = cl.n_states
    X = solve(1j * omega * jnp.eye(n) - cl.A.astype(jnp.complex128), cl.B.astype(jnp.complex128))
    return jnp.imag(X)


def _add(xp, m, idx, v):
    """``m[idx] += v`` out of place, in either array module."""
    if xp is np:
        m = m.copy()
        m[idx] += v
        return m
    return m.at[idx].add(v)


def _set(xp, m, idx, v):
    """``m[idx] = v`` out of place, in either array module."""
    if xp is np:
        m = m.copy()
        m[idx] = v
        return m
    return m.at[idx].set(v)


def _closed_loop(loop: Loop, xp) -> ClosedLoop:
    """:func:`closed_loop` in array module ``xp`` (numpy for concrete loops, jax.numpy under a trace)."""
    if loop.is_reset:
        r = loop.reset
        mid = LTI(r.A, r.B, r.C, r.D, xp.zeros(()))  # the BLS (cloc_jax.base_linear_system)
        if loop.parallel is not None:  # R_bl + C_par, block diagonal: [reset states, branch states]
            p, nr, npar = loop.parallel, r.A.shape[0], loop.parallel.A.shape[0]
            mid = LTI(xp.block([[r.A, xp.zeros((nr, npar))], [xp.zeros((npar, nr)), p.A]]),
                      xp.concatenate([r.B, p.B]), xp.concatenate([r.C, p.C], axis=1), r.D + p.D, xp.zeros(()))
    else:
        mid = LTI(xp.zeros((0, 0)), xp.zeros((0, 1)), xp.zeros((1, 0)), xp.ones((1, 1)), xp.zeros(()))  # unit gain
    kp = LTI(xp.zeros((0, 0)), xp.zeros((0, 1)), xp.zeros((1, 0)), xp.reshape(xp.asarray(loop.kp, float), (1, 1)),
             xp.zeros(()))
    plant = LTI(loop.plant.A, loop.plant.B, loop.plant.C, loop.plant.D, xp.zeros(()))
    stages = [("v", loop.pre), ("u_r", mid), (None, loop.post), ("u", kp), ("y", plant)]
    sizes = [s.n_states for _, s in stages]
    n = sum(sizes)
    offsets = [sum(sizes[:i]) for i in range(len(sizes))]
    # Open loop in terms of (x, e): x' = Ax x + Be e; signal s = cs x + ds e.
    Ax = xp.zeros((n, n))
    Be = xp.zeros((n,))
    c_sig, d_sig = xp.zeros((n,)), xp.asarray(1.0)  # the signal e itself
    rows = {"e": (c_sig, d_sig)}
    for (name, blk), off, k in zip(stages, offsets, sizes):
        sl = slice(off, off + k)
        if k:
            Ax = _add(xp, Ax, (sl, sl), blk.A)
            Ax = _add(xp, Ax, (sl, slice(None)), xp.outer(blk.B[:, 0], c_sig))
            Be = _add(xp, Be, sl, blk.B[:, 0] * d_sig)
        c_new = blk.D[0, 0] * c_sig
        if k:
            c_new = _add(xp, c_new, sl, blk.C[0])
        d_sig = blk.D[0, 0] * d_sig
        c_sig = c_new
        if name is not None:
            rows[name] = (c_sig, d_sig)
    cy, dy = rows["y"]
    # Close e = r - y = r - cy x - dy e  =>  e = (r - cy x) / (1 + dy).
    inv = 1.0 / (1.0 + dy)
    A = Ax - xp.outer(Be, cy) * inv
    B = Be * inv

    def closed_row(c, d):
        return c - d * cy * inv, d * inv

    closed = {k: closed_row(*v) for k, v in rows.items()}
    # Shaping filter driven by v.
    cv, dv = closed["v"]
    if loop.is_reset and loop.shaping is not None:
        sf = loop.shaping
        m = sf.n_states
        A = xp.block([[A, xp.zeros((n, m))], [xp.outer(sf.B[:, 0], cv), sf.A]])
        B = xp.concatenate([B, sf.B[:, 0] * dv])
        pad = lambda c: xp.concatenate([c, xp.zeros((m,))])  # noqa: E731
        closed = {k: (pad(c), d) for k, (c, d) in closed.items()}
        cv_full = pad(cv)
        rl = (sf.D[0, 0] * cv_full + xp.concatenate([xp.zeros((n,)), sf.C[0]]), sf.D[0, 0] * dv)
        closed["rl"] = rl
        n_total = n + m
    else:
        closed["rl"] = closed["v"]
        n_total = n
    J = xp.eye(n_total)
    r0 = offsets[1]
    r1 = r0 + (loop.reset.A.shape[0] if loop.is_reset else 0)  # the parallel branch's states do not reset
    if loop.is_reset:
        J = _set(xp, J, (slice(r0, r1), slice(r0, r1)), loop.reset.A_rho)
    C = xp.stack([closed[s][0] for s in SIGNALS])
    D = xp.stack([xp.asarray(closed[s][1], xp.float64) for s in SIGNALS])
    return ClosedLoop(A, B, C, D, J, (r0, r1), (offsets[4], offsets[4] + sizes[4]))
