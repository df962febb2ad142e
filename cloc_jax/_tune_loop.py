"""Gradient tuning of a reset loop against frequency- and time-domain objectives: :func:`tune_loop`.

``tune_loop(builder, objective, params)`` runs an optax optimizer (default Adam on a schedule)
on named parameters, through the tuning session of :mod:`cloc_jax._tune_session` (starts,
checkpoints, resume, Ctrl-C; the same as :func:`cloc_jax.tune_cglp`). ``builder(p)`` maps a
dict of parameter values (JAX scalars) to a :class:`cloc_jax.Loop` or to a dict of named loops
(e.g. one controller at several bandwidths, kp rescaled for each); a plain ``Loop`` is accepted
too, with ``kp`` (and ``gamma`` of a one-state reset element) as its parameters. ``objective``
is a :class:`cloc_jax.LoopObjective` (:mod:`cloc_jax._tune_objective`): a weighted sum of
terms, frequency-domain (:mod:`cloc_jax._tune_terms`) and simulated
(:mod:`cloc_jax._tune_sim_terms`), evaluated for all starts at once: one compiled program
gives every start's value and gradient, the simulations of all terms and starts run as one
batch, and a :class:`cloc_jax.Anneal` schedule of the smoothed reset's temperature is an input
of that program (never a recompile). The result's parameters and terms at the best and the
start point are read by that program too (:meth:`cloc_jax._tune_session.TuningSession.evaluate`):
a run compiles one program.

Parameters are constrained by reparametrization (:class:`cloc_jax.Param`). The simulations'
``n_bits`` (static) is fixed from the start point with 3 spare bits (an 8x margin on
``||M|| dt``) because the flow table's size is a shape.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from ._tune_engine import EngineState
from ._tune_objective import as_loop_dict, loop_objective_function
from ._tune_params import as_param
from ._tune_session import TuneInterrupted, TuningSession, check_real, check_run_settings
from ._validate import check_range, require_x64

__all__ = ["LoopTuneInterrupted", "LoopTuneResult", "start_terms", "tune_loop"]


@dataclasses.dataclass(frozen=True)
class LoopTuneResult:
    """Result of :func:`tune_loop`: ``params`` (tuned, fixed included), ``start``, loss and its
    terms before/after, ``history`` (per step, smallest loss over the starts), ``steps``,
    ``status`` (``max_steps``, ``converged``, ``interrupted``). ``loops()`` rebuilds the loops.

    Attributes
    ----------
    params : dict
        Parameter name -> value (float) at the best point found, fixed parameters included.
    start : dict
        Parameter name -> start value (float).
    loss, start_loss : float
        Weighted objective at ``params`` and at ``start``.
    terms, start_terms : dict
        Term name -> unweighted term value at ``params`` and at ``start``.
    history : tuple of float
        Per optimizer step, the smallest current loss over the live starts.
    steps : int
        Optimizer steps done (those of a resumed checkpoint included).
    status : str
        ``"max_steps"``, ``"converged"`` (``tol`` met) or ``"interrupted"``.
    free : tuple of str
        The tuned (not fixed) parameter names, in the order of ``params``.
    builder : callable
        The loop builder ``p -> Loop | dict[str, Loop]`` (for a plain ``Loop``, the internal
        builder that sets ``kp``/``gamma``); ``loops()`` calls it. Left out of the repr.
    start_best_losses : tuple of float
        Per start (row 0 is the start point, the others its random neighbours), the best loss it
        reached in the part of the run that counts (with an anneal: its cold part), ``nan`` where it
        reached none (a start that failed, or a run stopped before that part). Their spread says
        how much the outcome depends on the start.
    alive : tuple of bool
        Per start, False where its loss or gradient turned NaN/inf and it was frozen.
    best_start : int
        The start whose best point is ``params``.
    """

    params: dict
    start: dict
    loss: float
    start_loss: float
    terms: dict
    start_terms: dict
    history: tuple
    steps: int
    status: str
    free: tuple
    builder: Callable = dataclasses.field(repr=False, default=None)
    start_best_losses: tuple = ()
    alive: tuple = ()
    best_start: int = 0

    def loops(self) -> dict:
        return as_loop_dict(self.builder({k: jnp.asarray(v) for k, v in self.params.items()}))

    def to_dict(self) -> dict:
        return dict(params=self.params, start=self.start, loss=self.loss, start_loss=self.start_loss,
                    terms=self.terms, start_terms=self.start_terms, history=list(self.history), steps=self.steps,
                    status=self.status, free=list(self.free),
                    start_best_losses=[v if math.isfinite(v) else None for v in self.start_best_losses],
                    alive=list(self.alive), best_start=self.best_start)


# one interrupt class for every tuner (``except cloc_jax.TuneInterrupted`` catches tune_loop's too)
LoopTuneInterrupted = TuneInterrupted


def tune_loop(loop_builder_or_loop, objective, params: Mapping, *, fixed: Sequence[str] = (), steps: int = 60,
              learning_rate: float | None = None, optimizer=None, optimizer_name=None, n_starts: int = 1,
              spread: float = 0.1, seed: int = 0, tol: float | None = None, patience: int = 20, chunk: int = 5,
              callback: Callable | None = None, checkpoint=None, checkpoint_every: int | None = None,
              resume=None) -> LoopTuneResult:
    """Tune loop parameters by gradient descent on ``objective``.

    Parameters
    ----------
    loop_builder_or_loop : callable or Loop
        ``builder(p: dict) -> Loop | dict[str, Loop]`` (pure jnp in ``p``), or a ``Loop``
        (parameters ``kp`` and ``gamma``).
    objective : LoopObjective or sequence of terms
        The weighted sum to minimise; prepared (validated, ``n_bits`` fixed) at the start point.
    params : mapping name -> start value or :class:`Param`
        Every parameter the builder and the terms read, at least one; a plain number gets
        the default bounds of :class:`Param`. Names in ``fixed`` are held.
    fixed : sequence of str
        Names of ``params`` held at their start values (default none); at least one name
        must stay free.
    steps : int
        Optimizer steps, >= 1; default 60.
    learning_rate : float, optional
        Peak learning rate of the default optimizer (Adam on a warm-up + cosine schedule, as
        :func:`cloc_jax.tune_cglp`) in the unconstrained coordinates of :class:`Param`, > 0;
        default 0.03. Not allowed with ``optimizer``.
    optimizer : optax.GradientTransformation, optional
        Any optax optimizer, used instead of the default; default None.
    optimizer_name : str, optional
        A name for a custom ``optimizer`` (required with ``checkpoint`` or ``resume``), as in
        :func:`cloc_jax.tune_cglp`.
    chunk : int
        Steps per jitted chunk, >= 1 (default 5): progress, checkpoints, early stopping and
        Ctrl-C act between chunks.
    n_starts : int
        Starts run at once (vmapped), >= 1; default 1. Start 0 is ``params``.
    spread : float
        Standard deviation of the other starts around start 0, in the unconstrained
        coordinates of the free parameters; default 0.1.
    seed : int
        Seed of those draws (``jax.random.PRNGKey(seed)``), >= 0; default 0.
    tol, patience, callback, checkpoint, checkpoint_every, resume
        As in :func:`cloc_jax.tune_cglp` (defaults ``tol=None``, else > 0; ``patience=20``,
        >= 1); ``checkpoint_every`` (>= 1) needs ``checkpoint``; a resume follows the one
        rule of :mod:`cloc_jax._tune_session` (the same configuration, a state that fits).

    Returns
    -------
    LoopTuneResult

    Raises
    ------
    ValueError
        A setting outside its range, no or unknown parameter names, every name fixed, a
        start outside its bounds, a bad term setting, a NaN/inf objective at the start point,
        ``learning_rate`` with ``optimizer``, a checkpoint of another problem or with contents
        that do not fit the run.
    TypeError
        ``loop_builder_or_loop`` neither a ``Loop`` nor a callable, or a builder that does not
        return a ``Loop`` or a dict of them; ``optimizer`` not an
        ``optax.GradientTransformation``; a count that is not an int.
    FloatingPointError
        The loss or its gradient became NaN/inf at every start.
    cloc_jax.TuneInterrupted
        On Ctrl-C (``cloc_jax.LoopTuneInterrupted`` is the same class); ``.result`` is the
        best :class:`LoopTuneResult` so far (checkpointed if asked).
    """
    session = _session(loop_builder_or_loop, objective, params, fixed=fixed, steps=steps, learning_rate=learning_rate,
                       optimizer=optimizer, optimizer_name=optimizer_name, n_starts=n_starts, spread=spread,
                       seed=seed, tol=tol, patience=patience, chunk=chunk, checkpoint=checkpoint,
                       checkpoint_every=checkpoint_every, resume=resume)
    return session.run(callback)


def start_terms(loop_builder_or_loop, objective, params: Mapping, **settings) -> dict:
    """Term name -> value (float) at the start point, at the end of the anneal schedule, computed by
    the compiled chunk that :func:`tune_loop` with the same arguments runs: called first (the
    command line's check of its start point), it compiles the run's one program and the run then
    compiles nothing. ``settings``: :func:`tune_loop`'s keywords (``callback`` excluded); a
    ``resume`` is not read (the chunk does not depend on it)."""
    settings = {k: v for k, v in settings.items() if k != "resume"}
    session = _session(loop_builder_or_loop, objective, params, **settings)
    (_, aux), = session.evaluate([session.U0[0]])
    return aux["terms"]


def _session(loop_builder_or_loop, objective, params: Mapping, *, fixed: Sequence[str] = (), steps: int = 60,
             learning_rate: float | None = None, optimizer=None, optimizer_name=None, n_starts: int = 1,
             spread: float = 0.1, seed: int = 0, tol: float | None = None, patience: int = 20, chunk: int = 5,
             checkpoint=None, checkpoint_every: int | None = None, resume=None) -> TuningSession:
    """:func:`tune_loop`'s checks and its :class:`TuningSession` (not yet run)."""
    require_x64("tune_loop")
    run = check_run_settings(steps=steps, n_starts=n_starts, chunk=chunk, seed=seed, patience=patience,
                             learning_rate=learning_rate, tol=tol, checkpoint=checkpoint,
                             checkpoint_every=checkpoint_every, optimizer=optimizer, optimizer_name=optimizer_name,
                             default_learning_rate=0.03)
    spread = check_real("spread", spread)
    check_range("spread", spread, 0.0, float("inf"), hi_open=True)
    if not isinstance(params, Mapping) or not params:
        raise ValueError("params must be a mapping that names at least one parameter")
    if isinstance(fixed, str):
        raise TypeError(f"fixed must be a sequence of parameter names, got the string {fixed!r} "
                        f"(write fixed=({fixed!r},))")
    specs = {str(k): as_param(str(k), v) for k, v in params.items()}
    bad = [n for n in fixed if n not in specs]
    if bad:
        raise ValueError(f"fixed names {bad} are not in params {list(specs)}")
    names = list(specs)
    free = tuple(n for n in names if n not in fixed)
    if not free:
        raise ValueError("no parameter left to tune: every name is fixed")
    fn = loop_objective_function(loop_builder_or_loop, objective, specs, steps=run.steps)
    builder, objective, u0 = fn.builder, fn.objective, fn.u0
    start = {n: float(specs[n].start) for n in names}
    mask = np.array([1.0 if n in free else 0.0 for n in names])
    problem = dict(kind="tune_loop", params={n: dataclasses.asdict(specs[n]) for n in names}, free=list(free),
                   objective=repr(objective), spread=spread)

    def result(st: EngineState) -> LoopTuneResult:
        i = st.best_index
        u = u0 if not np.isfinite(st.best_loss[i]) else st.best_U[i]
        # the parameters and terms at the best and the start point at the final temperature, by the run's own
        # compiled chunk (no other program, no eager kernels)
        (tot, aux), (tot0, aux0) = session.evaluate([u, u0])
        per_start = tuple(float(v) if np.isfinite(v) else float("nan") for v in np.asarray(st.best_loss))
        return LoopTuneResult(aux["params"], dict(start), tot, tot0, aux["terms"], aux0["terms"], tuple(st.history),
                              st.step, st.status, free, builder, per_start, tuple(bool(a) for a in st.alive), i)

    anneal = objective.anneal
    session = TuningSession(run, None, u0, mask, spread * mask, problem, result,
                            start_error=f"the loop objective is NaN/inf at the start point {start}", resume=resume,
                            name="tune_loop", value_and_grad=fn.value_and_grad,
                            best_from=0 if anneal is None else anneal.best_from(run.steps))
    return session
