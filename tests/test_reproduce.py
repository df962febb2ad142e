"""``cloc-jax reproduce``: the whole pipeline on quick settings, its files, its numbers against
the library's functions called directly, its figures' curves, and its claims table."""

import json
import math
import os

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax.paper import pipeline as R
from cloc_jax.paper.claims import CLAIMS, VARIANT_LABELS, evaluate_claims
from cloc_jax.paper.report import render_markdown


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    rep = R.reproduce(out, quick=True, progress=False, keep_figures=True)
    return out, rep


def test_every_stage_runs_and_every_file_exists(run):
    out, rep = run
    bad = {k: v for k, v in rep["stages"].items() if v["status"] != "ok"}
    assert not bad, bad
    assert rep["meta"]["complete"] is True
    for stem in R.FIGURES:
        p = out / f"{stem}.png"
        assert p.is_file() and p.stat().st_size > 5000, stem
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("report.json", "report.md"):
        assert (out / name).stat().st_size > 1000
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["meta"]["complete"] is True
    assert set(on_disk["figures"]) == set(R.FIGURES)
    md = (out / "report.md").read_text()
    assert "| # | section | claim |" in md and "does not hold" in md and "kappa" in md


def test_phase_margins_agree_with_library_and_core_measurements(run):
    _, rep = run
    m = rep["margins"]
    # measured by the core (issue 2) with cloc_jax.phase_margin, degrees at 50/100/200 Hz
    expected = {"pid": (28.7, 40.7, 37.2), "cloc": (3.1, 25.5, 38.5), "cloc_k1": (16.5, 35.0, 43.9)}
    for name, pms in expected.items():
        for bw, pm in zip(("50", "100", "200"), pms):
            assert m[name][bw]["pm_deg"] == pytest.approx(pm, abs=0.05), (name, bw)
            assert m[name][bw]["crossover_hz"] == pytest.approx(float(bw), rel=1e-6)
    direct = cj.phase_margin(cj.paper_example("cloc", 200.0, kappa=1.0))
    assert m["cloc_k1"]["200"]["pm_deg"] == pytest.approx(direct.pm_deg, abs=1e-9)
    tuned = rep["variants"]["tuned"]["params"]
    keys = ("zeta", "eta", "gamma", "kappa", "omega_r", "omega_f", "M", "N", "omega_l", "omega_d", "omega_t", "omega_i")
    direct_t = cj.phase_margin(R.cloc_loop(100.0, **{k: tuned[k] for k in keys if k in tuned}))
    assert m["tuned"]["100"]["pm_deg"] == pytest.approx(direct_t.pm_deg, abs=1e-9)


def test_builtin_tuned_cloc_is_the_loop_tuners_and_is_current(run):
    """The shipped loop-tuned CLOC is the default tuned variant; the phase margins its tuning run
    recorded are those the present code measures (a stale file fails here)."""
    _, rep = run
    d = json.loads(open(R.BUILTIN_TUNED).read())
    assert rep["tuned"]["source"].startswith("built in")
    params = R.load_tuned(R.BUILTIN_TUNED)
    assert rep["variants"]["tuned"]["params"] == params
    for bw in ("50", "100", "200"):
        assert rep["margins"]["tuned"][bw]["pm_deg"] == pytest.approx(d["measured"]["tuned"][bw]["phase_margin_deg"],
                                                                      abs=1e-6)
        lp = R.cloc_loop(float(bw), **{k: v for k, v in params.items()})
        assert rep["margins"]["tuned"][bw]["pm_deg"] == pytest.approx(cj.phase_margin(lp).pm_deg, abs=1e-9)
    # the CgLp tuner ran too and is reported beside it
    cg = rep["tuned"]["cglp_tuner"]
    assert cg["loss"] < cg["loss_start"] and set(cg["metrics"]) >= {"slope_ratio", "gain_spread_db"}


def test_tuned_figure_shows_the_builtin_tuning_history(run):
    """Figure `tuned` has a panel of the shipped tuned CLOC's tuning history: the file's per-step
    loss on a log axis and each weighted term at the start and at the tuned design; the report
    says where the history comes from."""
    out, rep = run
    with open(R.BUILTIN_TUNED) as fh:
        d = json.load(fh)
    fig = rep["_figures"]["tuned"]
    (ax,) = [a for a in fig.axes if a.get_title().startswith("Tuning history")]
    assert ax.get_yscale() == "log" and "tune_paper_cloc" in ax.get_title()
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), d["history"])
    w = {t["name"]: t["weight"] for t in d["objective"]}
    drawn = {ln.get_label().split(":")[0]: np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()
             if "→" in ln.get_label() and not ln.get_label().startswith("loss")}
    assert set(drawn) == {k for k in w if w[k] > 0}
    for k, y in drawn.items():
        want = [v for v in (w[k] * d["start_terms"][k], w[k] * d["terms"][k]) if v > 0]
        np.testing.assert_allclose(y, want, rtol=1e-12)
    h = rep["tuned"]["history"]
    assert h["steps"] == len(d["history"]) and h["last"] == d["history"][-1]
    md = (out / "report.md").read_text()
    assert "Tuning history (figure `tuned`" in md and d["command"] in md


