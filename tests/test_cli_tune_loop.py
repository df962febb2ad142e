"""``cloc-jax tune-loop``: config -> loops/terms/params, a short run against tune_loop called directly,
Ctrl-C + --resume bit for bit, bad configs (exit 2, nothing written), the Pade delay model."""

import json
import math
import re
from pathlib import Path

import jax
import numpy as np
import pytest
from compile_counter import backend_compiles

import cloc_jax as cj
from cloc_jax.cli import main
from cloc_jax.cli import tune_loop as cli

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tune_loop.toml"
WN2, TWO_Z_WN = 3947.8417604357433, 12.566370614359172  # the example's plant: wn = 2 pi 10 Hz, z = 0.1
W = 2 * np.pi * np.array([1.0, 10.0, 60.0, 100.0, 300.0])


def _sub(text, old, new):
    assert old in text, f"the example no longer contains {old!r}"
    return text.replace(old, new, 1)


def _tiny_text():
    """The example with tiny simulation settings, 4 steps of 1 (shared by every run of this file)."""
    s = EXAMPLE.read_text()
    for old, new in (("M = 4 ", "M = 1 "), ("N = 4 ", "N = 1 "), ("pade_order = 2 ", "pade_order = 1 "),
                     ("n_steps = 600", "n_steps = 64"), ("steps_per_period = 256", "steps_per_period = 64"),
                     ("n_periods = 2 ", "n_periods = 1 "), ("freqs_hz = [5.0, 10.0]", "freqs_hz = [10.0]"),
                     ("steps = 100 ", "steps = 4 "), ("chunk = 5 ", "chunk = 1 "),
                     ("checkpoint_every = 25", "checkpoint_every = 2")):
        s = _sub(s, old, new)
    return s


def _json(path):
    return json.loads(Path(path).read_text())


def _L1(loop):
    return np.asarray(cj.open_loop_hosidf(loop, W, 1))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny config run by the CLI with a Ctrl-C at step 2, then ``--resume``d to the end.

    Every other run of this file has the same problem (one compiled objective when the tuner's
    chunk cache hits)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CLOC_JAX_CACHE_DIR", "off")  # no persistent cache: nothing written to ~/.cache by the tests
        d = tmp_path_factory.mktemp("tune_loop")
        cfg = d / "tiny.toml"
        cfg.write_text(_tiny_text())
        cut = d / "cut"
        real = cli._progress_class

        mark = []

        def ctrl_c_at_2():
            class P(real()):
                def compiling(self):
                    super().compiling()
                    mark.append(len(names))  # the start check is done: the run's program exists

                def __call__(self, step, steps, loss):
                    super().__call__(step, steps, loss)
                    if step >= 2:
                        raise KeyboardInterrupt

            return P

        mp.setattr(cli, "_progress_class", ctrl_c_at_2)
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err), backend_compiles() as names:
            rc = main(["tune-loop", str(cfg), "--out", str(cut)])
        assert rc == 130, err.getvalue()
        late = names[mark[0]:]  # compiled after the start check: the run and its result
        part = _json(cut / "result.json")
        ck_step = _json(cut / "checkpoint.json")["state"]["step"]
        mp.setattr(cli, "_progress_class", real)
        assert main(["tune-loop", str(cfg), "--out", str(cut), "--resume", "--quiet"]) == 0
        yield {"d": d, "cfg": cfg, "out": cut, "err": err.getvalue(), "part": part, "ck_step": ck_step, "late": late}


# ----------------------------------------------------------------------------- mapping, no run
def test_example_builds_the_loop_terms_and_params_it_documents():
    p = cli.load_config(EXAMPLE)
    start = {k: v.start for k, v in p.params.items()}
    # the loop, built here by hand with an exact delay (the CLI uses a [2/2] Pade: ~1e-7 at 300 Hz)
    ref = cj.make_loop(cj.tf([WN2], [1.0, TWO_Z_WN, WN2], delay=1e-4), pre=cj.first_order(418.9, 942.5),
                       cglp=cj.cglp(198.7, 0.0, 19869.0,
                                    shaping=cj.shaping_filter(198.7, 3.3, 7.7, 4, 4, 198.7)),
                       post=cj.pi_block(62.83))
    ref = cj.set_bandwidth(ref, 100.0)
    got = p.builder({k: np.float64(v) for k, v in start.items()})
    assert isinstance(got, cj.Loop)
    np.testing.assert_allclose(_L1(got), _L1(ref), rtol=1e-5)
    assert float(got.kp) == pytest.approx(float(ref.kp), rel=1e-6)
    assert p.objective.terms == (cj.PhaseMarginTerm(40.0, "loop", 628.3, weight=0.01),
                                 cj.StepTerm(0.03, kind="overshoot", n_steps=600, weight=1.0),
                                 cj.TrackingTerm((5.0, 10.0), steps_per_period=256, n_periods=2, weight=0.1))
    assert {k: p.params[k] for k in ("zeta", "eta", "gamma", "omega_r")} == {
        "zeta": cj.Param(3.3, 2.0, 6.0), "eta": cj.Param(7.7, 3.0, 15.0), "gamma": cj.Param(0.0, -0.5, 0.8),
        "omega_r": cj.Param(198.7, 60.0, 600.0)}
    assert set(p.fixed) == {"omega_l", "omega_f", "omega_d", "omega_t", "omega_i"}
    assert p.settings == {"steps": 100, "learning_rate": 0.05, "n_starts": 1, "spread": 0.1, "seed": 0, "chunk": 5,
                          "patience": 20, "tol": None, "checkpoint_every": 25}


