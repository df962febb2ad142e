"""``cloc-jax tune``: files, config, Ctrl-C + resume, atomic writes, bad input (issue 4, part 3)."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

import cloc_jax
from cloc_jax.cli import main
from cloc_jax.cli import tune as tune_cli

BASE = ["tune", "--omega-l", "1", "--omega-h", "10", "--beta", "0.4", "--M", "4", "--N", "4", "--n-starts", "2",
        "--quiet"]


def _strict_json(path):
    def bad(c):
        raise ValueError(f"non-standard JSON constant {c}")

    return json.loads(path.read_text(), parse_constant=bad)


def test_cli_writes_valid_files_and_config_matches_options(tmp_path):
    out = tmp_path / "a"
    assert main(BASE + ["--max-steps", "150", "--out", str(out)]) == 0
    d = _strict_json(out / "tuned.json")
    assert d["steps"] == 150 and len(d["history"]) == 150 and d["status"] == "max_steps"
    for f in ("response.png", "history.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the metrics in the file are those of the parameters in the file (recomputed independently of the run)
    p = d["params"]
    m = cloc_jax.cglp_metrics(1.0, 10.0, 0.4, **p)
    for k, v in m.as_dict().items():
        assert d["metrics"][k] == pytest.approx(v, rel=1e-9, abs=1e-12)
    assert d["loss"] < d["start_loss"]
    # the same run from a TOML config gives the same design
    cfg = tmp_path / "t.toml"
    cfg.write_text(textwrap.dedent("""
        omega_l = 1.0
        omega_h = 10.0
        beta = 0.4
        M = 4
        N = 4
        n_starts = 2
        max_steps = 150
    """))
    out2 = tmp_path / "b"
    assert main(["tune", "--config", str(cfg), "--out", str(out2), "--quiet", "--no-plots"]) == 0
    assert _strict_json(out2 / "tuned.json")["params"] == p


def test_ctrl_c_saves_best_and_resume_equals_uninterrupted(tmp_path, monkeypatch, capsys):
    args = BASE + ["--max-steps", "150", "--checkpoint-every", "50", "--no-plots", "--seed", "3"]
    full = tmp_path / "full"
    assert main(args + ["--out", str(full)]) == 0
    ref = _strict_json(full / "tuned.json")

    cut = tmp_path / "cut"
    orig = tune_cli._Progress.__call__

    def ctrl_c(self, step, steps, loss):
        orig(self, step, steps, loss)
        if step >= 100:
            raise KeyboardInterrupt

    monkeypatch.setattr(tune_cli._Progress, "__call__", ctrl_c)
    assert main(args + ["--out", str(cut)]) == 130
    assert "--resume" in capsys.readouterr().err
    part = _strict_json(cut / "tuned.json")
    assert part["status"] == "interrupted" and part["steps"] == 100
    assert part["loss"] == pytest.approx(min(part["history"]), rel=1e-12)
    monkeypatch.setattr(tune_cli._Progress, "__call__", orig)
    assert main(["tune", "--resume", str(cut), "--quiet", "--no-plots"]) == 0
    done = _strict_json(cut / "tuned.json")
    assert done["steps"] == 150
    assert done["params"] == ref["params"]  # bit for bit
    assert done["history"] == ref["history"]


_WRITER = """
import sys, numpy as np
from cloc_jax._checkpoint import atomic_write_json
path = sys.argv[1]
big = np.arange(200000, dtype=float).tolist()
i = 0
print("ready", flush=True)
while True:
    atomic_write_json(path, {"i": i, "data": big})
    i += 1
