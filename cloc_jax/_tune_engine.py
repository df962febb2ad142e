"""The optimizer loop shared by the tuners: several starts at once, optax, chunks, checkpoints.

``minimize(loss, U0, mask, ...)`` minimises ``loss(u)`` (``u`` a 1-D unconstrained vector)
from every row of ``U0`` at once, with an optax optimizer (default :func:`make_optimizer`:
Adam on a warm-up + cosine schedule). Entries of ``u`` where ``mask == 0`` are held fixed
(their gradient is zeroed and their update discarded).

The value and gradient over all starts is ``jax.vmap(jax.value_and_grad(loss))`` unless the
caller gives ``value_and_grad``, a function ``U (S, P) -> (loss (S,), grad (S, P))`` or
``(loss, grad, aux)`` with ``aux`` a pytree of ``(S, ...)`` arrays (the terms of the loss): an
objective that is cheaper batched by hand (one batched simulation for every start) plugs in
there, and the rest of the loop does not change.

:func:`evaluate` runs the same compiled chunk with every step inactive, to read the loss and
``aux`` at given points at the schedule's end (a tuner's result): a run compiles one program.

The loop runs in jitted chunks of ``chunk`` steps (``lax.scan``); between chunks it reports
progress, checks early stopping and hands the state to ``on_chunk`` (where the session of
:mod:`cloc_jax._tune_session` writes checkpoints). A partial last chunk is masked, never
recompiled, so every run of a problem executes the same compiled chunk and a run resumed from
a checkpoint reproduces the uninterrupted run exactly.

A start whose loss or gradient turns NaN/inf is frozen at its last finite point and
reported (``alive``); if every start fails, :class:`FloatingPointError` is raised.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

__all__ = ["EngineState", "Interrupted", "check_state", "evaluate", "initial_state", "make_optimizer", "minimize"]

_STATUSES = ("running", "interrupted", "max_steps", "converged")


def make_optimizer(learning_rate: float, steps: int) -> optax.GradientTransformation:
    """The tuners' default optimizer: Adam on a linear warm-up (5 % of the steps, from 10 % of
    the peak) then cosine decay to 1 % of the peak ``learning_rate`` at ``steps``."""
    warm = max(1, steps // 20)
    sched = optax.warmup_cosine_decay_schedule(
        init_value=0.1 * learning_rate, peak_value=learning_rate, warmup_steps=warm,
        decay_steps=max(steps, warm + 1), end_value=0.01 * learning_rate)
    return optax.adam(sched)


@dataclasses.dataclass
class EngineState:
    """Everything needed to continue a run (written to checkpoints by :meth:`to_json`)."""

    step: int
    U: np.ndarray  # (starts, params) current parameters
    opt_leaves: list  # optax state leaves
    best_loss: np.ndarray  # (starts,)
    best_U: np.ndarray  # (starts, params)
    alive: np.ndarray  # (starts,) bool
    history: list  # per step: smallest current loss over the live starts
    status: str = "running"
    start_losses: list = dataclasses.field(default_factory=list)  # loss of every start at step 0

    def to_json(self) -> dict:
        return {
            "step": int(self.step),
            "U": np.asarray(self.U).tolist(),
            "opt_leaves": [{"dtype": str(np.asarray(a).dtype), "shape": list(np.shape(a)),
                            "data": np.asarray(a).ravel().tolist()} for a in self.opt_leaves],
            "best_loss": [float(v) if np.isfinite(v) else None for v in np.asarray(self.best_loss)],
            "best_U": np.asarray(self.best_U).tolist(),
            "alive": [bool(v) for v in np.asarray(self.alive)],
            "history": [float(v) for v in self.history],
            "status": self.status,
            "start_losses": [float(v) if np.isfinite(v) else None for v in self.start_losses],
        }

    @classmethod
    def from_json(cls, d) -> EngineState:
        """Parse :meth:`to_json`'s dict; ValueError naming the entry that is missing or of the
        wrong type (shapes against the problem are :func:`check_state`'s job)."""
        if not isinstance(d, dict):
            raise ValueError(f"'state' must be a JSON object, got {type(d).__name__}")
        missing = [k for k in ("step", "U", "opt_leaves", "best_loss", "best_U", "alive", "history") if k not in d]
        if missing:
            raise ValueError(f"'state' lacks {missing}")
        step = d["step"]
        if isinstance(step, bool) or not isinstance(step, int):
            raise ValueError(f"'step' must be an integer, got {step!r}")
        if not isinstance(d["opt_leaves"], list):
            raise ValueError("'opt_leaves' must be a list")
        leaves = [_leaf(i, a) for i, a in enumerate(d["opt_leaves"])]
        status = d.get("status", "running")
        if status not in _STATUSES:
            raise ValueError(f"'status' must be one of {_STATUSES}, got {status!r}")
        return cls(
            step=step,
            U=_numbers("U", d["U"]),
            opt_leaves=leaves,
            best_loss=_numbers("best_loss", d["best_loss"], none_is=np.inf),
            best_U=_numbers("best_U", d["best_U"]),
            alive=_bools("alive", d["alive"]),
            history=list(_numbers("history", d["history"])),
            status=status,
            start_losses=list(_numbers("start_losses", d.get("start_losses", []), none_is=np.nan)),
        )

    @property
    def best_index(self) -> int:
        bl = np.where(np.isfinite(self.best_loss), self.best_loss, np.inf)
        return int(np.argmin(bl))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(name, v, none_is=None) -> np.ndarray:
    """A (nested) JSON list of numbers (``None`` read as ``none_is`` where allowed) as float64."""
    def walk(x):
        if isinstance(x, list):
            return [walk(y) for y in x]
        if x is None and none_is is not None:
            return none_is
        if not _is_number(x):
            raise ValueError(f"{name!r} must hold numbers only, found {x!r}")
        try:
            return float(x)
        except OverflowError:
            raise ValueError(f"{name!r} must hold numbers only, found {x!r}") from None

    if not isinstance(v, list):
        raise ValueError(f"{name!r} must be a list, got {type(v).__name__}")
    try:
        return np.asarray(walk(v), dtype=np.float64)
    except ValueError as exc:  # ragged nesting
        if "must hold" in str(exc):
            raise
        raise ValueError(f"{name!r} is not a rectangular array ({exc})") from None


def _bools(name, v) -> np.ndarray:
    if not isinstance(v, list) or not all(isinstance(x, bool) for x in v):
        raise ValueError(f"{name!r} must be a list of true/false")
    return np.asarray(v, dtype=bool)


def _leaf(i, a) -> np.ndarray:
    if not isinstance(a, dict) or not {"dtype", "shape", "data"} <= set(a):
        raise ValueError(f"'opt_leaves'[{i}] must be an object with dtype, shape and data")
    try:
        dtype = np.dtype(a["dtype"])
    except TypeError:
        raise ValueError(f"'opt_leaves'[{i}] has an unknown dtype {a['dtype']!r}") from None
    shape = a["shape"]
    if not isinstance(shape, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                              for s in shape):
        raise ValueError(f"'opt_leaves'[{i}] shape must be a list of sizes, got {shape!r}")
    data = a["data"]
    if not isinstance(data, list) or len(data) != math.prod(shape):
        raise ValueError(f"'opt_leaves'[{i}] must hold {math.prod(shape)} values for shape {shape}")
    if dtype.kind == "b":
        return _bools(f"opt_leaves[{i}]", data).reshape(shape)
    if np.issubdtype(dtype, np.integer):  # counts and raw PRNG keys: exact, not through float64
        if not all(isinstance(x, int) and not isinstance(x, bool) for x in data):
            raise ValueError(f"'opt_leaves'[{i}] ({dtype}) must hold integers only")
        try:
            return np.asarray(data, dtype=dtype).reshape(shape)
        except OverflowError:
            raise ValueError(f"'opt_leaves'[{i}] holds a value outside {dtype}") from None
    if not np.issubdtype(dtype, np.floating):
        raise ValueError(f"'opt_leaves'[{i}] has dtype {dtype}; optimizer states hold integers, floats or bools")
    return _numbers(f"opt_leaves[{i}]", data, none_is=np.nan).astype(dtype).reshape(shape)


def initial_state(U0, optimizer: optax.GradientTransformation) -> EngineState:
    """The state at step 0: every start alive at its row of ``U0``, the optimizer's fresh state."""
    U0 = jnp.asarray(U0, jnp.float64)
    leaves = jax.tree_util.tree_leaves(optimizer.init(U0))
    return EngineState(0, np.asarray(U0), [np.asarray(a) for a in leaves], np.full(U0.shape[0], np.inf),
                       np.asarray(U0), np.ones(U0.shape[0], bool), [])


def check_state(state: EngineState, fresh: EngineState, steps: int) -> None:
    """ValueError unless ``state`` can continue the run whose step-0 state is ``fresh``: the same
    shapes and optimizer-state leaves, ``0 <= step <= steps``, one history entry per step, finite
    parameters and at least one live start. The message says what differs."""
    S, P = fresh.U.shape
    if not 0 <= state.step <= steps:
        raise ValueError(f"step must lie in [0, {steps}] (the run's steps), got {state.step}")
    for name, want in (("U", (S, P)), ("best_U", (S, P)), ("best_loss", (S,)), ("alive", (S,))):
        got = np.shape(getattr(state, name))
        if got != want:
            raise ValueError(f"{name!r} has shape {got}, this run needs {want} ({S} starts x {P} parameters)")
    if len(state.history) != state.step:
        raise ValueError(f"'history' has {len(state.history)} entries for {state.step} steps (one per step)")
    if len(state.start_losses) not in ((0, S) if state.step == 0 else (S,)):
        raise ValueError(f"'start_losses' has {len(state.start_losses)} entries, expected {S}")
    if not (np.all(np.isfinite(state.U)) and np.all(np.isfinite(state.best_U))):
        raise ValueError("'U' and 'best_U' must be finite")
    if np.any(np.isnan(state.best_loss)):
        raise ValueError("'best_loss' must not hold NaN")
    if not state.alive.any():
        raise ValueError("every start is marked failed ('alive' all false): nothing to continue")
    if len(state.opt_leaves) != len(fresh.opt_leaves):
        raise ValueError(f"'opt_leaves' has {len(state.opt_leaves)} leaves, this run's optimizer state has "
                         f"{len(fresh.opt_leaves)} (another optimizer?)")
    for i, (a, b) in enumerate(zip(state.opt_leaves, fresh.opt_leaves)):
        if np.shape(a) != np.shape(b) or np.asarray(a).dtype != np.asarray(b).dtype:
            raise ValueError(f"'opt_leaves'[{i}] is {np.asarray(a).dtype}{list(np.shape(a))}, this run's "
                             f"optimizer needs {np.asarray(b).dtype}{list(np.shape(b))}")


class Interrupted(Exception):
    """Raised by :func:`minimize` on KeyboardInterrupt, carrying the state of the last full chunk."""

    def __init__(self, state: EngineState):
        super().__init__("interrupted")
        self.state = state


def _with_step(value_and_grad):
    """``value_and_grad`` as ``(U, step) -> (loss, grad)`` (a one-argument function ignores the step)."""
    try:
        n = len([p for p in inspect.signature(value_and_grad).parameters.values()
                 if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)])
    except (TypeError, ValueError):
        n = 1
    return value_and_grad if n >= 2 else (lambda U, step: value_and_grad(U))


