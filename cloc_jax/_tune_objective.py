"""The loop tuner's objective: a weighted sum of terms, evaluated for all starts at once.

:class:`LoopObjective` holds the terms (:mod:`cloc_jax._tune_terms`,
:mod:`cloc_jax._tune_sim_terms`). Its evaluation takes the parameters of ``S`` starts at once:

- the builder runs under ``jax.vmap`` over the starts (one loop pytree per name, with a leading
  start axis);
- the simulated terms' requests, deduplicated, become one :func:`cloc_jax.simulate_batch` per
  (step count, reset timing) with ``S x R`` members: the batched simulator pays for a reset only
  in the members that reset in a step, where ``jax.vmap`` of a simulation would compute the
  reset pass for every member at every step (``lax.cond`` becomes a select under ``vmap``);
- the other terms and the reductions are vmapped over the starts.

The gradient over the starts is ``jax.grad`` of the sum of their losses (the starts do not
interact), so one compiled program computes every start's value and gradient.

:class:`Anneal` anneals the temperature of the :class:`cloc_jax.Smoothed` runs towards the hard
reset: ``T(step)`` decays geometrically from ``t_start`` to ``t_end`` over the first ``fraction``
of the steps and stays at ``t_end`` (a blend that is a hard reset for any crossing farther than
a few ``t_end`` steps from a graze partner). The temperature is an input of the compiled step,
so the schedule never recompiles; the best point is taken from the last phase only (losses at
different temperatures are not comparable).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import sine_steady_state
from ._loop import Loop
from ._references import Reference
from ._reset_timing import Smoothed, as_regularization, as_timing
from ._simulate import flow_bits, simulate_batch
from ._tune_params import as_param, check_finite_scalar
from ._tune_sim_terms import SimRequest
from ._tune_window import next_half_period, split_state, zoom_start

__all__ = ["Anneal", "LoopObjective", "LoopObjectiveFunction", "as_loop_dict", "loop_objective_function"]


@dataclasses.dataclass(frozen=True)
class Anneal:
    """Temperature schedule of the :class:`cloc_jax.Smoothed` runs of an objective (module docstring).

    Parameters
    ----------
    t_start : float
        Temperature at step 0, in steps, > 0 (default 1.0: graze pairs closer than a few steps
        are faded).
    t_end : float
        Temperature from ``fraction * steps`` on, in steps, ``0 < t_end <= t_start`` (default
        1e-3: a hard reset for every crossing farther than ~0.005 steps from a graze partner).
    fraction : float
        Part of the run over which the temperature decays, in (0, 1] (default 0.7); the best
        point is taken from the rest (from the last step when ``fraction = 1``).

    Raises
    ------
    ValueError
        A value outside its range.

    Examples
    --------
    >>> import cloc_jax
    >>> a = cloc_jax.Anneal(1.0, 0.01, 0.5)
    >>> [round(float(a.temperature(s, 100)), 4) for s in (0, 25, 50, 99)]
    [1.0, 0.1, 0.01, 0.01]
    """

    t_start: float = 1.0
    t_end: float = 1e-3
    fraction: float = 0.7

    def __post_init__(self):
        for name in ("t_start", "t_end", "fraction"):
            check_finite_scalar(f"Anneal {name}", getattr(self, name))
        if not 0 < self.t_end <= self.t_start:
            raise ValueError(f"Anneal needs 0 < t_end <= t_start, got t_start={self.t_start}, t_end={self.t_end}")
        if not 0 < self.fraction <= 1:
            raise ValueError(f"Anneal fraction must lie in (0, 1], got {self.fraction}")

    def temperature(self, step, steps: int):
        """``T`` at optimizer step ``step`` (traced or concrete) of a run of ``steps`` steps."""
        n = max(1.0, self.fraction * steps)
        x = jnp.clip(jnp.asarray(step, jnp.float64) / n, 0.0, 1.0)
        return self.t_start * (self.t_end / self.t_start) ** x

    def best_from(self, steps: int) -> int:
        """The first step whose loss counts for the best point."""
        return min(int(math.ceil(self.fraction * steps)), steps - 1)


def as_loop_dict(out) -> dict:
    """A builder's output as ``{name: Loop}`` (a plain Loop is named ``"loop"``)."""
    if isinstance(out, Loop):
        return {"loop": out}
    if isinstance(out, Mapping) and out and all(isinstance(v, Loop) for v in out.values()):
        return {str(k): v for k, v in out.items()}
    raise TypeError(f"the loop builder must return a cloc_jax.Loop or a dict of Loops, got {type(out).__name__}")