"""


def test_atomic_write_survives_kill(tmp_path):
    target = tmp_path / "tuned.json"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        deadline = time.time() + 30
        while not target.exists() and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)  # let it be in the middle of some write
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    d = _strict_json(target)  # complete and valid, whatever instant the kill hit
    assert len(d["data"]) == 200000 and d["data"][-1] == 199999.0
    # the interrupted temp file (if any) never replaced the target; a fresh write still works
    cloc_jax._checkpoint.atomic_write_json(target, {"ok": True})
    assert _strict_json(target) == {"ok": True}


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    from cloc_jax import _checkpoint

    target = tmp_path / "tuned.json"
    _checkpoint.atomic_write_json(target, {"v": 1})

    def boom(fd):
        raise OSError("disk gone")

    monkeypatch.setattr(_checkpoint.os, "fsync", boom)
    with pytest.raises(OSError):
        _checkpoint.atomic_write_json(target, {"v": 2, "pad": list(range(1000))})
    assert _strict_json(target) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["tuned.json"]  # temp file removed


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--omega-l", "10", "--omega-h", "1", "--beta", "0.4"], "omega_h must be > omega_l"),
        (["--omega-l", "1", "--omega-h", "10", "--beta", "-0.2"], "beta must be > 0"),
        (["--omega-l", "1", "--omega-h", "10"], "--beta is required"),
        (["--beta", "0.3"], "the band is required"),
        (["--band-hz", "1", "2", "--omega-l", "1", "--beta", "0.3"], "either --band-hz"),
        (["--omega-l", "1", "--omega-h", "10", "--beta", "0.4", "--M", "2", "--N", "4", "--fix", "zeta", "--zeta",
          "3"], "infeasible"),
        (["--omega-l", "1", "--omega-h", "10", "--beta", "0.4", "--fix", "zeta,bogus"], "unknown parameter"),
    ],
)
def test_cli_bad_input_is_a_clear_error(tmp_path, capsys, argv, match):
    rc = main(["tune", *argv, "--out", str(tmp_path / "x"), "--quiet", "--max-steps", "5"])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err
    assert not (tmp_path / "x" / "tuned.json").exists()


def test_cli_bad_config_and_resume_folder(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("omega_l = 1\nomegah = 10\n")
    assert main(["tune", "--config", str(cfg), "--quiet"]) == 2
    assert "unknown key" in capsys.readouterr().err
    cfg.write_text("omega_l = [\n")
    assert main(["tune", "--config", str(cfg), "--quiet"]) == 2
    assert "invalid TOML" in capsys.readouterr().err
    assert main(["tune", "--resume", str(tmp_path), "--quiet"]) == 2
    assert "no run.json" in capsys.readouterr().err


# ----------------------------------------------------------------------------- fault paths (issues 12, 13)
@pytest.fixture
def stopped_run(tmp_path, monkeypatch):
    """A run in DIR stopped by Ctrl-C at step 100 of 150 (run.json and checkpoint.json there)."""
    out = tmp_path / "run"
    orig = tune_cli._Progress.__call__

    def ctrl_c(self, step, steps, loss):
        orig(self, step, steps, loss)
        if step >= 100:
            raise KeyboardInterrupt

    monkeypatch.setattr(tune_cli._Progress, "__call__", ctrl_c)
    assert main(BASE + ["--max-steps", "150", "--checkpoint-every", "50", "--no-plots", "--out", str(out)]) == 130
    monkeypatch.setattr(tune_cli._Progress, "__call__", orig)
    return out


@pytest.mark.parametrize("extra, toml", [
    (["--M", "5", "--N", "4"], None),  # M > N
    ([], "M = 4.5\n"),
    (["--gamma", "3"], None),
    (["--checkpoint-every", "0"], None),
])
def test_failed_start_next_to_an_existing_run_writes_nothing(stopped_run, tmp_path, capsys, extra, toml):
    before = {p.name: p.read_bytes() for p in stopped_run.iterdir()}
    argv = ["tune", "--out", str(stopped_run), "--quiet", "--no-plots"]
    if toml is None:
        argv += ["--omega-l", "1", "--omega-h", "10", "--beta", "0.4", "--M", "4", "--N", "4", *extra]
    else:
        cfg = tmp_path / "bad.toml"
        cfg.write_text("omega_l = 1.0\nomega_h = 10.0\nbeta = 0.4\nN = 4\n" + toml)
        argv += ["--config", str(cfg)]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in stopped_run.iterdir()} == before  # run.json untouched
    # and the stopped run still resumes to the end
    assert main(["tune", "--resume", str(stopped_run), "--quiet", "--no-plots"]) == 0
    assert _strict_json(stopped_run / "tuned.json")["steps"] == 150


@pytest.mark.parametrize("toml, match", [
    ("max_steps = 10.7\n", "max_steps must be an integer, got 10.7 (float)"),
    ("seed = true\n", "seed must be an integer, got True (bool)"),
    ("beta = \"0.4\"\n", "beta must be a number, got '0.4' (str)"),
    ("band_hz = [1.0]\n", "band_hz must be two numbers"),
    ("free = [\"zeta\", 3]\n", "free must be a list of names"),
    ("[start]\ngamma = \"x\"\n", "[start] gamma must be a number"),
])
def test_toml_value_types_are_named(tmp_path, capsys, toml, match):
    cfg = tmp_path / "t.toml"
    cfg.write_text("omega_l = 1.0\nomega_h = 10.0\n" + ("beta = 0.4\n" if "beta" not in toml else "") + toml)
    assert main(["tune", "--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert match in err and str(cfg) in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_resume_with_broken_files_names_them(stopped_run, capsys):
    ck = stopped_run / "checkpoint.json"
    d = _strict_json(ck)
    d["state"]["step"] = -20000
    ck.write_text(json.dumps(d))
    assert main(["tune", "--resume", str(stopped_run), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint.json" in err and "step must lie in [0, 150]" in err and "Traceback" not in err
    run_json = stopped_run / "run.json"
    run_json.write_text(json.dumps({"command": ["cloc-jax", "tune"]}))
    assert main(["tune", "--resume", str(stopped_run), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "run.json: no 'settings' object" in err and "Traceback" not in err
    run_json.write_text(json.dumps({"settings": {"omega_l": 1.0, "omega_h": 10.0, "beta": 0.4, "gamma": 3.0}}))
    assert main(["tune", "--resume", str(stopped_run), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "run.json: gamma must lie in" in err and "Traceback" not in err


def test_out_naming_a_file_is_bad_input(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("keep me")
    assert main(BASE + ["--max-steps", "5", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err
    assert f.read_text() == "keep me"


def test_ctrl_c_before_the_first_chunk_is_a_clean_stop(tmp_path, capsys, monkeypatch):
    def interrupted(*a, **k):  # Ctrl-C while the run is being set up
        raise KeyboardInterrupt

    monkeypatch.setattr(tune_cli, "resolve", interrupted)
    try:
        rc = main(BASE + ["--max-steps", "5", "--out", str(tmp_path / "o")])
    except KeyboardInterrupt:
        pytest.fail("the KeyboardInterrupt escaped cloc-jax tune (a traceback for the user)")
    assert rc == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err


def test_ctrl_c_during_the_first_chunk_saves_step_0_and_resumes(tmp_path, capsys, monkeypatch):
    from cloc_jax import _tune_engine

    real = _tune_engine._build_chunk

    def compiling(*a, **k):  # Ctrl-C while the first chunk compiles
        def run_chunk(*carry):
            raise KeyboardInterrupt
        return run_chunk

    out = tmp_path / "o"
    args = BASE + ["--max-steps", "150", "--no-plots", "--out", str(out)]
    monkeypatch.setattr(_tune_engine, "_build_chunk", compiling)
    assert main(args) == 130
    err = capsys.readouterr().err
    assert "--resume" in err and "Traceback" not in err
    part = _strict_json(out / "tuned.json")
    assert part["status"] == "interrupted" and part["steps"] == 0 and part["history"] == []
    assert _strict_json(out / "checkpoint.json")["state"]["step"] == 0
    monkeypatch.setattr(_tune_engine, "_build_chunk", real)
    assert main(["tune", "--resume", str(out), "--quiet", "--no-plots"]) == 0
    assert _strict_json(out / "tuned.json")["steps"] == 150
