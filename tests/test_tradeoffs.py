"""The trade-off view of the paper's tuned CLOC: target verdicts on hand-built measurements, the
choice of the best design per missed target, the trade-off file's reader and the shipped file."""

import json
import math

import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax.paper.design import printed_cloc_params
from cloc_jax.paper.stages.tradeoffs import MAX_RESETS, TARGETS, best_designs, evaluate_targets, tradeoffs_section
from cloc_jax.paper.tradeoffs import BUILTIN_TRADEOFFS, TRADEOFF_DESIGNS, load_tradeoffs

BWS = ("50", "100", "200")


def _design(os_, pm100, low, resets, peak, params=None, bls=(True, True, True)):
    """Measurements of one design: overshoots and 1 Hz / bw/20 / bw/10 ratios per bandwidth."""
    m = {}
    for i, bw in enumerate(BWS):
        b = float(bw)
        trk = {f"{f:g}": dict(ratio=r, resets_per_period=resets[i]) for f, r in zip((1.0, b / 20, b / 10), low[i])}
        m[bw] = dict(overshoot=os_[i], phase_margin_deg=pm100 if bw == "100" else 30.0, bls_stable=bls[i], tracking=trk)
    return dict(params=params or {}, measured=m, peak={bw: dict(peak=peak[i]) for i, bw in enumerate(BWS)})


def _designs():
    pr = printed_cloc_params()
    moved = dict(pr, zeta=pr["zeta"] * 0.9, eta=pr["eta"] * 1.06, omega_r=pr["omega_r"] * 0.8)
    barely = dict(pr, zeta=pr["zeta"] * 0.9, eta=pr["eta"] * 0.97, omega_r=pr["omega_r"] * 0.8)
    low = ((1.0, 2.0, 3.0),) * 3
    return {
        "pid": _design((0.5, 0.4, 0.4), 40.0, ((2.0, 4.0, 6.0),) * 3, (2, 2, 2), (2.0, 1.5, 1.6)),
        "printed": _design((0.9, 0.5, 0.3), 25.0, low, (10, 4, 4), (13.0, 2.0, 1.4), params=pr),
        # meets everything but the tracking against the printed CLOC and the reset count
        "tuned": _design((0.45, 0.2, 0.01), 47.0, ((1.2, 2.5, 3.0),) * 3, (6, 4, 6), (1.9, 1.1, 1.0),
                         params=barely),
        # few resets, but overshoots more than the PID at 50 Hz
        "few": _design((0.55, 0.3, 0.2), 41.0, ((1.1, 2.2, 3.0),) * 3, (2, 2, 4), (1.9, 1.2, 1.1), params=moved),
        # tracks better than the printed CLOC, at the price of the phase margin and the resets
        "track": _design((0.49, 0.35, 0.25), 38.0, ((0.9, 1.9, 3.0),) * 3, (8, 8, 8), (1.95, 1.4, 1.3),
                         params=moved),
    }