def test_time_domain_numbers_agree_with_library(run):
    _, rep = run
    s = R.Settings.quick_settings()
    loop = cj.paper_example("cloc", 100.0)
    out, _, _ = R.step_run(loop, 100.0, s, n_bits=rep["step"]["cloc"]["100"]["n_bits"])
    sm = cj.step_metrics(out)
    assert rep["step"]["cloc"]["100"]["overshoot"] == pytest.approx(sm.overshoot, rel=1e-12)
    assert rep["step"]["cloc"]["100"]["n_resets"] == out.n_resets
    # the overshoot is the peak of y above 1 (independent of step_metrics): grid max bounds it from below
    assert out.y.max() - 1 <= sm.overshoot + 1e-12 and sm.overshoot < out.y.max() - 1 + 1e-3
    sw, _ = R.sweep_run(cj.paper_example("pid", 100.0), s)
    np.testing.assert_allclose(rep["sensitivity"]["pid"]["ratio"], sw.ratio, rtol=1e-12)
    # the PID is linear: the simulated ||e||/||r|| is the exact |S(j w)| (steady state), and the DF "prediction" too
    L = np.asarray(cj.open_loop_hosidf(cj.paper_example("pid", 100.0), 2 * np.pi * sw.freqs_hz, 1))
    np.testing.assert_allclose(sw.ratio, np.abs(1 / (1 + L)), rtol=2e-3)
    tr, _ = R.sin_run(loop, s)
    assert rep["sin"]["cloc"]["e_rms"] == pytest.approx(tr.e_rms, rel=1e-12)


def test_frequency_domain_numbers_agree_with_library(run):
    _, rep = run
    # the paper's s^(0.4j) design scored by the tuner's independent metric function
    m = cj.cglp_metrics(1.0, 10.0, 0.4, zeta=3.72, eta=21.37, M=4, N=4)
    a = rep["approximations"]["s04j"]
    assert a["slope"] == pytest.approx(m.slope, rel=1e-9)
    assert a["gain_spread_db"] == pytest.approx(m.gain_spread_db, rel=1e-9)
    assert a["phase_residual_deg"] == pytest.approx(m.phase_residual_deg, rel=1e-9)
    h = cj.hbeta_test(cj.paper_example("cloc", 100.0))
    assert rep["hbeta"]["cloc"]["100"]["passed"] == h.passed
    assert rep["hbeta"]["cloc"]["100"]["bls_stable"] == h.bls_stable
    # psi(12 Hz) = -angle Q(j 2 pi 12): recomputed here from the corner frequencies (numpy)
    wc = 2 * np.pi * 100
    wl = 0.1 ** 0.5 * wc
    z = wl * 3.314 ** np.arange(8)
    p = wl * 7.714 ** np.arange(8)
    w = 2 * np.pi * 12
    psi = -np.degrees(np.sum(np.arctan(w / z)) - np.sum(np.arctan(w / p)))
    assert rep["openloop"]["cloc"]["psi_at_12hz_deg"] == pytest.approx(psi, abs=1e-9)
    # the harmonics' notch: where psi = -180 deg (reset at the BLS zero crossing), not at 12 Hz
    (notch,) = rep["openloop"]["cloc"]["harmonic_notches_hz"]
    (cross,) = rep["openloop"]["cloc"]["psi_mod180_crossings_hz"]
    assert abs(math.log10(notch / cross)) < 0.01 and notch > 1e3


def test_claims_table_is_complete_and_consistent(run):
    _, rep = run
    claims = {c["id"]: c for c in rep["claims"]}
    assert set(claims) == {c[0] for c in CLAIMS}
    for c in claims.values():
        if "all" in c["results"]:
            assert c["results"]["all"]["holds"] in (True, False)
        else:
            assert set(c["results"]) == set(VARIANT_LABELS)
            for v in c["results"].values():  # every claim measured (None only where there is nothing to check)
                assert v["holds"] in (True, False) or "nothing to check" in v["measured"], (c["id"], v)
                assert v["measured"]
    # the printed example does not reach the PID's phase margin at 100 Hz (25.5 / 35.0 vs 40.7 deg)
    assert claims["same-pm"]["results"]["cloc"]["holds"] is False
    assert claims["same-pm"]["results"]["cloc_k1"]["holds"] is False
    # overshoot verdict = comparison of the reported numbers
    st = rep["step"]
    for v in VARIANT_LABELS:
        lower = all(st[v][bw]["overshoot"] < st["pid"][bw]["overshoot"] for bw in ("50", "100", "200"))
        assert claims["lower-os-all"]["results"][v]["holds"] is lower
    sen = rep["sensitivity"]
    for v in VARIANT_LABELS:
        assert claims["lower-peak"]["results"][v]["holds"] is (sen[v]["peak"] < sen["pid"]["peak"])
    assert claims["psi-12hz"]["results"]["cloc"]["holds"] is False
    assert claims["notch-psi0"]["results"]["cloc"]["holds"] is True
    # a claim depends on kappa exactly when the two printed variants disagree
    for c in claims.values():
        if "all" not in c["results"]:
            assert c["depends_on_kappa"] == (c["results"]["cloc"]["holds"] != c["results"]["cloc_k1"]["holds"])
    assert any("Not supported" in f for f in rep["findings"])


