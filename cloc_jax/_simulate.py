"""Fixed-step simulation of a reset loop, the public entry points: :func:`simulate`, :func:`simulate_arrays`, :func:`simulate_batch`.

The closed loop, augmented with the reference generator (:mod:`cloc_jax._sim_system`), is flowed
exactly by matrix exponentials between resets (:mod:`cloc_jax._sim_flow`), so stiff shaping-filter
poles cost no accuracy at any ``dt``; reset instants are located inside the step or put at its
end by a reset-timing strategy, and a regularization decides which sign changes of the reset
signal reset (:mod:`cloc_jax._reset_timing`); the step and the scan run a whole batch of members
at once, paying for a reset only in the members that reset (:mod:`cloc_jax._sim_core`).

- :func:`simulate`: numpy in and out, one run; validates everything, warns on steps with
  several crossings, reports divergence with its time; compiled programs are shared between
  runs (step counts padded to buckets, parameters traced).
- :func:`simulate_arrays`: the jittable, differentiable core for one run (``jax.grad``,
  ``jax.jacfwd``); every argument not marked static may be traced.
- :func:`simulate_batch`: B runs as one batch (frequencies with their own ``dt``, parameter sets,
  tuner starts): far cheaper than B single runs and than ``jax.vmap`` of :func:`simulate_arrays`
  (under ``vmap`` the per-step reset decision becomes a select, so every member would pay for
  the crossing search at every step; pass ``axis_name=`` of a named ``vmap`` to share the decision
  across it if you must vmap).

Signals at a grid instant where a reset happens are the values just after it. Only one reset
per step is applied; ``n_extra`` counts what the step could not resolve (an even number of
crossings hidden in the step, a re-crossing right after the jump), and :func:`simulate` warns.

Plant input delay ``tau``: the plant's input ``u_d(t) = u(t - tau)`` is a two-state first-order
hold re-initialized every step from a ring buffer of the grid samples of ``u`` (linear
interpolation between samples when ``tau/dt`` is not an integer). Needs ``tau >= dt``. Second
order in dt for smooth ``u``; a jump of ``u`` at a reset is smeared over one step.

Long horizons: with ``checkpoint=True`` (default above 25,000 steps) the scan runs over chunks
of steps under ``jax.checkpoint``, so reverse mode stores one state per chunk plus one chunk of
residuals (``chunk`` defaults to ``sqrt(n_steps)``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ._frd import require_state_space
from ._loop import Loop
from ._references import Reference, as_reference
from ._reset_timing import Regularization, ResetTiming, as_regularization, as_timing
from ._sim_core import SimArrays, run
from ._sim_flow import bits_for
from ._sim_system import _norm, build, delay_setup, flow_bits, layout, samples
from ._validate import check_positive, check_scalar, is_concrete, outside_traces, require_x64

__all__ = [
    "METHODS",
    "SimArrays",
    "SimulationDivergedError",
    "SimulationResult",
    "flow_bits",
    "simulate",
    "simulate_arrays",
    "simulate_batch",
]

#: Shorthand strings accepted for ``method`` (see :func:`cloc_jax.as_timing`).
METHODS = ("grid", "interp", "smooth")
_DEFAULT_BITS = 40
# checkpoint=None: chunked checkpointing above this many steps. Below it the residuals of reverse
# mode (~380 bytes a step for the paper's CLOC, N = 24: 0.35 GiB at 1e6 steps) take < 10 MB, and
# checkpointing would only add a second forward pass (1e6 steps: grad/forward 4.4x with it, 3.5x
# without; benchmarks/bench_simulate.py).
_CHECKPOINT_ABOVE = 25_000
# Members reset at once by one block of the reset pass (blocks run only while firing members are
# left). One: crossings of different members rarely fall in one step, and a wider block computes
# masked resets (measured on a 64-frequency sweep of the paper's CLOC: 47 us/step with 1, 68 with 4).
_DEFAULT_SLOTS = 1
# Steps per block of the reset-free path (:func:`cloc_jax._sim_core._make_block_step`), the
# default for runs of at least _BLOCK_ABOVE member-steps; shorter runs go step by step (block=1).
# Measured (python -m benchmarks --only batch, AMD EPYC 2 cores; benchmarks/results/batch.json): the
# 64-frequency sweep (786k member-steps) 0.29 s against 2.20 s step by step one frequency at a time;
# 1M settled steps 0.61 s (5.3 s in session 6's results). The block step compiles the single step
# too: with block 16 for every run the README's API example (5000 steps) took 11-12 s in a fresh
# process against 9.0-10.2 s without, for a run about 15 ms shorter.
_DEFAULT_BLOCK = 16
_BLOCK_ABOVE = 100_000
# simulate's ring buffer of past plant inputs holds at least this many samples (4 KiB), so the
# delays of up to 1021 steps share one compiled program (the delay tests' three dt, three programs
# with capacities 128/256/512 before)
_MIN_DELAY_CAP = 1024


class SimulationDivergedError(ArithmeticError):
    """The closed loop left the bounds at ``time``: raised by :func:`simulate` (``on_divergence="raise"``).

    The bound is ``|y|`` or ``|e|`` above ``divergence_bound (1 + |r|max)``, or a non-finite state.
    A subclass of :class:`ArithmeticError`.

    Parameters
    ----------
    message : str
        The error message (it names the bound and the time).
    time : float
        The first grid instant ``t_k`` (s) whose state is out of bounds (``result.divergence_time``
        of the same run with ``on_divergence="warn"``). Stored as the attribute ``time``.
    """

    def __init__(self, message, time):
        super().__init__(message)
        self.time = time



def _check_loop(loop: Loop):
    if not isinstance(loop, Loop):
        raise TypeError(f"loop must be a cloc_jax.Loop (see make_loop / paper_example), got {type(loop).__name__}")
    require_state_space(loop.plant, "the simulator")
    for path, leaf in jax.tree_util.tree_leaves_with_path(loop):
        if is_concrete(leaf) and not np.all(np.isfinite(np.asarray(leaf))):
            name = jax.tree_util.keystr(path)
            raise ValueError(f"loop parameter loop{name} must be finite (no NaN or inf), got {np.asarray(leaf)!r}")


def _check_static(n_steps, n_bits, chunk, slots, block=None):
    if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps must be a Python int >= 1 (it decides array shapes), got {n_steps!r}")
    for name, v, lo in (("n_bits", n_bits, 0), ("chunk", chunk, 1), ("slots", slots, 1), ("block", block, 1)):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name} must be a Python int >= {lo} (static), got {v!r}")
        if v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v}")


def _bits(sys_M, dt, n_bits):
    """The static flow-table size: ``n_bits``, checked against what a concrete loop and dt need
    (a smaller cap would leave the Taylor remainder of an interior flow inaccurate), or that need."""
    if is_concrete(sys_M) and is_concrete(dt):
        return _bits_of_norm(float(jnp.max(jnp.sum(jnp.abs(sys_M), axis=-2))), dt, n_bits)
    return _DEFAULT_BITS if n_bits is None else int(n_bits)


def _table_bits(k: int) -> int:
    """The flow table's static size for a run that needs (or was capped at) ``k`` binary sub-steps:
    ``k`` rounded up to a multiple of 8, so that runs at other ``dt`` or of other loops share one
    compiled program (a run uses the digits it needs, ``kd <= k``, whatever the table's size: the
    entries above are unused; a larger table costs a few squarings once per run)."""
    return 8 * max(1, -(-int(k) // 8))


def _bits_of_norm(norm: float, dt, n_bits):
    """:func:`_bits` from the largest ``||M||_1`` of the members and a concrete ``dt``."""
    dt_max = float(np.max(np.asarray(dt)))
    need = bits_for(norm * dt_max)
    if n_bits is None:
        return need
    if int(n_bits) < need:
        raise ValueError(f"n_bits={int(n_bits)} is below the {need} binary sub-steps this loop needs at "
                         f"dt={dt_max:g} s (||M|| dt = {norm * dt_max:.3g}); "
                         f"pass n_bits >= {need} (cloc_jax.flow_bits) or None")
    return int(n_bits)


def _stack(items, what):
    leaves0, tdef = jax.tree_util.tree_flatten(items[0])
    for i, it in enumerate(items[1:], 1):
        lv, td = jax.tree_util.tree_flatten(it)
        if td != tdef or any(np.shape(a) != np.shape(b) for a, b in zip(lv, leaves0)):
            raise ValueError(f"{what}[{i}] has another structure than {what}[0] (a batch needs one structure: "
                             "the same blocks and state dimensions)")
    if is_concrete(items):  # on the host: eagerly, one jnp.stack per leaf is a kernel (and a compile) each
        return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *items)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *items)


def _batch_norm(loops, refs, *, loop_batched, ref_batched, delayed):
    """The largest ``||M||_1`` over the members (:func:`cloc_jax._sim_system._norm` of each)."""
    if not (loop_batched or ref_batched):
        return _norm(loops, refs, delayed)
    return jnp.max(jax.vmap(lambda lp, rf: _norm(lp, rf, delayed),
                            in_axes=(0 if loop_batched else None, 0 if ref_batched else None))(loops, refs))


_batch_norm_jit = jax.jit(_batch_norm, static_argnames=("loop_batched", "ref_batched", "delayed"))


def _batch_impl(loops, refs, dt, timing, reg, divergence_bound, x0, n_active, **static):
    return _core(loops, refs, dt=dt, timing=timing, reg=reg, divergence_bound=divergence_bound, x0=x0,
                 n_active=n_active, axis_name=None, **static)


# simulate_batch on concrete inputs: one compiled program per structure and static settings, loop
# parameters, references, dt, x0 and n_active traced. Eagerly, every call traced and compiled the
# scan again (4.3-5.0 s a call for a 4-member, 2048-step sine batch of the paper's CLOC, 0.02 s
# through this program; notes of session 11).
_batch_jit = jax.jit(_batch_impl, static_argnames=(
    "n_steps", "loop_batched", "ref_batched", "B", "n_bits", "chunk", "checkpoint", "return_states", "delay",
    "delay_capacity", "slots", "block"))


def _batch_size(*sizes):
    known = [s for s in sizes if s is not None]
    if not known:
        return 1
    if any(s != known[0] for s in known):
        raise ValueError(f"batch sizes disagree: {known} (loops, references, dt and x0 must give one member count)")
    return known[0]


def _core(loops, refs, n_steps, dt, *, loop_batched, ref_batched, B, timing, reg, n_bits, chunk, checkpoint,
          return_states, delay, delay_capacity, divergence_bound, x0, n_active, slots, axis_name, block=None):
    """Build the batch and run it (shared by the entry points); ``loops``/``refs`` stacked where batched."""
    loop0 = jax.tree_util.tree_map(lambda a: a[0], loops) if loop_batched else loops
    ref0 = jax.tree_util.tree_map(lambda a: a[0], refs) if ref_batched else refs
    dset = delay_setup(loop0, dt, delay, delay_capacity)
    delayed = dset is not None
    lay = layout(loop0, delayed)
    sys = jax.vmap(lambda lp, rf: build(lp, rf, delayed), in_axes=(0 if loop_batched else None,
                                                                   0 if ref_batched else None))(loops, refs) \
        if (loop_batched or ref_batched) else jax.tree_util.tree_map(lambda a: a[None], build(loops, refs, delayed))
    if sys.M.shape[0] != B:
        sys = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape[1:]), sys)
    dt = jnp.broadcast_to(jnp.asarray(dt, jnp.float64), (B,))
    K = _bits(sys.M, dt, n_bits)
    smp = None
    if ref0.kind == "sampled":
        fn = jax.vmap(lambda rf, d: jnp.stack(samples(rf, n_steps, d)), in_axes=(0 if ref_batched else None, 0))
        both = fn(refs, dt)
        smp = (both[:, 0], both[:, 1])
    scale = jax.vmap(lambda rf: rf.scale)(refs) if ref_batched else refs.scale
    bound = divergence_bound * (1.0 + scale)
    if x0 is not None:
        x0 = jnp.asarray(x0, jnp.float64)
        if x0.ndim == 1:
            x0 = jnp.broadcast_to(x0, (B,) + x0.shape)
    if checkpoint is None:
        checkpoint = n_steps > _CHECKPOINT_ABOVE
    if slots is None:
        slots = _DEFAULT_SLOTS
    return run(sys, lay, dt, timing, reg, bound, x0, n_steps if n_active is None else n_active, smp,
               None if dset is None else jnp.full((B,), dset[0]), n_steps=n_steps, K=K, chunk=chunk,
               checkpoint=bool(checkpoint), return_states=return_states, cap=None if dset is None else dset[1],
               slots=int(slots), axis_name=axis_name, block=int(_default_block(B, n_steps) if block is None else block))


def _default_block(B: int, n_steps: int) -> int:
    """``block=None``: the block path for long runs, step by step for short ones (its compile costs more
    than it saves there)."""
    return _DEFAULT_BLOCK if B * n_steps >= _BLOCK_ABOVE else 1


def _common_checks(dt, divergence_bound, n_active, n_steps):
    check_positive("dt", dt, unit="s")  # these checks skip traced values
    check_positive("divergence_bound", divergence_bound)
    if n_active is not None and is_concrete(n_active):
        na = np.asarray(n_active)
        if np.any(na < 0) or np.any(na > n_steps):
            raise ValueError(f"n_active must lie in [0, n_steps = {n_steps}], got {na}")


def simulate_arrays(loop: Loop, reference, n_steps: int, dt, *, method="interp", temperature=None,
                    regularization: Regularization | None = None, n_bits: int | None = None, chunk: int | None = None,
                    checkpoint: bool | None = None, return_states: bool = False, delay: float | None = None,
                    delay_capacity: int | None = None, divergence_bound=1e6, x0=None, n_active=None,
                    axis_name=None, block: int | None = None) -> SimArrays:
    """Pure-jnp simulation core for one run (see the module docstring).

    Jittable; every argument not marked static may be traced (``jax.grad``, ``jax.jacfwd``);
    under ``jit`` pass the static ones with ``static_argnames``. ``dt > 0``,
    ``divergence_bound > 0`` and ``0 <= n_active <= n_steps`` are checked where they are
    concrete (not traced). For many runs use :func:`simulate_batch` (one batch is far cheaper
    than ``jax.vmap`` of this function). Called outside any transformation it runs the compiled
    program that :func:`simulate_batch` runs for one member: the first call of a structure and
    static settings compiles it, later calls (other parameter values, ``dt``, reference) reuse it.

    Parameters
    ----------
    loop : Loop
        The reset loop (:func:`cloc_jax.make_loop`); its leaves may be traced. A plant input
        delay needs a concrete ``loop.plant.delay`` or ``delay=``.
    reference : Reference or array_like
        :func:`cloc_jax.step`, :func:`cloc_jax.sine` (``omega``/``amplitude`` may be traced) or
        :func:`cloc_jax.sampled`; an array of samples at ``dt`` (first-order hold) needs a
        concrete ``dt``.
    n_steps : int
        Number of steps (static, Python int >= 1): the grid is ``t_k = k dt``, ``k = 0..n_steps``.
    dt : float or scalar array
        The step (s), > 0; may be traced (pass ``n_bits`` from :func:`flow_bits` then). With a
        plant delay ``dt <= delay``.
    method : ResetTiming or {"interp", "grid", "smooth"}, optional
        Reset timing (:class:`cloc_jax.Interpolated` (default), :class:`cloc_jax.OnGrid`,
        :class:`cloc_jax.Smoothed`); its kind is static, a temperature may be traced.
    temperature : float, optional
        With ``method="smooth"`` only: the :class:`cloc_jax.Smoothed` temperature (default 0.01).
    regularization : Regularization, None or False, optional
        Which sign changes reset (:class:`cloc_jax.Regularization`); None (default): the
        default (relative band 1e-9); False: none.
    n_bits : int or None, optional
        Static cap (>= 0) on the binary sub-steps of the flow inside a step (the number used is
        chosen at run time from ``||M|| dt``; a larger cap only costs time). None (default):
        from a concrete loop and dt (:func:`flow_bits`), else 40 (``||M|| dt < 7e10``). With a
        concrete loop and dt, a cap below :func:`flow_bits` is a ValueError.
    chunk : int or None, optional
        Steps per chunk of the scan (static, >= 1); None (default):
        ``min(max(16, ceil(sqrt(n_steps))), n_steps)``.
    checkpoint : bool or None, optional
        Put each chunk under ``jax.checkpoint`` (static): reverse mode then stores one state
        per chunk plus one chunk of residuals, at the cost of a second forward pass. None
        (default): True above 25,000 steps.
    return_states : bool, optional
        Also return the augmented states (static; ``SimArrays.states``). Default False.
    delay : float or None, optional
        The plant input delay in s (static, >= 0; ``0.0`` for none). None (default): read
        ``loop.plant.delay``, which must then be concrete; pass ``delay=0.0`` when
        differentiating with respect to the whole Loop pytree.
    delay_capacity : int or None, optional
        Length of the ring buffer of past ``u`` samples (static), ``>= floor(delay / dt) + 3``
        with the smallest ``dt``. None (default): from a concrete ``dt``.
    divergence_bound : float, optional
        The loop has diverged when ``|y|`` or ``|e|`` exceeds ``divergence_bound (1 + |r|max)``
        (or the state is not finite); the state is held from there on. Default 1e6; may be traced.
    x0 : array_like or None, optional
        Initial loop state, shape ``(n,)`` in the order (and units) of
        :func:`cloc_jax.closed_loop`; may be traced. None (default): zero. No plant delay.
    n_active : int or None, optional
        Traced int in ``[0, n_steps]``: steps ``k >= n_active`` hold the state (padding of runs
        of different lengths in one compiled program). None (default): ``n_steps``.
    axis_name : hashable, optional
        The axis name of an enclosing ``jax.vmap(..., axis_name=...)``: the decision to run the
        reset pass is then taken once for the whole vmapped batch (any member crossing), instead
        of becoming a per-member select that runs the pass at every step.
    block : int or None, optional
        Steps per block of the reset-free path (static, >= 1): a member whose reset signal stays
        on its side at every exact sample of a block (and which stays in bounds) takes the whole
        block as one product with precomputed ``Phi^j`` maps; a block with a sign change runs step
        by step. The same results to rounding (resets identical, signals to about 1e-10, reset
        instants to the ~1e-8 of a step that slow crossings amplify rounding to); 1 runs every
        step on its own. None (default): 16 for runs of at least 100,000 member-steps (steps times
        batch members), else 1 (the block step compiles the single step too, which costs a short
        run more than it saves). Loops with a plant delay and sampled references always run step
        by step.

    Returns
    -------
    SimArrays
        Signals on the grid, resets, diagnostics and optionally the states.

    Raises
    ------
    ValueError
        An unknown ``method``; ``n_steps`` or ``chunk`` not a Python int >= 1, ``n_bits`` not an
        int >= 0 or (concrete loop and dt) below :func:`flow_bits`;
        ``dt``, ``divergence_bound`` not > 0 or ``n_active`` outside ``[0, n_steps]`` (when
        concrete); ``delay < 0``; ``dt`` above the plant delay; a traced plant delay without
        ``delay=``; a plant delay with a traced ``dt`` and no ``delay_capacity``; ``x0`` of the
        wrong shape or with a plant delay.
    TypeError
        ``reference`` is not a reference or an array (or an array with a traced ``dt``); a bad
        ``method`` or ``regularization`` object.
    """
    _check_static(n_steps, n_bits, chunk, None, block)
    timing = as_timing(method, temperature)
    reg = as_regularization(regularization)
    _common_checks(dt, divergence_bound, n_active, n_steps)
    reference = as_reference(reference, dt)
    if axis_name is None and outside_traces():  # the program simulate_batch runs for one member
        out = _batch_concrete(loop, reference, int(n_steps), dt, False, False, 1, timing, reg, n_bits, chunk,
                              checkpoint, return_states, delay, delay_capacity, divergence_bound,
                              None if x0 is None else np.asarray(x0, np.float64)[None], n_active, 1, block)
        return jax.tree_util.tree_map(lambda a: a[0], out)
    out = _core(loop, reference, int(n_steps), dt, loop_batched=False, ref_batched=False, B=1, timing=timing,
                reg=reg, n_bits=n_bits, chunk=chunk, checkpoint=checkpoint, return_states=return_states,
                delay=delay, delay_capacity=delay_capacity, divergence_bound=divergence_bound,
                x0=None if x0 is None else jnp.asarray(x0, jnp.float64)[None], n_active=n_active, slots=1,
                axis_name=axis_name, block=block)
    return jax.tree_util.tree_map(lambda a: a[0], out)


def simulate_batch(loops, references, n_steps: int, dt, *, method="interp", temperature=None,
                   regularization: Regularization | None = None, n_bits: int | None = None, chunk: int | None = None,
                   checkpoint: bool | None = None, return_states: bool = False, delay: float | None = None,
                   delay_capacity: int | None = None, divergence_bound=1e6, x0=None, n_active=None,
                   stacked: bool = False, slots: int | None = None, axis_name=None,
                   block: int | None = None) -> SimArrays:
    """Simulate a batch of B runs at once (one compiled program; the cost of a reset is paid only by
    the members that reset in that step). Jittable and differentiable like :func:`simulate_arrays`.
    Called outside any transformation it dispatches to one compiled program per structure, member
    count and static settings (the loops' parameters, references, ``dt``, ``x0`` and
    ``n_active`` are its arguments), so a second call with other values compiles nothing.

    The members share the loop structure (blocks and state dimensions), the reference kind,
    ``n_steps`` and the static settings; they may differ in every parameter value, reference
    frequency/amplitude, ``dt``, ``x0`` and ``n_active``.

    Parameters
    ----------
    loops : Loop or sequence of Loop
        One loop for every member, or one per member. With ``stacked=True``: one Loop whose
        leaves carry a leading member axis (e.g. built by ``jax.vmap`` of a builder).
    references : Reference or sequence of Reference
        One reference for every member, or one per member (or stacked, as ``loops``).
    n_steps : int
        Steps of every member (static, >= 1).
    dt : float or array_like, shape (B,)
        One step for every member, or one per member (s, > 0).
    method, temperature, regularization, n_bits, chunk, checkpoint, return_states, delay,
    delay_capacity, divergence_bound
        As in :func:`simulate_arrays` (``n_bits`` default from the largest ``dt``).
    x0 : array_like, shape (n,) or (B, n), optional
        Initial loop states (one for all, or one per member).
    n_active : int or array_like of int, shape (B,), optional
        Per member: steps from ``n_active`` on hold the state.
    stacked : bool, optional
        ``loops``/``references`` given as single pytrees with a leading member axis (default False).
    slots : int, optional
        Members whose reset is computed at once by one block of the reset pass (static, >= 1);
        the blocks run one after the other while firing members are left. Default 1 (crossings
        of different members rarely fall in one step; members that reset together, e.g. nearby
        starts of a tuner, gain from more).
    axis_name : hashable, optional
        As in :func:`simulate_arrays`, for an enclosing named ``jax.vmap``.
    block : int or None, optional
        As in :func:`simulate_arrays`. The members of a block with a sign change run it step by
        step in groups of four (only those members), so a crossing costs a batch little more than
        a single run.

    Returns
    -------
    SimArrays
        Every field with a leading member axis ``B``.

    Raises
    ------
    ValueError
        As :func:`simulate_arrays`; member counts that disagree; loops or references of
        different structures; an empty batch.
    TypeError
        As :func:`simulate_arrays`.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax as cj, numpy as np
    >>> loop = cj.make_loop(cj.tf([100.0], [1.0, 10.0]), reset=cj.fore(10.0, 0.0))
    >>> f = np.array([1.0, 2.0, 4.0])
    >>> out = cj.simulate_batch(loop, [cj.sine(fi) for fi in f], 256, 1.0 / (64 * f))
    >>> out.e.shape, [int(n) for n in out.reset.sum(axis=1)]
    ((3, 257), [16, 16, 15])
    """
    _check_static(n_steps, n_bits, chunk, slots, block)
    timing = as_timing(method, temperature)
    reg = as_regularization(regularization)
    _common_checks(dt, divergence_bound, n_active, n_steps)
    nb_loop = nb_ref = None
    if stacked:
        if not isinstance(loops, Loop) or not isinstance(references, Reference):
            raise TypeError("stacked=True needs one Loop and one Reference whose leaves carry the member axis")
        nb_loop = int(np.shape(jax.tree_util.tree_leaves(loops)[0])[0]) if jax.tree_util.tree_leaves(loops) else None
        nb_ref = int(np.shape(references.amplitude)[0])
        loop_b, ref_b = True, True
        lp, rf = loops, references
    else:
        loop_b = not isinstance(loops, Loop)
        if loop_b:
            loops = list(loops)
            if not loops:
                raise ValueError("loops must not be empty")
            for lp_ in loops:
                _check_loop(lp_)
            nb_loop = len(loops)
            lp = _stack(loops, "loops") if nb_loop > 1 else jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None],
                                                                                   loops[0])
        else:
            _check_loop(loops)
            lp = loops
        ref_b = not isinstance(references, Reference)
        if ref_b:
            refs = [as_reference(r, dt) for r in references]
            if not refs:
                raise ValueError("references must not be empty")
            nb_ref = len(refs)
            rf = _stack(refs, "references") if nb_ref > 1 else jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None],
                                                                                      refs[0])
        else:
            rf = as_reference(references, dt)
    nb_dt = int(np.shape(dt)[0]) if np.ndim(dt) == 1 else None
    if np.ndim(dt) > 1:
        raise ValueError(f"dt must be a scalar or 1-D (one per member), got shape {np.shape(dt)}")
    nb_x0 = int(np.shape(x0)[0]) if x0 is not None and np.ndim(x0) == 2 else None
    nb_na = int(np.shape(n_active)[0]) if n_active is not None and np.ndim(n_active) == 1 else None
    B = _batch_size(nb_loop, nb_ref, nb_dt, nb_x0, nb_na)
    if axis_name is None and outside_traces():
        return _batch_concrete(lp, rf, int(n_steps), dt, loop_b, ref_b, B, timing, reg, n_bits, chunk, checkpoint,
                               return_states, delay, delay_capacity, divergence_bound, x0, n_active, slots, block)
    return _core(lp, rf, int(n_steps), dt, loop_batched=loop_b, ref_batched=ref_b, B=B, timing=timing, reg=reg,
                 n_bits=n_bits, chunk=chunk, checkpoint=checkpoint, return_states=return_states, delay=delay,
                 delay_capacity=delay_capacity, divergence_bound=divergence_bound, x0=x0, n_active=n_active,
                 slots=slots, axis_name=axis_name, block=block)


def _batch_concrete(lp, rf, n_steps, dt, loop_b, ref_b, B, timing, reg, n_bits, chunk, checkpoint, return_states,
                    delay, delay_capacity, divergence_bound, x0, n_active, slots, block):
    """:func:`simulate_batch` outside any trace: the static settings decided here on the host (as
    ``_core`` decides them from concrete values), then the shared compiled program."""
    loop0 = jax.tree_util.tree_map(lambda a: a[0], lp) if loop_b else lp
    dt = np.asarray(dt, np.float64)
    dset = delay_setup(loop0, dt, delay, delay_capacity)
    delayed = dset is not None
    norm = float(_batch_norm_jit(lp, rf, loop_batched=loop_b, ref_batched=ref_b, delayed=delayed))
    n_bits = _table_bits(_bits_of_norm(norm, dt, n_bits))
    if x0 is not None:
        x0 = np.asarray(x0, np.float64)
    if n_active is not None:
        n_active = np.asarray(n_active)
    return _batch_jit(lp, rf, jnp.asarray(dt), timing, reg, jnp.asarray(float(divergence_bound)), x0, n_active,
                      n_steps=n_steps, loop_batched=loop_b, ref_batched=ref_b, B=B, n_bits=int(n_bits), chunk=chunk,
                      checkpoint=checkpoint, return_states=bool(return_states), delay=0.0 if dset is None else dset[0],
                      delay_capacity=None if dset is None else dset[1], slots=slots, block=block)


def _bucket(n: int) -> int:
    """Padded step count: the next of 2^e x {1, 1.25, 1.5, 1.75} (<= 25 % extra steps), so runs of
    different lengths share compiled code."""
    if n <= 64:
        return int(n)
    e = math.floor(math.log2(n))
    for m in (1.0, 1.25, 1.5, 1.75, 2.0):
        c = math.ceil(m * 2**e)
        if c >= n:
            return c
    return 2 ** (e + 1)


# Bytes the run keeps per step: t, r, e, u, y, reset signal, dy, the reset fraction and weight
# (float64), the reset, extra-crossing and suppression flags, and their numpy copies (x2).
_BYTES_PER_STEP = 2 * (9 * 8 + 3 * 4)
# A run may take at most this fraction of the memory available when it starts.
_MEMORY_FRACTION = 0.5
# Fewer steps than this per period of a sine reference can miss crossings between the samples.
_MIN_STEPS_PER_PERIOD = 8


def _available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def _check_memory(n_run: int, loop: Loop, return_states: bool, t_end, dt) -> None:
    """Refuse, before compiling, a run whose stored signals would not fit in memory."""
    per_step = _BYTES_PER_STEP + (2 * 8 * layout(loop, False).N if return_states else 0)
    need = (n_run + 1) * per_step
    avail = _available_memory()
    if avail is not None and need > _MEMORY_FRACTION * avail:
        raise ValueError(
            f"t_end / dt = {float(t_end):g} s / {float(dt):g} s is {n_run} steps, whose signals need about "
            f"{need / 2**30:.3g} GiB, more than {_MEMORY_FRACTION:g} of the {avail / 2**30:.3g} GiB available: use a "
            f"larger dt or a shorter t_end (at most about {int(_MEMORY_FRACTION * avail / per_step):d} steps)")


def _warn_coarse(reference: Reference, dt: float) -> None:
    """Warn when ``dt`` samples a sine reference too coarsely to see every crossing."""
    w = float(reference.omega) if is_concrete(reference.omega) else 0.0
    if w > 0 and 2 * math.pi / w < _MIN_STEPS_PER_PERIOD * dt:
        warnings.warn(
            f"dt = {dt:g} s gives {2 * math.pi / w / dt:.3g} steps per period of the {w / (2 * math.pi):g} Hz reference "
            f"(fewer than {_MIN_STEPS_PER_PERIOD}): crossings of the reset signal between the samples can be missed; "
            f"use dt <= {2 * math.pi / w / _MIN_STEPS_PER_PERIOD:.3g} s", RuntimeWarning, stacklevel=3)


def n_steps_for(t_end, dt) -> int:
    """Number of steps so that ``n dt >= t_end`` (``t_end/dt`` rounded when within 1e-9)."""
    ratio = float(t_end) / float(dt)
    n = round(ratio)
    if abs(n - ratio) > 1e-9 * max(1.0, ratio):
        n = math.ceil(ratio)
    return max(int(n), 1)


def _simulate_impl(loop, reference, dt, timing, reg, divergence_bound, n_active, *, n_steps, K, delay, cap,
                   return_states):
    return simulate_arrays(loop, reference, n_steps, dt, method=timing, regularization=reg, n_bits=K,
                           checkpoint=False, return_states=return_states, delay=delay, delay_capacity=cap,
                           divergence_bound=divergence_bound, n_active=n_active)


_simulate_jit = jax.jit(_simulate_impl, static_argnames=("n_steps", "K", "delay", "cap", "return_states"))


@dataclasses.dataclass(frozen=True, eq=False)
class SimulationResult:
    """Result of :func:`simulate` (numpy arrays).

    Unpacks like python-control's ``TimeResponseData``: ``t, y = result``; ``result.time`` and
    ``result.outputs`` are aliases of ``t`` and ``y`` (``result.inputs`` of ``r``), ``result.n_resets`` is
    ``reset_times.size``, ``result.plot()`` draws signals and reset instants.
    After a divergence the arrays stop at the last in-bounds instant.

    Attributes
    ----------
    t : ndarray, shape (n + 1,)
        The time grid ``k dt``, ``k = 0..n`` (s), ``n dt >= t_end``; fewer samples after a
        divergence.
    r : ndarray, shape like t
        The reference at ``t``.
    e : ndarray, shape like t
        The error ``r - y``.
    u : ndarray, shape like t
        The control signal (plant input before the plant's input delay).
    y : ndarray, shape like t
        The plant output.
    reset_signal : ndarray, shape like t
        The reset signal (shaping-filter output; resets where it changes sign). Signals at an
        instant where a reset happens are the values just after it.
    dy : ndarray, shape like t
        The exact derivative ``dy/dt`` (units of y per s).
    reset_times : ndarray, shape (n_resets,)
        The instants (s) of the applied resets, increasing: the located crossings for
        ``"interp"``/``"smooth"``, the end of the step for ``"grid"``.
    n_multiple_crossings : int
        Crossings of the reset signal the steps could not resolve (only one reset per step
        is applied); > 0 means ``dt`` is too large (:func:`simulate` warns).
    n_suppressed : int
        Sign changes of the reset signal that the regularization kept from resetting.
    diverged : bool
        Whether the loop left the bounds (``on_divergence`` ``"warn"``/``"ignore"``).
    divergence_time : float or None
        The first grid instant (s) out of bounds (not in ``t``), None if not diverged.
    method : str
        The reset timing's shorthand, ``"interp"``, ``"grid"`` or ``"smooth"``.
    timing : ResetTiming
        The reset timing used.
    regularization : Regularization
        The regularization used.
    dt : float
        The step (s).
    states : ndarray, shape (len(t), N), or None
        The augmented states (``return_states=True``; layout in :class:`SimArrays`), else None.
    reference : Reference or None
        The reference simulated (an array argument becomes :func:`cloc_jax.sampled`).
    """

    t: np.ndarray
    r: np.ndarray
    e: np.ndarray
    u: np.ndarray
    y: np.ndarray
    reset_signal: np.ndarray
    dy: np.ndarray
    reset_times: np.ndarray
    n_multiple_crossings: int
    n_suppressed: int
    diverged: bool
    divergence_time: float | None
    method: str
    timing: ResetTiming
    regularization: Regularization
    dt: float
    states: np.ndarray | None = None
    reference: Reference | None = None

    @property
    def n_resets(self) -> int:
        return int(self.reset_times.size)

    @property
    def time(self):
        return self.t

    @property
    def outputs(self):
        return self.y

    @property
    def inputs(self):
        """The closed loop's input signal, the reference ``r`` (python-control's ``inputs``)."""
        return self.r

    def __iter__(self):
        return iter((self.t, self.y))

    def __len__(self) -> int:
        return 2

    def plot(self, ax=None, signals=("r", "y"), resets: bool = True, **kwargs):
        """Plot ``signals`` (any of r, e, u, y, reset_signal) against t; returns the figure."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots()
        else:
            fig = ax.figure
        for name in signals:
            ax.plot(self.t, getattr(self, name), label=name, **kwargs)
        if resets and self.reset_times.size and self.reset_times.size <= 500:
            for tr in self.reset_times:
                ax.axvline(tr, color="0.8", lw=0.5, zorder=0)
        ax.set_xlabel("t [s]")
        ax.legend()
        return fig

    def __repr__(self) -> str:
        div = f", diverged at t={self.divergence_time:g}" if self.diverged else ""
        sup = f", {self.n_suppressed} suppressed" if self.n_suppressed else ""
        return (f"SimulationResult(method={self.method!r}, {self.t.size} samples, dt={self.dt:g}, "
                f"{self.n_resets} resets{sup}{div})")



