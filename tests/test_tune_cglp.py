"""The frequency-domain CgLp tuner (issue 4, part 1)."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_counter import backend_compiles

import cloc_jax
from cloc_jax._tune_cglp import TuneInterrupted, cglp_df, cglp_loss, step6_orders, tune_cglp
from cloc_jax._tune_engine import minimize
from cloc_jax._tune_metrics import df_metrics, metric_grid
from cloc_jax.paper.design import paper_designs

# a shaped-reset CgLp away from any special value
P = dict(zeta=2.7, eta=5.1, gamma=0.3, omega_r=2.2, kappa=1.3, omega_f=400.0)
WL, M_, N_ = 3.0, 5, 6


def test_closed_form_df_matches_library_and_exact_steady_state():
    w = np.logspace(-1, 3, 25)

    @jax.jit
    def library(p, w):  # the library's blocks: state-space SF, hosidf, exact steady state
        sf = cloc_jax.shaping_filter(WL, p["zeta"], p["eta"], M_, N_, p["omega_r"])
        c = cloc_jax.cglp(p["omega_r"], p["gamma"], p["omega_f"], kappa=p["kappa"], shaping=sf)
        phi = cloc_jax.reset_phase(sf, w)
        exact = cloc_jax.steady_state_harmonics(c.reset_element, w, phi, n_max=3)
        lead = jnp.stack([c.lead.frequency_response(n * w).complex for n in (1, 3)])
        return jnp.stack([cloc_jax.cglp_hosidf(c, w, n) for n in (1, 3)]), exact[:, ::2].T * lead

    lib, exact = (np.asarray(a) for a in library({k: jnp.asarray(v) for k, v in P.items()}, jnp.asarray(w)))
    for i, n in enumerate((1, 3)):
        fast = np.asarray(cglp_df(w, *P.values(), omega_l=WL, M=M_, N=N_, n=n))
        np.testing.assert_allclose(fast, lib[i], rtol=1e-9, atol=0)
        np.testing.assert_allclose(fast, exact[i], rtol=1e-8, atol=1e-14)
        # and the numpy evaluation (used for results and plots) is the same function
        np.testing.assert_allclose(cglp_df(w, *P.values(), omega_l=WL, M=M_, N=N_, n=n, xp=np), fast, rtol=1e-13)


def test_df_metrics_on_exact_complex_order_and_a_known_line():
    w = metric_grid(1.0, 10.0)
    # s^(0.4j) itself: slope exactly 0.4 ln 10, no residual, flat gain (eq. (complex_phase))
    m = df_metrics(w, np.asarray(cloc_jax.complex_order_response(w, 0.0, 0.4)), 0.4)
    assert m.slope_ratio == pytest.approx(1.0, abs=1e-12)
    assert m.phase_residual_deg < 1e-10 and m.gain_spread_db < 1e-10
    # phase = line + 3 deg sine bump, gain ramp of 2 dB: residual >= the bump's departure from its own fit
    x = np.log10(w)
    bump = np.radians(3.0) * np.sin(2 * np.pi * x)
    h = 10 ** (2 * x / 20) * np.exp(1j * (0.5 * x + bump))
    m = df_metrics(w, h, 0.5 / math.log(10))
    fit = np.polyfit(x, 0.5 * x + bump, 1)
    assert m.slope == pytest.approx(fit[0], rel=1e-12)
    assert m.phase_residual_deg == pytest.approx(np.degrees(np.max(np.abs(0.5 * x + bump - np.polyval(fit, x)))))
    assert m.gain_spread_db == pytest.approx(2.0, rel=1e-12)


def test_loss_gradient_matches_central_differences():
    kw = dict(omega_l=1.0, omega_h=10.0, beta=0.4, M=4, N=4)
    u = jnp.array([0.3, -0.4, 0.2, 0.1, 0.4, 0.05])
    f = jax.jit(lambda v: cglp_loss(v, **kw))
    g = np.asarray(jax.jit(jax.grad(lambda v: cglp_loss(v, **kw)))(u))
    h = 1e-5
    fd = np.array([(float(f(u.at[i].add(h))) - float(f(u.at[i].add(-h)))) / (2 * h) for i in range(6)])
    np.testing.assert_allclose(g, fd, rtol=2e-6, atol=1e-7 * np.max(np.abs(fd)))
    assert np.all(np.abs(g) > 0)  # every parameter moves the loss


# one budget for the runs below, so that they share one compiled optimizer chunk
RUN = dict(steps=500, n_starts=4, seed=0, chunk=50)


def test_tuner_meets_tolerance_on_small_case_and_beats_printed():
    d = paper_designs()["s04j"]
    printed = cloc_jax.cglp_metrics(1.0, 10.0, 0.4, **{k: d[k] for k in ("zeta", "eta", "gamma", "omega_r",
                                                                        "omega_f", "kappa", "M", "N")})
    r = tune_cglp(1.0, 10.0, 0.4, 4, 4, **RUN)
    assert r.loss < 0.25 * r.start_loss
    assert min(r.history) == pytest.approx(r.loss, rel=1e-9)
    # stated tolerance (the acceptance, on a reduced budget)
    assert abs(r.slope_ratio - 1) < 0.01
    assert r.phase_residual_deg <= 0.5 * printed.phase_residual_deg
    assert r.gain_spread_db <= 1.0
    # step 6 holds for the tuned ratios; omega_f held at 10 omega_h (default)
    assert 1.0 * r.zeta ** (r.M - 1) >= 10.0 and 1.0 * r.eta ** (r.N - 1) >= 10.0
    assert r.omega_f == pytest.approx(100.0, rel=1e-14)
    # the result's metrics (closed-form DF) agree with the library's state-space path
    lib = cloc_jax.cglp_metrics(1.0, 10.0, 0.4, **r.params, M=r.M, N=r.N)
    np.testing.assert_allclose(np.array(r.metrics), np.array(lib), rtol=1e-7, atol=1e-9)
    # deterministic for a seed
    r2 = tune_cglp(1.0, 10.0, 0.4, 4, 4, **RUN)
    assert r2.params == r.params


def test_interrupt_then_resume_is_exact(tmp_path):
    full = tune_cglp(1.0, 10.0, 0.4, 4, 4, **RUN)
    ck = tmp_path / "ck.json"

    def stop_at_250(step, steps, best):
        if step >= 250:
            raise KeyboardInterrupt

    with pytest.raises(TuneInterrupted) as exc:
        tune_cglp(1.0, 10.0, 0.4, 4, 4, callback=stop_at_250, checkpoint=ck, checkpoint_every=100, **RUN)
    part = exc.value.result
    assert part.steps == 250 and part.status == "interrupted" and part.history == full.history[:250]
    resumed = tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, **RUN)
    assert resumed.steps == 500
    assert resumed.params == full.params  # bit for bit
    assert resumed.history == full.history
    with pytest.raises(ValueError, match="different tuning problem"):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, **{**RUN, "seed": 6})


def test_step6_default_orders_and_fixed_parameters():
    # 3.72 < 10 <= 3.72^2 -> M = 3; 21.37 >= 10 -> N = 2, raised to M (proper Q). The paper's
    # N = M = 4 is more than step 6 asks.
    assert step6_orders(1.0, 10.0, 3.72, 21.37) == (3, 3)
    assert step6_orders(1.0, 100.0, 10.0, 10.0) == (3, 3)  # exact power: 10^2 = 100 suffices
    assert step6_orders(1.0, 10.0, 1.5, 3.0) == (7, 7)  # 1.5^5 < 10 <= 1.5^6; 3^2 < 10 <= 3^3 -> N = 4 -> 7
    r = tune_cglp(1.0, 10.0, 0.4, steps=100, n_starts=2, fixed=("gamma",), gamma=0.0, kappa=1.2)
    assert r.zeta ** (r.M - 1) >= 10 and r.eta ** (r.N - 1) >= 10 and r.M <= r.N
    assert r.gamma == 0.0 and r.free == ("zeta", "eta", "omega_r", "kappa")
    assert r.start["kappa"] == 1.2 and r.kappa != 1.2


@pytest.mark.parametrize(
    "args, kw, match",
    [
        ((10.0, 1.0, 0.4), {}, "omega_h must be > omega_l"),
        ((1.0, 1.0, 0.4), {}, "omega_h must be > omega_l"),
        ((-1.0, 10.0, 0.4), {}, "omega_l must be > 0"),
        ((1.0, 10.0, 0.0), {}, "beta must be > 0"),
        ((1.0, 10.0, -0.3), {}, "beta must be > 0"),
        ((1.0, 10.0, 0.4, 2, 4), {"zeta": 5.0, "fixed": ("zeta",)}, "fixed zeta=5.0 is infeasible with M=2"),
        ((1.0, 10.0, 0.4, 4, 4), {"gamma": 1.0}, "gamma must lie in"),
        ((1.0, 10.0, 0.4, 5, 4), {}, "M must be <= N"),
        ((1.0, 10.0, 0.4), {"fixed": ("bogus",)}, "unknown parameter 'bogus'"),
        ((1.0, 10.0, 0.4), {"free": ("zeta",), "fixed": ("zeta",)}, "no parameter left"),
        ((1.0, 10.0, 0.4), {"weights": {"phase": float("nan")}}, "must be finite"),
    ],
)
def test_bad_input_errors(args, kw, match):
    with pytest.raises(ValueError, match=match):
        tune_cglp(*args, steps=10, **kw)


def test_nan_loss_is_an_error_not_a_result():
    U0 = np.zeros((2, 1))
    with pytest.raises(ValueError, match="NaN/inf at the start"):
        minimize(lambda u: jnp.sum(u) + jnp.nan, U0, np.ones(1), steps=5, chunk=5)
    # finite at the start, NaN after a few steps everywhere -> FloatingPointError
    with pytest.raises(FloatingPointError, match="every start"):
        minimize(lambda u: jnp.where(u[0] < -0.1, jnp.nan, u[0]), U0, np.ones(1), steps=200, chunk=50,
                 learning_rate=0.05)


# ----------------------------------------------------------------------------- the session (issue 12)
def test_batched_value_and_grad_gives_the_vmapped_trajectory():
    c = jnp.array([0.3, -0.7, 1.1])
    w = jnp.array([1.0, 2.5, 0.4])

    def loss(u):  # one start
        return jnp.sum(w * (u - c) ** 2) + 0.1 * jnp.sum(u**4) + jnp.sin(u[0] * u[1])

    def batched(U):  # every start at once, batch axis written out (no vmap)
        return jnp.sum(w[None, :] * (U - c[None, :]) ** 2, axis=1) + 0.1 * jnp.sum(U**4, axis=1) \
            + jnp.sin(U[:, 0] * U[:, 1])

    def value_and_grad(U):
        val, pull = jax.vjp(batched, U)
        return val, pull(jnp.ones_like(val))[0]

    U0 = np.array([[1.0, 1.0, 1.0], [-0.5, 0.2, 2.0], [0.0, -1.0, 0.5]])
    mask = np.array([1.0, 1.0, 0.0])  # the third entry held
    kw = dict(steps=37, chunk=10, learning_rate=0.1)
    ref = minimize(loss, U0, mask, **kw)
    new = minimize(None, U0, mask, value_and_grad=value_and_grad, **kw)
    assert ref.step == new.step == 37 and len(new.history) == 37
    np.testing.assert_allclose(new.history, ref.history, rtol=1e-12, atol=0)
    np.testing.assert_allclose(new.U, ref.U, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(new.best_U, ref.best_U, rtol=1e-12, atol=1e-14)
    assert np.all(new.U[:, 2] == U0[:, 2]) and not np.allclose(new.U[:, :2], U0[:, :2])
    # the history is the loss of the best start at each step: check the last entry independently
    assert min(ref.history) == pytest.approx(float(np.min(ref.best_loss)), rel=1e-15)
    with pytest.raises(ValueError, match="value_and_grad must map"):
        minimize(None, U0, mask, value_and_grad=lambda U: (jnp.sum(U), U), **kw)


def test_a_run_traces_its_value_and_gradient_once():
    # trace time is compile time: on the paper's simulated objective one trace takes seconds, so the
    # chunk's skipped-step branch must not trace the objective a second time to learn its shapes
    traces = []

    def value_and_grad(U, step):
        traces.append(step)
        val = jnp.sum((U - 0.25) ** 2, axis=1) + 0.0 * step
        return val, 2.0 * (U - 0.25)

    U0 = np.array([[1.0, -1.0], [0.5, 0.0]])
    kw = dict(steps=23, chunk=10, learning_rate=0.05)  # three chunks, the last one partial
    st = minimize(None, U0, np.ones(2), value_and_grad=value_and_grad, **kw)
    assert st.step == 23 and np.all(np.abs(st.U - 0.25) < np.abs(U0 - 0.25))
    assert len(traces) == 1, f"value_and_grad traced {len(traces)} times"
    minimize(None, U0 + 0.125, np.ones(2), value_and_grad=value_and_grad, **kw)  # the same program
    assert len(traces) == 1


def test_evaluate_reads_loss_and_aux_at_the_schedules_end_by_the_runs_own_chunk():
    """engine.evaluate: the loss and aux of a (U, step) value_and_grad at optimizer step ``steps``
    (a schedule inside the loss ends there), by the compiled chunk of the run; a partial last chunk
    and evaluate's inactive steps skip the loss (counted here), the trajectory is unchanged."""
    from cloc_jax._tune_engine import evaluate

    c = jnp.array([0.3, -0.7])
    calls = []

    def value_and_grad(U, step):
        jax.debug.callback(lambda: calls.append(1))  # one host call per evaluation actually run
        scale = 1.0 + step / 10.0  # a schedule: the loss at step s is scale(s) |u - c|^2
        val = scale * jnp.sum((U - c) ** 2, axis=1)
        return val, 2.0 * scale * (U - c), {"scale": jnp.full(U.shape[:1], scale), "u0": U[:, 0]}

    U0 = np.array([[1.0, 1.0], [-0.5, 0.2]])
    kw = dict(steps=7, chunk=3, learning_rate=0.1, value_and_grad=value_and_grad)
    st = minimize(None, U0, np.ones(2), **kw)
    jax.effects_barrier()
    assert st.step == 7 and len(st.history) == 7
    assert len(calls) == 7  # 3 chunks of 3 steps: the last chunk's two inactive steps ran no loss
    calls.clear()
    pts = np.array([[0.1, 0.2], [2.0, -1.0]])
    with backend_compiles() as names:
        lval, aux = evaluate(None, pts, np.ones(2), **kw)
        jax.effects_barrier()
    assert names == [] and len(calls) == 1  # the run's program, the loss once
    np.testing.assert_allclose(lval, 1.7 * np.sum((pts - np.asarray(c)) ** 2, axis=1), rtol=1e-14)
    np.testing.assert_allclose(aux["scale"], [1.7, 1.7], rtol=1e-15)
    np.testing.assert_array_equal(aux["u0"], pts[:, 0])


