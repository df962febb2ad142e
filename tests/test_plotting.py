"""cloc_jax.plotting: every function draws on the axes it is given, returns that figure, and the
drawn data are the values computed independently here (closed forms in numpy)."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

import cloc_jax
from cloc_jax import plotting


def _axes(n=2):
    fig = Figure()
    return fig, fig.subplots(n, 1, squeeze=False)[:, 0]


def test_bode_draws_db_and_unwrapped_phase_on_given_axes():
    w = np.logspace(-1, 3, 50)
    h = 1.0 / (1j * w / 10 + 1) ** 3  # phase runs past -180 deg: must be unwrapped
    fig, (am, ap) = _axes()
    out = plotting.plot_bode(w, h, ax=(am, ap), label="lag3")
    assert out is fig
    (lm,), (lp,) = am.get_lines(), ap.get_lines()
    np.testing.assert_allclose(lm.get_xdata(), w)
    np.testing.assert_allclose(lm.get_ydata(), -60 * np.log10(np.abs(1j * w / 10 + 1)), rtol=1e-12, atol=1e-12)  # |lag|^3 in dB
    np.testing.assert_allclose(lp.get_ydata(), -3 * np.degrees(np.arctan(w / 10)), atol=1e-9)
    assert lm.get_label() == "lag3"


def test_bode_hz_axis_and_branch_of_loop_phase():
    w = np.logspace(0, 4, 30)
    L = 1e4 / (1j * w) ** 2 * (1 + 10 / (1j * w))  # a double integrator with PI: phase near -270 deg
    fig, (am, ap) = _axes()
    plotting.plot_bode(w, L, ax=(am, ap), Hz=True)
    np.testing.assert_allclose(am.get_lines()[0].get_xdata(), w / (2 * np.pi))
    ph = ap.get_lines()[0].get_ydata()
    expected = -180 - np.degrees(np.arctan(10 / w))  # principal values near -270 ... -180
    np.testing.assert_allclose(ph, expected, atol=1e-9)
    assert "Hz" in ap.get_xlabel()
    plotting.plot_bode(w, L, ax=(am, ap), initial_phase=90)
    np.testing.assert_allclose(ap.get_lines()[1].get_ydata(), expected + 360, atol=1e-9)


def test_bode_single_axes_is_magnitude_only_and_returns_figure():
    fig = Figure()
    ax = fig.subplots()
    w = np.logspace(0, 2, 10)
    assert plotting.plot_bode(w, 2.0 / (1j * w), ax=ax, dB=False) is fig
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), 2.0 / w)


def test_bode_new_figure_when_no_axes():
    import matplotlib.pyplot as plt

    fig = plotting.plot_bode(np.logspace(0, 1, 5), np.ones(5))
    assert len(fig.axes) == 2
    plt.close(fig)


def test_hosidf_of_clegg_matches_closed_form():
    # Clegg integrator (gamma = 0) under e = sin(w t): u = (sq(t) - cos(w t))/w with sq the unit square
    # wave (4/pi) sum_odd sin(n w t)/n, so H_1 = (4/pi - j)/w = (1 + 4j/pi)/(j w) and |H_n| = 4/(pi n w).
    w = np.logspace(-1, 1, 20)
    fig, (am, ap) = _axes()
    plotting.plot_hosidf(cloc_jax.clegg(0.0), w, harmonics=(1, 3), ax=(am, ap), label="CI")
    l1, l3 = am.get_lines()
    np.testing.assert_allclose(l1.get_ydata(), 20 * np.log10(np.abs(1 + 4j / np.pi) / w), atol=1e-9)
    np.testing.assert_allclose(l3.get_ydata(), 20 * np.log10(4 / (np.pi * 3 * w)), atol=1e-9)
    np.testing.assert_allclose(ap.get_lines()[0].get_ydata(), -90 + np.degrees(np.arctan(4 / np.pi)), atol=1e-9)
    assert [l.get_label() for l in (l1, l3)] == ["CI", "CI n=3"]


def test_hosidf_of_loop_equals_open_loop_hosidf_and_mapping_input():
    loop = cloc_jax.paper_example("cloc", 100.0)
    w = 2 * np.pi * np.logspace(1, 3, 16)
    fig, (am, ap) = _axes()
    plotting.plot_hosidf(loop, w, harmonics=(1, 3), ax=(am, ap), Hz=True, color="C3")
    for line, n in zip(am.get_lines(), (1, 3)):
        np.testing.assert_allclose(line.get_ydata(), 20 * np.log10(np.abs(np.asarray(cloc_jax.open_loop_hosidf(loop, w, n)))),
                                   rtol=1e-12)
        assert line.get_color() == "C3"
    fig2, axs2 = _axes()
    given = {1: np.full(w.shape, 10.0 + 0j), 3: np.zeros(w.shape, complex)}  # exact zero is floored, stays finite
    plotting.plot_hosidf(given, w, harmonics=(1, 3), ax=tuple(axs2), floor_db=-200)
    y3 = axs2[0].get_lines()[1].get_ydata()
    assert np.all(np.isfinite(y3)) and np.all(y3 == -200)


def test_time_and_tracking_plots_take_result_objects_and_pairs():
    class R:  # duck-typed simulation result
        t = np.linspace(0, 0.01, 11)
        y = 1 - np.exp(-t / 0.002)
        r = np.ones_like(t)
        e = r - y

    fig = Figure()
    ax = fig.subplots()
    assert plotting.plot_step(R(), ax=ax, reference=True, time_unit="ms") is fig
    ly, lr = ax.get_lines()
    np.testing.assert_allclose(ly.get_xdata(), R.t * 1e3)
    np.testing.assert_allclose(ly.get_ydata(), R.y)
    np.testing.assert_allclose(lr.get_ydata(), 1.0)
    fig2 = Figure()
    ax2 = fig2.subplots()
    plotting.plot_tracking((R.t, R.e), ax=ax2, scale=1e3)
    np.testing.assert_allclose(ax2.get_lines()[0].get_ydata(), 1e3 * R.e)


def test_sensitivity_and_history_plots():
    f = np.array([1.0, 10.0, 100.0])
    g = np.array([1e-4, 1e-2, 1.2])
    fig = Figure()
    ax = fig.subplots()
    assert plotting.plot_sensitivity(f, g, ax=ax) is fig
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), 20 * np.log10(g))
    plotting.plot_sensitivity(f, g, ax=ax, Hz=False, dB=False)
    np.testing.assert_allclose(ax.get_lines()[1].get_xdata(), 2 * np.pi * f)

    class Res:
        history = (5.0, 2.0, 1.0)

    fig3 = Figure()
    ax3 = fig3.subplots()
    assert plotting.plot_tuner_history(Res(), ax=ax3) is fig3
    np.testing.assert_allclose(ax3.get_lines()[0].get_ydata(), [5.0, 2.0, 1.0])
    assert ax3.get_yscale() == "log"


def test_mark_frequency_in_hz():
    fig, axs = _axes()
    plotting.mark_frequency(list(axs), 2 * np.pi * 12.0, Hz=True, label="12 Hz")
    for a in axs:
        np.testing.assert_allclose(a.get_lines()[0].get_xdata(), [12.0, 12.0])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: plotting.plot_bode([1.0], [1.0]), "at least 2"),
        (lambda: plotting.plot_bode([1.0, -2.0], [1.0, 1.0]), "omega must be finite and > 0"),
        (lambda: plotting.plot_bode([1.0, 2.0], [1.0, 1.0, 1.0]), "shape of omega"),
        (lambda: plotting.plot_hosidf(cloc_jax.clegg(), [1.0, 2.0], harmonics=(0,)), "harmonics"),
        (lambda: plotting.plot_hosidf(object(), [1.0, 2.0]), "Loop, CgLp, ResetElement"),
        (lambda: plotting.plot_sensitivity([0.0, 1.0], [1.0, 1.0]), "freqs_hz must be > 0"),
        (lambda: plotting.plot_time_response((np.arange(3), np.arange(4))), "shapes differ"),
        (lambda: plotting.plot_step(object()), "attributes 't'"),
        (lambda: plotting.plot_tracking((np.arange(3.0), np.arange(3.0)), time_unit="h"), "time_unit"),
        (lambda: plotting.plot_tuner_history([]), "empty"),
    ],
)
def test_bad_input_names_the_problem(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


def _term_lines(ax):
    """Label prefix -> (x, y) of the drawn term lines (those with a 'name: a → b' label)."""
    return {ln.get_label().split(":")[0]: (np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float))
            for ln in ax.get_lines() if "→" in ln.get_label()}


def test_tuner_history_of_the_shipped_tuning_run_shows_each_weighted_term_on_a_log_axis(tmp_path):
    """The shipped tuned CLOC's record (tune_paper_cloc's dict): the total per step, and every
    term of nonzero weight at the start and at the tuned design, weighted by the objective's
    weights: the weighted start terms add up to the start loss the tuner computed."""
    import json
    from pathlib import Path

    from cloc_jax.paper.tuned import BUILTIN_TUNED

    d = json.loads(Path(BUILTIN_TUNED).read_text())
    w = {t["name"]: t["weight"] for t in d["objective"]}
    assert sum(w[k] * d["start_terms"][k] for k in w) == pytest.approx(d["start_loss"], rel=1e-9)
    for source in (d, BUILTIN_TUNED):  # the mapping, and the file's path
        fig = Figure()
        ax = fig.subplots()
        plotting.plot_tuner_history(source, ax=ax)
        assert ax.get_yscale() == "log"
        np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), d["history"])
        lines = _term_lines(ax)
        assert set(lines) == {k for k in w if w[k] > 0}
        last = len(d["history"]) - 1
        for k, (x, y) in lines.items():
            ends = [(0, w[k] * d["start_terms"][k]), (last, w[k] * d["terms"][k])]
            kept = [(a, b) for a, b in ends if b > 0]  # values <= 0 cannot sit on a log axis
            np.testing.assert_allclose(x, [a for a, _ in kept])
            np.testing.assert_allclose(y, [b for _, b in kept], rtol=1e-12)
        assert "weighted" in ax.get_ylabel()


def test_tuner_history_of_cli_files_and_checkpoints(tmp_path):
    import json

    hist = [4.0, 2.0, 1.5, 1.0]
    res = {"history": hist, "loss": 1.0, "start_loss": 4.0,
           "terms": {"phase_margin": {"type": "PhaseMarginTerm", "weight": 0.5, "start": 6.0, "end": 1.0},
                     "off": {"type": "StepTerm", "weight": 0.0, "start": 3.0, "end": 3.0},
                     "step": {"type": "StepTerm", "weight": 2.0, "start": 0.5, "end": 0.25}}}
    run = tmp_path / "run"
    run.mkdir()
    (run / "result.json").write_text(json.dumps(res))  # cloc-jax tune-loop's result file
    fig = Figure()
    ax = fig.subplots()
    plotting.plot_tuner_history(run, ax=ax)  # the run folder
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), hist)
    lines = _term_lines(ax)
    assert set(lines) == {"phase_margin", "step"}  # weight 0: off, not drawn
    np.testing.assert_allclose(lines["phase_margin"][1], [3.0, 0.5])
    np.testing.assert_allclose(lines["step"][1], [1.0, 0.5])
    np.testing.assert_allclose(lines["step"][0], [0, 3])
    # a checkpoint holds the total per step only
    ck = tmp_path / "checkpoint.json"
    ck.write_text(json.dumps({"version": 1, "config": {}, "state": {"history": hist, "step": 4}}))
    fig2 = Figure()
    ax2 = fig2.subplots()
    plotting.plot_tuner_history(str(ck), ax=ax2)
    assert len(ax2.get_lines()) == 1 and ax2.get_yscale() == "log"
    np.testing.assert_allclose(ax2.get_lines()[0].get_ydata(), hist)
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(ValueError, match="holds no result.json"):
        plotting.plot_tuner_history(tmp_path / "empty_run")
    with pytest.raises(ValueError, match="cannot read"):
        plotting.plot_tuner_history(tmp_path / "missing.json")


def test_tuner_history_of_a_loop_tune_result():
    """A LoopTuneResult carries no weights: its terms are drawn unweighted, at the start and the end."""
    r = cloc_jax.LoopTuneResult(params={"kp": 1.0}, start={"kp": 2.0}, loss=0.5, start_loss=3.0,
                                terms={"a": 0.25, "b": 0.1}, start_terms={"a": 1.0, "b": 2.0},
                                history=(3.0, 1.0, 0.5), steps=3, status="max_steps", free=("kp",))
    fig = Figure()
    ax = fig.subplots()
    plotting.plot_tuner_history(r, ax=ax)
    assert ax.get_yscale() == "log" and "unweighted" in ax.get_ylabel()
    lines = _term_lines(ax)
    np.testing.assert_allclose(lines["a"][1], [1.0, 0.25])
    np.testing.assert_allclose(lines["b"][1], [2.0, 0.1])
    np.testing.assert_allclose(lines["b"][0], [0, 2])
