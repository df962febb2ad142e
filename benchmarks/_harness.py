"""Benchmark harness: timing, same-process peer comparison, accuracy, JSON results.

Every ``benchmarks/bench_<name>.py`` module defines ``run(quick: bool) -> dict`` and builds
its dict with this API (the runner, ``python -m benchmarks``, validates it with
:func:`validate` and writes ``results/<name>.json`` and the table ``results/RESULTS.md``):

``setup()``
    Enable float64 (benchmarks are programs, so they may; the library only warns).
``measure(fn, *, warmup=1, repeat=5, min_time=0.02, max_time=20.0) -> Timing``
    Time a zero-argument callable. ``warmup`` calls first (the first one is timed as
    ``first_s``: compile + run for a jitted function). Each repetition runs ``fn`` ``number``
    times (calibrated so one repetition lasts at least ``min_time`` seconds) and records the
    per-call time; stops early after ``max_time`` seconds of repetitions (at least one).
    JAX results are waited for (``jax.block_until_ready``) inside the timed region.
``compare(project, peer, *, warmup=(1, 1), repeat=5, min_time=0.02, max_time=30.0) -> (Timing, Timing)``
    Time two callables on the same work in the same process, repetitions interleaved
    (project, peer, project, peer, ...) so that both see the same machine load. This is
    how every project-vs-peer ratio is measured.
``compare_many(fns, *, warmup=1, repeat=5, min_time=0.02, max_time=30.0, names=None) -> [Timing, ...]``
    The same for several callables (e.g. two project variants and one peer).
``errors(value, reference, *, floor=0.0) -> dict``
    ``max_abs``, ``max_rel`` (relative to ``max(|reference|, floor)``), ``rms_rel``.
``timing_dict(t, name)``, ``case(label, *, params, project, peer=None, ratio=None, ratio_def=..., accuracy=None, target=None, notes="")``
    One row of the table. ``project``/``peer`` are :class:`Timing` (with a ``name``) or
    dicts from :func:`timing_dict`. ``ratio`` defaults to ``peer.median / project.median``
    ("speedup": above 1 means the project is faster). ``target`` is ``{"description": str,
    "met": bool}``. ``accuracy`` is a flat dict of numbers/strings, e.g. ``{"project_vs_peer_rel":
    3e-14, "project_vs_exact_rel": 2e-12}``.
``result(name, title, cases, *, quick, notes="", plots=(), skipped=())``
    The dict ``run`` returns. ``plots``: file names written under :func:`output_dir`.
    ``skipped``: strings saying what was not measured and why.
``output_dir()``
    Where results and plots go (the runner sets it; default ``benchmarks/results``).
``write_json(res, directory)``, ``validate(res)``, ``machine_info()``, ``render_markdown(results, machine)``.

Times are seconds (wall clock, ``time.perf_counter``); medians are reported.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

SCHEMA_VERSION = 1
DEFAULT_DIR = Path(__file__).resolve().parent / "results"
_output_dir = DEFAULT_DIR

__all__ = [
    "SCHEMA_VERSION",
    "Timing",
    "setup",
    "measure",
    "compare",
    "compare_many",
    "errors",
    "timing_dict",
    "case",
    "result",
    "output_dir",
    "set_output_dir",
    "write_json",
    "validate",
    "machine_info",
    "render_markdown",
    "block",
]


def setup() -> None:
    """float64 for the benchmarks (as users are told to enable it)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def output_dir() -> Path:
    """Directory for results and plots (created on demand)."""
    _output_dir.mkdir(parents=True, exist_ok=True)
    return _output_dir


def set_output_dir(path) -> None:
    global _output_dir
    _output_dir = Path(path)


def block(x):
    """Wait for JAX arrays in ``x`` (no-op for numpy/Python values)."""
    try:
        import jax

        return jax.block_until_ready(x)
    except ImportError:  # pragma: no cover
        return x


