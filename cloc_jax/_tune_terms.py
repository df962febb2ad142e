"""Objective terms of the loop tuner that need no simulation, and what every term shares.

A term is a frozen dataclass with ``name`` and ``weight``; :meth:`prepared` validates it against
the loops the builder returns (at the start point) and returns it; :meth:`__call__` ``(p, loops)``
is its value for one parameter set, pure jnp (the objective vmaps it over the starts).

- :class:`PhaseSlopeTerm`: the CgLp phase-slope loss of :func:`cloc_jax.tune_cglp`;
- :class:`PhaseMarginTerm`: ``relu(target - PM)^2`` (deg^2), the DF phase margin at the crossover
  found by Newton, the implicit derivative carried by one last step (:func:`phase_margin_implicit`);
- :class:`DFTrackingTerm`: ``ln |1/(1 + L_1)|``, the describing-function estimate of
  ``||e||_2/||r||_2`` (first harmonic only);
- :class:`StabilityTerm`: ``relu((alpha + margin)/scale)^2`` with ``alpha`` the spectral abscissa of
  the base linear loop (its closed-loop flow matrix), for each loop: a design whose base linear
  loop is unstable is penalized (a reset loop can be stable then, but the H_beta test and the
  describing functions assume a stable base linear system).

The simulated terms live in :mod:`cloc_jax._tune_sim_terms`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from ._closed_loop import closed_loop
from ._frd import require_state_space
from ._linalg import spectral_abscissas
from ._loop import Loop
from ._tune_cglp import _make_problem
from ._validate import check_positive

__all__ = [
    "DFTrackingTerm",
    "FrequencySet",
    "PhaseMarginTerm",
    "PhaseSlopeTerm",
    "StabilityTerm",
    "combine_values",
    "phase_margin_implicit",
    "select_loops",
]


def select_loops(loops: Mapping[str, Loop], keys) -> list:
    """The loop names a term reads (all when ``keys`` is None), checked against the builder's."""
    if keys is None:
        return list(loops)
    keys = [keys] if isinstance(keys, str) else list(keys)
    missing = [k for k in keys if k not in loops]
    if missing:
        raise ValueError(f"objective term names loop(s) {missing}, but the builder returned {list(loops)}")
    return keys


COMBINES = ("mean", "softmax", "hinge")


def combine_values(v, combine: str, temperature, at: float = 0.0):
    """The per-run values ``v`` as one number: their mean; a soft maximum
    ``T (logsumexp(v / T) - ln n)`` (-> max as ``T`` -> 0, mean + O(1/T) as ``T`` grows); or
    (``"hinge"``, a constraint) the sum of smooth hinges ``T ln(1 + e^((v - at) / T))`` (-> the sum
    of ``max(v - at, 0)`` as ``T`` -> 0): each run costs what it exceeds ``at`` by (the value of a
    run that is as good as its reference), a run below it almost nothing (``T ln 2`` at ``at``)."""
    if combine == "softmax":
        return temperature * (jax.nn.logsumexp(v / temperature) - math.log(v.shape[0]))
    if combine == "hinge":
        return temperature * jnp.sum(jax.nn.softplus((v - at) / temperature))
    return jnp.mean(v)


class FrequencySet:
    """Shared by the terms that evaluate loops at reference frequencies (``freqs_hz``, ``loops``,
    ``reference``, ``combine``, ``temperature`` fields): which loop at which frequencies, and the
    reference values their logarithms are taken against."""

    def freqs(self, loops):
        """``[(loop name, (f1, f2, ...)), ...]`` in Hz."""
        if isinstance(self.freqs_hz, Mapping):
            keys = select_loops(loops, self.loops if self.loops is not None else tuple(self.freqs_hz))
            missing = [k for k in keys if k not in self.freqs_hz]
            if missing:
                raise ValueError(f"{type(self).__name__} freqs_hz has no frequencies for loop(s) {missing}")
            return [(k, tuple(float(f) for f in self.freqs_hz[k])) for k in keys]
        return [(k, tuple(float(f) for f in self.freqs_hz)) for k in select_loops(loops, self.loops)]

    def refs(self, loops):
        """One reference value per (loop, frequency), in the order of :meth:`freqs`."""
        out = []
        for k, fs in self.freqs(loops):
            if self.reference is None:
                out += [1.0] * len(fs)
                continue
            ref = self.reference[k]
            ref = [float(ref)] * len(fs) if isinstance(ref, (int, float)) else [float(v) for v in ref]
            out += ref
        return out

    def check_frequencies(self, loops):
        fr = self.freqs(loops)
        if self.combine not in COMBINES:
            raise ValueError(f"{type(self).__name__} combine must be one of {COMBINES}, got {self.combine!r}")
        if self.combine != "mean":
            check_positive("temperature", self.temperature)
        if self.combine == "hinge" and self.reference is None:
            raise ValueError(f"{type(self).__name__} combine='hinge' needs a reference (the ratio each run has to "
                             "stay below)")
        for f in (f for _, fs in fr for f in fs):
            check_positive("freqs_hz", f, unit="Hz")
        if self.reference is not None:
            refs = self.refs(loops)
            if len(refs) != sum(len(fs) for _, fs in fr) or not all(math.isfinite(v) and v > 0 for v in refs):
                raise ValueError(f"{type(self).__name__} reference must give one positive ratio per loop (or per "
                                 "loop and frequency)")


