"""One tuning run around the optimizer loop: settings, starts, resume, checkpoints, Ctrl-C.

Both tuners (:func:`cloc_jax.tune_cglp`, :func:`cloc_jax.tune_loop`) and ``cloc-jax tune`` run
through a :class:`TuningSession`. It is built in two steps so that nothing is written before
everything is checked: the constructor validates the settings, draws the starts, builds the
configuration that identifies the problem and reads the resume file; :meth:`TuningSession.run`
then runs :func:`cloc_jax._tune_engine.minimize` in chunks, writes the checkpoint every
``checkpoint_every`` steps and at the end, and on Ctrl-C writes it and raises
:class:`TuneInterrupted` carrying the best result so far.

Starts: row 0 is the caller's start point ``u0``; row ``i > 0`` is ``u0 + scale * z_i`` with
``z = jax.random.normal(jax.random.PRNGKey(seed), (n_starts, P))`` (``scale`` zero on held
parameters), so a seed fixes the run.

The resume rule (one for every tuner): a checkpoint resumes a run when its ``version`` is
:data:`cloc_jax._checkpoint.CHECKPOINT_VERSION` and its ``config`` equals this run's key by
key after a JSON round trip (a key missing from the file counts as ``None``); otherwise a
ValueError names the file and every differing key with both values. Its ``state`` must then
fit the run (shapes, optimizer-state leaves, ``0 <= step <= steps``, one history entry per
step, at least one live start), else a ValueError names the file and what does not fit.

The optimizer in the configuration: the default (:func:`cloc_jax._tune_engine.make_optimizer`,
Adam on a warm-up + cosine schedule) is ``optimizer: None`` with its peak ``learning_rate``; a
custom ``optax.GradientTransformation`` is ``optimizer: {"name": optimizer_name, "state":
<the structure of its state>}`` with ``learning_rate: None``. Code cannot be compared across
processes, so the name given by the caller is what tells two custom optimizers of the same
state structure apart (``optax.adam(1e-3)`` from ``optax.adam(1e-2)``): it is required when a
custom optimizer is checkpointed or resumed.

A checkpoint file is ``{"version", "config", "state"}`` (``state``:
:meth:`cloc_jax._tune_engine.EngineState.to_json`), written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._checkpoint import CHECKPOINT_VERSION, atomic_write_json, read_json, to_jsonable
from ._tune_engine import EngineState, Interrupted, check_state, evaluate, initial_state, make_optimizer, minimize
from ._validate import check_int, check_positive

__all__ = ["RunSettings", "TuneInterrupted", "TuningSession", "check_real", "check_run_settings",
           "config_differences", "draw_starts"]


class TuneInterrupted(KeyboardInterrupt):
    """Ctrl-C during tuning (:func:`cloc_jax.tune_cglp`, :func:`cloc_jax.tune_loop`); ``.result``
    holds the best result up to the last completed chunk, and the checkpoint (when one was
    asked for) is written before it is raised. ``cloc_jax.LoopTuneInterrupted`` is this class.

    Parameters
    ----------
    result : TuneResult or LoopTuneResult
        The tuner's result at the last completed chunk (``status == "interrupted"``; the start
        point if no chunk completed).
    """

    def __init__(self, result):
        super().__init__("tuning interrupted")
        self.result = result


def check_real(name, x, *, optional=False):
    """``float(x)`` for a real number (not a bool or string), else TypeError naming ``name``."""
    if x is None and optional:
        return None
    arr = None if isinstance(x, (bool, np.bool_, str, bytes)) else np.asarray(x)
    if arr is None or arr.ndim != 0 or arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be a real number, got {x!r}")
    return float(arr)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """The validated settings of one run (:func:`check_run_settings`); ``learning_rate`` is None
    with a custom ``optimizer``."""

    steps: int
    n_starts: int
    learning_rate: float | None
    seed: int
    tol: float | None
    patience: int
    chunk: int
    optimizer: optax.GradientTransformation | None = None
    optimizer_name: str | None = None
    checkpoint: Path | None = None
    checkpoint_every: int | None = None

    def transformation(self) -> optax.GradientTransformation:
        """The optimizer the run uses (the default one built for ``steps``)."""
        return make_optimizer(self.learning_rate, self.steps) if self.optimizer is None else self.optimizer


def check_run_settings(*, steps, n_starts, chunk, seed, patience, learning_rate, tol, checkpoint=None,
                       checkpoint_every=None, optimizer=None, optimizer_name=None,
                       default_learning_rate: float) -> RunSettings:
    """Validate the settings shared by the tuners (each error names its argument)."""
    steps = check_int("steps", steps, minimum=1)
    n_starts = check_int("n_starts", n_starts, minimum=1)
    chunk = check_int("chunk", chunk, minimum=1)
    seed = check_int("seed", seed, minimum=0)
    patience = check_int("patience", patience, minimum=1)
    tol = check_real("tol", tol, optional=True)
    if tol is not None:
        check_positive("tol", tol)
    if optimizer is None:
        if optimizer_name is not None:
            raise ValueError("optimizer_name names a custom optimizer=; the default optimizer is identified by "
                             "learning_rate")
        learning_rate = check_real("learning_rate", default_learning_rate if learning_rate is None else learning_rate)
        check_positive("learning_rate", learning_rate)
    else:
        if not isinstance(optimizer, optax.GradientTransformation):
            raise TypeError(f"optimizer must be an optax.GradientTransformation (e.g. optax.adam(1e-2)), got "
                            f"{type(optimizer).__name__}")
        if learning_rate is not None:
            raise ValueError(f"learning_rate={learning_rate!r} sets the default optimizer's schedule; with "
                             "optimizer= give the rate to the optimizer itself")
        if optimizer_name is not None and not (isinstance(optimizer_name, str) and optimizer_name.strip()):
            raise TypeError(f"optimizer_name must be a non-empty string, got {optimizer_name!r}")
    if checkpoint is not None:
        if not isinstance(checkpoint, (str, os.PathLike)):
            raise TypeError(f"checkpoint must be a file path, got {type(checkpoint).__name__}")
        checkpoint = Path(checkpoint)
        if checkpoint.is_dir():
            raise ValueError(f"checkpoint must name a file, {checkpoint} is a folder")
    if checkpoint_every is not None:
        checkpoint_every = check_int("checkpoint_every", checkpoint_every, minimum=1)
        if checkpoint is None:
            raise ValueError("checkpoint_every needs checkpoint= (the file to write)")
    return RunSettings(steps, n_starts, learning_rate, seed, tol, patience, chunk, optimizer, optimizer_name,
                       checkpoint, checkpoint_every)


def draw_starts(u0, scale, n_starts: int, seed: int) -> np.ndarray:
    """``(n_starts, P)`` starts: row 0 is ``u0``, the others ``u0 + scale * z`` with ``z`` drawn
    from ``jax.random.PRNGKey(seed)`` (module docstring)."""
    u0 = np.asarray(u0, dtype=np.float64)
    z = np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (n_starts, u0.shape[0])))
    U0 = np.asarray(u0[None, :] + z * np.asarray(scale, dtype=np.float64))
    U0[0] = u0
    return U0


def _canon(v) -> str:
    return json.dumps(to_jsonable(v), sort_keys=True)


def config_differences(old: Mapping, new: Mapping) -> list:
    """``[(key, old value, new value)]`` for every key whose JSON forms differ (the resume rule
    of the module docstring; a missing key counts as ``None``)."""
    return [(k, old.get(k), new.get(k)) for k in sorted(set(old) | set(new), key=str)
            if _canon(old.get(k)) != _canon(new.get(k))]


def _short(v, n=80) -> str:
    s = _canon(v)
    return s if len(s) <= n else s[: n - 3] + "..."


class TuningSession:
    """One tuning run (module docstring): built checks everything and reads the resume file,
    :meth:`run` runs it.

    Parameters
    ----------
    settings : RunSettings
        From :func:`check_run_settings`.
    loss : callable or None
        ``loss(u) -> scalar`` on one row of unconstrained parameters (vmapped over the starts);
        hashable by value for repeated runs to reuse the compiled chunk. None with
        ``value_and_grad``.
    u0 : array (P,)
        The caller's start point (row 0 of the starts).
    mask : array (P,)
        1 for tuned, 0 for held entries of ``u``.
    scale : array (P,)
        Spread of the other starts around ``u0``, per entry (0 where held).
    problem : dict
        The JSON-able description of the problem (``kind`` first); the run's settings are
        added to it to make :attr:`config`.
    make_result : callable
        ``make_result(state: EngineState)`` -> the tuner's result.
    start_error : str
        Message of the ValueError when the loss at ``u0`` is NaN/inf.
    resume : str, path or mapping, optional
        A checkpoint (file or its loaded dict) to continue (the resume rule of the module
        docstring).
    value_and_grad : callable, optional
        ``U (S, P) -> (loss (S,), grad (S, P))`` (or ``(U, step) -> ...``), used instead of
        vmapping ``loss``.
    best_from : int
        Steps before it count neither for the best point nor for early stopping (default 0).
    name : str
        The tuner's name, for warnings.

    Attributes
    ----------
    U0 : ndarray (n_starts, P)
        The starts.
    config : dict
        ``problem`` plus the run's settings: what checkpoints record and resumes compare.
    state : EngineState or None
        The resumed state (None for a fresh run).
    """

    def __init__(self, settings: RunSettings, loss: Callable | None, u0, mask, scale, problem: dict,
                 make_result: Callable[[EngineState], Any], *, start_error: str, resume=None,
                 value_and_grad: Callable | None = None, name: str = "tune", best_from: int = 0):
        self.settings = settings
        self.loss = loss
        self.value_and_grad = value_and_grad
        self.best_from = int(best_from)
        self.mask = np.asarray(mask, dtype=np.float64)
        self.U0 = draw_starts(u0, scale, settings.n_starts, settings.seed)
        self.make_result = make_result
        self.start_error = start_error
        self.name = name
        opt = settings.transformation()
        self._fresh = initial_state(self.U0, opt)
        if settings.optimizer is None:
            opt_id = None
        else:
            if settings.optimizer_name is None and (settings.checkpoint is not None or resume is not None):
                raise ValueError("optimizer_name is required with a custom optimizer and checkpoint= or resume=: "
                                 "it is how a resume recognises the optimizer (e.g. optimizer_name='adam(1e-2)')")
            structure = jax.tree_util.tree_structure(opt.init(jnp.asarray(self.U0)))
            opt_id = {"name": settings.optimizer_name, "state": str(structure)}
        s = settings
        self.config = dict(problem, steps=s.steps, n_starts=s.n_starts, learning_rate=s.learning_rate, seed=s.seed,
                           tol=s.tol, patience=s.patience, chunk=s.chunk, optimizer=opt_id)
        self.state = None
        if resume is not None:
            self.resume_from(resume)

    def resume_from(self, resume) -> EngineState:
        """Read a checkpoint (file or its loaded dict) and make :meth:`run` continue from it.

        Parameters
        ----------
        resume : str, path or mapping
            The checkpoint; it must follow the resume rule of the module docstring.

        Returns
        -------
        EngineState
            The state the run continues from (also :attr:`state`).

        Raises
        ------
        ValueError
            Not a checkpoint, another version, another configuration (every differing key
            named with both values) or a state that does not fit the run; the message names
            the file.
        """
        label = "the resume mapping" if isinstance(resume, Mapping) else str(resume)
        d = resume if isinstance(resume, Mapping) else read_json(resume)
        if not isinstance(d, Mapping) or "state" not in d or not isinstance(d.get("config"), Mapping):
            raise ValueError(f"{label} is not a cloc_jax tuner checkpoint (needs 'version', 'config' and 'state')")
        if d.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{label}: checkpoint version {d.get('version')!r}; this cloc_jax reads version "
                             f"{CHECKPOINT_VERSION}")
        diffs = config_differences(d["config"], self.config)
        if diffs:
            what = "; ".join(f"{k} (file {_short(a)}, now {_short(b)})" for k, a, b in diffs)
            raise ValueError(f"checkpoint {label} was written for a different tuning problem; differing settings: "
                             f"{what}")
        try:
            state = EngineState.from_json(d["state"])
            check_state(state, self._fresh, self.settings.steps)
        except ValueError as exc:
            raise ValueError(f"checkpoint {label}: {exc}") from None
        self.state = state
        return state

    def write_checkpoint(self, state: EngineState) -> Path:
        """Atomically write ``{version, config, state}`` to the settings' checkpoint file."""
        return atomic_write_json(self.settings.checkpoint,
                                 {"version": CHECKPOINT_VERSION, "config": self.config, "state": state.to_json()})

    def run(self, callback: Callable | None = None):
        """Run (or continue) the optimisation; returns ``make_result`` of the final state.

        Parameters
        ----------
        callback : callable, optional
            ``callback(step, steps, best_loss)`` after every chunk.

        Raises
        ------
        TuneInterrupted
            On Ctrl-C (after the checkpoint is written, when there is one).
        """
        s = self.settings
        last = [0 if self.state is None else self.state.step]

        def on_chunk(st: EngineState):
            if s.checkpoint is not None and s.checkpoint_every is not None and st.step - last[0] >= s.checkpoint_every:
                self.write_checkpoint(st)
                last[0] = st.step

        try:
            st = minimize(self.loss, self.U0, self.mask, tol=s.tol, patience=s.patience, state=self.state,
                          callback=callback, on_chunk=on_chunk, start_error=self.start_error, **self._chunk_kwargs())
        except Interrupted as exc:
            if s.checkpoint is not None:
                self.write_checkpoint(exc.state)
            raise TuneInterrupted(self._finish(exc.state)) from None
        if s.checkpoint is not None and s.checkpoint_every is not None:
            self.write_checkpoint(st)
        return self._finish(st)

    def evaluate(self, points):
        """The loss and ``aux`` of ``value_and_grad`` at each of ``points`` (rows of unconstrained
        parameters; ``n_starts`` of them a call) at the end of the schedule, by the run's compiled
        chunk (:func:`cloc_jax._tune_engine.evaluate`: nothing new is compiled): a list of
        ``(loss: float, aux)``, ``aux`` with float leaves, one per point."""
        points = [np.asarray(p, np.float64) for p in points]
        S = self.U0.shape[0]
        out = []
        for k in range(0, len(points), S):
            rows = points[k:k + S]
            U = np.tile(rows[0], (S, 1))
            U[:len(rows)] = rows
            lval, aux = evaluate(self.loss, U, self.mask, **self._chunk_kwargs())
            out += [(float(lval[i]), jax.tree_util.tree_map(lambda a: float(a[i]), aux)) for i in range(len(rows))]
        return out

    def _chunk_kwargs(self) -> dict:
        """The engine's keywords that decide the compiled chunk: :meth:`run` and :meth:`evaluate`
        pass the same ones, so that the evaluation reuses the run's program."""
        s = self.settings
        return dict(steps=s.steps, learning_rate=0.0 if s.learning_rate is None else s.learning_rate,
                    optimizer=s.optimizer, chunk=s.chunk, value_and_grad=self.value_and_grad, best_from=self.best_from)

    def _finish(self, st: EngineState):
        failed = int((~st.alive).sum())
        if failed:
            warnings.warn(f"{self.name}: {failed} of {len(st.alive)} starts hit a NaN/inf loss and were frozen",
                          RuntimeWarning, stacklevel=4)
        return self.make_result(st)
