"""The simulated stage's stable start (cloc_jax.paper.starts) against python-control's closed-loop poles."""

import math

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax.paper.design import paper_start
from cloc_jax.paper.starts import stable_start
from cloc_jax.paper.tuning import paper_cloc_builder, paper_tuning_problem

MARGIN = 2 * math.pi * 2.0  # the paper objective's stability margin (stability_margin_hz = 2)
BUILD = paper_cloc_builder()


def control_abscissa(params) -> dict:
    """Rightmost closed-loop pole of each bandwidth's base linear loop, by python-control (an independent
    computation: the controller's base linear system and the plant converted, closed with feedback)."""
    out = {}
    for k, lp in BUILD(params).items():
        C = cj.to_control(lp, which="controller", bls=True)
        P = cj.to_control(lp.plant)
        out[k] = float(np.max(control.feedback(C * P, 1).poles().real))
    return out


@pytest.fixture(scope="module")
def stable():
    p = paper_start()
    return p, stable_start(BUILD, p, margin=MARGIN, lower=p["kappa"] / math.exp(1.2), tol=1e-5)


def test_the_printed_cloc_is_unstable_at_50_hz_and_the_stable_start_only_lowers_kappa(stable):
    printed, s = stable
    ab = control_abscissa(printed)
    assert ab["50"] > 10.0 and ab["100"] < 0 and ab["200"] < 0  # +21.6, -16.1, -62.6 rad/s
    assert {k: v for k, v in s.items() if k != "kappa"} == {k: v for k, v in printed.items() if k != "kappa"}
    assert printed["kappa"] / math.exp(1.2) < s["kappa"] < printed["kappa"]


def test_the_stable_start_is_the_largest_kappa_with_every_pole_left_of_the_margin(stable):
    _, s = stable
    at = control_abscissa(s)
    assert max(at.values()) <= -MARGIN + 1e-6 * MARGIN, at
    above = control_abscissa({**s, "kappa": s["kappa"] * (1 + 5e-5)})
    assert max(above.values()) > -MARGIN, above  # a larger kappa violates the margin: the largest one


def test_a_start_that_already_meets_the_margin_is_returned_unchanged():
    p = {**paper_start(), "kappa": 0.8}
    assert max(control_abscissa(p).values()) < -MARGIN
    assert stable_start(BUILD, p, margin=MARGIN, lower=0.5) == p


@pytest.mark.parametrize("kw, match", [
    (dict(margin=1e4, lower=0.5), r"no kappa in \(0.5, 1.6.*\] makes every base linear loop.*-10000 rad/s"),
    (dict(margin=-1.0, lower=0.5), r"margin must be a finite number >= 0"),
    (dict(margin=MARGIN, lower=2.0), r"lower must be in \(0, start\['kappa'\]"),
    (dict(margin=MARGIN, lower=0.0), r"lower must be in \(0, start\['kappa'\]"),
])
def test_stable_start_refuses_what_it_cannot_do(kw, match):
    with pytest.raises(ValueError, match=match):
        stable_start(BUILD, paper_start(), n_grid=4, **kw)


@pytest.mark.parametrize("kw, err, match", [
    (dict(start="warm"), ValueError, r"start must be 'printed', 'stable' or a mapping"),
    (dict(start=3.0), TypeError, r"start must be 'printed', 'stable' or a mapping"),
    (dict(start="stable", stage="df"), ValueError, r"start='stable' applies to the simulated stage"),
    (dict(start="stable", free=("zeta", "eta")), ValueError, r"add 'kappa' to free"),
    (dict(start={"omega_f": 1e4}), ValueError, r"start\['omega_f'\] = 10000.0, but omega_f is held at .* add 'omega_f' to free"),
    (dict(start={"kp": 1.0}), ValueError, r"start: unknown parameter 'kp'"),
    (dict(start={"kappa": 10.0}), ValueError, r"start\['kappa'\] must lie inside its trust bounds \(0.48"),
    (dict(start={"zeta": "x"}), ValueError, r"start\['zeta'\] must be a number"),
])
def test_the_tuning_problem_names_a_bad_start_before_it_runs_anything(kw, err, match):
    kw = {"stage": "simulated", **kw}
    with pytest.raises(err, match=match):
        paper_tuning_problem(**kw)


def test_at_the_stable_start_the_50_hz_tracking_gradient_is_a_derivative(stable):
    """The printed 50 Hz loop (unstable base linear loop) tracks 1 Hz with ~100 resets a period: its
    tracking error is not smooth there, and its reverse-mode gradient is no derivative (central
    differences 34-38 % away at every h from 1e-4 to 1e-6, measured). At the stable start it resets
    twice a period: central differences agree to 2e-5 - 2e-4 (measured). One compiled program (value
    and gradient) serves the differences too; forward against reverse mode is test_tune_anneal's."""
    printed, s = stable
    term = cj.TrackingTerm({"50": (1.0,)}, loops=("50",), steps_per_period=800, n_periods=3)
    obj = cj.LoopObjective((term,)).prepared(BUILD(printed))

    def f(p):
        return obj.values(p, BUILD(p))["tracking"]

    vg = jax.jit(jax.value_and_grad(f))

    def fd_rel(p0, k, h=1e-5):
        p = {n: jnp.asarray(v) for n, v in p0.items()}
        d = h * p0[k]
        hi, lo = (float(vg({**p, k: jnp.asarray(p0[k] + sd)})[0]) for sd in (d, -d))
        g = float(vg(p)[1][k])
        return abs((hi - lo) / (2 * d) - g) / abs(g)

    for k in ("kappa", "zeta"):
        assert fd_rel(s, k) < 1e-3, k
        assert fd_rel(printed, k) > 0.05, k  # the reason for the stable start (if it stops holding, say why)


def test_a_whole_result_can_be_the_start_and_only_its_free_values_move_the_start():
    """A DF-stage result names every parameter: the simulated stage takes its free values and accepts the
    held ones (omega_f, omega_l: the printed values) without running anything else twice."""
    printed = paper_start()
    result = {**printed, "kappa": 1.1, "omega_d": printed["omega_d"] * 1.2, "omega_t": printed["omega_t"]}
    pr = paper_tuning_problem(stage="df", start=result, steps=1)
    got = {n: sp.start for n, sp in pr["specs"].items()}
    assert got == {**printed, "kappa": 1.1, "omega_d": printed["omega_d"] * 1.2}
    assert pr["out"]["start_from"] == "given"
    for n, sp in pr["specs"].items():  # the trust bounds stay the printed CLOC's
        if n not in ("gamma", "zeta", "eta"):
            assert sp.lower == pytest.approx(printed[n] / math.exp(1.2), rel=1e-12)