class _ByValue:
    """A bound method that compares and hashes by its object's value (Python compares bound methods
    by the identity of ``__self__``, so equal objective functions would never share a compiled chunk)."""

    def __init__(self, method):
        self.obj, self.func = method.__self__, method.__func__
        self.__signature__ = inspect.signature(method)

    def __call__(self, *args, **kwargs):
        return self.func(self.obj, *args, **kwargs)

    def __eq__(self, other):
        return isinstance(other, _ByValue) and self.func is other.func and self.obj == other.obj

    def __hash__(self):
        return hash((self.func, self.obj))


def _by_value(f):
    """``f``, or :class:`_ByValue` of it when it is a bound method of an object hashable by value."""
    if inspect.ismethod(f):
        try:
            hash(f.__self__)
        except TypeError:
            return f
        return _ByValue(f)
    return f


def _build_chunk(loss, mask: tuple, steps: int, chunk: int, opt_key, value_and_grad, best_from: int = 0):
    """The jitted chunk, cached on its arguments when they are hashable: ``loss`` should be
    hashable by value (e.g. a bound method of a frozen dataclass) for repeated runs to reuse it;
    ``opt_key`` is ``("default", learning_rate)`` or the optimizer itself."""
    loss, value_and_grad = _by_value(loss), _by_value(value_and_grad)
    try:
        return _build_chunk_cached(loss, mask, steps, chunk, opt_key, value_and_grad, best_from)
    except TypeError:  # an unhashable loss or optimizer: compiled for this run only
        return _build_chunk_cached.__wrapped__(loss, mask, steps, chunk, opt_key, value_and_grad, best_from)