def test_claim_evaluation_on_synthetic_numbers():
    # the verdicts follow the numbers they are given (no simulation): a report built by hand
    rep = {"variants": {"pid": {}, "cloc": {}, "cloc_k1": {}},
           "margins": {v: {bw: {"pm_deg": pm} for bw, pm in zip(("50", "100", "200"), pms)}
                       for v, pms in {"pid": (30, 40, 37), "cloc": (20, 39, 45), "cloc_k1": (48, 45, 50)}.items()},
           "step": {v: {bw: {"overshoot": o} for bw, o in zip(("50", "100", "200"), os_)}
                    for v, os_ in {"pid": (0.5, 0.4, 0.45), "cloc": (0.4, 0.3, 0.2), "cloc_k1": (0.6, 0.3, 0.2)}.items()}}
    c = {x["id"]: x for x in evaluate_claims(rep)}
    assert c["same-pm"]["results"]["cloc"]["holds"] is True  # |39 - 40| <= 2
    assert c["same-pm"]["results"]["cloc_k1"]["holds"] is False
    assert c["lower-os-all"]["results"]["cloc"]["holds"] is True
    assert c["lower-os-all"]["results"]["cloc_k1"]["holds"] is False  # 0.6 > 0.5 at 50 Hz
    assert c["lower-os-all"]["depends_on_kappa"] is True
    assert c["pid-pm-falls"]["results"]["cloc"]["holds"] is True  # 40 -> 37, overshoot 0.4 -> 0.45
    assert c["cloc-pm-rises"]["results"]["cloc"]["holds"] is True
    assert c["both-lose-50"]["results"]["cloc"]["holds"] is True  # PM 39 -> 20, overshoot 0.3 -> 0.4; PID too
    assert c["both-lose-50"]["results"]["cloc_k1"]["holds"] is False  # PM 45 -> 48 at 50 Hz: no loss
    assert c["lower-peak"]["results"]["cloc"]["holds"] is None  # not measured
    md = render_markdown(dict(rep, claims=list(c.values())))
    assert "not measured" in md and "**holds**" in md


def _lines_of(ax):
    return [ln for ln in ax.get_lines() if len(np.atleast_1d(ln.get_xdata())) > 2]


def _lines(fig):
    return [ln for ax in fig.axes for ln in ax.get_lines() if len(np.atleast_1d(ln.get_xdata())) > 2]


@pytest.mark.parametrize("stem", list(R.FIGURES))
def test_figure_curves_are_finite_and_in_range(run, stem):
    _, rep = run
    fig = rep["_figures"][stem]
    lines = _lines(fig)
    assert lines, f"{stem}: no curves"
    for ln in lines:
        x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(y)), (stem, ln.get_label())
    if stem in ("s04j", "s_1_02j", "cglp", "controllers", "openloop", "tuned"):
        ax_mag = fig.axes[0]
        for ln in ax_mag.get_lines():
            y = np.asarray(ln.get_ydata(), float)
            if y.size > 2:
                assert -350 < y.min() and y.max() < 200, (stem, ln.get_label())
    if stem == "step":
        for ax in fig.axes:
            for ln in ax.get_lines():
                y = np.asarray(ln.get_ydata(), float)
                if y.size > 2:
                    # starts at rest, stays bounded (the 50 Hz CLOCs, PM 3 deg and below, ring for the whole horizon)
                    assert y[0] == pytest.approx(0.0, abs=1e-9) and -1.0 < y.min() and y.max() < 3.0
                    if ln.get_label().startswith("PID"):
                        assert abs(y[-1] - 1.0) < 0.05  # the PID has settled at the end of each horizon
        assert len(fig.axes) == 3 and all(len(_lines_of(ax)) == 4 for ax in fig.axes)  # 4 controllers per bandwidth
    if stem == "sensitivity":
        for ln in fig.axes[0].get_lines():
            y = np.asarray(ln.get_ydata(), float)
            if y.size > 2:
                assert -150 < y.min() and y.max() < 10, ln.get_label()  # dB; peaks ~ +1.7 dB
    if stem == "sin":
        for ln in fig.axes[0].get_lines():
            y = np.asarray(ln.get_ydata(), float)
            assert np.max(np.abs(y)) < 100, ln.get_label()  # micro-units: errors ~1e-5 for r = sin(2 pi t)
    if stem == "openloop":  # the drawn PID magnitude is |L(j w)| of the library
        ln = fig.axes[0].get_lines()[0]
        f = np.asarray(ln.get_xdata(), float)
        L = np.asarray(cj.open_loop_hosidf(cj.paper_example("pid", 100.0), 2 * np.pi * f, 1))
        np.testing.assert_allclose(ln.get_ydata(), 20 * np.log10(np.abs(L)), atol=1e-9)