@dataclasses.dataclass
class Timing:
    """Per-call times of one callable. ``first_s``: the first warm-up call (compile + run)."""

    times_s: list
    number: int
    first_s: float | None = None
    name: str = ""

    @property
    def median_s(self) -> float:
        return float(np.median(self.times_s))

    @property
    def min_s(self) -> float:
        return float(np.min(self.times_s))


def _one(fn: Callable, number: int) -> float:
    t0 = time.perf_counter()
    for _ in range(number):
        block(fn())
    return (time.perf_counter() - t0) / number


def _calibrate(fn: Callable, min_time: float) -> tuple[int, float | None]:
    """Inner loop count so one repetition takes about ``min_time`` seconds.

    Returns ``(number, sample)``: when one call already takes ``min_time``, that call's time
    is kept as the first repetition (``sample``), so slow peers are not run an extra time.
    """
    t = _one(fn, 1)
    if t >= min_time or t <= 0:
        return 1, t
    return int(min(10_000, math.ceil(min_time / t))), None


def _warm(fn: Callable, warmup: int) -> float | None:
    first = None
    for i in range(warmup):
        t0 = time.perf_counter()
        block(fn())
        if i == 0:
            first = time.perf_counter() - t0
    return first


def measure(fn: Callable, *, warmup: int = 1, repeat: int = 5, min_time: float = 0.02,
            max_time: float = 20.0, name: str = "") -> Timing:
    """Time ``fn()`` (see the module docstring)."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    first = _warm(fn, warmup)
    number, sample = _calibrate(fn, min_time)
    times = [] if sample is None else [sample]
    start = time.perf_counter()
    for _ in range(repeat - len(times)):
        times.append(_one(fn, number))
        if time.perf_counter() - start > max_time:
            break
    return Timing(times, number, first, name)


def compare_many(fns: Sequence[Callable], *, warmup: Sequence[int] | int = 1, repeat: int = 5,
                 min_time: float = 0.02, max_time: float = 30.0, names: Sequence[str] | None = None) -> list:
    """Interleaved timing of several callables on the same work: rep 1 of each, rep 2 of each, ..."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    fns = list(fns)
    warm = [warmup] * len(fns) if isinstance(warmup, int) else list(warmup)
    names = list(names) if names is not None else [""] * len(fns)
    if not (len(warm) == len(names) == len(fns)):
        raise ValueError("warmup and names must have one entry per callable")
    firsts = [_warm(f, w) for f, w in zip(fns, warm)]
    calib = [_calibrate(f, min_time) for f in fns]
    numbers = [n for n, _ in calib]
    times = [[] if sample is None else [sample] for _, sample in calib]
    start = time.perf_counter()
    for _ in range(repeat):
        for f, n, ts in zip(fns, numbers, times):
            if len(ts) < repeat:
                ts.append(_one(f, n))
        if time.perf_counter() - start > max_time or all(len(ts) >= repeat for ts in times):
            break
    return [Timing(ts, n, first, name) for ts, n, first, name in zip(times, numbers, firsts, names)]


def compare(project: Callable, peer: Callable, *, warmup: Sequence[int] = (1, 1), repeat: int = 5,
            min_time: float = 0.02, max_time: float = 30.0, names: Sequence[str] = ("", "")) -> tuple:
    """Interleaved timing of ``project`` and ``peer`` on the same work (same process)."""
    a, b = compare_many([project, peer], warmup=warmup, repeat=repeat, min_time=min_time,
                        max_time=max_time, names=names)
    return a, b


def errors(value, reference, *, floor: float = 0.0) -> dict:
    """Error of ``value`` against ``reference`` (any array shapes that broadcast)."""
    v = np.asarray(value)
    r = np.asarray(reference)
    diff = np.abs(v - r)
    scale = np.maximum(np.abs(r), floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0), np.where(diff > 0, np.inf, 0.0))
    return {
        "max_abs": float(np.max(diff)) if diff.size else 0.0,
        "max_rel": float(np.max(rel)) if rel.size else 0.0,
        "rms_rel": float(np.sqrt(np.mean(rel**2))) if rel.size else 0.0,
    }


