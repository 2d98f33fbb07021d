"""The ``native`` backend: a host search called inside jit as an XLA FFI custom call.

The build is the FFI target ``spmhd_native_rows`` (``host_ffi``;
``vmap_method='sequential'``), which fills XLA's output buffers in place; being named,
not a Python callback, it leaves the step cacheable by JAX's persistent compilation
cache.  The target is registered when this module is imported.  The box and radii travel
as the call's string attribute (``spec``).  The host function sees stop-gradient inputs
(the list is integer data; gradients flow through the pair terms, not the search).

``host_rows`` picks the host search: the numba cell list (``cell_list``) where h is nearly
uniform (max h ≤ 2 min h) and the grid is not mostly empty (``cell_list.applies``), else
the k-d tree with its levels of h (``kdtree``), whose candidate count does not grow with
a density contrast.  Both give the pair set of eq. (1) bit for bit (the same separations
and radii), near entries (3) first; the order of the other entries differs between them.
Both run in up to one thread per core, at most 8: the cell list's rows do not depend on
the thread count, the k-d tree's slabs order the entries of a row by slab.
"""
from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from jax.sharding import PartitionSpec as P

from .. import devices, host_ffi
from ..box import Box
from . import kdtree

_MAX_SEARCH_THREADS = 8
TARGET = "spmhd_native_rows"


def search_threads() -> int:
    """Threads of the host search: the cores this process may use, at most 8."""
    return max(1, min(devices.cores(), _MAX_SEARCH_THREADS))


def host_rows(x, h, box: Box, factor, K, near_factor, out=None, queries=None):
    """Padded rows (M, K) int32, counts of eq. (1) (``factor`` = (1 + s) R) and near
    counts of eq. (3) (``near_factor`` = R (1 + δ)), near entries first, of the query
    particles ``queries`` = (first, last) (all N by default), on the host (x (N, ndim),
    h (N,) float64): the cell list where ``cell_list.applies``, else the threaded k-d
    tree (which searches all N and keeps the query range: its rows depend on its thread
    count, so it keeps the one-device thread count).  ``K = 0`` gives the counts alone.
    ``out``: three arrays to fill (and return) instead."""
    from . import cell_list   # numba is imported by the native search only

    n = x.shape[0]
    first, last = (0, n) if queries is None else queries
    if cell_list.applies(x, h, box, factor):
        threads = max(1, search_threads() * (last - first) // n)
        return cell_list.rows(x, h, box, factor, K, threads, near_factor, out, (first, last))
    found = kdtree.rows(x, h, box, factor, K, search_threads(), near_factor)
    found = tuple(f[first:last] for f in found)
    if out is None:
        return found
    for o, f in zip(out, found):
        o[...] = f
    return out


def spec(search) -> str:
    """The box and radii of ``search`` (a ``NeighbourSearch``) as the FFI call's string
    attribute (floats written with repr: they round-trip exactly)."""
    b = search.box
    return json.dumps(dict(lo=list(b.lo), hi=list(b.hi), periodic=[bool(p) for p in b.periodic],
                           factor=float(search.search_factor), near_factor=float(search.near_factor)))


@functools.lru_cache(maxsize=64)
def _host_spec(attribute: str):
    """(Box, search factor, near factor) from the string attribute of ``spec``."""
    d = json.loads(attribute)
    return Box(tuple(d["lo"]), tuple(d["hi"]), tuple(d["periodic"])), d["factor"], d["near_factor"]


def _host_native(args, rets, attrs):
    """Body of the FFI target: fills ``rets`` = (idx (M, K), count (M,), near_count (M,))
    int32 in place, XLA's own output buffers (a ``pure_callback`` would return new arrays
    that XLA then copies: one more (N, K) array at the peak), from ``args`` = (x, h) of
    all N particles and, on a particle mesh, the first query particle (the rows are
    those of particles first … first + M - 1; rows past N are padding), and the search's
    box and radii (the string attribute ``search``).  Non-finite input or h ≤ 0 gives
    rows of padding with count = near_count = K + 1 (a failed build)."""
    idx, count, near = rets
    box, factor, near_factor = _host_spec(attrs["search"])
    K = idx.shape[1]
    x = args[0].astype(np.float64, copy=False)
    h = args[1].astype(np.float64, copy=False)
    n = x.shape[0]
    first = int(args[2]) if len(args) > 2 else 0
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h)) and np.all(h > 0)):
        idx[...] = n
        count[...] = K + 1
        near[...] = K + 1
        return
    last = min(first + idx.shape[0], n)
    real = last - first
    idx[real:], count[real:], near[real:] = n, 0, 0
    host_rows(x, h, box, factor, K, near_factor, (idx[:real], count[:real], near[:real]), (first, last))


host_ffi.register(TARGET, _host_native)


class NativeBackend:
    """The ``native`` backend (``neighbours.Backend``): per-particle radii, no state
    (``aux`` is None), no limit beyond those of ``NeighbourSearch``."""

    def allocate(self, search, x, h, capacity, margin):
        """(idx, count, near_count, None) of a first build on the host; ``capacity`` K,
        or a function giving K from the true counts (then found by a first, count-only
        search)."""
        x, h = x.astype(np.float64), h.astype(np.float64)
        if callable(capacity):
            capacity = capacity(host_rows(x, h, search.box, search.search_factor, 0, search.near_factor)[1])
        idx, count, near = host_rows(x, h, search.box, search.search_factor, capacity, search.near_factor)
        return idx, count, near, None

    def rows(self, search, x, h, nl):
        """(idx, count, near_count, None, False) from the FFI call at (x, h), nl's
        capacity; on a particle mesh (``devices``) every device searches the rows of its
        own range of particles among all of them."""
        n, K = x.shape[0], nl.capacity
        shapes = lambda m: (jax.ShapeDtypeStruct((m, K), jnp.int32), jax.ShapeDtypeStruct((m,), jnp.int32),
                            jax.ShapeDtypeStruct((m,), jnp.int32))
        D = devices.axis_size()
        if D == 1:
            idx, count, near = host_ffi.call(TARGET, shapes(n), x, h, search=spec(search))
            return idx, count, near, nl.aux, False
        n_own = -(-n // D)

        def own(x, h):
            first = jax.lax.axis_index(devices.AXIS).astype(jnp.int32) * n_own
            return host_ffi.call(TARGET, shapes(n_own), x, h, first, search=spec(search))

        found = jax.shard_map(own, in_specs=(P(), P()), out_specs=P(devices.AXIS), check_vma=False)(x, h)
        idx, count, near = (f[:n] for f in found)
        return idx, count, near, nl.aux, False

    def covers(self, search, h, nl):
        """True: every h that ``NeighbourSearch`` admits can be searched."""
        return True
