"""Docstrings of the public API: the ``>>>`` examples run (doctest), and every public function
documents each of its arguments in a numpydoc ``Parameters`` section (classes: ``Parameters``
or ``Attributes`` for the constructor's arguments / dataclass fields)."""

from __future__ import annotations

import dataclasses
import doctest
import inspect
import re

import pytest

import cloc_jax as cj

# The frequency-domain core (issue 2), then the modules of later issues whose docstrings
# are complete. The remaining modules join this set as their docstrings are completed.
CORE = {
    "cloc_jax._lti", "cloc_jax._reset_element", "cloc_jax._hosidf", "cloc_jax._steady_state",
    "cloc_jax._shaping_filter", "cloc_jax._complex_order", "cloc_jax._cglp", "cloc_jax._loop",
    "cloc_jax._closed_loop", "cloc_jax._bandwidth", "cloc_jax._margins", "cloc_jax._hbeta",
    "cloc_jax._interop", "cloc_jax._expm",
    # later issues, docstrings completed (cloc_jax._checkpoint exports nothing through
    # cloc_jax/__init__.py, so it has no public objects to check)
    "cloc_jax._closed_loop_hosidf", "cloc_jax._metrics", "cloc_jax._nonlinearity",
    "cloc_jax._references", "cloc_jax._sharding",
    # the tuners (issue 4), sweeps (issue 3), reproduce (issue 5)
    "cloc_jax._tune_cglp", "cloc_jax._tune_loop", "cloc_jax._tune_metrics", "cloc_jax._tune_session",
    "cloc_jax._sweep",
    # the paper's example (cloc_jax.paper): design, tuned result, its tuning, reproduce
    "cloc_jax.paper.design", "cloc_jax.paper.tuned", "cloc_jax.paper.tuning", "cloc_jax.paper.pipeline",
    # the simulator (docstrings completed in session 2)
    "cloc_jax._simulate", "cloc_jax._sim_core", "cloc_jax._sim_system", "cloc_jax._reset_timing",
    # sigma measures and the lead's corner (issue 14)
    "cloc_jax._sigma", "cloc_jax._lead_corner", "cloc_jax._frd",
}


def _public():
    out = []
    for name in sorted(dir(cj)):
        if name.startswith("_"):
            continue
        obj = getattr(cj, name)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and getattr(obj, "__module__", "") in CORE:
            out.append((name, obj))
    return out


PUBLIC = _public()


def test_core_is_exported():
    modules = {obj.__module__ for _, obj in PUBLIC}
    assert modules == CORE - {"cloc_jax._validate"}, CORE - modules


def _section(doc: str, title: str) -> list[str]:
    """Names listed in a numpydoc section (``name : type`` or ``name`` lines at the base indent)."""
    lines = inspect.cleandoc(doc).splitlines()
    names: list[str] = []
    for i, line in enumerate(lines[:-1]):
        if line.strip() == title and set(lines[i + 1].strip()) == {"-"}:
            for entry in lines[i + 2:]:
                if not entry.strip():
                    continue
                if entry.startswith(" "):
                    continue  # description
                if set(entry.strip()) == {"-"} or re.fullmatch(r"[A-Z][A-Za-z ]+", entry.strip()):
                    break  # next section
                head = entry.split(" : ")[0]
                names += [n.strip().lstrip("*") for n in head.split(",")]
    return names


def _required(obj) -> list[str]:
    if inspect.isclass(obj):
        if dataclasses.is_dataclass(obj) and "__init__" not in obj.__dict__:
            return [f.name for f in dataclasses.fields(obj)]
        if issubclass(obj, tuple) and hasattr(obj, "_fields"):  # NamedTuple results
            return list(obj._fields)
        target = obj.__init__
    else:
        target = obj
    params = inspect.signature(target).parameters
    return [p.lstrip("*") for p in params if p not in ("self", "cls")]


@pytest.mark.parametrize("name, obj", PUBLIC, ids=[n for n, _ in PUBLIC])
def test_parameters_are_documented(name, obj):
    doc = inspect.getdoc(obj) or ""
    assert doc.strip(), f"{name} has no docstring"
    documented = set(_section(doc, "Parameters")) | set(_section(doc, "Attributes"))
    missing = [p for p in _required(obj) if p not in documented]
    assert not missing, f"{name}: not in its Parameters/Attributes section: {missing}"


def test_examples_run():
    """Every ``>>>`` example in the public docstrings (and the module docstrings) runs."""
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    seen, n_examples = set(), 0
    modules = {inspect.getmodule(obj) for _, obj in PUBLIC} | {cj}
    for mod in sorted(modules, key=lambda m: m.__name__):
        for test in finder.find(mod, mod.__name__, globs={}):
            if test.name in seen:
                continue
            seen.add(test.name)
            n_examples += len(test.examples)
            runner.run(test)
    results = runner.summarize(verbose=False)
    assert results.failed == 0
    assert n_examples >= 5  # the examples exist


def test_section_parser():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two.
    *blocks : LTI
        Many.
    c
        Untyped.

    Returns
    -------
    x : float
    """
    assert _section(doc, "Parameters") == ["a", "b", "blocks", "c"]
    assert _section(doc, "Returns") == ["x"]
