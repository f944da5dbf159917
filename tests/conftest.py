"""Strict test settings shared by the whole suite: float64, no silent rank promotion."""

import os

os.environ.setdefault("XLA_FLAGS", "")
# before `import jax` (XLA reads XLA_FLAGS when JAX first computes): the programs the tests compile
# are then those of `cdpr-mc` (YNNPACK fusions off), figure for figure
from cdpr_jax._xla_flags import disable_ynn_fusions  # noqa: E402  (imports no JAX)

disable_ynn_fusions()
# certify's time budget per step (5 s by default) would make the tests' verdicts depend on the
# speed of the machine (a loaded CI runner turns certified steps into "time budget"): the
# tests give it 120 s, and test the budget itself with explicit values.
os.environ.setdefault("CERTIFY_TIME_BUDGET", "120")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def _test_compilation_cache() -> None:
    """JAX's persistent compilation cache, shared by the test processes: the two xdist workers
    of a run (a program one compiled, the other loads) and the later runs (CI's heavy and slow
    runs after the default one, a developer's next run). The folder is $CDPR_TEST_JAX_CACHE,
    else .pytest_cache/jax in the repository (ignored by git; deleting it is always safe);
    CDPR_TEST_JAX_CACHE=off turns it off, and a JAX_COMPILATION_CACHE_DIR already set is
    left alone. The programs are the same machine code either way: no test's outcome depends
    on it (every test passes with it off)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    from pathlib import Path

    from cdpr_jax._cache import is_off, use_compilation_cache

    folder = os.environ.get("CDPR_TEST_JAX_CACHE")
    if is_off(folder):
        return
    if folder is None:
        folder = str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax")
    use_compilation_cache(folder)  # a run of the suite writes about 40 MB


_test_compilation_cache()


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def _memory_maps() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's compiled programs after a test module once the process holds many memory
    mappings. Every XLA CPU executable holds mappings of its own; one process running the
    whole suite came within 13 % of Linux's default limit of 65,530 per process
    (vm.max_map_count), past which a compile aborts the process. Clearing only past half the
    limit keeps the programs that later modules reuse in the common case."""
    yield
    if _memory_maps() > 30_000:
        jax.clear_caches()
