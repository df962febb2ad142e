"""The smooth part of the chatter term (``excess_lobes``): the depth of the reset signal's extra
crossing pairs, checked against a plain numpy walk over one period, for continuity where a pair
vanishes and for its gradient against central differences; and the term's option check."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax._tune_sim_terms import excess_lobes


def _numpy_lobes(rl, max_resets):
    """Independent: the resets are the sign changes of the samples; lobes by walking the period."""
    s = np.sign(rl)
    reset = np.zeros(rl.size, bool)
    reset[1:] = s[1:] * s[:-1] < 0
    reset[0] = s[0] * s[-1] < 0  # the period wraps
    idx = np.nonzero(reset)[0]
    n = idx.size
    if n <= max_resets:
        return 0.0, reset
    heights = []
    for a, b in zip(idx, np.roll(idx, -1)):
        part = np.abs(rl[a:b]) if b > a else np.abs(np.concatenate([rl[a:], rl[:b]]))
        heights.append(part.max())
    heights = np.sort(heights)
    k = -(-(n - int(max_resets)) // 2)  # each removed lobe merges its neighbours: two resets fewer
    return float(np.sum(np.sqrt(heights[:k] / heights[-1]))), reset


def _period(dip, p=400):
    """One period of a sine (two resets) with dips across zero: near its extremes, of depth about
    ``dip`` (a lobe of ~dip), and near +-0.5 (more crossing pairs, shallower lobes)."""
    t = np.arange(p) / p
    sine = lambda x: np.sin(2 * np.pi * x + 0.1)  # noqa: E731
    out = sine(t)
    for c, depth in ((0.234, dip), (0.734, dip), (0.40, dip / 3), (0.90, dip / 3)):
        out = out - (sine(c) + np.sign(sine(c)) * depth) * np.exp(-((t - c) / 0.02) ** 2)
    return out


@pytest.mark.parametrize("max_resets", [2, 4, 6])
def test_excess_lobes_matches_a_numpy_walk_over_the_period(max_resets):
    f = jax.jit(excess_lobes, static_argnums=2)
    for dip in (0.05, 0.2, 0.6):
        rl = _period(dip)
        want, reset = _numpy_lobes(rl, max_resets)
        assert reset.sum() >= 6
        # the simulator marks the step in which rl changes sign (sample k is its end)
        got = float(f(jnp.asarray(rl), jnp.asarray(reset), max_resets))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15), (dip, reset.sum())


def test_excess_lobes_falls_continuously_to_zero_as_a_pair_vanishes_and_its_gradient_is_right():
    # a sine with one dip across zero (two extra resets) of depth d: the measure is sqrt(d/max)
    p = 2000
    t = np.arange(p) / p

    def period(d):
        return np.sin(2 * np.pi * t + 0.1) + (1.0 + d) * np.exp(-((t - 0.734) / 0.02) ** 2)

    vals = []
    for d in (1e-2, 1e-3, 1e-4):
        rl = period(d)
        want, reset = _numpy_lobes(rl, 2)
        assert reset.sum() == 4
        vals.append(float(excess_lobes(jnp.asarray(rl), jnp.asarray(reset), 2)))
        assert vals[-1] == pytest.approx(want, rel=1e-12)
    np.testing.assert_allclose(vals, np.sqrt([1e-2, 1e-3, 1e-4]), rtol=0.05)  # sqrt(depth / 1): -> 0 with it
    # gradient in rl against central differences of the same measure (resets held)
    rl = jnp.asarray(period(1e-2))
    reset = jnp.asarray(_numpy_lobes(np.asarray(rl), 2)[1])
    direction = jnp.asarray(np.cos(3 * np.pi * t) + 0.5)
    g = jax.grad(lambda x: excess_lobes(x, reset, 2))(rl)
    h = 1e-7
    fd = (excess_lobes(rl + h * direction, reset, 2) - excess_lobes(rl - h * direction, reset, 2)) / (2 * h)
    assert float(jnp.dot(g, direction)) == pytest.approx(float(fd), rel=1e-5)
    assert float(excess_lobes(rl, reset, 4)) == 0.0  # no more resets than allowed: nothing
    # a lobe of height 0 (two resets with only zero samples between them) adds 0, not sqrt(1)
    flat = jnp.asarray([1.0, 1.0, -1.0, 0.0, 0.0, 1.0, -1.0, -1.0])
    marks = jnp.asarray([False, False, True, True, False, True, True, False])
    assert float(excess_lobes(flat, marks, 2)) == 0.0
    assert float(excess_lobes(flat, marks, 0)) == pytest.approx(1.0)  # then the next lowest: 1/1


def test_chatter_depth_must_be_non_negative():
    term = cj.ChatterTerm({"a": (10.0,)}, depth=-1.0)
    with pytest.raises(ValueError, match="depth"):
        term.prepared(["a"])