def _bls_start(loop, omega, warm):
    """The base linear loop's sinusoidal steady state under ``sin(omega t)`` (zero when not warm)."""
    return jnp.where(warm, sine_steady_state(loop, jnp.where(warm, omega, 0.0)), 0.0)


def _same_structure(loops) -> bool:
    leaves0, tdef = jax.tree_util.tree_flatten(loops[0])
    for lp in loops[1:]:
        lv, td = jax.tree_util.tree_flatten(lp)
        if td != tdef or any(jnp.shape(a) != jnp.shape(b) for a, b in zip(lv, leaves0)):
            return False
    return True


def run_requests(loops_b: Mapping[str, Loop], reqs, n_bits: int, temperature, regularization):
    """Every request for every start: ``[{signal: (S, n + 1) array, ...} per request]``.

    ``loops_b``: loops whose leaves carry a leading start axis ``S``. Requests with one step
    count and timing kind, and loops of one structure, run as one
    :func:`cloc_jax.simulate_batch` of ``S x R`` members. ``temperature`` (traced) replaces the
    temperature of smoothed requests when not None. Windows (``SimRequest.zoom``) run in a second
    pass, from their parents' states (the parents' batches then return their states)."""
    S = int(jnp.shape(jax.tree_util.tree_leaves(next(iter(loops_b.values())))[0])[0])
    out = [None] * len(reqs)
    parents = {r.zoom[0] for r in reqs if r.zoom}
    missing = [p for p in parents if p not in reqs]
    if missing:
        raise ValueError(f"a window's parent run is not among the requests: {missing[0]}")
    for zoom_pass in (False, True):
        groups: dict = {}
        for i, r in enumerate(reqs):
            if bool(r.zoom) == zoom_pass:
                key = (r.n_steps, r.method[0]) if temperature is not None else (r.n_steps, r.method)
                groups.setdefault(key + ((r.zoom[2],) if zoom_pass else ()), []).append(i)
        for key, idx in groups.items():
            # one batch per loop structure within the group
            by_struct: list = []
            for i in idx:
                for g in by_struct:
                    if _same_structure([loops_b[reqs[g[0]].loop], loops_b[reqs[i].loop]]):
                        g.append(i)
                        break
                else:
                    by_struct.append([i])
            for members in by_struct:
                rs = [reqs[i] for i in members]
                stacked = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=0),
                                                 *[loops_b[r.loop] for r in rs])

                def per(field, dtype=jnp.float64):
                    return jnp.repeat(jnp.asarray([getattr(r, field) for r in rs], dtype), S)

                omega, phase, dt, warm = per("omega"), per("phase"), per("dt"), per("warm", bool)
                if zoom_pass:
                    starts = [zoom_start(out[reqs.index(r.zoom[0])], r) for r in rs]
                    x0, amplitude, phase = (jnp.concatenate([s_[j] for s_ in starts], axis=0) for j in range(3))
                else:
                    x0, amplitude = jax.vmap(_bls_start)(stacked, omega, warm), jnp.ones(omega.shape[0])
                kind, t0 = rs[0].method
                if kind == "smooth":
                    timing = Smoothed(t0 if temperature is None else temperature)
                else:
                    timing = as_timing(kind)

                def simulate(x0, amplitude, phase, return_states):
                    # block=1: every step on its own. The block path makes the paper's 3-bandwidth value-and-gradient
                    # (4 starts) slower: 4.8 s against 1.7-2.1 s a call in session 8 (3.64 against 2.52 s in session
                    # 7), the value no faster (python -m benchmarks.tune_step_cost 50,100,200 4; the runs of 2400 steps
                    # cross in about half of the steps, so most blocks also run step by step). Cause in reverse mode
                    # not measured
                    refs = Reference(amplitude, omega, phase, None, kind="sine")
                    return simulate_batch(stacked, refs, rs[0].n_steps, dt, method=timing, regularization=regularization,
                                          n_bits=n_bits, checkpoint=False, delay=0.0, x0=x0, stacked=True, block=1,
                                          return_states=return_states)

                for _ in range(rs[0].zoom[2] if zoom_pass else 0):  # fixed-point passes towards the orbit
                    z_end = simulate(x0, amplitude, phase, True).states[:, -1]
                    x0, amplitude, phase = split_state(next_half_period(stacked, omega, dt * rs[0].n_steps, z_end))
                states = any(r in parents for r in rs)
                sim = simulate(x0, amplitude, phase, states)
                weight = jnp.where(sim.reset, sim.reset_weight, 0.0)
                fields = dict(t=sim.t, e=sim.e, r=sim.r, y=sim.y, dy=sim.dy, reset=sim.reset, reset_weight=weight,
                              n_extra=sim.n_extra, rl=sim.reset_signal)
                if states:
                    fields["states"] = sim.states
                for j, i in enumerate(members):
                    out[i] = {k: v[j * S:(j + 1) * S] for k, v in fields.items()}
    return out


