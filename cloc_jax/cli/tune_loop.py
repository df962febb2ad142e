"""``cloc-jax tune-loop``: tune a reset loop with :func:`cloc_jax.tune_loop` from a TOML file.

Examples::

    cloc-jax tune-loop examples/tune_loop.toml --out runs/loop
    cloc-jax tune-loop examples/tune_loop.toml --out runs/loop --steps 10      # a short try
    cloc-jax tune-loop examples/tune_loop.toml --out runs/loop --resume        # continue a stopped run

The file (``examples/tune_loop.toml`` documents every key) has the tables

- ``[plant]``: ``num``/``den`` (transfer function), ``zeros``/``poles``/``k`` (zpk; a complex
  root as ``[re, im]``, conjugates listed too) or ``A``/``B``/``C``/``D``; optional ``delay``
  (s) and ``pade_order`` (the delay as its Pade approximant, for every term);
- ``[controller]``: ``structure = "paper_cloc"`` (:func:`cloc_jax.paper_cloc` with the plant
  replaced) or ``"make_loop"`` (a CgLp, optionally shaped, between ``pre`` and ``post`` linear
  blocks ``"lead"``, ``"pi"``, ``"lowpass"``); ``bandwidth_hz`` (kp from
  :func:`cloc_jax.set_bandwidth`; a list gives one loop per bandwidth) or a parameter ``kp``;
- ``[params]``: the tuned parameters, ``[params.NAME]`` with ``start``, ``lower``, ``upper``
  (:class:`cloc_jax.Param`; ``-inf``/``inf``: no bound) or ``NAME = start``; ``[fixed]``: held ones;
- ``[[terms]]``: one per objective term, ``type`` (``phase_slope``, ``phase_margin``,
  ``df_tracking``, ``stability``, ``tracking``, ``step``, ``chatter``) and the keyword arguments
  of its class; ``[anneal]`` (optional): :class:`cloc_jax.Anneal`;
- ``[optimizer]``: ``steps``, ``learning_rate``, ``n_starts``, ``spread``, ``seed``, ``chunk``,
  ``patience``, ``tol``, ``checkpoint_every`` (defaults those of :func:`cloc_jax.tune_loop`).

Every key is checked (unknown keys and wrong types are errors naming the file and the key: an
integer given as ``10.7`` is refused, not cut), the loop is built and the objective evaluated at
the start point before anything is written. Writes in ``--out DIR`` (atomically): ``run.json``
(the resolved settings: what ``--resume`` compares), ``checkpoint.json`` (every
``checkpoint_every`` steps and on Ctrl-C), ``result.json`` (tuned parameters, loss and every term
at start and end, history, settings, versions, wall time). A fresh run replaces the run in DIR;
``--resume`` continues it bit for bit from its checkpoint (same config file contents required).
Exit status: 0 done, 1 the run failed (NaN/inf at every start), 2 bad input, 130 interrupted
(Ctrl-C; the best design so far is in result.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math
import platform
import sys
import time
from pathlib import Path

from .._tune_loop import tune_loop

__all__ = ["add_arguments", "load_config", "run"]

PROG = "cloc-jax tune-loop"

# the optimizer settings, their type, and tune_loop's defaults (read from its signature)
_API_DEFAULTS = {k: v.default for k, v in inspect.signature(tune_loop).parameters.items()}
_OPTIMIZER_KEYS = {"steps": int, "learning_rate": float, "n_starts": int, "spread": float, "seed": int,
                   "chunk": int, "patience": int, "tol": float, "checkpoint_every": int}
_TOP_KEYS = ("plant", "controller", "params", "fixed", "terms", "anneal", "optimizer")
_CONTROLLER_KEYS = ("structure", "bandwidth_hz", "M", "N", "cglp", "shaping", "pre", "post")
_ANNEAL_KEYS = ("t_start", "t_end", "fraction")
_PLANT_FORMS = {"tf": ("num", "den"), "zpk": ("zeros", "poles", "k"), "ss": ("A", "B", "C", "D")}
# the parameters each controller structure reads (rad/s where a frequency)
_PAPER_PARAMS = ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_f", "omega_l", "omega_d", "omega_t", "omega_i")
_BLOCKS = {"lead": ("omega_d", "omega_t"), "pi": ("omega_i",), "lowpass": ("omega_lp",)}
_CGLP_NEEDS, _CGLP_OPTIONAL, _SHAPING_NEEDS = ("omega_r", "gamma", "omega_f"), ("kappa",), ("omega_l", "zeta", "eta")


class _Bad(ValueError):
    """Bad input: the one-line message names the file and the key."""


def _term_classes() -> dict:
    import cloc_jax as cj

    return {"phase_slope": cj.PhaseSlopeTerm, "phase_margin": cj.PhaseMarginTerm, "df_tracking": cj.DFTrackingTerm,
            "stability": cj.StabilityTerm, "tracking": cj.TrackingTerm, "step": cj.StepTerm,
            "chatter": cj.ChatterTerm, "chatter_window": cj.ResetWindowTerm}


# ----------------------------------------------------------------------------- typed values
def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Where:
    """A place in the file, for messages: ``FILE: [section] key: ...``."""

    def __init__(self, path, section: str):
        self.path, self.section = path, section

    def bad(self, key, msg) -> _Bad:
        where = f"{self.section} {key}" if key else self.section
        return _Bad(f"{self.path}: {where}: {msg}")

    def keys(self, table, allowed, required=()):
        if not isinstance(table, dict):
            raise self.bad("", f"must be a table, got {table!r}")
        unknown = [k for k in table if k not in allowed]
        if unknown:
            raise self.bad(unknown[0], f"unknown key; allowed: {', '.join(allowed)}")
        for k in required:
            if k not in table:
                raise self.bad(k, "is required")

    def real(self, key, v) -> float:
        if not _is_num(v):
            raise self.bad(key, f"must be a number, got {v!r} ({type(v).__name__})")
        return float(v)

    def integer(self, key, v) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.bad(key, f"must be an integer, got {v!r} ({type(v).__name__}); it is not rounded")
        return v

    def string(self, key, v, allowed=None) -> str:
        if not isinstance(v, str):
            raise self.bad(key, f"must be a string, got {v!r} ({type(v).__name__})")
        if allowed is not None and v not in allowed:
            raise self.bad(key, f"must be one of {', '.join(map(repr, allowed))}, got {v!r}")
        return v

    def reals(self, key, v) -> tuple:
        if not isinstance(v, list) or not all(_is_num(x) for x in v):
            raise self.bad(key, f"must be a list of numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def names(self, key, v) -> tuple:
        if isinstance(v, str):
            return (v,)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise self.bad(key, f"must be a name or a list of names, got {v!r}")
        return tuple(v)


def _load_toml(path: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise _Bad(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise _Bad(f"{path}: is a folder, not a config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise _Bad(f"{path}: invalid TOML ({exc})") from None


# ----------------------------------------------------------------------------- plant
def _root(w: _Where, key, v) -> complex:
    if _is_num(v):
        return complex(float(v))
    if isinstance(v, list) and len(v) == 2 and all(_is_num(x) for x in v):
        return complex(float(v[0]), float(v[1]))
    raise w.bad(key, f"entries must be numbers or [re, im] pairs, got {v!r}")


def _plant_spec(path, cfg) -> tuple:
    """``[plant]`` as a hashable spec ``(form, data, delay, pade_order)`` (checked, not yet built)."""
    w = _Where(path, "[plant]")
    if "plant" not in cfg:
        raise _Bad(f"{path}: [plant] is required (num/den, zeros/poles/k or A/B/C/D)")
    t = cfg["plant"]
    allowed = [k for ks in _PLANT_FORMS.values() for k in ks] + ["delay", "pade_order"]
    w.keys(t, allowed)
    forms = [f for f, ks in _PLANT_FORMS.items() if any(k in t for k in ks)]
    if len(forms) != 1:
        raise w.bad("", f"give exactly one of num/den, zeros/poles/k or A/B/C/D, got keys {sorted(t)}")
    form = forms[0]
    need = _PLANT_FORMS[form] if form != "ss" else ("A", "B", "C")
    for k in need:
        if k not in t:
            raise w.bad(k, f"is required with {'/'.join(_PLANT_FORMS[form])}")
    if form == "tf":
        data = (w.reals("num", t["num"]), w.reals("den", t["den"]))
    elif form == "zpk":
        for k in ("zeros", "poles"):
            if not isinstance(t[k], list):
                raise w.bad(k, f"must be a list, got {t[k]!r}")
        data = (tuple(_root(w, "zeros", z) for z in t["zeros"]), tuple(_root(w, "poles", p) for p in t["poles"]),
                w.real("k", t["k"]))
    else:
        A = t["A"]
        if not isinstance(A, list) or not all(isinstance(r, list) for r in A):
            raise w.bad("A", f"must be a list of rows (lists of numbers), got {A!r}")
        data = (tuple(w.reals("A", r) for r in A), w.reals("B", t["B"]), w.reals("C", t["C"]),
                w.real("D", t.get("D", 0.0)))
    delay = w.real("delay", t.get("delay", 0.0))
    if not (math.isfinite(delay) and delay >= 0):
        raise w.bad("delay", f"must be >= 0 seconds, got {delay}")
    order = t.get("pade_order")
    if order is not None:
        order = w.integer("pade_order", order)
        if not 1 <= order <= 6:
            raise w.bad("pade_order", f"must be an integer in [1, 6], got {order}")
        if delay == 0:
            raise w.bad("pade_order", "needs a delay > 0")
    return form, data, delay, order


def pade(delay: float, order: int):
    """The ``[order/order]`` Pade approximant of ``e^(-s delay)`` as an LTI (no delay).

    Realised in the scaled variable ``x = s delay`` (coefficients of order 1) and mapped back,
    ``A = A_x / delay``, ``B = B_x / delay``, so the state matrix is well scaled for any delay."""
    import numpy as np

    from .. import ss

    n = order
    # [n/n] Pade of e^(-x): c_k = (2n-k)! n! / ((2n)! k! (n-k)!), num(x) = sum (-1)^k c_k x^k, den = sum c_k x^k
    c = np.array([math.factorial(2 * n - k) * math.factorial(n) / (math.factorial(2 * n) * math.factorial(k)
                                                                    * math.factorial(n - k)) for k in range(n + 1)])
    a = c[:n] / c[n]  # monic denominator in x: x^n + sum_k a_k x^k
    b = (-1.0) ** np.arange(n + 1) * c / c[n]  # numerator, same scaling; feedthrough d = b_n = (-1)^n
    d = b[n]
    # controllable canonical form in x (state order x^(n-1) ... x^0), then s = x / delay
    A = np.zeros((n, n))
    A[0, :] = -a[::-1]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros(n)
    B[0] = 1.0
    C = (b[:n] - d * a)[::-1]
    return ss(A / delay, B / delay, C, d)


def build_plant(spec):
    """The plant LTI of a spec from :func:`_plant_spec`."""
    import numpy as np

    from .. import series, ss, tf, zpk

    form, data, delay, order = spec
    d = 0.0 if order is not None else delay
    if form == "tf":
        p = tf(list(data[0]), list(data[1]), delay=d)
    elif form == "zpk":
        p = zpk(np.asarray(data[0]), np.asarray(data[1]), data[2], delay=d)
    else:
        p = ss(np.asarray(data[0]), np.asarray(data[1]), np.asarray(data[2]), data[3], delay=d)
    return p if order is None else series(p, pade(delay, order))


# ----------------------------------------------------------------------------- controller
@dataclasses.dataclass(frozen=True)
class ConfigBuilder:
    """``p -> Loop`` (or ``{f"{bw:g}": Loop}`` for several bandwidths) from a config file.

    Hashable by value (plant and structure as tuples): two builders of the same file are equal,
    so runs of one problem share the compiled optimizer chunk.
    """

    structure: str
    plant: tuple
    bandwidths: tuple | None  # None: kp is a parameter
    single: bool
    M: int | None = None
    N: int | None = None
    cglp: bool = True
    shaping: bool = True
    pre: tuple = ()
    post: tuple = ()

    def loop(self, p):
        """The loop at kp = 1 (or the parameter kp), before any bandwidth is set."""
        from .. import cglp, make_loop, series, shaping_filter
        from .._lti import first_order, pi_block
        from ..paper.tuning import paper_cloc_builder

        plant = build_plant(self.plant)
        if self.structure == "paper_cloc":
            q = {k: v for k, v in p.items() if k in _PAPER_PARAMS}
            lp = paper_cloc_builder(None, M=self.M, N=self.N, plant=plant)(q)  # kp = 1: bandwidths set below
        else:
            def blocks(names):
                if not names:
                    return 1.0
                out = []
                for b in names:
                    if b == "lead":
                        out.append(first_order(p["omega_d"], p["omega_t"]))
                    elif b == "pi":
                        out.append(pi_block(p["omega_i"]))
                    else:
                        out.append(first_order(None, p["omega_lp"]))
                return series(*out)

            c = None
            if self.cglp:
                sf = shaping_filter(p["omega_l"], p["zeta"], p["eta"], self.M, self.N, p["omega_r"]) \
                    if self.shaping else None
                c = cglp(p["omega_r"], p["gamma"], p["omega_f"], kappa=p.get("kappa"), shaping=sf)
            lp = make_loop(plant, pre=blocks(self.pre), cglp=c, post=blocks(self.post))
        if self.bandwidths is None:
            lp = lp.replace(kp=p["kp"])
        return lp

    def __call__(self, p):
        from .. import set_bandwidth, set_bandwidths

        lp = self.loop(p)
        if self.bandwidths is None:
            return lp
        if self.single:
            return set_bandwidth(lp, self.bandwidths[0])
        # one frequency-vectorised DF evaluation for every bandwidth (one copy in a traced gradient)
        return dict(zip((f"{b:g}" for b in self.bandwidths), set_bandwidths(lp, self.bandwidths)))

    def param_names(self) -> tuple:
        """``(required, optional)`` parameter names the structure reads."""
        kp = ("kp",) if self.bandwidths is None else ()
        if self.structure == "paper_cloc":
            return kp, _PAPER_PARAMS
        need = list(kp)
        opt: list = []
        if self.cglp:
            need += _CGLP_NEEDS + (_SHAPING_NEEDS if self.shaping else ())
            opt += _CGLP_OPTIONAL
        for b in self.pre + self.post:
            need += [n for n in _BLOCKS[b] if n not in need]
        return tuple(need), tuple(opt)


def _builder(path, cfg) -> ConfigBuilder:
    w = _Where(path, "[controller]")
    if "controller" not in cfg:
        raise _Bad(f"{path}: [controller] is required (structure = 'paper_cloc' or 'make_loop')")
    t = cfg["controller"]
    w.keys(t, _CONTROLLER_KEYS, required=("structure",))
    structure = w.string("structure", t["structure"], ("paper_cloc", "make_loop"))
    bw, single = None, True
    if "bandwidth_hz" in t:
        v = t["bandwidth_hz"]
        single = not isinstance(v, list)
        bw = (w.real("bandwidth_hz", v),) if single else w.reals("bandwidth_hz", v)
        if not bw or not all(math.isfinite(b) and b > 0 for b in bw):
            raise w.bad("bandwidth_hz", f"must be a number > 0 (Hz) or a non-empty list of them, got {v!r}")
        if len({f"{b:g}" for b in bw}) != len(bw):
            raise w.bad("bandwidth_hz", f"has repeated values {list(bw)}")
    plant = _plant_spec(path, cfg)
    MN = {k: w.integer(k, t[k]) for k in ("M", "N") if k in t}
    for k, v in MN.items():
        if v < 1:
            raise w.bad(k, f"must be an integer >= 1, got {v}")
    if structure == "paper_cloc":
        extra = [k for k in ("cglp", "shaping", "pre", "post") if k in t]
        if extra:
            raise w.bad(extra[0], "belongs to structure = 'make_loop' (paper_cloc's blocks are fixed)")
        b = ConfigBuilder("paper_cloc", plant, bw, single, MN.get("M", 8), MN.get("N", 8))
    else:
        has_cglp = t.get("cglp", True)
        if not isinstance(has_cglp, bool):
            raise w.bad("cglp", f"must be true or false, got {has_cglp!r}")
        shaping = t.get("shaping", has_cglp)
        if not isinstance(shaping, bool):
            raise w.bad("shaping", f"must be true or false, got {shaping!r}")
        if shaping and not has_cglp:
            raise w.bad("shaping", "needs cglp = true")
        pre, post = (w.names(k, t.get(k, [])) for k in ("pre", "post"))
        for k, names in (("pre", pre), ("post", post)):
            bad = [n for n in names if n not in _BLOCKS]
            if bad:
                raise w.bad(k, f"unknown block {bad[0]!r}; allowed: {', '.join(_BLOCKS)}")
        if len(set(pre + post)) != len(pre + post):
            raise w.bad("pre", "a block appears twice in pre + post (its parameters would be shared)")
        if shaping and not ("M" in MN and "N" in MN):
            raise w.bad("M" if "M" not in MN else "N", "is required with shaping = true (zeros/poles of Q)")
        if not shaping and MN:
            raise w.bad(next(iter(MN)), "applies only with shaping = true")
        b = ConfigBuilder("make_loop", plant, bw, single, MN.get("M"), MN.get("N"), has_cglp, shaping, pre, post)
    return b


# ----------------------------------------------------------------------------- parameters
def _params(path, cfg, builder: ConfigBuilder):
    """``(params {name: Param}, fixed names)``."""
    from .._tune_params import DEFAULT_BOUNDS, Param

    need, optional = builder.param_names()
    allowed = tuple(need) + tuple(n for n in optional if n not in need)
    params: dict = {}
    fixed = []
    for section in ("params", "fixed"):
        t = cfg.get(section, {})
        w = _Where(path, f"[{section}]")
        if not isinstance(t, dict):
            raise w.bad("", f"must be a table, got {t!r}")
        for name, spec in t.items():
            if name not in allowed:
                raise w.bad(name, f"is not a parameter of structure {builder.structure!r} here; allowed: "
                                  f"{', '.join(allowed)}")
            if name in params:
                raise w.bad(name, "is given both in [params] and [fixed]")
            ws = _Where(path, f"[{section}.{name}]")
            lo, hi = DEFAULT_BOUNDS.get(name, (0.0, None))
            if section == "fixed":
                params[name] = Param(ws.real("", spec), None, None)  # held: no bounds needed
                fixed.append(name)
                continue
            if isinstance(spec, dict):
                ws.keys(spec, ("start", "lower", "upper"), required=("start",))
                start = ws.real("start", spec["start"])
                if "lower" in spec:
                    lo = ws.real("lower", spec["lower"])
                    lo = None if lo == -math.inf else lo
                if "upper" in spec:
                    hi = ws.real("upper", spec["upper"])
                    hi = None if hi == math.inf else hi
            else:
                start = _Where(path, "[params]").real(name, spec)
            try:
                params[name] = Param(start, lo, hi)
            except ValueError as exc:
                raise ws.bad("", str(exc)) from None
    missing = [n for n in need if n not in params]
    if missing:
        raise _Bad(f"{path}: [params] {missing[0]}: is required by structure {builder.structure!r} "
                   f"(needs {', '.join(need)}); give it in [params] or [fixed]")
    if not any(n not in fixed for n in params):
        raise _Bad(f"{path}: [params]: no parameter to tune (every name is in [fixed] or none is given)")
    return params, tuple(fixed)


# ----------------------------------------------------------------------------- terms
def _term_value(w: _Where, key, annotation: str, v):
    """A TOML value as the term's keyword argument of that annotation (typed: no silent casts)."""
    from .. import as_timing

    if key in ("method", "window_method"):
        if isinstance(v, dict):
            w.keys(v, ("kind", "temperature"), required=("kind",))
            kind = w.string(f"{key}.kind", v["kind"])
            temp = w.real(f"{key}.temperature", v["temperature"]) if "temperature" in v else None
            try:
                return as_timing(kind, temp)
            except ValueError as exc:
                raise w.bad(key, str(exc)) from None
        v = w.string(key, v)
        try:
            as_timing(v)
        except ValueError as exc:
            raise w.bad(key, str(exc)) from None
        return v  # the shorthand itself: the term's repr (its compile cache key) stays that of the API default
    if key in ("freqs_hz", "reference", "t_end"):
        if isinstance(v, dict):
            return {str(k): (w.reals(f"{key}.{k}", x) if isinstance(x, list) else w.real(f"{key}.{k}", x))
                    for k, x in v.items()}
        if key == "freqs_hz":
            return w.reals(key, v)
        if key == "t_end":
            return w.real(key, v)
        raise w.bad(key, f"must be a table loop name -> ratio(s), got {v!r}")
    if key == "weights":  # PhaseSlopeTerm: (name, value) pairs
        if not isinstance(v, dict):
            raise w.bad(key, f"must be a table name -> weight, got {v!r}")
        return tuple((str(k), w.real(f"weights.{k}", x)) for k, x in v.items())
    if key in ("loops",):
        return w.names(key, v)
    base = annotation.replace(" | None", "").strip()
    if base == "float":
        return w.real(key, v)
    if base == "int":
        return w.integer(key, v)
    if base == "str":
        return w.string(key, v)
    return tuple(v) if isinstance(v, list) else v


