"""Smoke test of the benchmark runner and harness (benchmarks/): one tiny benchmark, the JSON schema."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import benchmarks  # noqa: E402
from benchmarks import _harness as H  # noqa: E402
from benchmarks.bench_hosidf import numpy_loop, peer_inputs  # noqa: E402

import cloc_jax as cj  # noqa: E402


def _small_cglp():
    return cj.cglp(10.0, 0.0, 1000.0, shaping=cj.shaping_filter(10.0, 4.0, 6.0, 2, 3, 10.0))


def _tiny_module():
    """A benchmark module built only from the harness API, as bench_*.py files are."""

    def run(quick: bool) -> dict:
        c = _small_cglp()
        m = peer_inputs(c)
        w = np.logspace(0, 3, 20)
        t_p, t_q = H.compare(lambda: cj.sweep_hosidf(c, w, 3), lambda: numpy_loop(m, w, (1, 3)),
                             repeat=2, min_time=0.001, names=("sweep_hosidf", "numpy loop"))
        acc = H.errors(np.asarray(cj.sweep_hosidf(c, w, 3))[0::2], numpy_loop(m, w, (1, 3)))
        row = H.case("tiny", params=dict(n_freq=20), project=t_p, peer=t_q,
                     accuracy={"vs_peer_rel": acc["max_rel"]},
                     target={"description": "runs", "met": True})
        return H.result("tiny", "Tiny smoke benchmark", [row], quick=quick, notes="smoke")

    mod = types.ModuleType("benchmarks.bench_tiny")
    mod.run = run
    return mod


def _broken_module():
    mod = types.ModuleType("benchmarks.bench_broken")

    def run(quick):
        raise RuntimeError("deliberately broken")

    mod.run = run
    return mod


def test_runner_writes_json_and_table(tmp_path):
    results = benchmarks.run_benchmarks([_tiny_module(), _broken_module()], quick=True, out_dir=tmp_path,
                                        stream=open(tmp_path / "log.txt", "w"))
    assert [r["name"] for r in results] == ["tiny", "broken"]
    data = json.loads((tmp_path / "tiny.json").read_text())
    H.validate(data)
    assert data["schema"] == H.SCHEMA_VERSION and data["quick"] is True
    row = data["cases"][0]
    assert row["project"]["name"] == "sweep_hosidf" and row["peer"]["name"] == "numpy loop"
    assert row["project"]["median_s"] > 0 and len(row["project"]["times_s"]) >= 1
    assert row["ratio"] == pytest.approx(row["peer"]["median_s"] / row["project"]["median_s"])
    assert row["accuracy"]["vs_peer_rel"] < 1e-9  # the numpy loop and the project agree
    assert set(data["machine"]) >= {"cpu_model", "nproc", "jax", "jax_devices"}
    broken = json.loads((tmp_path / "broken.json").read_text())
    assert "deliberately broken" in broken["error"]
    table = (tmp_path / "RESULTS.md").read_text()
    assert "| tiny | sweep_hosidf |" in table and "**Failed:**" in table


def test_validate_rejects_bad_results():
    t = H.Timing([0.1, 0.2], 1, None, "x")
    good = H.result("g", "G", [H.case("c", params={}, project=t)], quick=False)
    H.validate(good)
    bad = json.loads(json.dumps(good))
    del bad["cases"][0]["accuracy"]
    with pytest.raises(ValueError, match="accuracy"):
        H.validate(bad)
    bad = json.loads(json.dumps(good))
    bad["cases"][0]["project"]["median_s"] = 0.0
    with pytest.raises(ValueError, match="median_s"):
        H.validate(bad)
    bad = json.loads(json.dumps(good))
    bad["cases"][0]["target"] = {"description": "x"}
    with pytest.raises(ValueError, match="target"):
        H.validate(bad)
    with pytest.raises(ValueError, match="lacks key 'cases'"):
        H.validate({k: v for k, v in good.items() if k != "cases"})


def test_harness_timing_and_errors():
    calls = []
    t = H.measure(lambda: calls.append(1), warmup=2, repeat=3, min_time=0.0)
    assert len(t.times_s) == 3 and t.number == 1 and len(calls) >= 2 + 3
    a, b = H.compare(lambda: sum(range(100)), lambda: sum(range(10_000)), repeat=3, min_time=0.002)
    assert b.median_s > a.median_s  # 100x more work measured as slower
    e = H.errors([1.0, 2.0 + 1e-6], [1.0, 2.0])
    assert e["max_abs"] == pytest.approx(1e-6) and e["max_rel"] == pytest.approx(5e-7)


def test_peer_loop_matches_exact_steady_state():
    """The benchmark's numpy peer is itself correct: against the exact periodic orbit."""
    c = _small_cglp()
    w = np.logspace(0, 3, 10)  # same grid as tests/test_sharding.py (shares compiled kernels)
    peer = numpy_loop(peer_inputs(c), w, (1, 3))
    zeros, poles = cj.filter_corners(10.0, 4.0, 6.0, 2, 3)
    s = 1j * w
    sf = np.prod([1 + s / z for z in np.asarray(zeros)], 0) / np.prod([1 + s / p for p in np.asarray(poles)], 0)
    sf = sf / (1 + s / 10.0)
    ss = np.asarray(cj.steady_state_harmonics(c.reset_element, w, np.angle(sf), 3))
    lead = lambda x: (1 + 1j * x / (float(c.kappa) * 10.0)) / (1 + 1j * x / 1000.0)
    exact = np.stack([ss[:, 0] * lead(w), ss[:, 2] * lead(3 * w)])
    assert H.errors(peer, exact)["max_rel"] < 1e-9