@dataclasses.dataclass(frozen=True)
class LoopObjective:
    """A weighted sum of terms (each has ``weight`` and ``name``), evaluated for all starts at once.

    Terms that simulate (:class:`cloc_jax.TrackingTerm`, :class:`cloc_jax.StepTerm`,
    :class:`cloc_jax.ChatterTerm`) hand their runs to the objective, which runs the distinct
    ones of all terms and starts as one batch per (step count, timing) (module docstring).

    Parameters
    ----------
    terms : sequence of terms
        The terms of :mod:`cloc_jax._tune_terms` and :mod:`cloc_jax._tune_sim_terms` (or objects
        with the same interface), with distinct ``name`` and finite ``weight >= 0``; a tuple.
    n_bits : int, optional
        Size (in bits) of the simulator's flow table (static), shared by every simulation.
        Default None: fixed when the objective is prepared at the start point
        (:func:`cloc_jax.tune_loop` does this) as 3 + the most any run needs.
    anneal : Anneal, optional
        Temperature schedule of the terms' :class:`cloc_jax.Smoothed` runs (their own
        temperature is then ignored); default None: each term's temperature.
    regularization : Regularization, None or False
        The simulations' reset regularization (:class:`cloc_jax.Regularization`; None: the
        default, False: none).

    Raises
    ------
    ValueError
        Two terms with the same name, or a weight that is negative or not finite; an anneal
        schedule without a smoothed term.
    TypeError
        ``anneal`` not an :class:`Anneal`.
    """

    terms: tuple
    n_bits: int | None = None
    anneal: Anneal | None = None
    regularization: object = None

    def __post_init__(self):
        object.__setattr__(self, "terms", tuple(self.terms))
        if not self.terms:
            raise ValueError("a LoopObjective needs at least one term")
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"objective terms need distinct names, got {names} (set name=...)")
        for t in self.terms:
            check_finite_scalar(f"weight of term {t.name!r}", t.weight)
            if t.weight < 0:
                raise ValueError(f"weight of term {t.name!r} must be >= 0, got {t.weight}")
        if self.anneal is not None and not isinstance(self.anneal, Anneal):
            raise TypeError(f"anneal must be a cloc_jax.Anneal, got {type(self.anneal).__name__}")
        as_regularization(self.regularization)

    def _plan(self, loops):
        """The deduplicated requests and, per simulated term, the indices of its runs."""
        reqs: list[SimRequest] = []
        spans = {}
        for t in self.terms:
            if hasattr(t, "requests"):
                idx = []
                for r in t.requests(loops):
                    if r not in reqs:
                        reqs.append(r)
                    idx.append(reqs.index(r))
                spans[t.name] = idx
        return reqs, spans

    def batched_values(self, P: Mapping, loops_b: Mapping, temperature=None) -> dict:
        """Term name -> values ``(S,)`` for the parameter dict ``P`` and loops ``loops_b`` of ``S``
        starts (every leaf with a leading start axis); ``temperature`` (traced) for the smoothed runs."""
        template = jax.tree_util.tree_map(lambda a: a[0], dict(loops_b))
        reqs, spans = self._plan(template)
        sims = run_requests(loops_b, reqs, self.n_bits, temperature,
                            as_regularization(self.regularization)) if reqs else []
        out = {}
        for t in self.terms:
            if t.name in spans:
                runs = [sims[i] for i in spans[t.name]]
                out[t.name] = jax.vmap(lambda rs, p, lp, t=t: t.reduce(rs, p, lp))(runs, dict(P), dict(loops_b))
            else:
                out[t.name] = jax.vmap(lambda p, lp, t=t: t(p, lp))(dict(P), dict(loops_b))
        return out

    def values(self, p: Mapping, loops: Mapping, temperature=None) -> dict:
        """Term name -> value for one parameter set (:meth:`batched_values` with one start)."""
        add = lambda a: jnp.asarray(a)[None]  # noqa: E731
        P = {k: add(v) for k, v in p.items()}
        lb = {k: jax.tree_util.tree_map(add, v) for k, v in loops.items()}
        return {k: v[0] for k, v in self.batched_values(P, lb, temperature).items()}

    def total(self, values: Mapping):
        """The weighted sum of the term values (scalars or arrays over starts)."""
        return sum(t.weight * values[t.name] for t in self.terms)

    def prepared(self, loops) -> LoopObjective:
        """The objective validated against the builder's loops at the start point, ``n_bits`` fixed."""
        terms = tuple(t.prepared(loops) for t in self.terms)
        obj = dataclasses.replace(self, terms=terms)
        reqs, _ = obj._plan(loops)
        time_domain = [t.name for t in terms if hasattr(t, "requests") or type(t).__name__ == "StabilityTerm"]
        delayed = sorted(k for k, lp in loops.items() if float(lp.plant.delay) > 0)
        if time_domain and delayed:
            # the batched runs and closed_loop model no input delay: their numbers would be silently wrong
            raise ValueError(f"terms {time_domain} do not model the plant's input delay of loops {delayed}: give the "
                             "plant its delay as a rational (Pade) approximant (plant delay = 0), or use "
                             "frequency-domain terms only (PhaseMarginTerm, DFTrackingTerm, PhaseSlopeTerm)")
        if self.anneal is not None and not any(r.method[0] == "smooth" for r in reqs):
            raise ValueError("anneal needs a simulated term with method=Smoothed(...) (or 'smooth')")
        bits = self.n_bits
        if bits is None and reqs:
            bits = 3 + max(int(flow_bits(loops[r.loop], Reference(jnp.ones(()), jnp.asarray(r.omega),
                                                                  jnp.asarray(r.phase), None, kind="sine"), r.dt))
                           for r in reqs)
        return dataclasses.replace(obj, n_bits=bits)