def test_example_shows_every_key():
    text = EXAMPLE.read_text()
    shown = set(re.findall(r"^#?\s*([A-Za-z_]+)\s*=", text, flags=re.MULTILINE))
    keys = {*cli._OPTIMIZER_KEYS, *(k for ks in cli._PLANT_FORMS.values() for k in ks), "delay", "pade_order",
            *cli._CONTROLLER_KEYS, *cli._ANNEAL_KEYS}
    assert not keys - shown, sorted(keys - shown)
    assert all(f'"{t}"' in text or f"{t} (" in text for t in cli._term_classes()), "a term type is not shown"
    for line in text.splitlines():
        if re.match(r"^\s*\w+\s*=", line):
            assert "#" in line, f"undocumented key line: {line!r}"


def test_plant_forms_and_paper_structure(tmp_path):
    # zpk and state space give the tf plant's loop; paper_cloc at three bandwidths is paper_cloc_builder's
    zp = [complex(r) for r in np.roots([1.0, TWO_Z_WN, WN2])]
    base = "[controller]\nstructure = 'paper_cloc'\nbandwidth_hz = [50, 100.0, 200]\n[params]\nzeta = 3.5\n" \
           "[[terms]]\ntype = 'df_tracking'\nfreqs_hz = [5.0]\n"
    plants = {
        "tf": f"num = [{WN2!r}]\nden = [1.0, {TWO_Z_WN!r}, {WN2!r}]",
        "zpk": f"zeros = []\npoles = [[{zp[0].real!r}, {zp[0].imag!r}], [{zp[1].real!r}, {zp[1].imag!r}]]\n"
               f"k = {WN2!r}",
        "ss": f"A = [[0.0, 1.0], [{-WN2!r}, {-TWO_Z_WN!r}]]\nB = [0.0, 1.0]\nC = [{WN2!r}, 0.0]",
    }
    loops = {}
    for form, text in plants.items():
        f = tmp_path / f"{form}.toml"
        f.write_text(f"[plant]\n{text}\n" + base)
        p = cli.load_config(f)
        loops[form] = p.builder({"zeta": np.float64(3.5)})
        assert list(loops[form]) == ["50", "100", "200"]
    from cloc_jax.paper.tuning import paper_cloc_builder

    plant = cj.tf([WN2], [1.0, TWO_Z_WN, WN2])
    ref = paper_cloc_builder(plant=plant)({"zeta": np.float64(3.5)})
    for form, lp in loops.items():
        for k, r in ref.items():
            np.testing.assert_allclose(_L1(lp[k]), _L1(r), rtol=1e-9, err_msg=f"{form} {k}")


def test_paper_cloc_builder_on_another_plant():
    """paper_cloc_builder(plant=...): the paper's plant given explicitly builds the default loops
    (every leaf to 1e-15); another plant gives the loop that make_loop assembles from the paper's
    blocks on that plant (built here independently), kp set so that |L_1| = 1 at each bandwidth."""
    from cloc_jax._lti import first_order, pi_block
    from cloc_jax.paper.design import CROSSOVER_RAD_S, PAPER, mass_plant, paper_cglp
    from cloc_jax.paper.tuning import paper_cloc_builder

    p = {"zeta": np.float64(3.5), "kappa": np.float64(1.3), "omega_d": np.float64(400.0)}
    default, explicit = paper_cloc_builder()(p), paper_cloc_builder(plant=mass_plant())(p)
    assert paper_cloc_builder(plant=mass_plant()) == paper_cloc_builder(plant=mass_plant())  # shares compiled code
    assert list(default) == list(explicit) == ["50", "100", "200"]
    for k in default:
        la, lb = (jax.tree_util.tree_leaves(x[k]) for x in (default, explicit))
        assert len(la) == len(lb)
        for a, b in zip(la, lb):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-15, atol=1e-15)
    plant = cj.tf([WN2], [1.0, TWO_Z_WN, WN2])
    other = paper_cloc_builder(plant=plant)(p)
    c = PAPER["cloc"]
    direct = cj.make_loop(plant, pre=first_order(400.0, c["t"] * CROSSOVER_RAD_S),
                          cglp=paper_cglp(zeta=3.5, kappa=1.3), post=pi_block(c["i"] * CROSSOVER_RAD_S))
    for k, lp in other.items():
        bw = 2 * np.pi * float(k)
        assert abs(complex(np.asarray(cj.open_loop_hosidf(lp, np.array([bw]), 1))[0])) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(_L1(lp), _L1(direct.replace(kp=lp.kp)), rtol=1e-12)
        assert not np.allclose(_L1(lp), _L1(default[k]), rtol=1e-3)
    assert paper_cloc_builder(plant=plant) != paper_cloc_builder()
    with pytest.raises(ValueError, match="bandwidths_hz"):
        paper_cloc_builder((50.0, -1.0))
    with pytest.raises(TypeError):
        paper_cloc_builder(plant="1/s^2")