def _terms(path, cfg, loop_names):
    classes = _term_classes()
    raw = cfg.get("terms")
    if raw is None:
        raise _Bad(f"{path}: [[terms]] is required (at least one objective term)")
    if not isinstance(raw, list) or not raw or not all(isinstance(t, dict) for t in raw):
        raise _Bad(f"{path}: terms must be an array of tables [[terms]] with at least one entry")
    out = []
    for i, t in enumerate(raw, 1):
        w = _Where(path, f"[[terms]] #{i}")
        if "type" not in t:
            raise w.bad("type", f"is required; allowed: {', '.join(classes)}")
        typ = w.string("type", t["type"], tuple(classes))
        cls = classes[typ]
        fields = {f.name: f for f in dataclasses.fields(cls)}
        w = _Where(path, f"[[terms]] #{i} (type {typ!r})")
        w.keys(t, ("type", *fields))
        kw = {k: _term_value(w, k, str(fields[k].type), v) for k, v in t.items() if k != "type"}
        if typ == "phase_margin" and "loop" not in kw and len(loop_names) == 1:
            kw["loop"] = loop_names[0]  # the one loop
        missing = [k for k, f in fields.items() if f.default is dataclasses.MISSING
                   and f.default_factory is dataclasses.MISSING and k not in kw]
        if missing:
            raise w.bad(missing[0], f"is required by {cls.__name__}")
        try:
            out.append((w, cls(**kw)))
        except (TypeError, ValueError) as exc:
            raise w.bad("", str(exc)) from None
    return out