@functools.lru_cache(maxsize=32)
def _build_chunk_cached(loss, mask: tuple, steps: int, chunk: int, opt_key, value_and_grad, best_from: int):
    opt = _optimizer(opt_key, steps)
    if value_and_grad is None:
        vmapped = jax.vmap(jax.value_and_grad(loss))
        vg = lambda U, step: vmapped(U)  # noqa: E731
    else:
        vg = _with_step(value_and_grad)
    mask = jnp.asarray(mask, jnp.float64)

    def with_aux(U, step):
        out = vg(U, step)
        if not isinstance(out, tuple) or len(out) not in (2, 3):
            raise ValueError("value_and_grad must return (loss, grad) or (loss, grad, aux)")
        lval, g = out[0], out[1]
        if jnp.shape(lval) != U.shape[:1] or jnp.shape(g) != U.shape:
            raise ValueError(f"value_and_grad must map U {U.shape} to (loss {U.shape[:1]}, grad {U.shape}), got "
                             f"shapes {jnp.shape(lval)} and {jnp.shape(g)}")
        return lval, g, (out[2] if len(out) == 3 else {})

    # jitted so that the shapes below and the branch share one trace of the value-and-gradient (an
    # unjitted function is traced once by eval_shape and again by lax.cond: 6.5 s each on the
    # paper's three-bandwidth simulated objective)
    traced = jax.jit(with_aux)

    def body(carry, i):
        step, U, st, best_l, best_U, alive = carry
        active = step < steps
        # an inactive step (a partial last chunk, or evaluate()'s steps after its first) skips the loss: the
        # predicate is one unbatched scalar, so this is a branch, not a select
        shapes = jax.eval_shape(traced, U, step)
        lval, g, aux = jax.lax.cond(active | (i == 0), traced,
                                    lambda U, step: jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                                                           shapes), U, step)
        ok = jnp.isfinite(lval) & jnp.all(jnp.isfinite(g), axis=1)
        alive_now = alive & (ok | ~active)
        g = jnp.where(alive_now[:, None], g * mask, 0.0)
        upd, st_new = opt.update(g, st, U)
        U_new = jnp.where((alive_now & active)[:, None], U + upd * mask, U)
        st_new = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), st_new, st)
        improved = alive_now & active & (lval < best_l) & (step >= best_from)
        best_l = jnp.where(improved, lval, best_l)
        best_U = jnp.where(improved[:, None], U, best_U)
        rec = jnp.where(active, jnp.min(jnp.where(alive_now, lval, jnp.inf)), jnp.nan)
        return (step + active.astype(step.dtype), U_new, st_new, best_l, best_U, alive_now), (rec, lval, aux)

    @jax.jit
    def run_chunk(step, U, st, best_l, best_U, alive):
        carry, (rec, lvals, aux) = jax.lax.scan(body, (step, U, st, best_l, best_U, alive), jnp.arange(chunk))
        return carry, rec, lvals[0], jax.tree_util.tree_map(lambda a: a[0], aux)

    return run_chunk