@dataclasses.dataclass(frozen=True)
class PhaseSlopeTerm:
    """The CgLp phase-slope loss of :func:`cloc_jax.tune_cglp` (deg^2 + dB^2 + %^2 terms, its
    default weights unless ``weights``) on ``[omega_l, omega_h]`` for ``s^(j beta)``.

    It reads the parameters ``zeta, eta, gamma, omega_r, kappa, omega_f`` (tuned or fixed; a
    missing one is a ValueError) and, if present, ``omega_l`` (the first corner of ``Q``; the
    band stays this term's ``omega_l``) from the parameter dict, not from the loops; the loss
    uses 41 band points and 11 harmonic points, as :func:`cloc_jax.tune_cglp`'s defaults.

    Parameters
    ----------
    omega_l, omega_h : float
        Band in rad/s, ``0 < omega_l < omega_h``.
    beta : float
        Target imaginary order, > 0.
    M, N : int
        Numbers of zeros and poles of ``Q`` (static), ``M <= N``; they must match the
        builder's shaping filter. The band, ``beta``, ``M`` and ``N`` are not validated by the
        term.
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    weights : tuple
        ``(name, value)`` pairs overriding :data:`cloc_jax._tune_cglp.DEFAULT_WEIGHTS`
        (names ``phase``, ``gain``, ``harmonics``, ``level``; a tuple so that the term stays
        hashable); default ``()``: the defaults.
    name : str
        Key of the term in the result's ``terms``; default ``"phase_slope"``.
    """

    omega_l: float
    omega_h: float
    beta: float
    M: int
    N: int
    weight: float = 1.0
    weights: tuple = ()
    name: str = "phase_slope"

    def __call__(self, p, loops):
        prob = _make_problem(self.omega_l, self.omega_h, self.beta, self.M, self.N, dict(self.weights) or None, 0.0,
                             41, 11, 1e6 * self.omega_h)
        need = ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_f")
        missing = [k for k in need if k not in p]
        if missing:
            raise ValueError(f"PhaseSlopeTerm needs the parameters {missing} (tuned or fixed)")
        return prob.weighted(prob.terms_at(*(p[k] for k in need), omega_l=p.get("omega_l")))

    def prepared(self, loops):
        return self


def phase_margin_implicit(loop: Loop, omega0, iters: int = 8):
    """``(pm_deg, omega_c)`` of ``loop``'s DF at the gain crossover found by Newton from ``omega0``
    (rad/s), as :func:`cloc_jax.crossover_newton`, but cheap to differentiate: the Newton
    iterations run in a ``fori_loop`` on stop-gradient values, and one last step
    ``log w* = log w - f(log w)/f'`` (``f = log|L_1|``, ``f'`` held) carries the implicit-function
    derivative ``d log w*/d theta = -(df/d theta)/f'`` exactly at the root. Differentiating
    ``crossover_newton`` itself (Newton iterations through ``jvp``: second-order AD) compiles
    about 10x slower (measured 110 s vs 11 s for a step simulation's gradient here)."""
    from ._loop import open_loop_hosidf_unchecked

    def f(lp, lw):
        return jnp.log(jnp.abs(open_loop_hosidf_unchecked(lp, jnp.exp(lw), 1)))

    ls = jax.lax.stop_gradient(loop)

    def newton(_, lw):
        val, slope = jax.jvp(lambda x: f(ls, x), (lw,), (jnp.ones_like(lw),))
        return lw - val / slope

    lw = jax.lax.fori_loop(0, iters, newton, jnp.log(jnp.asarray(omega0, jnp.float64)))
    slope = jax.jvp(lambda x: f(ls, x), (lw,), (jnp.ones_like(lw),))[1]
    lw_star = lw - f(loop, lw) / slope  # implicit step (f = 0 at the root)
    w = jnp.exp(lw_star)
    L = open_loop_hosidf_unchecked(loop, w, 1)
    return jnp.degrees(jnp.angle(-L)), w


@dataclasses.dataclass(frozen=True)
class PhaseMarginTerm:
    """``relu(target_deg - PM)^2`` (deg^2) with PM the DF phase margin of loop ``loop`` at the
    crossover found by Newton from ``omega0`` (rad/s) (:func:`phase_margin_implicit`).

    Parameters
    ----------
    target_deg : float
        Phase margin below which the term is positive, degrees.
    loop : str
        Name of the loop in the builder's dict (``"loop"`` when the builder returns one
        ``Loop``).
    omega0 : float
        Start of the Newton search (in ``log omega``) for the gain crossover, rad/s, > 0;
        choose it near the expected crossover (not validated: a bad start gives a NaN or
        another crossing).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    name : str
        Key of the term in the result's ``terms``; default ``"phase_margin"`` (give distinct
        names to several phase-margin terms).
    """

    target_deg: float
    loop: str
    omega0: float
    weight: float = 1.0
    name: str = "phase_margin"

    def pm(self, loops):
        return phase_margin_implicit(loops[self.loop], self.omega0)[0]

    def __call__(self, p, loops):
        return jax.nn.relu(self.target_deg - self.pm(loops)) ** 2

    def prepared(self, loops):
        select_loops(loops, self.loop)
        return self