def test_custom_optimizer_is_applied_exactly():
    """optax.sgd through tune_cglp against a hand-written gradient descent on the same loss."""
    import optax

    lr, steps = 0.003, 20  # small enough that the loss falls steadily (no chaotic growth of rounding)
    r = tune_cglp(1.0, 10.0, 0.4, 4, 4, steps=steps, n_starts=1, chunk=10, optimizer=optax.sgd(lr))
    assert r.config["optimizer"]["name"] is None and r.config["learning_rate"] is None
    kw = dict(omega_l=1.0, omega_h=10.0, beta=0.4, M=4, N=4)
    from cloc_jax._tune_cglp import PARAM_NAMES, _make_problem

    prob = _make_problem(1.0, 10.0, 0.4, 4, 4, None, 0.0, 41, 11, 1e7)
    u = jnp.asarray(prob.to_u(r.start))
    mask = jnp.array([1.0 if n in r.free else 0.0 for n in PARAM_NAMES])
    vg = jax.jit(jax.value_and_grad(lambda v: cglp_loss(v, **kw)))
    losses = []
    for _ in range(steps):  # u <- u - lr g on the free entries
        val, g = vg(u)
        losses.append(float(val))
        u = u - lr * g * mask
    np.testing.assert_allclose(r.history, losses, rtol=1e-12)
    assert losses[-1] < 0.7 * losses[0]
    default = tune_cglp(1.0, 10.0, 0.4, 4, 4, steps=steps, n_starts=1, chunk=10)
    assert default.history[1] != pytest.approx(r.history[1], rel=1e-6)  # not the default Adam


