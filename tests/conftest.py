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


# Every compiled XLA CPU program maps its code into memory (~650 mappings for the simulator's
# forward program, ~1,600 for its gradient: a few per kernel); a process may hold at most
# vm.max_map_count (65,530 here) mappings, and the suite compiles thousands of programs (the
# property suite alone adds ~20,000 mappings). Past the limit the next compilation crashes
# (segfault or abort inside backend_compile_and_load, seen twice in full runs). So JAX's caches
# are dropped (their executables freed and unmapped) between test files once the mappings pass a
# quarter of the limit: a file's tests share their programs (module fixtures, one worker per
# file), other files rarely do. Inside a file only past half the limit, a margin of ~32,000
# mappings for one test: a drop there makes the file's later tests compile again (it cost the
# annealed-run file 42 s in a full run when the drop came after its first tuning run).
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


_MAP_LIMIT = _map_limit()


def pytest_runtest_teardown(item, nextitem):
    last_of_file = nextitem is None or nextitem.path != item.path
    count = _map_count()
    if count > _MAP_LIMIT // 2 or (last_of_file and count > _MAP_LIMIT // 4):
        import gc

        jax.clear_caches()
        gc.collect()