@dataclasses.dataclass(frozen=True)
class DFTrackingTerm(FrequencySet):
    """``ln |1/(1 + L_1(j 2 pi f))|``, the describing-function estimate of ``||e||_2/||r||_2`` for
    ``r = sin(2 pi f t)`` (first harmonic only: no simulation, cheap to compile), combined over
    loops and frequencies as :class:`cloc_jax.TrackingTerm` (same ``freqs_hz``, ``loops``,
    ``reference``, ``combine``, ``temperature``). It neglects the higher harmonics of the reset,
    so it is a good guide only while the reset stays moderate; judge the result with the simulator.

    Parameters
    ----------
    freqs_hz : sequence of float or mapping
        Frequencies in Hz, > 0: a tuple for every loop in ``loops``, or a mapping loop name ->
        tuple of frequencies.
    loops : tuple of str, optional
        Loop names; default None: every loop of the builder (with a mapping ``freqs_hz``: its
        keys).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    reference : mapping, optional
        Loop name -> reference ``|S_1|`` (one number, or a tuple with one per frequency), > 0;
        each value becomes ``ln(|S_1| / reference)``. Default None: plain ``ln |S_1|``.
    combine : str
        ``"mean"`` (default), ``"softmax"`` (smooth maximum over loops and frequencies) or
        ``"hinge"`` (a constraint: each ``ln`` ratio below 0; needs a ``reference``).
    temperature : float
        Temperature of ``"softmax"`` and ``"hinge"``, > 0; default 0.05.
    name : str
        Key of the term in the result's ``terms``; default ``"tracking_df"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    reference: object = None
    combine: str = "mean"
    temperature: float = 0.05
    name: str = "tracking_df"

    def __call__(self, p, loops):
        from ._loop import open_loop_hosidf_unchecked

        vals = []
        refs = iter(self.refs(loops))
        for k, fs in self.freqs(loops):
            for f in fs:
                L = open_loop_hosidf_unchecked(loops[k], jnp.asarray(2 * math.pi * f), 1)
                vals.append(-jnp.log(jnp.abs(1.0 + L)) - math.log(next(refs)))  # e/r ~ S_1 = 1/(1 + L_1), DF
        return combine_values(jnp.stack(vals), self.combine, self.temperature)

    def prepared(self, loops):
        self.check_frequencies(loops)
        return self


@dataclasses.dataclass(frozen=True)
class StabilityTerm:
    """``sum over loops of relu((alpha + margin) / scale)^2``, ``alpha = max Re eig(A)`` the spectral
    abscissa of each loop's base linear system (the flow matrix of :func:`cloc_jax.closed_loop`):
    positive while some base linear loop has a pole right of ``-margin``.

    The eigenvalue derivative is that of a simple eigenvalue (:func:`cloc_jax._linalg.spectral_abscissas`:
    ``u^H dA v / u^H v``): defined wherever the rightmost pole is simple, which holds except on a set
    of measure zero.

    Parameters
    ----------
    loops : tuple of str, optional
        Loop names; default None: every loop of the builder.
    margin : float
        Required distance of every pole from the imaginary axis, rad/s (finite; default 0:
        stable). Negative allows that much instability.
    scale : float
        Unit of ``alpha + margin`` in the penalty, rad/s, > 0 (default 1).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    name : str
        Key of the term in the result's ``terms``; default ``"stability"``.
    """

    loops: tuple | None = None
    margin: float = 0.0
    scale: float = 1.0
    weight: float = 1.0
    name: str = "stability"

    def abscissa(self, loops):
        """``{name: max Re eig(A_BLS)}`` (rad/s)."""
        names = list(select_loops(loops, self.loops))
        # one batched LAPACK call per matrix shape, one after the other, and a derivative without
        # LAPACK: batched eigvals of every loop side by side can hang XLA:CPU (cloc_jax._linalg)
        return dict(zip(names, spectral_abscissas([closed_loop(loops[k]).A for k in names])))

    def __call__(self, p, loops):
        a = jnp.stack(list(self.abscissa(loops).values()))
        return jnp.sum(jax.nn.relu((a + self.margin) / self.scale) ** 2)

    def prepared(self, loops):
        for k in select_loops(loops, self.loops):  # refused when the objective is built, not at its first value
            require_state_space(loops[k].plant, "StabilityTerm (the base linear loop's poles)")
        if not math.isfinite(float(self.margin)):
            raise ValueError(f"StabilityTerm margin must be a finite number of rad/s, got {self.margin!r}")
        check_positive("scale", self.scale, unit="rad/s")
        return self