# ----------------------------------------------------------------------------- the whole file
@dataclasses.dataclass
class Problem:
    """A checked config: what :func:`cloc_jax.tune_loop` is called with."""

    builder: ConfigBuilder
    objective: object
    params: dict
    fixed: tuple
    settings: dict  # tune_loop's run keywords (steps, ...)
    config: dict  # the file's contents, with --steps applied (JSON-able)


def load_config(path, steps: int | None = None) -> Problem:
    """Parse and check ``path`` (every key), build the loops and prepare the objective at the start.

    Parameters
    ----------
    path : str or Path
        The TOML file.
    steps : int, optional
        Overrides ``[optimizer] steps``.

    Returns
    -------
    Problem

    Raises
    ------
    ValueError
        Anything wrong in the file; the message names the file and the key.
    """
    import copy

    from .. import Anneal, LoopObjective
    from .._tune_objective import as_loop_dict, loop_objective_function
    from .._tune_session import check_run_settings

    path = Path(path)
    cfg = _load_toml(path)
    unknown = [k for k in cfg if k not in _TOP_KEYS]
    if unknown:
        raise _Bad(f"{path}: unknown key {unknown[0]!r}; allowed top-level keys/tables: {', '.join(_TOP_KEYS)}")
    w = _Where(path, "[optimizer]")
    opt = cfg.get("optimizer", {})
    w.keys(opt, tuple(_OPTIMIZER_KEYS))
    settings = {k: (w.integer(k, v) if _OPTIMIZER_KEYS[k] is int else w.real(k, v)) for k, v in opt.items()}
    if steps is not None:
        settings["steps"] = int(steps)
    run_kw = {k: settings.get(k, _API_DEFAULTS[k]) for k in _OPTIMIZER_KEYS}
    try:
        check_run_settings(steps=run_kw["steps"], n_starts=run_kw["n_starts"], chunk=run_kw["chunk"],
                           seed=run_kw["seed"], patience=run_kw["patience"], learning_rate=run_kw["learning_rate"],
                           tol=run_kw["tol"], checkpoint="checkpoint.json",
                           checkpoint_every=run_kw["checkpoint_every"], default_learning_rate=0.03)
        if not (math.isfinite(run_kw["spread"]) and run_kw["spread"] >= 0):
            raise ValueError(f"spread must be a number >= 0, got {run_kw['spread']}")
    except (TypeError, ValueError) as exc:
        raise w.bad("", str(exc)) from None
    builder = _builder(path, cfg)
    params, fixed = _params(path, cfg, builder)
    start = {k: p.start for k, p in params.items()}
    import jax.numpy as jnp

    try:
        loops0 = as_loop_dict(builder({k: jnp.asarray(v) for k, v in start.items()}))
    except (TypeError, ValueError) as exc:
        raise _Bad(f"{path}: [controller]/[plant]/[params]: the loop cannot be built at the start point: {exc}") \
            from None
    terms = _terms(path, cfg, list(loops0))
    for wt, term in terms:
        try:
            term.prepared(loops0)
        except (TypeError, ValueError) as exc:
            raise wt.bad("", str(exc)) from None
    if builder.plant[2] > 0 and builder.plant[3] is None:
        sim = [wt for wt, term in terms if hasattr(term, "requests") or type(term).__name__ == "StabilityTerm"]
        if sim:
            raise sim[0].bad("", "simulates the loop (or reads its base linear poles), which tune_loop does without "
                                 "the plant's input delay; set [plant] pade_order = N to model the delay as its "
                                 "Pade approximant for every term, or drop the delay")
    anneal = None
    if "anneal" in cfg:
        wa = _Where(path, "[anneal]")
        wa.keys(cfg["anneal"], _ANNEAL_KEYS)
        try:
            anneal = Anneal(**{k: wa.real(k, v) for k, v in cfg["anneal"].items()})
        except ValueError as exc:
            raise wa.bad("", str(exc)) from None
    try:
        objective = LoopObjective(tuple(t for _, t in terms), anneal=anneal)
    except (TypeError, ValueError) as exc:
        raise _Bad(f"{path}: [[terms]]: {exc}") from None
    try:  # the terms prepared at the start point: a bad term setting named here, before anything runs
        loop_objective_function(builder, objective, params, steps=run_kw["steps"])
    except (TypeError, ValueError) as exc:
        raise _Bad(f"{path}: [[terms]]: {exc}") from None
    config = copy.deepcopy(cfg)
    config.setdefault("optimizer", {})
    if steps is not None:
        config["optimizer"]["steps"] = int(steps)
    return Problem(builder, objective, params, fixed, run_kw, config)