def simulate(loop: Loop, reference, t_end, dt, *, method="interp", temperature=None,
             regularization: Regularization | None = None, return_states: bool = False, divergence_bound=1e6,
             on_divergence: str = "raise", warn_multiple: bool = True, n_bits: int | None = None) -> SimulationResult:
    """Simulate ``loop`` tracking ``reference`` on ``t = 0, dt, ..., n dt`` (``n dt >= t_end``).

    Parameters
    ----------
    loop : Loop
        The reset (or linear) loop, :func:`cloc_jax.make_loop`; concrete, finite parameters.
        A plant input delay (``loop.plant.delay``) is simulated and needs ``dt <= delay``.
    reference : Reference or array_like
        :func:`cloc_jax.step`, :func:`cloc_jax.sine`, :func:`cloc_jax.sampled`, or an array of
        samples at ``dt`` (first-order hold).
    t_end, dt : float
        Horizon and step (s), ``dt > 0``, ``t_end >= dt``.
    method : ResetTiming or {"interp", "grid", "smooth"}, optional
        Reset timing: :class:`cloc_jax.Interpolated` (default; exact to rounding when at most one
        crossing falls in a step), :class:`cloc_jax.OnGrid`, :class:`cloc_jax.Smoothed`.
    temperature : float, optional
        With ``method="smooth"`` only: the :class:`cloc_jax.Smoothed` temperature in steps
        (> 0, default 0.01).
    regularization : Regularization, None or False, optional
        Which sign changes of the reset signal reset (:class:`cloc_jax.Regularization`: dwell
        time, band, relative band). None (default): ``Regularization()``, a band of 1e-9 of the
        running peak of the reset signal, which stops the chattering of a settled loop at
        rounding level. False: every sign change resets.
    return_states : bool, optional
        Also return the augmented states (``result.states``, shape ``(n + 1, N)``). Default False.
    divergence_bound : float, optional
        The loop has diverged when ``|y|`` or ``|e|`` exceeds ``divergence_bound (1 + |r|max)``
        (> 0, default 1e6), or when the state is not finite.
    on_divergence : {"raise", "warn", "ignore"}, optional
        Default ``"raise"``: :class:`SimulationDivergedError` with the time; otherwise the result is
        cut at the divergence and ``result.diverged`` is set.
    warn_multiple : bool, optional
        Warn when a step contains more than one crossing of the reset signal (default True).
    n_bits : int or None, optional
        Cap (>= 0, at least :func:`flow_bits`) on the binary sub-steps of the flow inside a step (as for
        :func:`simulate_arrays`). None (default): :func:`flow_bits` of ``loop``,
        ``reference`` and ``dt``. The compiled flow table holds this count rounded up to a
        multiple of 8 (unused entries), so that runs at other ``dt`` share one program.

    Returns
    -------
    SimulationResult
        Numpy signals on ``t = k dt``, ``k = 0..n``, the reset instants and diagnostics.

    Raises
    ------
    SimulationDivergedError
        The loop diverged and ``on_divergence="raise"`` (the default).
    ValueError
        A non-positive or non-finite ``dt``, ``t_end``, ``divergence_bound`` or temperature;
        ``t_end < dt``; an unknown ``method`` or ``on_divergence``; a non-finite loop parameter;
        ``dt`` above the plant's input delay; ``n_bits`` not an int >= 0, or below what the loop needs.
    TypeError
        ``loop`` is not a :class:`cloc_jax.Loop`, ``reference`` is not a reference or an
        array, or a bad ``method``/``regularization`` object.

    Warns
    -----
    RuntimeWarning
        On a divergence with ``on_divergence="warn"``, and when steps contained more than
        one crossing of the reset signal (``warn_multiple``).

    Notes
    -----
    Compiled programs are shared between runs: ``n`` is padded up to the next of
    ``2^e x {1, 1.25, 1.5, 1.75}`` (n > 64) and the padding is dropped; loop parameters, ``dt``,
    the temperature and the regularization are traced, so another loop of the same structure
    reuses the program.
    """
    require_x64("simulate")
    _check_loop(loop)
    for name, v in (("dt", dt), ("t_end", t_end), ("divergence_bound", divergence_bound)):
        check_scalar(name, v)
    check_positive("dt", dt, unit="s")
    check_positive("t_end", t_end, unit="s")
    if float(t_end) < float(dt) * (1 - 1e-12):
        raise ValueError(f"t_end must be >= dt (one step at least), got t_end={float(t_end):g} s, dt={float(dt):g} s")
    timing = as_timing(method, temperature)
    reg = as_regularization(regularization)
    if not isinstance(on_divergence, str) or on_divergence not in ("raise", "warn", "ignore"):
        raise ValueError(f"on_divergence must be 'raise', 'warn' or 'ignore', got {on_divergence!r}")
    check_positive("divergence_bound", divergence_bound)
    _check_static(1, n_bits, None, None)
    try:
        reference = as_reference(reference, float(dt))
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"reference: {exc}") from None
    n = n_steps_for(t_end, dt)
    need = flow_bits(loop, reference, float(dt))
    if n_bits is None:
        n_bits = need
    elif int(n_bits) < need:
        raise ValueError(f"n_bits={int(n_bits)} is below the {need} binary sub-steps this loop needs at dt={float(dt):g} s; "
                         f"pass n_bits >= {need} (cloc_jax.flow_bits) or None")
    delay = float(loop.plant.delay)
    cap = None
    if delay > 0:
        if delay < float(dt) * (1 - 1e-9):
            raise ValueError(f"dt must be <= the plant's input delay ({delay:g} s) to simulate it, got dt={float(dt):g} s")
        # shared compiles: at least _MIN_DELAY_CAP samples (a step writes one and reads two, whatever
        # the length), powers of two above
        cap = max(_MIN_DELAY_CAP, 2 ** math.ceil(math.log2(math.floor(delay / float(dt) + 1e-9) + 3)))
    n_run = _bucket(n)
    _check_memory(n_run, loop, return_states, t_end, dt)
    _warn_coarse(reference, float(dt))
    res = _simulate_jit(loop, reference, jnp.asarray(float(dt)), timing, reg, float(divergence_bound), n,
                        n_steps=n_run, K=_table_bits(n_bits), delay=delay, cap=cap, return_states=return_states)
    res = jax.tree_util.tree_map(np.asarray, res)
    div = int(res.diverged_step)
    n_keep = n + 1 if div < 0 else min(div, n + 1)
    m = max(n_keep - 1, 0)
    k = np.nonzero(res.reset[:m])[0]
    rt = (k + (1.0 if timing.kind == "grid" else res.reset_frac[k])) * float(dt)
    n_multi = int(np.sum(res.n_extra[:m]))
    n_supp = int(np.sum(res.suppressed[:m]))
    tdiv = None
    if div >= 0:
        tdiv = float(res.t[div])
        msg = (f"the closed loop diverged: |y| or |e| left the bound {divergence_bound:g} (1 + |r|max) at "
               f"t = {tdiv:g} s; results are cut there")
        if on_divergence == "raise":
            raise SimulationDivergedError(msg + " (pass on_divergence='warn' to get them)", tdiv)
        if on_divergence == "warn":
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
    if n_multi and warn_multiple:
        warnings.warn(
            f"{n_multi} step(s) contained more than one crossing of the reset signal (dt = {float(dt):g} s is "
            "too large for it); only one reset per step is applied. Reduce dt.",
            RuntimeWarning,
            stacklevel=2,
        )
    sl = slice(0, n_keep)
    return SimulationResult(
        t=res.t[sl], r=res.r[sl], e=res.e[sl], u=res.u[sl], y=res.y[sl], reset_signal=res.reset_signal[sl],
        dy=res.dy[sl], reset_times=rt, n_multiple_crossings=n_multi, n_suppressed=n_supp, diverged=div >= 0,
        divergence_time=tdiv, method=timing.kind, timing=timing, regularization=reg, dt=float(dt),
        states=None if res.states is None else res.states[sl], reference=reference,
    )