@dataclasses.dataclass(frozen=True, eq=False)
class LoopObjectiveFunction:
    """The function :func:`cloc_jax.tune_loop` minimises, in the unconstrained coordinates ``u``.

    ``to_p(u)`` the parameter dict, ``values(u)`` per term, ``loss(u)`` the weighted sum (one
    start); ``batched_values(U)`` and :meth:`value_and_grad` ``(U, step)`` for all starts at once
    (what the optimizer calls: one compiled program). Two of them are equal when builder,
    objective (by its repr, which spells out every setting) and parameters are, so repeated runs
    of one problem reuse the compiled optimizer chunk.

    Attributes
    ----------
    names : tuple of str
        Parameter names, the order of ``u``.
    u0 : ndarray
        The start point.
    builder : callable
        ``p -> Loop | dict[str, Loop]``.
    objective : LoopObjective
        Prepared at the start point.
    specs : dict
        Name -> :class:`cloc_jax.Param`.
    steps : int
        Optimizer steps of the run (for the anneal schedule; 1 when not tuning).
    """

    names: tuple
    u0: np.ndarray
    builder: Callable
    objective: LoopObjective
    specs: dict
    steps: int = 1

    def _key(self):
        return (self.names, self.builder, repr(self.objective), repr(sorted(self.specs.items())), self.steps)

    def __eq__(self, other):
        return isinstance(other, LoopObjectiveFunction) and self._key() == other._key()

    def __hash__(self):
        try:
            return hash(self._key())
        except TypeError:  # an unhashable builder: identity
            return id(self)

    def to_p(self, u):
        return {n: self.specs[n].to_x(u[..., i]) for i, n in enumerate(self.names)}

    def temperature(self, step):
        a = self.objective.anneal
        return None if a is None else a.temperature(step, self.steps)

    def batched_values(self, U, temperature=None) -> dict:
        """Term name -> ``(S,)`` values at the rows of ``U`` (S, P)."""
        P = self.to_p(U)
        loops_b = jax.vmap(lambda p: as_loop_dict(self.builder(p)))(P)
        return self.objective.batched_values(P, loops_b, temperature)

    def values(self, u, temperature=None) -> dict:
        return {k: v[0] for k, v in self.batched_values(jnp.asarray(u)[None], temperature).items()}

    def loss(self, u):
        return self.objective.total(self.values(u))

    def __call__(self, u):
        return self.loss(u)

    def value_and_grad(self, U, step):
        """``(loss (S,), grad (S, P), aux)`` at the rows of ``U``, the temperature of optimizer step
        ``step``; ``aux`` (the engine's): ``{"terms": term name -> (S,) unweighted values, "params":
        parameter name -> (S,) values}``."""
        temperature = self.temperature(step)

        def total(U):
            vals = self.batched_values(U, temperature)
            tot = self.objective.total(vals)
            return jnp.sum(tot), (tot, vals)

        g, (tot, vals) = jax.grad(total, has_aux=True)(U)
        return tot, g, {"terms": vals, "params": self.to_p(U)}