def _tune_kwargs(problem: Problem) -> dict:
    """The settings of the run, as :func:`cloc_jax.tune_loop` keywords."""
    s = problem.settings
    return dict(fixed=problem.fixed, steps=s["steps"], learning_rate=s["learning_rate"], n_starts=s["n_starts"],
                spread=s["spread"], seed=s["seed"], tol=s["tol"], patience=s["patience"], chunk=s["chunk"],
                checkpoint_every=s["checkpoint_every"])


def check_start(problem: Problem, path, checkpoint) -> dict:
    """Term values at the start point, at the end of the anneal schedule: compiles the run's one
    program (:func:`cloc_jax._tune_loop.start_terms`; the run reuses it); a NaN/inf is bad input
    naming its terms."""
    import numpy as np

    from .._tune_loop import start_terms

    vals = start_terms(problem.builder, problem.objective, problem.params, checkpoint=checkpoint,
                       **_tune_kwargs(problem))
    bad = [k for k, v in vals.items() if not np.isfinite(v)]
    if bad:
        start = {k: p.start for k, p in problem.params.items()}
        raise _Bad(f"{path}: [[terms]]: term(s) {bad} are NaN/inf at the start point {start}")
    return vals


# ----------------------------------------------------------------------------- the command
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the subcommand's arguments to its parser ``p`` (``CONFIG.toml``, ``--out``, ``--resume``,
    ``--steps``, ``--quiet``)."""
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = __doc__.split("\n", 1)[1]
    p.add_argument("config", type=Path, metavar="CONFIG.toml", help="the run's TOML file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--resume", action="store_true", help="continue the run in DIR from its checkpoint")
    p.add_argument("--steps", type=int, metavar="N", help="optimizer steps (overrides [optimizer] steps)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _progress_class():
    from . import tune as tune_cli

    class Progress(tune_cli._Progress):
        def compiling(self):  # the start check compiled the run's program: only the clock starts here
            self.t0 = time.perf_counter()

    return Progress


def _versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("cloc-jax", "jax", "jaxlib", "optax", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _result_dict(res, problem: Problem, args, wall: float, resumed_from) -> dict:
    weights = {t.name: float(t.weight) for t in problem.objective.terms}
    types = {t.name: type(t).__name__ for t in problem.objective.terms}
    terms = {k: {"type": types[k], "weight": weights[k], "start": res.start_terms[k], "end": res.terms[k],
                 "weighted_start": weights[k] * res.start_terms[k], "weighted_end": weights[k] * res.terms[k]}
             for k in res.terms}
    return {"params": res.params, "start": res.start, "free": list(res.free), "fixed": list(problem.fixed),
            "loss": res.loss, "start_loss": res.start_loss, "terms": terms, "history": list(res.history),
            "steps": res.steps, "status": res.status,
            "start_best_losses": list(res.start_best_losses),  # NaN -> null: atomic_write_json
            "alive": list(res.alive), "best_start": res.best_start,
            "settings": problem.settings, "config": problem.config,
            "config_file": str(args.config), "command": _command(args), "versions": _versions(),
            "wall_time_s": wall, "resumed_from_step": resumed_from}


def _command(args) -> list:
    cmd = ["cloc-jax", "tune-loop", str(args.config), "--out", str(args.out)]
    if args.steps is not None:
        cmd += ["--steps", str(args.steps)]
    return cmd + (["--resume"] if args.resume else []) + (["--quiet"] if args.quiet else [])


def run(args) -> int:
    """Run ``cloc-jax tune-loop`` with the parsed ``args``.

    Parameters
    ----------
    args : argparse.Namespace
        From the parser of :func:`add_arguments`.

    Returns
    -------
    int
        Exit status: 0 done, 1 the run failed, 2 bad input (nothing written), 130 interrupted.
    """
    try:
        return _run(args)
    except KeyboardInterrupt:  # outside the tuner's own handling (imports, checks, writing the results)
        print(f"\n{PROG}: interrupted; the files written so far are complete (every write is atomic)",
              file=sys.stderr)
        return 130


def _run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from .. import TuneInterrupted
    from .._checkpoint import atomic_write_json, read_json
    from .._tune_session import config_differences

    t0 = time.perf_counter()
    out: Path = args.out
    run_file, ck, result_file = out / "run.json", out / "checkpoint.json", out / "result.json"
    say = (lambda msg: None) if args.quiet else (lambda msg: print(f"{PROG}: {msg}", file=sys.stderr, flush=True))
    try:
        if args.steps is not None and args.steps < 1:
            raise _Bad(f"--steps must be an integer >= 1, got {args.steps}")
        if out.exists() and not out.is_dir():
            raise _Bad(f"--out {out} is a file, not a folder")
        problem = load_config(args.config, args.steps)
        resume, resumed_from = None, None
        if args.resume:
            if not run_file.exists():
                raise _Bad(f"--resume: {run_file} does not exist (not a {PROG} output folder)")
            old = read_json(run_file)
            old = old.get("config") if isinstance(old, dict) else None
            if not isinstance(old, dict):
                raise _Bad(f"{run_file}: no 'config' object (not written by {PROG})")
            diffs = config_differences(old, problem.config)
            if diffs:
                k, a, b = diffs[0]
                raise _Bad(f"--resume: {args.config} differs from the run in {run_file}: {k} (run {a!r}, now {b!r})"
                           + (f" and {len(diffs) - 1} more" if len(diffs) > 1 else ""))
            if ck.exists():
                resume = ck
                resumed_from = read_json(ck).get("state", {}).get("step")
            else:
                say(f"no checkpoint in {out} yet; starting that run from step 0")
        say("compiling the objective (first step), then evaluating it at the start point...")
        t_compile = time.perf_counter()
        start_vals = check_start(problem, args.config, ck)
        say(f"compiled and evaluated in {time.perf_counter() - t_compile:.1f} s")
        if not args.quiet:
            print("  start: " + ", ".join(f"{k} {v:.6g}" for k, v in start_vals.items()), file=sys.stderr)
        # everything is checked: now DIR may be written
        try:
            out.mkdir(parents=True, exist_ok=True)
            if not args.resume:
                for stale in (ck, result_file):  # a fresh run replaces the run in DIR
                    stale.unlink(missing_ok=True)
                atomic_write_json(run_file, {"config": problem.config, "config_file": str(args.config),
                                             "command": _command(args)})
        except OSError as exc:
            raise _Bad(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
        progress = _progress_class()(not args.quiet)
        progress.compiling()
        try:
            res = tune_loop(problem.builder, problem.objective, problem.params, callback=progress, checkpoint=ck,
                            resume=resume, **_tune_kwargs(problem))
        except TuneInterrupted as exc:
            progress.close()
            atomic_write_json(result_file, _result_dict(exc.result, problem, args, time.perf_counter() - t0,
                                                        resumed_from))
            again = [a for a in _command(args) if a not in ("--resume", "--quiet")] + ["--resume"]
            print(f"{PROG}: interrupted at step {exc.result.steps}; best so far in {result_file}; continue with "
                  f"`{' '.join(again)}`", file=sys.stderr)
            return 130
        except FloatingPointError as exc:
            progress.close()
            print(f"{PROG}: the run failed: {exc}", file=sys.stderr)
            return 1
        progress.close()
    except (_Bad, ValueError, TypeError, FileNotFoundError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    path = atomic_write_json(result_file, _result_dict(res, problem, args, time.perf_counter() - t0, resumed_from))
    if not args.quiet:
        print(f"{PROG}: loss {res.start_loss:.6g} -> {res.loss:.6g} after {res.steps} steps ({res.status})",
              file=sys.stderr)
    print("\n".join(f"{k:16s} {res.start[k]:12.6g} -> {v:12.6g}" for k, v in res.params.items())
          + f"\nwrote {path}")
    return 0
