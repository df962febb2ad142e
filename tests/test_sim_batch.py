"""simulate_batch: a batch gives every member exactly what its own run gives, through one compiled
program, and the vmap route shares the reset decision (axis_name). Option checks of the simulator.

The reset pass runs only for the members that fire in a step, in blocks of ``slots`` members,
as many blocks as needed. The cases below exercise one block, a full block and several blocks
(identical members fire together)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_counter import backend_compiles
from jit_call import jit_call

import cloc_jax as cj

N_BITS = 24

# The judge of every batch member: its own single run, simulate_arrays traced under one jit (dt, x0
# and n_active traced, as the batch traces them): the inline path, not the program it dispatches to
# when called on concrete values. The loop is traced too, so its plant delay must be given:
# delay=0.0, the paper plant's (none).
_single = functools.partial(jax.jit(cj.simulate_arrays, static_argnames=("n_steps", "n_bits", "delay")), delay=0.0)


@pytest.fixture(scope="module")
def cloc():
    return cj.paper_example("cloc", 100.0)


def _members_equal(batch, singles, tol=1e-10):
    for i, one in enumerate(singles):
        for name in ("e", "y", "u", "reset_signal"):
            a, b = np.asarray(getattr(batch, name)[i]), np.asarray(getattr(one, name))
            assert np.max(np.abs(a - b)) <= tol * max(1.0, np.max(np.abs(b))), (i, name)
        assert np.array_equal(np.asarray(batch.reset[i]), np.asarray(one.reset)), i
        np.testing.assert_allclose(np.asarray(batch.reset_frac[i]), np.asarray(one.reset_frac), atol=tol)
        assert int(batch.n_extra[i].sum()) == int(one.n_extra.sum())


def test_batch_of_frequencies_each_with_its_dt_equals_single_runs(cloc):
    f = np.array([20.0, 50.0, 50.0, 50.0, 130.0, 130.0, 300.0])  # identical members fire together
    dts = 1.0 / (512 * f)
    refs = [cj.sine(float(fi)) for fi in f]
    n = 2048
    out = jit_call(cj.simulate_batch, cloc, refs, n, dts, n_bits=N_BITS, slots=2)
    assert out.e.shape == (f.size, n + 1)
    singles = [_single(cloc, r, n_steps=n, dt=float(d), n_bits=N_BITS) for r, d in zip(refs, dts)]
    _members_equal(out, singles)
    assert all(int(o.reset.sum()) >= 8 for o in singles)
    fires = np.asarray(out.reset).sum(axis=0)
    assert fires.max() > 2  # several blocks of 2 in one step
    assert np.any(fires == 1) and np.any(fires == 2)  # a partial and a full block


def test_batch_of_parameter_sets_equals_single_runs_and_warm_starts(cloc):
    kps = np.asarray(cloc.kp) * np.array([0.7, 1.0, 1.4])
    loops = [cloc.replace(kp=float(k)) for k in kps]
    x0 = np.zeros((3, cj.closed_loop(cloc).n_states))
    x0[1, 0] = 1e-3
    out = jit_call(cj.simulate_batch, loops, cj.step(), 1500, 1e-5, n_bits=N_BITS, x0=x0,
               n_active=np.array([1500, 1200, 900]), delay=0.0)  # stacked under jit: the delay as a float
    singles = [_single(lp, cj.step(), n_steps=1500, dt=1e-5, n_bits=N_BITS, x0=x0[i], n_active=na)
               for i, (lp, na) in enumerate(zip(loops, (1500, 1200, 900)))]
    _members_equal(out, singles)
    assert np.all(np.asarray(out.y[2, 901:]) == np.asarray(out.y[2, 900]))  # held after n_active


def test_vmap_with_axis_name_equals_the_batch(cloc):
    f = np.array([30.0, 80.0, 200.0])
    dts = jnp.asarray(1.0 / (512 * f))
    refs = cj.Reference(jnp.ones(3), jnp.asarray(2 * np.pi * f), jnp.zeros(3), None, kind="sine")
    batch = jit_call(cj.simulate_batch, cloc, [cj.sine(float(fi)) for fi in f], 1024, dts, n_bits=N_BITS)

    def one(ref, dt):
        return cj.simulate_arrays(cloc, ref, 1024, dt, n_bits=N_BITS, delay=0.0, axis_name="members")

    vm = jax.jit(jax.vmap(one, axis_name="members"))(refs, dts)
    np.testing.assert_allclose(np.asarray(vm.e), np.asarray(batch.e), rtol=0, atol=1e-12)
    assert np.array_equal(np.asarray(vm.reset), np.asarray(batch.reset))


def test_called_on_concrete_values_one_compiled_program_serves_every_call(cloc):
    # outside any transformation simulate_batch and simulate_arrays dispatch to a compiled program
    # (eagerly each call used to trace and compile its scan again, seconds a call); it gives what the
    # traced inline path gives, and other values of the same structure compile nothing
    f = np.array([40.0, 90.0, 210.0])
    dts = 1.0 / (256 * f)
    refs = [cj.sine(float(fi)) for fi in f]
    other = cj.paper_cloc(140.0, zeta=3.0, eta=8.0, gamma=0.2, kappa=1.2)
    eager = cj.simulate_batch([cloc, other, cloc], refs, 1024, dts, n_bits=N_BITS)
    one = cj.simulate_arrays(other, refs[1], 1024, dts[1], n_bits=N_BITS)  # the one-member program
    _members_equal(jax.tree_util.tree_map(lambda a: a[1:2], eager), [one])
    f2 = np.array([25.0, 60.0, 333.0])
    with backend_compiles() as names:
        b2 = cj.simulate_batch([other, cloc, other], [cj.sine(float(fi)) for fi in f2], 1024, 1.0 / (300 * f2),
                               n_bits=N_BITS)
        o2 = cj.simulate_arrays(cloc, cj.sine(70.0), 1024, 1.0 / (300 * 70.0), n_bits=N_BITS)
    assert names == [], names
    assert np.all(np.asarray(b2.reset).sum(axis=1) >= 4) and int(np.asarray(o2.reset).sum()) >= 4
    # against the traced inline path, with a plant input delay (its ring buffer decided on the host)
    tau = 2.5e-4
    delayed = cloc.replace(plant=cj.ss(cloc.plant.A, cloc.plant.B, cloc.plant.C, cloc.plant.D, delay=tau))
    e1 = cj.simulate_batch(delayed, cj.step(), 800, np.array([1e-5, 2e-5]), n_bits=N_BITS)
    t1 = jit_call(cj.simulate_batch, delayed, cj.step(), 800, np.array([1e-5, 2e-5]), n_bits=N_BITS, delay=tau)
    _members_equal(e1, [jax.tree_util.tree_map(lambda a: a[i], t1) for i in range(2)], tol=1e-12)
    assert int(np.asarray(e1.reset).sum()) >= 4


def test_simulate_shares_its_program_across_loops_of_one_structure(cloc):
    cj.simulate(cloc, cj.step(), 0.003, 1e-5, n_bits=N_BITS)
    other = cj.paper_cloc(140.0, zeta=3.0, eta=8.0, gamma=0.2, kappa=1.2)
    with backend_compiles() as names:
        r1 = cj.simulate(other, cj.step(), 0.003, 1e-5, n_bits=N_BITS)
        r2 = cj.simulate(cloc, cj.sine(37.0), 0.0029, 1.1e-5, n_bits=N_BITS, method=cj.Smoothed(0.05))
    assert r1.n_resets >= 1 and r2.t.size > 100
    sim = [n for n in names if "simulate" in n]
    # another loop of the same structure, another dt, step -> sine reference, horizon in the same
    # bucket: at most the smoothed strategy's own program
    assert len(sim) <= 1, names
    with backend_compiles() as names:  # the counter sees a new structure
        cj.simulate(cj.paper_example("pid"), cj.step(), 0.003, 1e-5, n_bits=N_BITS)
    assert any("simulate" in n for n in names), names


def test_simulate_shares_its_program_across_the_flow_bits_a_dt_needs(cloc):
    """The flow table's static size is rounded up to a multiple of 8 binary sub-steps: the paper's
    CLOC at dt = 10 us (16 sub-steps) and 2.5 us (14) runs one program, and the finer run gives
    what a table of exactly the 14 it needs gives (the traced path, n_bits = 14)."""
    dts = (1e-5, 2.5e-6)
    need = [cj.flow_bits(cloc, cj.step(), dt) for dt in dts]
    assert need == [16, 14]
    cj.simulate(cloc, cj.step(), 1000 * dts[0], dts[0])
    with backend_compiles() as names:
        r = cj.simulate(cloc, cj.step(), 1000 * dts[1], dts[1])
    assert not [n for n in names if "simulate" in n], names
    exact = _single(cloc, cj.step(), 1000, dts[1], n_bits=need[1])
    assert r.t.size == 1001 and r.n_resets >= 1
    np.testing.assert_allclose(r.y, np.asarray(exact.y), rtol=0, atol=1e-13)
    np.testing.assert_allclose(r.u, np.asarray(exact.u), rtol=0, atol=1e-13 * np.max(np.abs(r.u)))
    fired = np.asarray(exact.reset)
    steps = np.nonzero(fired)[0]
    np.testing.assert_allclose(r.reset_times, (steps + np.asarray(exact.reset_frac)[fired]) * dts[1], rtol=0,
                               atol=1e-9 * dts[1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_bits": 2}, "n_bits=2 is below the"),
        ({"n_bits": -1}, "n_bits must be"),
        ({"n_bits": 2.5}, "n_bits must be"),
        ({"method": "smooth", "temperature": -1.0}, "temperature must be > 0"),
        ({"method": "smooth", "temperature": 0.0}, "temperature must be > 0"),
        ({"regularization": "yes"}, "regularization must be"),
        ({"method": 3}, "method must be"),
    ],
)
def test_bad_options_name_the_option(cloc, kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        cj.simulate(cloc, cj.step(), 0.001, 1e-5, **kwargs)
    with pytest.raises((ValueError, TypeError), match=match):
        cj.simulate_arrays(cloc, cj.step(), 10, 1e-5, **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dwell": -1e-3}, "dwell must be a finite number >= 0"),
        ({"band": -1.0}, "band must be a finite number >= 0"),
        ({"relative": float("nan")}, "relative must be a finite number >= 0"),
        ({"dwell": [1e-3, 2e-3]}, "dwell must be a scalar"),
    ],
)
def test_bad_regularization_names_the_option(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cj.Regularization(**kwargs)


def test_bad_batches(cloc):
    with pytest.raises(ValueError, match="batch sizes disagree"):
        cj.simulate_batch([cloc, cloc], cj.step(), 10, np.array([1e-5, 1e-5, 1e-5]))
    with pytest.raises(ValueError, match="another structure"):
        cj.simulate_batch([cloc, cj.paper_example("pid")], cj.step(), 10, 1e-5)
    with pytest.raises(ValueError, match="slots must be"):
        cj.simulate_batch([cloc, cloc], cj.step(), 10, 1e-5, slots=0)
    with pytest.raises(ValueError, match="must not be empty"):
        cj.simulate_batch([], cj.step(), 10, 1e-5)


def test_strategy_objects_equal_their_shorthands(cloc):
    for obj, short, kw in ((cj.Interpolated(), "interp", {}), (cj.OnGrid(), "grid", {}),
                           (cj.Smoothed(0.02), "smooth", {"temperature": 0.02})):
        a = cj.simulate(cloc, cj.step(), 0.004, 1e-5, method=obj, n_bits=N_BITS)
        b = cj.simulate(cloc, cj.step(), 0.004, 1e-5, method=short, n_bits=N_BITS, **kw)
        assert np.array_equal(a.y, b.y) and a.method == short and a.timing.kind == short
    assert cj.as_timing("smooth").temperature == pytest.approx(0.01)
