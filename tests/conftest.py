import gc
import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# The suite is dominated by XLA's compile time (many small programs, each run for a few
# steps), so it builds them with the legacy elemental emitters at LLVM -O0: compile
# time falls ~3.5x, run time rises ~2-3x.  The program semantics are the same (no fast
# math either way).  Setting XLA_FLAGS yourself replaces these: XLA's own defaults are
# `XLA_FLAGS=--xla_backend_optimization_level=3 pytest ...` (the production code
# generation; an empty or blank XLA_FLAGS is read by XLA as a file name and aborts).
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")
# The package turns on a persistent compilation cache in ~/.cache at import unless told
# otherwise; the suite uses its own, empty at the start of each run (the fixture below),
# and its subprocesses none.
os.environ.setdefault("SPMHD_JAX_CACHE", "off")

import jax  # noqa: E402
import pytest  # noqa: E402

import spmhd_jax  # noqa: E402,F401  (enables float64)


@pytest.fixture(autouse=True, scope="session")
def _shared_compilation_cache(tmp_path_factory):
    """One JAX persistent compilation cache for the whole run, shared by the xdist
    workers: the suite compiles many identical programs in different modules (the
    module fixture below drops the in-memory ones).  It lives in pytest's temporary
    directory for this run, so every run starts from an empty cache, as CI does."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    jax.config.update("jax_compilation_cache_dir", str(root / "xla-cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    yield


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop each module's compiled XLA programs when it is done: one process runs ~400
    tests and otherwise keeps every executable alive (a native crash was seen once at
    the very end of a full run, in a test that passes alone)."""
    yield
    jax.clear_caches()
    gc.collect()