def timing_dict(t: Timing | dict, name: str | None = None) -> dict:
    if isinstance(t, dict):
        return t
    return {
        "name": name if name is not None else t.name,
        "median_s": t.median_s,
        "min_s": t.min_s,
        "times_s": [float(x) for x in t.times_s],
        "number": int(t.number),
        "first_s": None if t.first_s is None else float(t.first_s),
    }


def case(label: str, *, params: dict, project, peer=None, ratio: float | None = None,
         ratio_def: str = "peer/project (speedup)", accuracy: dict | None = None,
         target: dict | None = None, notes: str = "") -> dict:
    """One row (see the module docstring)."""
    p = timing_dict(project)
    q = None if peer is None else timing_dict(peer)
    if ratio is None and q is not None and p["median_s"] > 0:
        ratio = q["median_s"] / p["median_s"]
    return {
        "label": label,
        "params": dict(params),
        "project": p,
        "peer": q,
        "ratio": None if ratio is None else float(ratio),
        "ratio_def": ratio_def,
        "accuracy": dict(accuracy or {}),
        "target": target,
        "notes": notes,
    }


def result(name: str, title: str, cases: Iterable[dict], *, quick: bool, notes: str = "",
           plots: Sequence[str] = (), skipped: Sequence[str] = ()) -> dict:
    return {
        "schema": SCHEMA_VERSION,
        "name": name,
        "title": title,
        "quick": bool(quick),
        "cases": list(cases),
        "plots": list(plots),
        "skipped": list(skipped),
        "notes": notes,
    }


_TIMING_KEYS = {"name": str, "median_s": float, "min_s": float, "times_s": list, "number": int}


def validate(res: dict) -> dict:
    """Check the schema of a benchmark result; returns it, raises ``ValueError`` naming the problem."""
    if not isinstance(res, dict):
        raise ValueError(f"a benchmark's run() must return a dict, got {type(res).__name__}")
    for key, typ in (("schema", int), ("name", str), ("title", str), ("quick", bool), ("cases", list),
                     ("plots", list), ("skipped", list), ("notes", str)):
        if key not in res:
            raise ValueError(f"benchmark result lacks key {key!r}")
        if not isinstance(res[key], typ):
            raise ValueError(f"benchmark result key {key!r} must be {typ.__name__}, got {type(res[key]).__name__}")
    if res["schema"] != SCHEMA_VERSION:
        raise ValueError(f"schema must be {SCHEMA_VERSION}, got {res['schema']}")
    for i, c in enumerate(res["cases"]):
        where = f"{res['name']} case {i}"
        for key in ("label", "params", "project", "peer", "ratio", "ratio_def", "accuracy", "target", "notes"):
            if key not in c:
                raise ValueError(f"{where} lacks key {key!r}")
        for side in ("project", "peer"):
            t = c[side]
            if t is None and side == "peer":
                continue
            for key, typ in _TIMING_KEYS.items():
                if key not in t or not isinstance(t[key], (typ, int) if typ is float else typ):
                    raise ValueError(f"{where} {side} timing lacks {key!r} of type {typ.__name__}")
            if not t["median_s"] > 0 or not math.isfinite(t["median_s"]):
                raise ValueError(f"{where} {side} median_s must be a finite time > 0, got {t['median_s']}")
        if c["ratio"] is not None and not (isinstance(c["ratio"], (int, float)) and math.isfinite(c["ratio"])):
            raise ValueError(f"{where} ratio must be a finite number or None")
        if not isinstance(c["accuracy"], dict):
            raise ValueError(f"{where} accuracy must be a dict")
        if c["target"] is not None and not (isinstance(c["target"], dict) and "description" in c["target"]
                                            and isinstance(c["target"].get("met"), bool)):
            raise ValueError(f"{where} target must be None or {{'description': str, 'met': bool}}")
    json.dumps(res)  # must be JSON-serialisable
    return res