def test_target_verdicts_follow_the_numbers():
    D = _designs()
    t = evaluate_targets(D)
    assert set(t) == {tid for tid, _, _ in TARGETS}
    assert "pid" not in t["os-below-pid"] and "printed" not in t["os-below-printed"]
    assert "printed" not in t["moved-5pct"]
    # eta moved 3 % only: not tuned; the score is minus the smallest move
    assert t["moved-5pct"]["tuned"]["holds"] is False
    assert t["moved-5pct"]["tuned"]["score"] == pytest.approx(-0.03)
    assert t["moved-5pct"]["few"]["holds"] is True
    assert t["os-below-pid"]["tuned"]["holds"] is True
    assert t["os-below-pid"]["few"]["holds"] is False  # 0.55 > 0.5 at 50 Hz
    assert t["os-below-pid"]["few"]["score"] == pytest.approx(0.55 / 0.5)
    assert t["os-below-printed"]["tuned"]["holds"] is True
    assert t["os-below-printed"]["track"]["holds"] is True
    # tracking: 1 Hz and bw/20 only (bw/10 is not a target frequency)
    assert t["track-below-printed"]["tuned"]["score"] == pytest.approx(2.5 / 2.0)
    assert t["track-below-printed"]["track"]["holds"] is True
    assert t["track-below-printed"]["track"]["score"] == pytest.approx(1.9 / 2.0)
    assert t["track-below-pid"]["printed"]["holds"] is True
    assert t["pm100-pid"]["track"]["holds"] is False and t["pm100-pid"]["few"]["holds"] is True
    assert t["peak-below-pid"]["tuned"]["holds"] is True  # 1.9 < 2.0, 1.1 < 1.5, 1.0 < 1.6
    assert t["peak-below-pid"]["track"]["holds"] is True
    assert t["peak-below-printed"]["track"]["score"] == pytest.approx(max(1.95 / 13, 1.4 / 2.0, 1.3 / 1.4))
    assert t["resets-le-4"]["few"]["holds"] is True and t["resets-le-4"]["tuned"]["score"] == 6
    assert t["resets-le-4"]["printed"]["measured"] == "10/4/4"
    D["tuned"]["measured"]["200"]["bls_stable"] = False
    assert evaluate_targets(D)["bls-stable"]["tuned"]["measured"] == "unstable at 200 Hz"
    assert MAX_RESETS == 4


def test_best_design_per_missed_target_and_what_it_costs():
    D = _designs()
    t = evaluate_targets(D)
    b = best_designs(t, ["tuned", "few", "track"])
    assert set(b) == {"moved-5pct", "track-below-printed", "resets-le-4"}  # the targets 'tuned' misses
    assert b["resets-le-4"]["best"] == "few" and b["resets-le-4"]["holds"] is True
    assert b["resets-le-4"]["misses"] == ["track-below-printed", "os-below-pid"]
    assert b["track-below-printed"]["best"] == "track"
    assert b["track-below-printed"]["misses"] == ["pm100-pid", "resets-le-4"]
    assert b["moved-5pct"]["best"] in ("few", "track") and b["moved-5pct"]["holds"] is True
    # of two designs that meet a target equally well, the one that misses fewer others is the best
    for bw in BWS:
        for v in D["track"]["measured"][bw]["tracking"].values():
            v["resets_per_period"] = 4
    t2 = evaluate_targets(D)
    assert t2["resets-le-4"]["track"]["score"] == t2["resets-le-4"]["few"]["score"] == 4
    b2 = best_designs(t2, ["tuned", "few", "track"])
    assert b2["resets-le-4"]["best"] == "track" and b2["resets-le-4"]["misses"] == ["pm100-pid"]
    # without alternatives the tuned design is its own best, and still misses
    b1 = best_designs(t, ["tuned"])
    assert b1["resets-le-4"] == dict(best="tuned", holds=False, score=6.0,
                                     misses=["moved-5pct", "track-below-printed", "resets-le-4"])
    md = "\n".join(tradeoffs_section({"tradeoffs": dict(
        designs={n: dict(label=n, source="hand-built") for n in D}, targets=t, tradeoffs=b,
        target_text={tid: text for tid, text, _ in TARGETS})}))
    assert "## Tuning targets and trade-offs" in md and "best **few** (meets it" in md
    assert md.count("**no**") == sum(not c["holds"] for row in t.values() for c in row.values())


def test_tradeoff_file_reader(tmp_path):
    assert load_tradeoffs(tmp_path / "absent.json") == {}
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"nope": 1}))
    with pytest.raises(ValueError, match="designs"):
        load_tradeoffs(p)
    good = dict(printed_cloc_params())
    p.write_text(json.dumps({"designs": {"a": {"params": good, "favours": "x"},
                                         "b": {"params": dict(good, gamma=1.5)}}}))
    with pytest.raises(ValueError, match="design 'b'.*gamma"):
        load_tradeoffs(p)
    p.write_text(json.dumps({"designs": {"a": {"params": good, "favours": "x"}}}))
    d = load_tradeoffs(p)
    assert d["a"]["favours"] == "x" and d["a"]["params"]["zeta"] == pytest.approx(good["zeta"])