@dataclasses.dataclass(frozen=True, eq=False)
class _LoopParams:
    """The builder for a plain ``Loop``: ``kp`` and/or ``gamma`` (one-state reset element) replaced."""

    loop: Loop
    names: tuple

    def __call__(self, p):
        lp = self.loop
        if "kp" in p:
            lp = lp.replace(kp=p["kp"])
        if "gamma" in p:
            lp = lp.replace(reset=dataclasses.replace(lp.reset, A_rho=jnp.reshape(p["gamma"], (1, 1))))
        return lp

    def __eq__(self, other):
        return isinstance(other, _LoopParams) and other.loop is self.loop and other.names == self.names

    def __hash__(self):
        return hash((id(self.loop), self.names))


def _loop_builder(loop: Loop, names):
    bad = [n for n in names if n not in ("kp", "gamma")]
    if bad:
        raise ValueError(f"a plain Loop can tune 'kp' and 'gamma' only (got {bad}); pass a builder function "
                         "p -> Loop for other parameters")
    if "gamma" in names and (loop.reset is None or loop.reset.n_states != 1):
        raise ValueError("'gamma' needs a loop with a one-state reset element")
    return _LoopParams(loop, tuple(names))




def loop_objective_function(loop_builder_or_loop, objective, params: Mapping, *, steps: int = 1) -> LoopObjectiveFunction:
    """The function :func:`cloc_jax.tune_loop` minimises (for inspection, gradient checks and custom
    optimisers): the objective prepared at the start point.

    Parameters
    ----------
    loop_builder_or_loop : callable or Loop
        As :func:`cloc_jax.tune_loop`.
    objective : LoopObjective or sequence of terms
        The objective.
    params : mapping name -> start value or :class:`cloc_jax.Param`
        The parameters.
    steps : int
        Optimizer steps of the run the function is for (the anneal schedule); default 1.

    Returns
    -------
    LoopObjectiveFunction
    """
    specs = {str(k): as_param(str(k), v) for k, v in params.items()}
    names = tuple(specs)
    builder = _loop_builder(loop_builder_or_loop, names) if isinstance(loop_builder_or_loop, Loop) \
        else loop_builder_or_loop
    if not callable(builder):
        raise TypeError("loop_builder_or_loop must be a Loop or a callable p -> Loop")
    if not isinstance(objective, LoopObjective):
        objective = LoopObjective(tuple(objective))
    loops0 = as_loop_dict(builder({k: jnp.asarray(s.start) for k, s in specs.items()}))
    objective = objective.prepared(loops0)
    u0 = np.array([specs[n].to_u(specs[n].start) for n in names])
    return LoopObjectiveFunction(names, u0, builder, objective, specs, int(steps))

