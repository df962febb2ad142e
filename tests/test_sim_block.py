"""The block path of the simulator (``block``): a member whose reset signal stays on its side over a
block of steps takes the block as one product with precomputed ``Phi^j`` maps; a block with a sign
change (or a divergence, or the end of ``n_active``) runs step by step. Judge: the same batch with
``block=1`` (every step on its own), which ``tests/test_simulate.py`` checks against the
event-exact reference. Resets, their instants, the regularization's decisions, divergence steps
and gradients must agree; signals to rounding."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jit_call import jit_call

import cloc_jax as cj
from cloc_jax._pytree import replace

N_BITS = 24


@pytest.fixture(scope="module")
def cloc():
    return cj.paper_example("cloc", 100.0)


def _same(a, b, tol=1e-10, states=False):
    names = ("e", "y", "u", "reset_signal", "dy") + (("states",) if states else ())
    for name in names:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= tol * scale, (name, float(np.max(np.abs(x - y))))
    assert np.array_equal(np.asarray(a.reset), np.asarray(b.reset))
    # a slow crossing amplifies rounding in its instant (~1e-8 of a step on the paper's CLOC, see
    # cloc_jax._sim_core._reset_fn); the block products round differently from the steps (1e-13)
    np.testing.assert_allclose(np.asarray(a.reset_frac), np.asarray(b.reset_frac), rtol=0, atol=1e-7)
    assert np.array_equal(np.asarray(a.n_extra), np.asarray(b.n_extra))
    assert np.array_equal(np.asarray(a.suppressed), np.asarray(b.suppressed))
    assert np.array_equal(np.asarray(a.diverged_step), np.asarray(b.diverged_step))


# block 7 does not divide the chunk (a partial last block); block 16, the default, in the tests below
@pytest.mark.parametrize("block", [7])
def test_sine_batch_equals_step_by_step(cloc, block):
    # each frequency with its own dt; 7 does not divide the chunk: the chunk is rounded up to whole blocks
    f = np.array([20.0, 130.0, 300.0])
    dts = 1.0 / (512 * f)
    refs = [cj.sine(float(fi)) for fi in f]
    kw = dict(n_bits=N_BITS, return_states=True)
    a = jit_call(cj.simulate_batch, cloc, refs, 2048, dts, block=block, **kw)
    b = jit_call(cj.simulate_batch, cloc, refs, 2048, dts, block=1, **kw)
    _same(a, b, states=True)
    assert np.all(np.asarray(b.reset).sum(axis=1) >= 8)  # resets in many blocks


def test_step_batch_with_regularization_n_active_and_divergence(cloc):
    # a dwell time and a relative threshold (their state carried across blocks), members that
    # stop at n_active inside a block, and members that leave the bounds (diverged_step: |y| above
    # 2 x 0.765 = 1.53, which the step of kp x 0.8 reaches, 1.577, and the others do not)
    kps = np.asarray(cloc.kp) * np.array([0.8, 1.0, 1.25, 1.6])
    loops = [cloc.replace(kp=float(k)) for k in kps]
    reg = cj.Regularization(dwell=2e-4, band=0.0, relative=0.3)  # dwell longer than a block
    kw = dict(n_bits=N_BITS, regularization=reg, divergence_bound=0.765, n_active=np.array([3000, 1237, 3000, 2001]),
              delay=0.0)  # the stacked loops are traced under jit: no plant delay, said as a float
    a = jit_call(cj.simulate_batch, loops, cj.step(), 3000, 1e-5, block=16, **kw)
    b = jit_call(cj.simulate_batch, loops, cj.step(), 3000, 1e-5, block=1, **kw)
    _same(a, b)
    div = np.asarray(b.diverged_step)
    assert np.any(div >= 0) and np.any(div < 0), div  # both kinds in the batch
    assert int(np.asarray(b.suppressed).sum()) > 0  # the regularization decided something


def test_smooth_surrogate_equals_step_by_step(cloc):
    f = np.array([40.0, 250.0])
    dts = 1.0 / (400 * f)
    refs = [cj.sine(float(fi)) for fi in f]
    kw = dict(n_bits=N_BITS, method=cj.Smoothed(0.05))
    a = jit_call(cj.simulate_batch, cloc, refs, 1600, dts, block=16, **kw)
    b = jit_call(cj.simulate_batch, cloc, refs, 1600, dts, block=1, **kw)
    _same(a, b)
    np.testing.assert_allclose(np.asarray(a.reset_weight), np.asarray(b.reset_weight), rtol=0, atol=1e-9)


def test_gradients_equal_step_by_step(cloc):
    # reverse mode through the block products and the step-by-step blocks
    dt, n = 1.0 / (512 * 50.0), 1536

    def loss(p, block):
        rst = replace(cloc.reset, A_rho=cloc.reset.A_rho + p[1])  # the after-reset fraction (gamma)
        lp = cloc.replace(kp=p[0] * cloc.kp, reset=rst)
        out = cj.simulate_arrays(lp, cj.sine(50.0), n, dt, n_bits=N_BITS, delay=0.0, block=block)
        return jnp.mean(out.e[n // 2:] ** 2)

    p = jnp.array([1.0, 0.1])
    # two programs, not four: reverse mode is the transpose of the block path's own JVP (a wrong
    # block JVP makes g16 wrong too), and forward = reverse mode step by step is checked in
    # test_sim_gradients; so reverse mode with blocks against forward mode step by step covers both
    g16 = jax.jit(jax.grad(loss), static_argnums=1)(p, 16)
    fwd1 = jax.jit(jax.jacfwd(loss), static_argnums=1)(p, 1)
    assert np.all(np.isfinite(np.asarray(g16))) and np.all(np.abs(np.asarray(g16)) > 0)
    np.testing.assert_allclose(np.asarray(g16), np.asarray(fwd1), rtol=1e-8, atol=0)


@pytest.mark.parametrize("bad, err", [(0, ValueError), (-3, ValueError), (2.5, (TypeError, ValueError)),
                                      (True, (TypeError, ValueError))])
def test_bad_block_names_the_option(cloc, bad, err):
    with pytest.raises(err, match="block"):
        cj.simulate_arrays(cloc, cj.step(), 10, 1e-5, block=bad)
    with pytest.raises(err, match="block"):
        cj.simulate_batch([cloc, cloc], cj.step(), 10, 1e-5, block=bad)
    with pytest.raises(err, match="block"):
        cj.sensitivity_sweep(cloc, [10.0], block=bad)