def test_custom_optimizer_round_trips_the_checkpoint_and_is_identified(tmp_path):
    import optax

    opt = optax.chain(optax.clip_by_global_norm(1.0),
                      optax.sgd(optax.exponential_decay(0.05, 40, 0.5), momentum=0.9))
    kw = dict(steps=100, n_starts=2, chunk=50, optimizer=opt, optimizer_name="sgd-momentum")
    full = tune_cglp(1.0, 10.0, 0.4, 4, 4, **kw)
    ck = tmp_path / "ck.json"

    def stop(step, steps, best):
        if step >= 50:
            raise KeyboardInterrupt

    with pytest.raises(cloc_jax.TuneInterrupted) as exc:
        tune_cglp(1.0, 10.0, 0.4, 4, 4, callback=stop, checkpoint=ck, **kw)
    assert exc.value.result.steps == 50
    resumed = tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, **kw)
    assert resumed.params == full.params and resumed.history == full.history  # bit for bit
    # a resume with another optimizer is refused, naming the file and the setting
    other = {**kw, "optimizer_name": "adam"}
    with pytest.raises(ValueError, match=r"ck\.json was written for a different tuning problem.*optimizer"):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, **other)
    with pytest.raises(ValueError, match="differing settings: learning_rate.*optimizer"):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, steps=100, n_starts=2, chunk=50)
    with pytest.raises(ValueError, match="optimizer"):  # same name, another state structure
        tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=ck, **{**kw, "optimizer": optax.adam(0.01)})
    with pytest.raises(ValueError, match="optimizer_name is required"):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, checkpoint=ck, **{**kw, "optimizer_name": None})