def _optimizer(opt_key, steps):
    if isinstance(opt_key, tuple) and len(opt_key) == 2 and opt_key[0] == "default":
        return make_optimizer(opt_key[1], steps)
    return opt_key


def _chunk_for(loss, U0, mask, steps, learning_rate, optimizer, chunk, value_and_grad, best_from):
    """The compiled chunk of a run, its optimizer and the optimizer state's tree structure."""
    U0 = jnp.asarray(U0, jnp.float64)
    opt_key = ("default", float(learning_rate)) if optimizer is None else optimizer
    opt = _optimizer(opt_key, steps)
    treedef = jax.tree_util.tree_structure(opt.init(U0))
    run_chunk = _build_chunk(loss, tuple(float(m) for m in np.asarray(mask)), steps, chunk, opt_key, value_and_grad,
                             int(best_from))
    return run_chunk, opt, treedef


def _carry(state: EngineState, treedef):
    st = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in state.opt_leaves])
    return (jnp.asarray(state.step, jnp.int64 if jax.config.jax_enable_x64 else jnp.int32),
            jnp.asarray(state.U), st, jnp.asarray(state.best_loss), jnp.asarray(state.best_U),
            jnp.asarray(state.alive))


def evaluate(loss: Callable | None, U, mask, *, steps: int, learning_rate: float = 0.05,
             optimizer: optax.GradientTransformation | None = None, chunk: int = 50,
             value_and_grad: Callable | None = None, best_from: int = 0):
    """The loss ``(S,)`` and ``aux`` (``{}`` for a plain ``loss``) at the rows of ``U`` at optimizer
    step ``steps`` (the end of any schedule inside the loss), computed by the compiled chunk of the
    :func:`minimize` run with the same arguments: every step of the chunk inactive, the loss
    evaluated at its first only. Nothing new is compiled after that run; ``U`` must have the
    run's shape (starts x parameters). Returns numpy arrays."""
    U = jnp.asarray(U, jnp.float64)
    run_chunk, opt, treedef = _chunk_for(loss, U, mask, steps, learning_rate, optimizer, chunk, value_and_grad,
                                         best_from)
    state = initial_state(U, opt)
    state.step = int(steps)
    _, _, lval, aux = run_chunk(*_carry(state, treedef))
    return np.asarray(lval), jax.tree_util.tree_map(np.asarray, aux)


