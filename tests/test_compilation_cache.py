"""The package's default JAX persistent compilation cache (spmhd_jax/__init__.py): on by
default under ~/.cache/spmhd_jax/xla, moved by SPMHD_JAX_CACHE, off with
SPMHD_JAX_CACHE=off, never over a cache the user chose, and a directory that cannot be
written costs a warning, not the run."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_PRINT_DIR = ("import spmhd_jax, jax, jax.numpy as jnp; "
              "print(float(jax.jit(lambda x: 2 * x + 1)(jnp.float64(1.0)))); "
              "print(jax.config.jax_compilation_cache_dir)")


def _cache_dir(tmp_path, **env):
    full = {k: v for k, v in os.environ.items()
            if k not in ("JAX_COMPILATION_CACHE_DIR", "SPMHD_JAX_CACHE")}
    full.update(HOME=str(tmp_path), PYTHONPATH=str(ROOT), **env)
    r = subprocess.run([sys.executable, "-c", _PRINT_DIR], capture_output=True, text=True, env=full,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    value, where = r.stdout.split()[-2:]
    assert value == "3.0"
    return where, r.stderr


@pytest.mark.parametrize("env, expected", [
    ({}, "{home}/.cache/spmhd_jax/xla"),
    ({"SPMHD_JAX_CACHE": "{home}/elsewhere"}, "{home}/elsewhere"),
    ({"SPMHD_JAX_CACHE": "off"}, "None"),
    ({"SPMHD_JAX_CACHE": "OFF"}, "None"),
    ({"JAX_COMPILATION_CACHE_DIR": "{home}/users_own", "SPMHD_JAX_CACHE": "{home}/ignored"}, "{home}/users_own"),
])
def test_default_cache_directory(tmp_path, env, expected):
    env = {k: v.format(home=tmp_path) for k, v in env.items()}
    assert _cache_dir(tmp_path, **env)[0] == expected.format(home=tmp_path)


def test_a_cache_that_cannot_be_written_only_warns(tmp_path):
    where, err = _cache_dir(tmp_path, SPMHD_JAX_CACHE="/dev/null/cache",
                            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    assert where == "/dev/null/cache"
    assert "persistent compilation cache" in err