@pytest.mark.parametrize("kw, err, match", [
    (dict(optimizer="adam"), TypeError, "optimizer must be an optax.GradientTransformation"),
    (dict(optimizer=(lambda p: p, lambda g, s, p: (g, s))), TypeError, "optimizer must be"),
    (dict(learning_rate=0.1, optimizer="x"), TypeError, "optimizer must be"),
    (dict(optimizer_name="mine"), ValueError, "optimizer_name names a custom optimizer"),
    (dict(learning_rate="fast"), TypeError, "learning_rate must be a real number"),
    (dict(free="gamma"), TypeError, "free must be a sequence of parameter names"),
    (dict(gamma="0.3"), TypeError, "gamma must be a real number"),
    (dict(checkpoint_every=0, checkpoint="x.json"), ValueError, "checkpoint_every must be an integer >= 1"),
])
def test_run_settings_are_validated(kw, err, match):
    with pytest.raises(err, match=match):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, steps=10, **kw)


def test_learning_rate_with_custom_optimizer_is_refused():
    import optax

    with pytest.raises(ValueError, match="learning_rate=0.1 sets the default optimizer"):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, steps=10, learning_rate=0.1, optimizer=optax.adam(0.1))


@pytest.fixture(scope="module")
def checkpoint_100(tmp_path_factory):
    """A checkpoint of the RUN problem at step 100 (the chunk compiled once for the module)."""
    ck = tmp_path_factory.mktemp("ck") / "ck.json"

    def stop(step, steps, best):
        if step >= 100:
            raise KeyboardInterrupt

    with pytest.raises(cloc_jax.TuneInterrupted):
        tune_cglp(1.0, 10.0, 0.4, 4, 4, callback=stop, checkpoint=ck, **RUN)
    return json.loads(ck.read_text())


