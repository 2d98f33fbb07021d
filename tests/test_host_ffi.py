"""Host functions called as XLA FFI custom calls (spmhd_jax.host_ffi): operands, results
and string attributes reach the function; under vmap it runs per member; an exception
becomes an error the caller sees; and a program that calls the native neighbour search
is written to JAX's persistent compilation cache and runs from it in a new process."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from spmhd_jax import host_ffi

ROOT = Path(__file__).resolve().parent.parent
seen_attrs = []


def _affine(args, rets, attrs):
    """rets[0] = a x + b (a, b from the attribute), rets[1] = the row sums of an int matrix."""
    x, m = args
    a, b = (float(v) for v in attrs["coefficients"].split(","))
    seen_attrs.append(dict(attrs))
    rets[0][...] = a * x + b
    rets[1][...] = m.sum(axis=1)


def _fails(args, rets, attrs):
    raise ValueError(f"bad input of shape {args[0].shape}")


host_ffi.register("spmhd_test_affine", _affine)
host_ffi.register("spmhd_test_fails", _fails)


def _affine_call(x, m, coefficients="2.0,0.5"):
    shapes = (jax.ShapeDtypeStruct(x.shape, x.dtype), jax.ShapeDtypeStruct(m.shape[:1], m.dtype))
    return host_ffi.call("spmhd_test_affine", shapes, x, m, coefficients=coefficients)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_operands_results_and_attributes_reach_the_host_function(dtype):
    x = jnp.linspace(-1.0, 1.0, 7, dtype=dtype).reshape(7, 1) * jnp.ones((1, 3), dtype)
    m = jnp.arange(12, dtype=jnp.int32).reshape(4, 3)
    y, s = jax.jit(lambda x, m: _affine_call(x, m, "-3.0,0.25"))(x, m)
    assert y.dtype == dtype and y.shape == (7, 3)
    np.testing.assert_array_equal(np.asarray(y), -3.0 * np.asarray(x) + np.asarray(0.25, dtype))
    np.testing.assert_array_equal(np.asarray(s), np.asarray(m).sum(axis=1))
    assert seen_attrs[-1] == {"coefficients": "-3.0,0.25"}


def test_under_vmap_the_host_function_runs_once_per_member():
    x = jnp.arange(12.0).reshape(3, 4)
    m = jnp.ones((3, 2, 5), jnp.int32)
    before = len(seen_attrs)
    y, s = jax.jit(jax.vmap(_affine_call))(x, m)
    assert len(seen_attrs) - before == 3
    np.testing.assert_array_equal(np.asarray(y), 2.0 * np.asarray(x) + 0.5)
    np.testing.assert_array_equal(np.asarray(s), np.full((3, 2), 5))


def test_an_exception_in_the_host_function_is_raised_to_the_caller():
    x = jnp.zeros((5, 2))
    f = jax.jit(lambda x: host_ffi.call("spmhd_test_fails", jax.ShapeDtypeStruct(x.shape, x.dtype), x))
    with pytest.raises(Exception, match=r"spmhd_test_fails.*ValueError: bad input of shape \(5, 2\)"):
        jax.block_until_ready(f(x))


def test_bad_registrations_and_calls_are_refused():
    with pytest.raises(ValueError, match="already registered with another function"):
        host_ffi.register("spmhd_test_affine", _fails)
    host_ffi.register("spmhd_test_affine", _affine)   # the same function again: a no-op
    with pytest.raises(ValueError, match="no host function registered as 'spmhd_test_nothing'"):
        host_ffi.call("spmhd_test_nothing", jax.ShapeDtypeStruct((1,), jnp.float64), jnp.zeros(1))
    with pytest.raises(ValueError, match=r"attributes \['coefficients'\] must be strings"):
        host_ffi.call("spmhd_test_affine", jax.ShapeDtypeStruct((1,), jnp.float64), jnp.zeros(1),
                      coefficients=2.0)


_PERSISTED = textwrap.dedent("""
    import logging, os, sys
    import jax, jax.numpy as jnp, numpy as np
    import spmhd_jax
    from spmhd_jax.box import Box
    from spmhd_jax.neighbours import NeighbourSearch
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("jax._src.compiler").setLevel(logging.DEBUG)
    x = np.random.default_rng(3).uniform(0.0, 1.0, (400, 3))
    h = np.full(400, 0.12)
    search = NeighbourSearch(Box((0.0,) * 3, (1.0,) * 3, (True,) * 3), kernel_radius=2.0)
    nl = search.allocate(x, h)
    def rebuilt_rows(x, h, nl):
        return search.build(x, h, nl).idx
    rows = jax.jit(rebuilt_rows)(jnp.asarray(x), jnp.asarray(h), nl)
    assert np.array_equal(np.asarray(rows), np.asarray(nl.idx))
    print("checksum", int(np.asarray(rows, np.int64).sum()))
""")


def test_a_program_calling_the_native_search_is_cached_and_reloaded(tmp_path):
    """The native search is an FFI call, not a Python callback, so JAX writes the
    program to its persistent cache; a second process loads it (a cache hit) and the
    search it runs gives the same rows."""
    cache = tmp_path / "cache"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    runs = [subprocess.run([sys.executable, "-c", _PERSISTED, str(cache)], capture_output=True, text=True,
                           cwd=ROOT, env=env, timeout=600) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
    assert any(p.name.startswith("jit_rebuilt_rows") for p in cache.iterdir())
    assert "Not writing persistent cache entry for 'jit_rebuilt_rows'" not in runs[0].stderr
    assert "persistent compilation cache hit for 'jit_rebuilt_rows'" in runs[1].stderr.lower()
    assert runs[0].stdout.split()[-1] == runs[1].stdout.split()[-1]
