"""The trade-off designs: the paper's CLOC tuned with one target weighted up, beside the built-in result.

The built-in tuned CLOC (:data:`cloc_jax.paper.tuned.BUILTIN_TUNED`) is one compromise of the
simulated objective (:func:`cloc_jax.paper.objectives.paper_objective`). Where a target cannot be met
together with the others, the report shows the trade-off: the best design found for that target
(the same tuning run with that target's term weighted up, or with another seed,
:data:`TRADEOFF_DESIGNS`) and what the other targets become for it. ``python -m benchmarks.tune_paper_tradeoffs`` tunes them and writes
:data:`BUILTIN_TRADEOFFS`; the report's ``tradeoffs`` stage measures them again with the hard-reset
simulator (:mod:`cloc_jax.paper.stages.tradeoffs`).
"""

from __future__ import annotations

import os

from .._checkpoint import read_json
from .objectives import SESSION12_WEIGHTS
from .tuned import tuned_params

__all__ = ["TRADEOFF_BASE", "TRADEOFF_DESIGNS", "BUILTIN_TRADEOFFS", "load_tradeoffs", "tradeoff_run_kw"]

#: name -> (the target it favours, the weights of :func:`cloc_jax.paper.objectives.paper_objective`
#: that differ from :data:`cloc_jax.paper.objectives.SESSION12_WEIGHTS`, the seed; the objective's
#: ``pid_combine="softmax"``: the built-in objective of sessions 12-19, :data:`TRADEOFF_BASE`). Same steps and
#: learning rate as the built-in result; ``few_resets_seed3`` is the built-in run's objective with
#: another seed (the run's outcome depends on its start: the four starts of seed 3 end with few
#: resets and low overshoot, at the price of tracking); ``chatter_depth`` adds the depth of the
#: extra crossing pairs to the chatter term (:func:`cloc_jax._tune_sim_terms.excess_lobes`), which
#: gives the count a gradient; ``depth_tracking`` is that run with the tracking term weighted up too
#: (eta moved with the tracking below the PID's), ``depth_tracking_os`` the same with the step
#: term against the PID's overshoot weighted up as well.
TRADEOFF_DESIGNS = {
    "few_resets": ("resets per period in steady sine tracking at most 4", {"chatter": 5.0}, 0),
    "tracking": ("||e||/||r|| at 1 Hz and bw/20 below the printed CLOC's", {"tracking": 12.0}, 0),
    "peak": ("simulated sensitivity peak below the PID's at every bandwidth", {"peak": 12.0}, 0),
    "few_resets_seed3": ("at most 4 resets per period with the overshoot below the PID's", {}, 3),
    "chatter_depth": ("zeta, eta and omega_r each moved >= 5 % (the chatter term with a gradient: the depth of "
                      "the extra crossing pairs)", {"chatter_depth": 10.0}, 0),
    "depth_tracking": ("zeta, eta and omega_r each moved >= 5 % with the tracking below the PID's (the chatter "
                       "depth with the tracking term weighted up)", {"chatter_depth": 10.0, "tracking": 8.0}, 0),
    "depth_tracking_os": ("||e||/||r|| at 1 Hz and bw/20 and the overshoot below the PID's with fewer resets than "
                          "the built-in run (the chatter depth with the tracking and PID-overshoot terms "
                          "weighted up)", {"chatter_depth": 10.0, "tracking": 8.0, "step_pid": 6.0}, 0),
}

#: What the trade-off runs pass to :func:`cloc_jax.tune_paper_cloc` besides a design's weights: the
#: objective they were tuned with (sessions 12-19's built-in one; the built-in result moved on in session
#: 20, :data:`cloc_jax.paper.objectives.DEFAULT_WEIGHTS`).
TRADEOFF_BASE = dict(weights=SESSION12_WEIGHTS, objective_kw={"pid_combine": "softmax", "window_s": 0.01})


def tradeoff_run_kw(name: str) -> dict:
    """``weights`` (every term's) and ``objective_kw`` of design ``name``'s run."""
    _, weights, _ = TRADEOFF_DESIGNS[name]
    return dict(weights=dict(TRADEOFF_BASE["weights"], **weights), objective_kw=dict(TRADEOFF_BASE["objective_kw"]))


#: Path of the trade-off designs shipped with the package (module docstring).
BUILTIN_TRADEOFFS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data",
                                 "tradeoff_paper_cloc.json")


def load_tradeoffs(path=BUILTIN_TRADEOFFS) -> dict:
    """``{name: {"favours": str, "weights": dict, "params": dict, ...}}`` from a trade-off file, each
    ``params`` checked by :func:`cloc_jax.paper.tuned.tuned_params`; ``{}`` when ``path`` does not exist.

    Parameters
    ----------
    path : path
        A file written by ``python -m benchmarks.tune_paper_tradeoffs``; default the shipped one,
        :data:`BUILTIN_TRADEOFFS`.

    Returns
    -------
    dict
        Design name -> its record (``favours``, ``weights``, ``params``, ``measured``, ``command``, ...).

    Raises
    ------
    ValueError
        A file without ``designs``, or a design whose parameters are missing or out of range.
    """
    if not os.path.exists(path):
        return {}
    d = read_json(path)
    designs = d.get("designs") if isinstance(d, dict) else None
    if not isinstance(designs, dict):
        raise ValueError(f"{path}: expected {{'designs': {{name: {{'params': ...}}}}}}")
    out = {}
    for name, rec in designs.items():
        if not isinstance(rec, dict):
            raise ValueError(f"{path}: design {name!r} is not a mapping")
        out[str(name)] = dict(rec, params=tuned_params(rec, f"{path}: design {name!r}"))
    return out