@pytest.mark.skipif(not load_tradeoffs(), reason="no trade-off designs shipped")
def test_shipped_tradeoff_designs_are_current():
    """The shipped file was written for the designs of TRADEOFF_DESIGNS, and each stored measurement
    belongs to its parameters (phase margins recomputed here)."""
    from cloc_jax.paper.tuning import paper_cloc_builder

    d = load_tradeoffs(BUILTIN_TRADEOFFS)
    assert set(d) == set(TRADEOFF_DESIGNS)
    build = paper_cloc_builder()
    for name, rec in d.items():
        favours, weights, seed = TRADEOFF_DESIGNS[name]
        assert rec["favours"] == favours and rec["weights"] == weights and rec["seed"] == seed, name
        loops = build({k: v for k, v in rec["params"].items() if k not in ("M", "N")})
        for bw in BWS:
            pm = float(cj.phase_margin(loops[bw]).pm_deg)
            assert math.isclose(pm, rec["measured"][bw]["phase_margin_deg"], abs_tol=1e-6), (name, bw)
            assert np.isfinite(rec["measured"][bw]["overshoot"])


def test_stage_uses_a_stored_record_only_when_it_belongs_to_the_parameters(monkeypatch):
    """A stored measurement whose phase margins are not those of the design's parameters (a stale
    file) is measured again; a matching one is used as stored. The measurement and the peak sweeps
    are replaced by stand-ins here (they are tested on their own)."""
    import types

    from cloc_jax.paper import tuning
    from cloc_jax.paper.context import Settings, Variant
    from cloc_jax.paper.stages import tradeoffs as T
    from cloc_jax.paper.tuned import BUILTIN_TUNED

    stored = json.loads(open(BUILTIN_TUNED).read())["measured"]
    stale = json.loads(json.dumps(stored["tuned"]))
    stale["100"]["phase_margin_deg"] += 1.0  # as if the parameters had changed since
    calls = []

    def fake_measure(loops, **kw):
        calls.append(kw)
        return json.loads(json.dumps(stored["printed"]))

    monkeypatch.setattr(tuning, "measure_paper_loops", fake_measure)
    monkeypatch.setattr(T, "_peak", lambda loop, bw, ctx, nb: dict(peak=1.0, peak_hz=bw, peak_rel_accuracy=0.0))
    monkeypatch.setattr(T, "_peak_bits", lambda loops, ctx, nb: 20)
    from cloc_jax.paper.tuned import load_tuned

    params = load_tuned(BUILTIN_TUNED)
    from cloc_jax.paper.design import paper_cloc

    variants = {"cloc": Variant("cloc", "printed", lambda bw: cj.paper_example("cloc", bw), printed_cloc_params(), "C3"),
                "tuned": Variant("tuned", "tuned", lambda bw: paper_cloc(bw, **params), params, "C2")}
    # a tuned file without the references' records (e.g. --tuned FILE): the shipped ones serve
    for record, expect_calls in ((dict(stored, tuned=stale), 1), (stored, 0), (dict(tuned=stored["tuned"]), 0)):
        calls.clear()
        ctx = types.SimpleNamespace(variants=variants, settings=Settings.quick_settings(),
                                    results={"tuned": {"tuner_record": {"measured": record}}})
        monkeypatch.setattr("cloc_jax.paper.tradeoffs.load_tradeoffs", lambda path: {})
        out = T.stage_tradeoffs(ctx)
        assert len(calls) == expect_calls
        src = out["designs"]["tuned"]["source"]
        assert src.startswith("measured in this run") if expect_calls else src.startswith("stored"), src
        assert out["designs"]["pid"]["source"].startswith("stored")
        assert out["designs"]["printed"]["source"].startswith("stored")
