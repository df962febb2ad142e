import os

# Small LAPACK calls (the exact reference solvers) are ~100x slower with OpenBLAS threads
# competing for the 2 cores of CI; set before numpy is imported. OPENBLAS_CORETYPE is left alone.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The command line turns on JAX's persistent compilation cache; tests that call it in-process
# must not write to the user's cache or change this process's compilation (one test turns it on
# in a subprocess).
os.environ.setdefault("CLOC_JAX_CACHE_DIR", "off")

import jax  # noqa: E402

# Tests run in float64, as users are told to (the library itself only warns).
jax.config.update("jax_enable_x64", True)

# One persistent XLA compilation cache for the whole run, shared by the xdist workers, the notebook
# kernels and the command lines the tests start: a program that two test files (or a file after
# the map-count guard below dropped the caches) need is compiled once. The controller makes a fresh
# folder per run (a stale cache would hide compile time from the next run) and removes it at the
# end; the workers inherit its name. ``CLOC_JAX_TEST_XLA_CACHE=off`` runs without it. A cache hit
# still reports ``/jax/core/compile/backend_compile_duration``: the compile counters
# (tests/compile_counter.py) see every program a process did not hold in memory, as without it.
TEST_CACHE_ENV = "CLOC_JAX_TEST_XLA_CACHE"


def _use_test_cache(path):
    if path and path.strip().lower() != "off":
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_configure(config):
    if not hasattr(config, "workerinput") and TEST_CACHE_ENV not in os.environ:  # the controller
        import tempfile

        config._cloc_jax_test_cache = tempfile.mkdtemp(prefix="cloc_jax_test_xla_cache_")
        os.environ[TEST_CACHE_ENV] = config._cloc_jax_test_cache
    _use_test_cache(os.environ.get(TEST_CACHE_ENV))


def pytest_unconfigure(config):
    path = getattr(config, "_cloc_jax_test_cache", None)
    if path:
        import shutil

        shutil.rmtree(path, ignore_errors=True)


# Every compiled XLA CPU program maps its code into memory; a process may hold at most
# vm.max_map_count (65,530 here) mappings, and the suite compiles thousands of programs (the
# property suite alone adds ~20,000 mappings). Past the limit the next compilation crashes
# (segfault or abort inside backend_compile_and_load, seen twice in full runs). So when the
# mappings pass a third of the limit, drop JAX's caches: their executables are freed and
# unmapped, and later tests recompile what they need.
def _map_count() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux: no such limit to watch
        return 0


def _map_limit() -> int:
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read())
    except (OSError, ValueError):
        return 65530


_MAP_THRESHOLD = _map_limit() // 3


def pytest_runtest_teardown(item, nextitem):
    if _map_count() > _MAP_THRESHOLD:
        import gc

        jax.clear_caches()
        gc.collect()