def test_discover_and_cli_list():
    names = benchmarks.discover()
    assert {"hosidf", "freqresp", "scaling", "gradients"} <= set(names)
    out = subprocess.run([sys.executable, "-m", "benchmarks", "--list"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "hosidf" in out.stdout.split()


def test_isolated_run_records_a_dead_child(tmp_path):
    """A benchmark whose process dies (here: the child rejects an unknown name, exit status 2)
    is recorded as failed instead of stopping the suite."""
    res = benchmarks._run_isolated("no_such_benchmark", True, tmp_path, open(tmp_path / "log.txt", "w"))
    assert "ended without a result (exit status 2" in res["error"]
    assert json.loads((tmp_path / "no_such_benchmark.json").read_text())["error"] == res["error"]


def test_tune_sim_smoke(tmp_path, monkeypatch):
    """The Adam vs Nelder-Mead benchmark of the simulated objective (benchmarks/bench_tune_sim.py),
    on its stand-in objective: both optimizers minimise the same function of the same parameter
    vector, the result has the harness's schema, the loss-vs-time curves and the plot."""
    from benchmarks import bench_tune_sim as B
    from cloc_jax.paper.design import paper_start

    monkeypatch.setattr(H, "_output_dir", tmp_path)
    monkeypatch.delenv(B.BUDGET_ENV, raising=False)
    res = H.validate(B.run(smoke=True, steps=6, n_starts=2, maxfev=40))
    assert res["name"] == "tune_sim" and res["plots"] == ["tune_sim_smoke.png"]
    assert (tmp_path / "tune_sim_smoke.png").stat().st_size > 1000
    acc = res["cases"][0]["accuracy"]
    def closed(p):
        return math.log(p["kappa"] / 1.2) ** 2 + math.log(p["omega_d"] / 300.0) ** 2

    # the stand-in loss at the printed start and at each side's answer, by its closed form
    assert acc["start_loss"] == pytest.approx(closed(paper_start()), rel=1e-12)
    for side in ("adam", "nelder_mead"):
        s = res["sides"][side]
        assert s["loss"] == pytest.approx(closed(s["params"]), rel=1e-10, abs=1e-14), side
        assert s["loss"] < 0.9 * acc["start_loss"], side
        assert s["compile_s"] > 0 and s["wall_s"] > 0
        # only the free parameters moved
        start = paper_start()
        assert {k for k in start if abs(s["params"][k] - start[k]) > 1e-9 * abs(start[k])} <= {"kappa", "omega_d"}
    assert acc["nm_evaluations"] == 40 and acc["adam_steps_done"] == 6
    nm = [m[2] for m in res["curves"]["nelder_mead"]["marks"]]
    assert all(b <= a for a, b in zip(nm[:-1], nm[1:]))  # a running best
    assert nm[-1] == acc["nm_final_loss"]
    t = acc["nm_time_to_common_s"]
    assert isinstance(t, float) and 0 < t <= acc["nm_wall_s"]