def test_pade_is_the_closed_form_delay():
    w = np.array([1e3, 2e3, 3e3])
    for n in (1, 2, 3):
        g = cli.pade(1e-4, n)
        h = np.array([complex(g(1j * x)) for x in w])
        np.testing.assert_allclose(np.abs(h), 1.0, atol=1e-13)  # all-pass
        x = w * 1e-4
        # [n/n] Pade of e^(-x): leading error (n!)^2 / ((2n)! (2n+1)!) x^(2n+1)
        lead = math.factorial(n) ** 2 / (math.factorial(2 * n) * math.factorial(2 * n + 1)) * x ** (2 * n + 1)
        np.testing.assert_allclose(np.abs(h - np.exp(-1j * x)), lead, rtol=0.05, atol=1e-15)


# ----------------------------------------------------------------------------- runs
def test_run_then_resume_equals_tune_loop_called_directly(runs):
    """Ctrl-C at step 2 + --resume gives, bit for bit, the uninterrupted tune_loop of the same problem,
    built here object by object."""
    assert "compiling the objective (first step)" in runs["err"] and "compiled and evaluated in" in runs["err"]
    assert "--resume" in runs["err"]
    assert runs["late"] == [], runs["late"]  # one program: the start check's; the run and its result reuse it
    part = runs["part"]
    assert part["status"] == "interrupted" and part["steps"] == 2 and runs["ck_step"] == 2
    res = _json(runs["out"] / "result.json")
    assert res["steps"] == 4 and len(res["history"]) == 4 and res["status"] == "max_steps"
    assert res["resumed_from_step"] == 2 and part["history"] == res["history"][:2]
    assert set(res["terms"]) == {"phase_margin", "step", "tracking"}
    assert res["versions"]["jax"] and res["wall_time_s"] > 0 and res["settings"]["steps"] == 4
    assert _json(runs["out"] / "run.json")["config"] == res["config"]
    P = cj.Param
    params = {"zeta": P(3.3, 2.0, 6.0), "eta": P(7.7, 3.0, 15.0), "gamma": P(0.0, -0.5, 0.8),
              "omega_r": P(198.7, 60.0, 600.0)}
    fixed = {"omega_l": 198.7, "omega_f": 19869.0, "omega_d": 418.9, "omega_t": 942.5, "omega_i": 62.83}
    params.update({k: P(v, None, None) for k, v in fixed.items()})
    terms = [cj.PhaseMarginTerm(40.0, "loop", 628.3, weight=0.01),
             cj.StepTerm(0.03, kind="overshoot", n_steps=64, weight=1.0),
             cj.TrackingTerm((10.0,), steps_per_period=64, n_periods=1, weight=0.1)]
    builder = cli.load_config(runs["cfg"]).builder
    api = cj.tune_loop(builder, terms, params, fixed=tuple(fixed), steps=4, learning_rate=0.05, n_starts=1,
                       spread=0.1, seed=0, chunk=1, patience=20)
    assert res["params"] == api.params
    assert res["history"] == list(api.history) and res["loss"] == api.loss and res["start_loss"] == api.start_loss
    assert {k: v["end"] for k, v in res["terms"].items()} == api.terms
    assert {k: v["start"] for k, v in res["terms"].items()} == api.start_terms
    assert res["loss"] < res["start_loss"]
    # the builder at the tuned point is the loop assembled by hand (a second, independent point)
    q = res["params"]
    plant = cj.series(cj.tf([WN2], [1.0, TWO_Z_WN, WN2]), cli.pade(1e-4, 1))
    ref = cj.set_bandwidth(cj.make_loop(
        plant, pre=cj.first_order(q["omega_d"], q["omega_t"]),
        cglp=cj.cglp(q["omega_r"], q["gamma"], q["omega_f"],
                     shaping=cj.shaping_filter(q["omega_l"], q["zeta"], q["eta"], 1, 1, q["omega_r"])),
        post=cj.pi_block(q["omega_i"])), 100.0)
    np.testing.assert_allclose(_L1(builder({k: np.float64(v) for k, v in q.items()})), _L1(ref), rtol=1e-10)


