"""Where the paper's loop tuning starts: the printed CLOC, or the printed CLOC made base-linear stable.

The printed CLOC (kappa = :func:`cloc_jax.default_kappa`, about 1.62) has an unstable base
linear loop at 50 Hz (spectral abscissa +21.6 rad/s). Reset stabilizes it, but into a sustained
oscillation of the reset signal: in sine tracking at 1 Hz the 50 Hz loop resets ~100 times a
period (2 at kappa = 1; measured, README "What we found"). A simulated objective evaluated there
is not smooth: each of those resets moves with the parameters, appears and disappears, and the
reverse- and forward-mode gradients of the tracking term disagree by 3-8 % (two compiled programs
round differently and follow different reset sequences). The simulated stage can therefore start
from :func:`stable_start`: the printed CLOC with kappa (the lead's corner shift, which moves the
base linear loop's poles most) lowered, by bisection on the exact eigenvalues of the base linear
closed loops (:meth:`cloc_jax.StabilityTerm.abscissa`), to the largest value for which every bandwidth's
poles lie left of the objective's stability margin. The trust bounds and the references of the
relative terms stay those of the printed CLOC.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax.numpy as jnp
import numpy as np

from .._tune_objective import as_loop_dict
from .._tune_terms import StabilityTerm

__all__ = ["bls_abscissa", "stable_start"]


def bls_abscissa(builder: Callable, params: Mapping) -> dict:
    """``{loop name: max Re eig(A)}`` of each base linear closed loop of ``builder(params)``, rad/s: the
    abscissas of :meth:`cloc_jax.StabilityTerm.abscissa`, the stability term's own computation."""
    loops = as_loop_dict(builder({k: jnp.asarray(v) for k, v in params.items()}))
    return {k: float(a) for k, a in StabilityTerm().abscissa(loops).items()}


def stable_start(builder: Callable, start: Mapping, *, margin: float, lower: float, name: str = "kappa",
                 tol: float = 1e-4, n_grid: int = 24) -> dict:
    """``start`` with ``start[name]`` lowered until every base linear loop's poles lie left of ``-margin``.

    The largest value in ``(lower, start[name]]`` (searched from the top on a geometric grid of
    ``n_grid`` points above ``lower``, then bisected to a relative ``tol``) with ``max Re eig <= -margin`` for
    every loop of ``builder``; ``start`` unchanged when it already satisfies it.

    Parameters
    ----------
    builder : callable
        ``p -> {name: Loop}`` (e.g. :func:`cloc_jax.paper.tuning.paper_cloc_builder`).
    start : mapping
        The parameters, including ``name``.
    margin : float
        Required distance of every pole from the imaginary axis, rad/s (>= 0): the objective's
        :class:`cloc_jax.StabilityTerm` margin, so that the start pays no stability penalty.
    lower : float
        Open lower bound, 0 < lower < ``start[name]`` (the trust bound; the result lies above it).
    name : str
        The parameter lowered; default ``"kappa"``.

    Returns
    -------
    dict
        A copy of ``start`` with ``name`` replaced (a float).

    Raises
    ------
    ValueError
        ``margin`` < 0, ``lower`` not in ``(0, start[name])``, or no value down to ``lower``
        makes every base linear loop stable with that margin (the message gives the abscissas at
        ``lower``).
    """
    if not np.isfinite(margin) or margin < 0:
        raise ValueError(f"margin must be a finite number >= 0 rad/s, got {margin!r}")
    top = float(start[name])
    if not (0 < lower < top):
        raise ValueError(f"lower must be in (0, start[{name!r}] = {top:g}), got {lower!r}")

    def worst(v):
        return max(bls_abscissa(builder, {**start, name: v}).values())

    if worst(top) <= -margin:
        return dict(start)
    grid = np.geomspace(top, lower, n_grid + 1)[1:-1]
    bad = top
    for v in grid:
        if worst(float(v)) <= -margin:
            good = float(v)
            break
        bad = float(v)
    else:
        ab = bls_abscissa(builder, {**start, name: float(grid[-1])})
        raise ValueError(f"no {name} in ({lower:g}, {top:g}] makes every base linear loop's poles lie left of "
                         f"-{margin:g} rad/s (abscissas at {name} = {grid[-1]:g}: "
                         + ", ".join(f"{k}: {a:+.3g}" for k, a in ab.items()) + " rad/s)")
    while bad - good > tol * good:
        mid = 0.5 * (good + bad)
        if worst(mid) <= -margin:
            good = mid
        else:
            bad = mid
    return {**start, name: good}