def _hostile(d, path, edit):
    d = json.loads(json.dumps(d))
    edit(d)
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["state"].update(step=-20000), r"step must lie in \[0, 500\]"),
    (lambda d: d["state"].update(step=900), r"step must lie in \[0, 500\]"),
    (lambda d: d["state"].update(step=101), "'history' has 100 entries for 101 steps"),
    (lambda d: d["state"].update(step=10.5), "'step' must be an integer"),
    (lambda d: d["state"].update(U=[r[:5] for r in d["state"]["U"]]),
     r"'U' has shape \(4, 5\), this run needs \(4, 6\)"),
    (lambda d: d["state"].update(U=d["state"]["U"][:3]), r"'U' has shape \(3, 6\)"),
    (lambda d: d["state"].update(best_loss=d["state"]["best_loss"][:2]), "'best_loss' has shape"),
    (lambda d: d["state"].update(alive=[False] * 4), "every start is marked failed"),
    (lambda d: d["state"].update(alive=["yes"] * 4), "'alive' must be a list of true/false"),
    (lambda d: d["state"]["U"][0].__setitem__(0, "1.0"), "'U' must hold numbers only"),
    (lambda d: d["state"]["opt_leaves"][1].update(shape=[4, 5]), r"'opt_leaves'\[1\] must hold 20 values"),
    (lambda d: d["state"]["opt_leaves"].pop(), "'opt_leaves' has"),
    (lambda d: d["state"].pop("history"), r"'state' lacks \['history'\]"),
    (lambda d: d.update(version=99), "checkpoint version 99"),
    (lambda d: d.pop("state"), "is not a cloc_jax tuner checkpoint"),
    (lambda d: d["config"].update(seed=7), r"differing settings: seed \(file 7, now 0\)"),
])
def test_hostile_checkpoint_contents_are_refused_naming_the_file(checkpoint_100, tmp_path, edit, match):
    path = _hostile(checkpoint_100, tmp_path / "hostile.json", edit)
    with pytest.raises(ValueError, match=match) as exc:
        tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=path, **RUN)
    assert "hostile.json" in str(exc.value)


def test_unchanged_checkpoint_resumes(checkpoint_100, tmp_path):
    """The control for the hostile cases: the same file, unedited, continues to step 500."""
    path = _hostile(checkpoint_100, tmp_path / "fine.json", lambda d: None)
    r = tune_cglp(1.0, 10.0, 0.4, 4, 4, resume=path, **RUN)
    assert r.steps == 500 and len(r.history) == 500