def test_resume_with_other_settings_is_refused_before_writing(runs, capsys):
    out = runs["out"]
    before = {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in out.iterdir()}
    assert main(["tune-loop", str(runs["cfg"]), "--out", str(out), "--resume", "--steps", "6", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "differs from the run" in err and "optimizer" in err and "'steps': 6" in err, err
    assert {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in out.iterdir()} == before


BAD = {  # name -> (old, new) in the tiny config, and what the one-line message must name
    "unknown term type": (('type = "step" ', 'type = "stepp" '), r"\[\[terms\]\] #2 type: must be one of .*'step'"),
    "unknown term key": (("n_steps = 64", "n_step = 64"), r"\[\[terms\]\] #2 \(type 'step'\) n_step: unknown key"),
    "float steps": (("steps = 4 ", "steps = 10.7 "), r"\[optimizer\] steps: must be an integer, got 10.7"),
    "float int of a term": (("steps_per_period = 64", "steps_per_period = 64.0"),
                            r"steps_per_period: must be an integer"),
    "lower > upper": (("lower = 2.0 ", "lower = 7.0 "), r"\[params.zeta\]: .*lower < upper, got \(7.0, 6.0\)"),
    "misspelt plant": (("[plant]\n", "[plantt]\n"), r"unknown key 'plantt'"),
    "unknown parameter": (("[params.zeta]", "[params.zetta]"), r"\[params\] zetta: is not a parameter"),
    "delay without pade": (("pade_order = 1 ", "# pade_order = 1 "), r"pade_order"),
    "unknown top key": (("[optimizer]", "[optimiser]"), r"unknown key 'optimiser'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_config_exits_2_naming_file_and_key_and_writes_nothing(runs, tmp_path, case, capsys):
    full = runs["out"]  # an existing run: run.json, checkpoint.json, result.json
    (old, new), pattern = BAD[case]
    bad = tmp_path / "bad.toml"
    bad.write_text(_sub(_tiny_text(), old, new))
    before = {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in full.iterdir()}
    assert main(["tune-loop", str(bad), "--out", str(full), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err, err
    assert re.search(pattern, err), err
    assert {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in full.iterdir()} == before


def test_missing_plant_and_int_for_float(tmp_path, capsys):
    text = _tiny_text()
    i, j = text.index("[plant]"), text.index("[controller]")
    bad = tmp_path / "noplant.toml"
    bad.write_text(text[:i] + text[j:])
    out = tmp_path / "out"
    assert main(["tune-loop", str(bad), "--out", str(out), "--quiet"]) == 2
    assert "[plant] is required" in capsys.readouterr().err and not out.exists()
    ok = tmp_path / "int.toml"  # an int where a float is fine
    ok.write_text(_sub(_sub(text, "weight = 1.0", "weight = 1"), "target_deg = 40.0", "target_deg = 40"))
    terms = cli.load_config(ok).objective.terms
    assert terms[0].target_deg == 40.0 and isinstance(terms[0].target_deg, float) and terms[1].weight == 1.0


def test_chatter_window_term_from_the_config(tmp_path):
    """``type = "chatter_window"``: a ResetWindowTerm with its window keys typed as the class's; its reset
    timing, like ``method``, a shorthand or a table; a bad value names the term and the key."""
    base = (f"[plant]\nnum = [{WN2!r}]\nden = [1.0, {TWO_Z_WN!r}, {WN2!r}]\n[controller]\nstructure = 'paper_cloc'\n"
            "bandwidth_hz = 100\n[params]\nzeta = 3.5\n[[terms]]\ntype = 'chatter_window'\nfreqs_hz = [1.0]\n"
            "steps_per_period = 800\nwindow = 0.01\nn_steps = 2400\nsettle = 1\n")
    f = tmp_path / "w.toml"
    f.write_text(base + "window_method = {kind = 'smooth', temperature = 0.01}\n")
    (term,) = cli.load_config(f).objective.terms
    assert isinstance(term, cj.ResetWindowTerm)
    assert (term.window, term.n_steps, term.settle, term.steps_per_period) == (0.01, 2400, 1, 800)
    assert repr(term.window_method) == "Smoothed(temperature=0.01)"
    f.write_text(base + "window_method = 'interp'\n")
    assert cli.load_config(f).objective.terms[0].window_method == "interp"
    f.write_text(base.replace("window = 0.01", "window = -0.01"))
    with pytest.raises(cli._Bad, match=r"\[\[terms\]\] #1 \(type 'chatter_window'\).*window must be > 0"):
        cli.load_config(f)
