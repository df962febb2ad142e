"""The loop tuner with time-domain norms (issue 4, part 2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import cloc_jax
from cloc_jax._lti import first_order, pi_block
from cloc_jax._tune_loop import LoopTuneInterrupted, tune_loop
from cloc_jax._tune_objective import LoopObjective, loop_objective_function
from cloc_jax._tune_params import Param
from cloc_jax._tune_sim_terms import StepTerm, TrackingTerm
from cloc_jax._tune_terms import PhaseMarginTerm, phase_margin_implicit


def small_loop(kp=1.0, gamma=0.3):
    """Mass plant, lead, conventional-reset FORE, PI: crossover near 1 rad/s, 5 states."""
    return cloc_jax.make_loop(cloc_jax.mass_plant(), pre=first_order(0.4, 2.5), reset=cloc_jax.fore(0.3, gamma),
                              post=pi_block(0.3), kp=kp)


def test_simulated_terms_match_linear_closed_forms_and_finite_differences():
    loop = small_loop()
    f_hz = 0.1
    obj = LoopObjective((StepTerm(30.0, n_steps=768, weight=1.0),
                         TrackingTerm((f_hz,), steps_per_period=256, n_periods=3, weight=0.5)))
    # gamma up to 1.5 so that gamma = 1 (the reset does nothing: a linear loop) is reachable
    params = {"kp": 1.0, "gamma": Param(0.3, -1.0, 1.5)}
    fn = loop_objective_function(loop, obj, params)
    vg = jax.jit(jax.value_and_grad(lambda u: (fn.loss(u), fn.values(u)), has_aux=True))
    u0 = jnp.asarray(fn.u0)
    (val, terms), g = vg(u0)
    assert float(val) == pytest.approx(float(terms["step"]) + 0.5 * float(terms["tracking"]), rel=1e-12)
    # gradient against central differences of the same loss, with the reset active
    h = 1e-5
    fd = np.array([(float(vg(u0.at[i].add(h))[0][0]) - float(vg(u0.at[i].add(-h))[0][0])) / (2 * h)
                   for i in range(2)])
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-8)
    assert np.all(np.abs(fd) > 1e-4)
    # gamma = 1: linear loop; the terms against closed forms that share nothing with the simulator
    u1 = jnp.array([fn.u0[0], params["gamma"].to_u(1.0)])
    _, t1 = vg(u1)[0]
    cl = cloc_jax.closed_loop(loop)
    A, B = np.asarray(cl.A), np.asarray(cl.B)
    Ce, De = (np.asarray(a) for a in cl.row("e"))
    Cy, Dy = (np.asarray(a) for a in cl.row("y"))
    w = 2 * np.pi * f_hz
    S = Ce @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + De  # e/r = C_e (jw - A)^-1 B + D_e
    assert float(t1["tracking"]) == pytest.approx(np.log(abs(S)), abs=1e-6)
    t = np.linspace(0.0, 30.0, 30001)
    n = A.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = A, B  # x' = A x + B, x(0) = 0: [x; 1]' = [[A, B], [0, 0]] [x; 1]
    E = scipy.linalg.expm(big * (t[1] - t[0]))
    z = np.zeros(n + 1)
    z[n] = 1.0
    ys = []
    for _ in t:
        ys.append(Cy @ z[:n] + Dy)
        z = E @ z
    assert float(t1["step"]) == pytest.approx(max(ys) - 1.0, rel=1e-5)


def test_implicit_phase_margin_matches_crossover_newton_grid_search_and_fd():
    loop = small_loop(kp=1.3, gamma=0.2)
    w0 = 1.0

    def build(x):
        return loop.replace(kp=x[0], reset=cloc_jax.ResetElement._unchecked(
            A=loop.reset.A, B=loop.reset.B, C=loop.reset.C, D=loop.reset.D, A_rho=jnp.reshape(x[1], (1, 1))))

    @jax.jit
    def both(x):  # the implicit-step margin: value and gradient
        (pm, wc), g = jax.value_and_grad(lambda x: phase_margin_implicit(build(x), w0), has_aux=True)(x)
        return pm, wc, g

    x = jnp.array([1.3, 0.2])
    pm_i, wc_i, g_i = both(x)
    ref = cloc_jax.phase_margin(loop)  # grid bracketing + crossover_newton (+ bisection)
    assert float(pm_i) == pytest.approx(ref.pm_deg, abs=1e-8) and float(wc_i) == pytest.approx(ref.omega_c, rel=1e-10)
    h = 1e-6
    fd = np.array([(float(both(x.at[i].add(h))[0]) - float(both(x.at[i].add(-h))[0])) / (2 * h) for i in range(2)])
    np.testing.assert_allclose(np.asarray(g_i), fd, rtol=1e-6)
    assert np.all(np.abs(fd) > 1e-3)


def test_phase_margin_target_is_met_measured_independently_and_resume_is_exact(tmp_path):
    loop = small_loop(kp=1.0, gamma=0.3)
    pm0 = float(jax.jit(phase_margin_implicit)(loop, 1.0)[0])  # (checked against phase_margin above)
    target = pm0 + 8.0
    obj = [PhaseMarginTerm(target, "loop", 1.0, weight=1.0)]
    params = {"kp": 1.0, "gamma": Param(0.3, -1.0, 1.0)}
    kw = dict(steps=60, chunk=10, learning_rate=0.05)
    r = tune_loop(loop, obj, params, **kw)
    assert r.loss < 0.05 * r.start_loss
    pm = cloc_jax.phase_margin(r.loops()["loop"])  # grid + Newton, not the loss's Newton from omega0
    assert pm.pm_deg >= target - 0.5
    assert r.params["gamma"] != 0.3 and -1 < r.params["gamma"] < 1
    # interrupted at step 30, resumed from the checkpoint: the same result bit for bit
    ck = tmp_path / "loop_ck.json"

    def stop(step, steps, best):
        if step >= 30:
            raise KeyboardInterrupt

    with pytest.raises(LoopTuneInterrupted) as exc:
        tune_loop(loop, obj, params, callback=stop, checkpoint=ck, checkpoint_every=10, **kw)
    assert exc.value.result.steps == 30 and exc.value.result.status == "interrupted"
    again = tune_loop(loop, obj, params, resume=ck, **kw)
    assert again.params == r.params and again.history == r.history


def test_paper_builder_reproduces_the_printed_cloc():
    from cloc_jax.paper.design import paper_start
    from cloc_jax.paper.tuning import paper_cloc_builder

    loops = paper_cloc_builder()({k: jnp.asarray(v) for k, v in paper_start().items()})
    for bw in (50.0, 100.0, 200.0):
        ref = cloc_jax.paper_example("cloc", bw)
        lp = loops[f"{bw:g}"]
        assert float(lp.kp) == pytest.approx(float(ref.kp), rel=1e-12)
        w = np.logspace(1, 5, 7)
        np.testing.assert_allclose(np.asarray(cloc_jax.open_loop_hosidf(lp, w)),
                                   np.asarray(cloc_jax.open_loop_hosidf(ref, w)), rtol=1e-10)


def test_bad_input_errors():
    loop = small_loop()
    obj = [PhaseMarginTerm(40.0, "loop", 1.0)]
    with pytest.raises(ValueError, match="fixed names"):
        tune_loop(loop, obj, {"kp": 1.0}, fixed=("gamma",), steps=1)
    with pytest.raises(ValueError, match="every name is fixed"):
        tune_loop(loop, obj, {"kp": 1.0}, fixed=("kp",), steps=1)
    with pytest.raises(ValueError, match="kp' and 'gamma' only"):
        tune_loop(loop, obj, {"omega_r": 1.0}, steps=1)
    with pytest.raises(ValueError, match="inside the open bounds"):
        tune_loop(loop, obj, {"kp": -1.0}, steps=1)
    with pytest.raises(ValueError, match="lower < upper"):
        Param(0.5, 1.0, 0.0)
    with pytest.raises(ValueError, match="names loop"):
        tune_loop(loop, [PhaseMarginTerm(40.0, "100", 1.0)], {"kp": 1.0}, steps=1)
    with pytest.raises(TypeError, match="must return a cloc_jax.Loop"):
        tune_loop(lambda p: 3.0, obj, {"kp": 1.0}, steps=1)
    with pytest.raises(ValueError, match="distinct names"):
        LoopObjective((PhaseMarginTerm(40.0, "loop", 1.0), PhaseMarginTerm(30.0, "loop", 1.0)))
    with pytest.raises(ValueError, match="kind must be"):
        tune_loop(loop, [StepTerm(1.0, kind="peak")], {"kp": 1.0}, steps=1)
    loops = {"a": loop, "b": loop}
    with pytest.raises(ValueError, match="combine must be"):
        StepTerm(1.0, combine="max").prepared(loops)
    with pytest.raises(ValueError, match="temperature must be > 0"):
        StepTerm(1.0, combine="softmax", temperature=0.0).prepared(loops)
    with pytest.raises(ValueError, match="reference has no value for loop 'b'"):
        StepTerm(1.0, reference={"a": 0.5}).prepared(loops)
    with pytest.raises(ValueError, match="reference must be finite and > 0"):
        StepTerm(1.0, reference=-0.1).prepared(loops)
    with pytest.raises(ValueError, match="reference must be a number or a mapping"):
        StepTerm(1.0, reference="pid").prepared(loops)
    with pytest.raises(ValueError, match="combine='hinge' needs a reference"):
        StepTerm(1.0, combine="hinge").prepared(loops)
    with pytest.raises(ValueError, match="combine='hinge' needs a reference"):
        TrackingTerm((1.0,), combine="hinge").prepared(loops)
    with pytest.raises(ValueError, match="combine must be one of"):
        TrackingTerm((1.0,), combine="max").prepared(loops)


def test_step_term_reference_and_softmax_against_numpy():
    """``StepTerm(reference=, combine="softmax")`` on synthetic runs whose peaks are known: each loop's
    overshoot over its reference, soft maximum ``T (logsumexp(v/T) - ln n)`` computed in numpy; ITAE
    against a reference is ``ln(ITAE / ref)``."""
    t = np.linspace(0.0, 1.0, 201)
    sims = []
    for amp in (0.3, 0.5):  # y = 1 + amp sin(pi t): peak 1 + amp at t = 0.5 (a sample)
        y = 1.0 + amp * np.sin(np.pi * t)
        sims.append(dict(t=jnp.asarray(t), y=jnp.asarray(y), dy=jnp.asarray(amp * np.pi * np.cos(np.pi * t)),
                         e=jnp.asarray(1.0 - y)))
    loops = {"a": None, "b": None}
    refs = {"a": 0.4, "b": 0.45}
    v = np.array([0.3 / 0.4, 0.5 / 0.45])
    T = 0.05
    term = StepTerm(1.0, reference=refs, combine="softmax", temperature=T)
    want = T * (np.log(np.mean(np.exp(v / T))))
    assert float(term.reduce(sims, None, loops)) == pytest.approx(want, rel=1e-12)
    assert float(StepTerm(1.0, reference=refs).reduce(sims, None, loops)) == pytest.approx(v.mean(), rel=1e-12)
    assert float(StepTerm(1.0).reduce(sims, None, loops)) == pytest.approx(0.4, rel=1e-12)
    # hinge: sum over loops of T ln(1 + e^((v - 1)/T)) on the overshoot ratios (0.75 met, 1.11 not)
    hinge = StepTerm(1.0, reference=refs, combine="hinge", temperature=T).reduce(sims, None, loops)
    assert float(hinge) == pytest.approx(T * np.sum(np.log1p(np.exp((v - 1.0) / T))), rel=1e-12)
    # about the excess of the loop above its reference (each run adds at most T ln 2 to max(v - 1, 0))
    assert v[1] - 1.0 < float(hinge) < v[1] - 1.0 + 2 * T * np.log(2)
    # the tracking terms' hinge is on ln ratios: at 0
    from cloc_jax._tune_terms import combine_values
    lv = np.array([-0.3, 0.2, 0.05])
    assert float(combine_values(jnp.asarray(lv), "hinge", T)) == pytest.approx(T * np.sum(np.log1p(np.exp(lv / T))),
                                                                                rel=1e-12)
    it = [np.trapezoid(t * np.abs(np.asarray(s["e"])), t) for s in sims]
    got = float(StepTerm(1.0, kind="itae", reference=0.01).reduce(sims, None, loops))
    assert got == pytest.approx(np.mean(np.log(np.asarray(it) / 0.01)), rel=1e-3)


def test_pid_step_overshoot_matches_scipy_step_response():
    """The PID reference of the paper objective's ``step_pid`` term against scipy's step response of
    the same closed loop on a grid 4x finer (an independent integration)."""
    import scipy.signal

    from cloc_jax.paper.design import paper_example
    from cloc_jax.paper.objectives import pid_step_overshoot

    got = pid_step_overshoot((50.0, 200.0), n_grid=4000)
    for bw in (50.0, 200.0):
        cl = cloc_jax.closed_loop(paper_example("pid", bw))
        cy, dy = cl.row("y")
        sys = scipy.signal.StateSpace(np.asarray(cl.A), np.asarray(cl.B)[:, None], np.asarray(cy)[None, :],
                                      np.array([[float(dy)]]))
        t_end = 30e-3 * 100.0 / bw
        _, y = scipy.signal.step(sys, T=np.linspace(0.0, t_end, 16001))
        assert got[f"{bw:g}"] == pytest.approx(float(np.max(y)) - 1.0, abs=2e-6)


def test_df_tracking_term_matches_linear_closed_loop_and_finite_differences():
    from cloc_jax._tune_terms import DFTrackingTerm

    loop = small_loop()
    fs = (0.05, 0.2)
    term = DFTrackingTerm(fs, weight=1.0, reference={"loop": (2.0, 0.5)}, combine="mean")
    params = {"kp": 1.0, "gamma": Param(0.3, -1.0, 1.5)}
    fn = loop_objective_function(loop, [term], params)
    vg = jax.jit(jax.value_and_grad(fn.loss))
    # gamma = 1: no reset, the DF is the linear loop's; S from the closed loop's state space
    # (e/r = C_e (jw - A)^-1 B + D_e), which shares nothing with the open-loop HOSIDF
    u1 = jnp.array([fn.u0[0], params["gamma"].to_u(1.0)])
    cl = cloc_jax.closed_loop(loop)
    A, B = np.asarray(cl.A), np.asarray(cl.B)
    Ce, De = (np.asarray(a) for a in cl.row("e"))
    S = [abs((Ce @ np.linalg.solve(2j * np.pi * f * np.eye(A.shape[0]) - A, B) + De).item()) for f in fs]
    expect = np.mean([np.log(S[0] / 2.0), np.log(S[1] / 0.5)])
    assert float(vg(u1)[0]) == pytest.approx(expect, rel=1e-9)
    # with the reset active: gradient against central differences
    u0 = jnp.asarray(fn.u0)
    g = np.asarray(vg(u0)[1])
    h = 1e-5
    fd = np.array([(float(vg(u0.at[i].add(h))[0]) - float(vg(u0.at[i].add(-h))[0])) / (2 * h) for i in range(2)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)
    assert np.all(np.abs(fd) > 1e-3)
    with pytest.raises(ValueError, match="one positive ratio"):
        tune_loop(loop, [DFTrackingTerm(fs, reference={"loop": (1.0,)})], {"kp": 1.0}, steps=1)


def test_paper_tuner_bad_input_errors():
    from cloc_jax.paper.objectives import paper_df_objective

    with pytest.raises(ValueError, match="stage must be"):
        cloc_jax.tune_paper_cloc(1, stage="both", measure=False)
    with pytest.raises(ValueError, match="trust_factor"):
        cloc_jax.tune_paper_cloc(1, trust_factor=0.5, measure=False)
    with pytest.raises(ValueError, match="unknown parameter"):
        cloc_jax.tune_paper_cloc(1, free=("omega_x",), measure=False)
    ref = {"50": (1.0,), "100": (1.0,), "200": (1.0,)}
    with pytest.raises(ValueError, match="no loop at 70"):
        paper_df_objective(reference=ref, pm_target_deg=40.0, pm_floors_deg={"70": 10.0})
    with pytest.raises(ValueError, match="unknown term"):
        paper_df_objective(reference=ref, pm_target_deg=40.0, weights={"overshoot": 1.0})


def test_paper_objective_record_is_json():
    """The objective record ``tune_paper_cloc`` writes (each term's settings) is strict JSON with
    every simulated term's reset timing and references (a Smoothed object once broke the write of a
    finished tuning run)."""
    import json

    from cloc_jax.paper.objectives import paper_objective
    from cloc_jax.paper.tuning import _term_settings

    obj = paper_objective(reference={"50": (1.0, 1.0, 1.0), "100": (1.0, 1.0, 1.0), "200": (1.0, 1.0, 1.0)},
                          step_reference={"50": 0.55, "100": 0.41, "200": 0.42}, pm_target_deg=41.0)
    rec = [dict(name=t.name, weight=t.weight, **_term_settings(t)) for t in obj.terms]
    back = json.loads(json.dumps(rec, allow_nan=False))
    by_name = {r["name"]: r for r in back}
    assert set(by_name) == {"tracking", "peak", "step", "step_pid", "chatter", "chatter_window", "stability",
                            "phase_margin"}
    assert by_name["step_pid"]["method"] == "Smoothed(temperature=1)"
    assert by_name["step_pid"]["reference"] == {"50": 0.55, "100": 0.41, "200": 0.42}
    assert by_name["step_pid"]["combine"] == "hinge"
    assert by_name["chatter_window"]["window_method"] == "interp" and by_name["chatter_window"]["max_resets"] == 2.0
    # tracking_pid: only with a reference and a weight, on the tracking term's runs
    pid = {"50": (6e-5, 1e-3, 7e-3), "100": (2.5e-5, 2.8e-3, 1.8e-2), "200": (1e-5, 7e-3, 3.3e-2)}
    assert "tracking_pid" not in {t.name for t in paper_objective(pid_reference=pid, weights={"tracking_pid": 0}).terms}
    assert "tracking_pid" not in {t.name for t in paper_objective().terms}
    obj = paper_objective(pid_reference=pid, weights={"tracking_pid": 3.0})
    by_name = {t.name: t for t in obj.terms}
    assert by_name["tracking_pid"].weight == 3.0
    assert by_name["tracking_pid"].freqs_hz == by_name["tracking"].freqs_hz
    assert _term_settings(by_name["tracking_pid"])["reference"] == {k: list(v) for k, v in pid.items()}


def test_paper_objective_windows_at_fractions_of_the_bandwidth_zoom_into_the_tracking_runs():
    """``window_fractions`` adds reset windows at those fractions of each bandwidth, on the
    tracking term's own runs (the same frequencies, bit for bit, so the parents are shared);
    a fraction the tracking term does not run is refused by name."""
    from cloc_jax.paper.objectives import paper_objective

    by_name = {t.name: t for t in paper_objective().terms}
    assert {k: tuple(v) for k, v in by_name["chatter_window"].freqs_hz.items()} == {k: (1.0,) for k in ("50", "100", "200")}
    by_name = {t.name: t for t in paper_objective(window_fractions=(0.05, 0.1)).terms}
    win, trk = by_name["chatter_window"].freqs_hz, by_name["tracking"].freqs_hz
    assert {k: tuple(v) for k, v in win.items()} == {k: tuple(v) for k, v in trk.items()}
    assert tuple(win["100"]) == (1.0, 5.0, 10.0)
    by_name = {t.name: t for t in paper_objective(window_fractions=(0.1,)).terms}
    assert tuple(by_name["chatter_window"].freqs_hz["200"]) == (1.0, 20.0)
    with pytest.raises(ValueError, match=r"window_fractions.*0\.2"):
        paper_objective(window_fractions=(0.2,))


@pytest.mark.parametrize("kw, match", [
    (dict(patience=0), "patience"),
    (dict(tol=-1.0), "tol"),
    (dict(spread=-0.1), "spread"),
    (dict(checkpoint_every=5), "checkpoint_every needs checkpoint"),
])
def test_tune_loop_settings_are_validated(kw, match):
    obj = [PhaseMarginTerm(40.0, "loop", 1.0, weight=1.0)]
    with pytest.raises(ValueError, match=match):
        tune_loop(small_loop(), obj, {"kp": 1.0}, steps=2, **kw)


def test_param_bounds_must_be_finite():
    with pytest.raises(ValueError, match="lower bound must be finite"):
        Param(1.0, lower=-np.inf)
    assert isinstance(cloc_jax.LoopTuneInterrupted(None), KeyboardInterrupt)


def test_one_interrupt_class_and_a_custom_optimizer_resume_exactly(tmp_path):
    import optax

    assert cloc_jax.LoopTuneInterrupted is cloc_jax.TuneInterrupted
    from cloc_jax._tune_terms import DFTrackingTerm

    loop = small_loop(kp=1.0, gamma=0.3)
    obj = [DFTrackingTerm((0.05,), weight=1.0)]  # cheap to compile (the phase-margin term is 7x slower)
    params = {"kp": 1.0, "gamma": Param(0.3, -1.0, 1.0)}
    opt = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(0.05))
    kw = dict(steps=10, chunk=5, n_starts=2, optimizer=opt, optimizer_name="clip-adam")
    full = tune_loop(loop, obj, params, **kw)
    assert full.loss < full.start_loss
    # the per-start record: both alive, the result is the better start's best point
    assert full.alive == (True, True) and len(full.start_best_losses) == 2
    assert full.best_start == int(np.argmin(full.start_best_losses))
    assert full.loss == pytest.approx(full.start_best_losses[full.best_start], rel=1e-12)
    assert full.to_dict()["start_best_losses"] == list(full.start_best_losses)
    ck = tmp_path / "ck.json"

    def stop(step, steps, best):
        if step >= 5:
            raise KeyboardInterrupt

    try:  # the CgLp tuner's class catches an interrupted tune_loop
        tune_loop(loop, obj, params, callback=stop, checkpoint=ck, **kw)
        raise AssertionError("not interrupted")
    except cloc_jax.TuneInterrupted as exc:
        assert exc.result.steps == 5 and exc.result.status == "interrupted"
        assert exc.result.history == full.history[:5]
    again = tune_loop(loop, obj, params, resume=ck, **kw)
    assert again.params == full.params and again.history == full.history  # bit for bit
    assert again.start_best_losses == full.start_best_losses and again.best_start == full.best_start
    with pytest.raises(ValueError, match=r"ck\.json was written for a different tuning problem.*spread"):
        tune_loop(loop, obj, params, resume=ck, spread=0.2, **kw)
    with pytest.raises(TypeError, match="optimizer must be an optax.GradientTransformation"):
        tune_loop(loop, obj, params, steps=2, optimizer=optax.adam)
    with pytest.raises(ValueError, match="learning_rate=0.1 sets the default optimizer"):
        tune_loop(loop, obj, params, steps=2, learning_rate=0.1, optimizer=opt)


def test_pid_tracking_ratios_match_the_exact_sine_response():
    """The reference of the paper objective's ``tracking_pid`` term (``|S|`` of the linear PID at the
    tracking frequencies, from its transfer function) against ``||e||_2/||r||_2`` over one period of
    the PID's closed loop driven from rest for 0.5 s first (the slowest closed-loop pole, ~59 rad/s,
    has decayed to 1e-13), stepped exactly: the loop and the sine generator ``[s, c]' = w [c, -s]``
    as one system, advanced by its matrix exponential (scipy), 400 samples a period (they agree to
    1.3e-11 at worst, at 1 Hz for 200 Hz, where |S| is 1e-5)."""
    import scipy.linalg

    from cloc_jax.paper.design import paper_example
    from cloc_jax.paper.objectives import pid_tracking_ratios

    got = pid_tracking_ratios((1.0,), (0.05, 0.1), (50.0, 200.0))
    for bw in (50.0, 200.0):
        cl = cloc_jax.closed_loop(paper_example("pid", bw))
        A, B = np.asarray(cl.A), np.asarray(cl.B)
        ce, de = (np.asarray(v) for v in cl.row("e"))
        n = A.shape[0]
        for f, want in zip((1.0, 0.05 * bw, 0.1 * bw), got[f"{bw:g}"]):
            w, h = 2 * np.pi * f, 1.0 / (400 * f)
            M = np.zeros((n + 2, n + 2))
            M[:n, :n], M[:n, n] = A, B
            M[n, n + 1], M[n + 1, n] = w, -w
            P = scipy.linalg.expm(M * h)
            z = np.concatenate([np.zeros(n), [0.0, 1.0]])  # x = 0, r = sin(w t) = 0 at t = 0
            for _ in range(int(np.ceil(0.5 / h / 400)) * 400):  # whole periods: r back at sin = 0
                z = P @ z
            ee, rr = [], []
            for _ in range(400):
                ee.append(ce @ z[:n] + de * z[n])
                rr.append(z[n])
                z = P @ z
            assert want == pytest.approx(float(np.sqrt(np.sum(np.square(ee)) / np.sum(np.square(rr)))), rel=1e-9)


def test_a_start_that_turns_nan_is_frozen_and_recorded():
    """A start whose loss is NaN (here: the builder gives NaN below gamma = 0.28, where the second
    start of seed 0 lies: gamma 0.264, 0.0785 below the first in the unconstrained coordinate) is
    frozen with a warning, and the result says so: ``alive``, its best loss NaN (None in ``to_dict``), the result
    from the live start."""
    from cloc_jax._tune_terms import DFTrackingTerm

    def builder(p):
        return small_loop(kp=1.0, gamma=jnp.where(p["gamma"] < 0.28, jnp.nan, p["gamma"]))

    obj = [DFTrackingTerm((0.05,), weight=1.0)]
    with pytest.warns(RuntimeWarning, match="1 of 2 starts hit a NaN/inf loss"):
        res = tune_loop(builder, obj, {"gamma": Param(0.3, -1.0, 1.0)}, steps=4, chunk=4, n_starts=2,
                        learning_rate=0.005, spread=0.1, seed=0)
    assert res.alive == (True, False) and res.best_start == 0
    assert np.isfinite(res.start_best_losses[0]) and np.isnan(res.start_best_losses[1])
    assert res.to_dict()["start_best_losses"][1] is None and res.params["gamma"] >= 0.28