def write_json(res: dict, directory=None) -> Path:
    directory = Path(directory) if directory is not None else output_dir()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{res['name']}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(res, indent=1, sort_keys=False) + "\n")
    os.replace(tmp, path)
    return path


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    import jax
    import numpy
    info = {
        "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu_model": _cpu_model(),
        "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": numpy.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    for mod in ("scipy", "control"):
        try:
            info[mod] = __import__(mod).__version__
        except ImportError:
            info[mod] = None
    try:
        info["loadavg_1min"] = os.getloadavg()[0]
    except OSError:
        pass
    info["git_commit"] = git_commit()
    return info


def _fmt_time(t: float | None) -> str:
    if t is None:
        return ""
    if t >= 1:
        return f"{t:.2f} s"
    if t >= 1e-3:
        return f"{t * 1e3:.2f} ms"
    return f"{t * 1e6:.1f} us"


def _fmt_acc(acc: dict) -> str:
    parts = []
    for k, v in acc.items():
        if isinstance(v, float):
            parts.append(f"{k} {v:.1e}")
        else:
            parts.append(f"{k} {v}")
    return "; ".join(parts)


def render_markdown(results: Sequence[dict], machine: dict, *, command: str = "") -> str:
    """The results table (one section per benchmark)."""
    lines = ["# Benchmark results", ""]
    dates = sorted({r.get("machine", {}).get("date_utc", "") for r in results} - {""})
    if len(dates) > 1:
        lines.append(f"Rows come from runs on {', '.join(dates)} (same machine unless the JSON says otherwise).")
    lines.append(f"Machine: {machine.get('cpu_model')}, {machine.get('nproc')} cores visible, "
                 f"JAX {machine.get('jax')} on {machine.get('jax_backend')} ({len(machine.get('jax_devices', []))} "
                 f"device(s)), numpy {machine.get('numpy')}, scipy {machine.get('scipy')}, "
                 f"python-control {machine.get('control')}; {machine.get('date_utc')}; "
                 f"1-min load average at the start {machine.get('loadavg_1min', 'n/a')}.")
    if command:
        lines.append(f"Reproduce with `{command}` from the repository root (`--only NAME` reruns one benchmark; "
                     "each JSON file records the command that produced it).")
    lines.append("Times are medians of repetitions after warm-up; the project and its peer run interleaved "
                 "in the same process. 'first call' is the first (compiling) call of the project.")
    lines.append("")
    for res in results:
        lines.append(f"## {res['title']} (`{res['name']}`{', quick' if res.get('quick') else ''})")
        lines.append("")
        if res.get("error"):
            lines.append(f"**Failed:** `{res['error']}`")
            lines.append("")
            continue
        lines.append("| case | project | time | first call | peer | time | ratio | accuracy | target |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for c in res["cases"]:
            p, q = c["project"], c["peer"]
            ratio = "" if c["ratio"] is None else f"{c['ratio']:.3g} ({c['ratio_def']})"
            tgt = ""
            if c["target"]:
                tgt = ("met: " if c["target"]["met"] else "**missed**: ") + c["target"]["description"]
            lines.append(
                f"| {c['label']} | {p['name']} | {_fmt_time(p['median_s'])} | {_fmt_time(p.get('first_s'))} | "
                f"{'' if q is None else q['name']} | {'' if q is None else _fmt_time(q['median_s'])} | {ratio} | "
                f"{_fmt_acc(c['accuracy'])} | {tgt} |"
            )
        lines.append("")
        for plot in res.get("plots", []):
            lines.append(f"![{plot}]({plot})")
        if res.get("plots"):
            lines.append("")
        if res.get("notes"):
            lines.append(res["notes"])
            lines.append("")
        for s in res.get("skipped", []):
            lines.append(f"- Not measured: {s}")
        if res.get("skipped"):
            lines.append("")
    return "\n".join(lines) + "\n"


def git_commit() -> str | None:
    """The repository's commit (with ``+dirty`` when the tracked files differ from it), or None
    outside a git checkout. A tuning run's result depends on the exact floating-point path (a
    1e-12 change of the objective can end the simulated tuning run at another design), so results
    record the code that produced them."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10,
                              check=False)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10, check=False)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