def minimize(loss: Callable | None, U0, mask, *, steps: int, learning_rate: float = 0.05,
             optimizer: optax.GradientTransformation | None = None, chunk: int = 50, tol: float | None = None,
             patience: int = 200, state: EngineState | None = None, callback: Callable | None = None,
             on_chunk: Callable | None = None, start_error: str = "the loss is NaN/inf at the start point",
             value_and_grad: Callable | None = None, best_from: int = 0) -> EngineState:
    """Minimise ``loss`` from every row of ``U0``; returns the final :class:`EngineState`.

    ``optimizer``: any optax transformation (default :func:`make_optimizer` ``(learning_rate,
    steps)``; ``learning_rate`` is used by the default only). ``tol``: stop early when the best
    loss fell by less than ``tol * |best|`` over the last ``patience`` steps (checked between
    chunks). ``state``: continue from a checkpointed state. ``callback(step, steps,
    best_loss)`` and ``on_chunk(state)`` run between chunks. ``value_and_grad``: ``U (S, P) ->
    (loss (S,), grad (S, P))`` (or ``(U, step) -> ...``: the optimizer step as a traced int, for
    schedules inside the loss) used instead of ``jax.vmap(jax.value_and_grad(loss))`` (``loss``
    may then be None). ``best_from``: steps before it do not count for the best point nor for
    early stopping (an annealed loss is not comparable across its schedule). A non-finite loss
    at step 0 of row 0 (the caller's start point) raises ``ValueError(start_error)``.
    """
    if loss is None and value_and_grad is None:
        raise ValueError("minimize needs loss or value_and_grad")
    run_chunk, opt, treedef = _chunk_for(loss, U0, mask, steps, learning_rate, optimizer, chunk, value_and_grad,
                                         best_from)
    if state is None:
        state = initial_state(U0, opt)
    carry = _carry(state, treedef)
    history = list(state.history)

    start_losses = list(state.start_losses)

    def snapshot(carry, status):
        step, U, st, best_l, best_U, alive = carry
        return EngineState(int(step), np.asarray(U), [np.asarray(a) for a in jax.tree_util.tree_leaves(st)],
                           np.asarray(best_l), np.asarray(best_U), np.asarray(alive), list(history), status,
                           list(start_losses))

    status = "max_steps"
    current = snapshot(carry, "running")
    try:
        while current.step < steps:
            first_step = int(carry[0]) == 0
            new_carry, rec, l0, _ = run_chunk(*carry)
            rec = np.asarray(rec)
            if first_step:
                start_losses = [float(v) for v in np.asarray(l0)]
                if not np.isfinite(start_losses[0]):
                    raise ValueError(start_error)
            carry = new_carry
            history.extend(float(v) for v in rec[np.isfinite(rec)])
            current = snapshot(carry, "running")
            if not current.alive.any():
                raise FloatingPointError(
                    f"the loss or its gradient became NaN/inf at every start (by step {current.step}); "
                    "check the parameter ranges and weights")
            if callback is not None:
                callback(current.step, steps, float(np.min(current.best_loss)))
            stop = False
            if tol is not None and len(history) > best_from + patience:
                run_min = np.minimum.accumulate(np.asarray(history[best_from:]))
                if run_min[-patience - 1] - run_min[-1] <= tol * max(abs(run_min[-1]), 1e-300):
                    stop = True
            if stop:
                status = "converged"
                current.status = status
            if on_chunk is not None:
                on_chunk(current)
            if stop:
                break
    except KeyboardInterrupt:
        current.status = "interrupted"
        raise Interrupted(current) from None
    current.status = status if current.step >= steps or status == "converged" else "max_steps"
    return current