def test_cli_runs_a_subset_and_reports_failures(tmp_path, monkeypatch, capsys):
    from cloc_jax.cli import main

    assert main(["reproduce", "--out", str(tmp_path / "a"), "--quick", "--quiet", "--stages", "margins"]) == 0
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    assert list(rep["stages"]) == ["margins"] and rep["margins"]["pid"]["100"]["pm_deg"] == pytest.approx(40.7, abs=0.05)

    def boom(ctx):
        raise RuntimeError("boom")

    stages = tuple((n, boom if n == "cglp_concept" else f) for n, f in R.STAGES)
    monkeypatch.setattr(R, "STAGES", stages)
    code = main(["reproduce", "--out", str(tmp_path / "b"), "--quick", "--quiet", "--stages", "cglp_concept,margins"])
    assert code == 1
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert rep["stages"]["cglp_concept"]["status"] == "error" and "boom" in rep["stages"]["cglp_concept"]["error"]
    assert rep["stages"]["margins"]["status"] == "ok"  # the other stage still ran and was written
    assert "boom" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown stage"):
        R.reproduce(tmp_path / "c", stages=["nope"], progress=False)
    assert main(["reproduce", "--out", str(tmp_path / "d"), "--stages", "nope"]) == 2


def test_report_writing_is_atomic_and_json_clean(tmp_path):
    from cloc_jax.paper.report import to_jsonable, write_json

    write_json(tmp_path / "r.json", {"a": np.float64(1.5), "b": np.array([1, 2]), "c": float("nan"), "d": (np.bool_(1),)})
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": 1.5, "b": [1, 2], "c": None, "d": [True]}
    assert [p for p in os.listdir(tmp_path) if p.startswith(".tmp")] == []
    assert to_jsonable({"x": complex(1, 2)}) == {"x": {"re": 1.0, "im": 2.0}}


def test_tradeoff_stage_numbers_agree_with_the_other_stages_and_exact_values(run):
    """The targets table: the PID's simulated peak at each bandwidth is the exact max |1/(1+L)| of a
    linear loop (dense numpy grid); the tuned design's verdicts agree with the step and margin stages."""
    from cloc_jax.paper.stages.tradeoffs import TARGETS

    _, rep = run
    tr = rep["tradeoffs"]
    assert set(tr["targets"]) == {tid for tid, _, _ in TARGETS}
    assert {"pid", "printed", "tuned"} <= set(tr["designs"])
    for bw in ("50", "100", "200"):
        pid = cj.paper_example("pid", float(bw))
        f = np.geomspace(0.5 * float(bw), 2.0 * float(bw), 4001)
        S = np.abs(1 / (1 + np.asarray(cj.open_loop_hosidf(pid, 2 * np.pi * f, 1))))
        pk = tr["designs"]["pid"]["peak"][bw]
        s_at = float(np.abs(1 / (1 + np.asarray(cj.open_loop_hosidf(pid, 2 * np.pi * np.array([pk["peak_hz"]]), 1))))[0])
        assert pk["peak"] == pytest.approx(s_at, rel=3e-3), bw  # the simulated ratio is |S| where it was found
        assert S.max() * (1 - 0.05) <= pk["peak"] <= S.max() * (1 + 3e-3), bw  # and near the exact maximum
    # the tuned design's stored measurements are its own: same phase margins as the margins stage
    for bw in ("50", "100", "200"):
        assert tr["designs"]["tuned"]["measured"][bw]["phase_margin_deg"] == pytest.approx(
            rep["margins"]["tuned"][bw]["pm_deg"], abs=1e-6)
    pid_os = {bw: rep["step"]["pid"][bw]["overshoot"] for bw in ("50", "100", "200")}
    lower = all(tr["designs"]["tuned"]["measured"][bw]["overshoot"] < pid_os[bw] for bw in pid_os)
    assert tr["targets"]["os-below-pid"]["tuned"]["holds"] is lower
    md = (run[0] / "report.md").read_text()
    assert "## Tuning targets and trade-offs" in md
