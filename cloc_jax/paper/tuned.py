"""The tuned CLOC that ships with the package, and the reader of tuned-parameter files.

``cloc_jax/data/tuned_paper_cloc.json`` is the output of ``python -m benchmarks.tune_paper_loop
--stage simulated --builtin`` (:func:`cloc_jax.tune_paper_cloc`, stage ``"simulated"``: Adam through
the simulator at 50, 100 and 200 Hz, then measured with the hard-reset simulator at dt <= 1e-5 s and
again at a quarter of every dt), so that ``reproduce`` shows a tuned design without re-running a
tuning job of several minutes.
"""

from __future__ import annotations

import os

import numpy as np

from .._checkpoint import read_json
from .design import OMEGA_L, PAPER

__all__ = ["BUILTIN_TUNED", "load_tuned", "tuned_params"]

#: Path of the loop-tuned CLOC shipped with the package (module docstring).
BUILTIN_TUNED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data",
                             "tuned_paper_cloc.json")


def load_tuned(path) -> dict:
    """CgLp parameters (rad/s) from a JSON file of tuned parameters.

    Parameters
    ----------
    path : path
        ``cloc-jax tune``'s ``tuned.json``, the dict of :func:`cloc_jax.tune_paper_cloc` saved
        as JSON, or ``{"params": {...}}`` / a flat dict with ``zeta, eta, gamma, kappa,
        omega_r, omega_f`` (``omega_l, M, N`` and the linear corners ``omega_d, omega_t,
        omega_i`` optional). :data:`BUILTIN_TUNED` is the shipped one.

    Returns
    -------
    dict
        ``zeta, eta, gamma, kappa, omega_r, omega_f, omega_l, M, N`` and whichever of
        ``omega_d, omega_t, omega_i`` the file has: keyword arguments of :func:`cloc_jax.paper_cloc`.

    Raises
    ------
    ValueError
        A parameter missing or out of range (frequencies and kappa > 0, -1 < gamma <= 1).
    """
    return tuned_params(read_json(path), path)


def tuned_params(d, path) -> dict:
    """:func:`load_tuned` on the parsed JSON ``d`` (``path`` names it in errors)."""
    p = d.get("params", d) if isinstance(d, dict) else None
    need = ("zeta", "eta", "gamma", "kappa", "omega_r", "omega_f")
    if not isinstance(p, dict) or any(k not in p for k in need):
        raise ValueError(f"{path}: expected the CgLp parameters {need} (under 'params' or at the top level)")
    out = {k: float(p[k]) for k in need}
    out["omega_l"] = float(p.get("omega_l", OMEGA_L))
    out["M"] = int(p.get("M", d.get("M", PAPER["M"])))
    out["N"] = int(p.get("N", d.get("N", PAPER["N"])))
    for k in ("omega_d", "omega_t", "omega_i"):  # the linear corners, where a loop tuner moved them
        if k in p:
            out[k] = float(p[k])
    bad = [k for k, v in out.items() if not np.isfinite(v) or (k != "gamma" and v <= 0)]
    if bad or not -1.0 < out["gamma"] <= 1.0:
        raise ValueError(f"{path}: parameters {bad or ['gamma']} out of range (frequencies and kappa > 0, "
                         f"-1 < gamma <= 1): {out}")
    return out
