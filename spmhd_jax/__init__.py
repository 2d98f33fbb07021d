"""spmhd_jax: differentiable smoothed particle (magneto)hydrodynamics in JAX.

Importing the package sets two JAX options:

- float64 by default (``jax_enable_x64``): conservation tests need it (``docs/conventions.md``).
  Users who want float32 pass dtype=jnp.float32 to the setups; nothing is downcast
  silently.
- JAX's persistent compilation cache, unless one is already chosen (the
  ``JAX_COMPILATION_CACHE_DIR`` environment variable or ``jax_compilation_cache_dir``):
  ``$SPMHD_JAX_CACHE``, else ``~/.cache/spmhd_jax/xla``; ``SPMHD_JAX_CACHE=off`` leaves it
  off.  A 3D MHD step that takes 3-5 s to compile then loads in ~1 s in the next
  process (a notebook restarted, the CLI run again).  Every program is written, however
  quick its compilation (``jax_persistent_cache_min_compile_time_secs`` = 0, where the
  environment does not set it): a small run's diagnostics and set-up programs compile in
  0.1-0.7 s each, more than loading them costs.
"""
import os

import jax

jax.config.update("jax_enable_x64", True)


def _default_compilation_cache():
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return
    where = os.environ.get("SPMHD_JAX_CACHE", os.path.join("~", ".cache", "spmhd_jax", "xla"))
    if where.strip().lower() == "off":
        return
    jax.config.update("jax_compilation_cache_dir", os.path.expanduser(where))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


_default_compilation_cache()

__version__ = "0.1.0"
