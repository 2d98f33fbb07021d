"""Neighbour search with per-particle search radii: fixed-capacity rows for jit.

Conventions (see DESIGN.md)
---------------------------
Let ``R`` be the kernel support radius in units of h (2 for M4, 3 for M6) and ``s``
the fractional skin.  A build at positions ``x⁰`` and smoothing lengths ``h⁰`` stores,
in row ``a``, every particle ``b ≠ a`` with

    |r_ab| < (1 + s) R max(h⁰_a, h⁰_b)                                   (1)

where ``r_ab`` is the minimum-image separation (``Box.minimum_image``).  Rows are not
sorted by distance (but see "Near partners first") and are padded with ``N`` (never a
valid index), so
``jnp.take(f, nl.idx, axis=0, mode='fill', fill_value=0)`` and the mask
``nl.idx < N`` give padded gathers.

Validity between builds.  Let ``d_max`` be the largest minimum-image displacement of any
particle since the build.  The list still contains every pair with
``|r_ab| < R max(h_a, h_b)`` at the current ``(x, h)`` as long as, for every ``a``,

    R (1 + s) h⁰_a − R h_a ≥ 2 d_max.                                    (2)

Proof: a pair missing from the list had ``|r⁰_ab| ≥ (1+s) R max(h⁰_a, h⁰_b)``, and
``|r_ab| ≥ |r⁰_ab| − 2 d_max``; by (2) applied to whichever of ``a, b`` has the larger
current ``h``, ``|r_ab| ≥ R max(h_a, h_b)``.  ``needs_rebuild`` is exactly ``not (2)``
(and is True for non-finite input, since every comparison with NaN fails).  ``update``
is ``lax.cond(needs_rebuild, build, identity)``; under ``vmap`` a batched predicate turns
the cond into a select, so batch members should share one rebuild decision.

Near partners first.  Every backend also orders each row: the entries with

    |r_ab| < R (1 + δ) max(h⁰_a, h⁰_b)                                   (3)

(δ = ``near_margin``, the growth of h allowed for during the density solve) come first,
``near_count`` of them, then the rest of (1).  The argument for (2) with δ in place of s
says that while

    R (1 + δ) h⁰_a − R h_a ≥ 2 d_max   for every a                        (4)

every pair inside the kernel supports at the current (x, h) is among the first
``near_count`` entries of its rows.  ``support_prefix`` gives, per row, the prefix the
pair passes must visit: ``near_count`` where (4) holds (just after a build if h grew by
at most δ, and later while the particles have moved less than R δ h / 2), the whole row
otherwise.  The later entries of a row lie outside the supports, where every pair term
vanishes, so visiting only the prefixes (``operators.blocked_neighbour_loop``'s
``length``) gives the sums over the whole rows bit for bit; on the 3D Orszag-Tang slab
at t = 0 the prefix holds 56 of the 84 entries (skin 0.15).  The density solve and the
force pass use them (``integrate.locate``).

Capacity and failure.  ``allocate`` (outside jit) chooses the row capacity
``K = ceil(margin · max count)``.  ``build`` (inside jit) keeps ``K``; ``count`` holds
the true number of neighbours found, so ``nl.overflow`` (``max(count) > K``) says that
rows were truncated.  ``build`` reports every other way in which it cannot produce a
complete, meaningful list the same way, by setting ``count = max(count, K + 1)`` for
all particles, so that ``overflow`` is True:

* ``(1 + s) R max(h) ≥ L/2`` along a periodic axis (h grew inside jit; the minimum
  image would then miss images of the same particle),
* non-finite positions or smoothing lengths, or ``h ≤ 0``,
* ``jaxmd`` backend only: ``(1 + s) R max(h)`` above the global cutoff chosen at
  allocation, or a jax-md cell-list / neighbour-list buffer overflow.

The remedy is always the same: call ``allocate`` again outside jit and redo the
chunk.  ``allocate`` either returns a complete list or raises a ``ValueError`` saying
what is wrong (for example a periodic box too small for the search radius).

Backends
--------
``native`` (default): a host search called inside jit as the XLA FFI custom call
``spmhd_native_rows`` (``host_ffi``; ``vmap_method='sequential'``), which fills XLA's
output buffers in place; being named, not a Python callback, it leaves the step
cacheable by JAX's persistent compilation cache.  Where h is nearly uniform
(max h ≤ 2 min h) and the grid is not mostly empty, it is the numba cell list of
``cell_list`` (threaded over columns of cells; rows independent of the thread count): on the 3D Orszag-Tang slab at
nx = 64, 1.3–1.5 µs per particle per rebuild on 2 cores against 10–13 µs for the tree
below, the same pair sets.  Otherwise it is a ``scipy.spatial.cKDTree``.  Particles are grouped into
levels of h (ratio 1.25 between levels); pairs inside a level come from
``query_pairs`` and pairs with lower levels from ``sparse_distance_matrix``, both with
the level's largest radius, so a density contrast does not multiply the candidate
count (the cell list's cells follow the largest h); every candidate is then filtered
with (1) computed exactly as
``Box.minimum_image`` does, and the symmetric rows are assembled with vectorised numpy
(scipy's C++ COO→CSR counting sort, or a 16-bit radix argsort if that private helper
is missing; no Python loop over particles).  With several cores the box is cut into
equal-count slabs along its longest axis, one per core (at most 8), each searched in its
own thread with a halo of width (1+s) R max(h) (cKDTree and numpy release the GIL); each
slab fills the rows of its own particles (every partner of one is in the slab or its
halo), so the rows hold the one-tree pair set exactly, but the order of the entries in a
row (hence the last bits of the sums) depends on the number of cores.  Measured on the 2-core development
machine (``python -m benchmarks.neighbours``): ~8–15 µs per particle per rebuild for
the tree, versus ~50 µs wall / ~70 µs CPU and ~10× the memory for ``jaxmd``.  Open axes of a
mixed box are given a tree box larger than the particle extent plus twice the search
radius, so nothing wraps.  The callback sees stop-gradient inputs (the list is
integer data; gradients flow through the pair terms, not the search).

``jaxmd``: ``jax_md.partition.neighbor_list`` (Dense) with one global cutoff
``(1 + s) R max(h)`` chosen at allocation (plus a relative 1e-6 guard for jax-md's
float32 cell grid), then each row is filtered to (1) and compacted to ``K``.  jax-md's
space is periodic along every axis; open axes are emulated by a box wider than the
particle extent plus twice the cutoff, particles being shifted by their minimum along
that axis at each build (the metric given to jax-md is the true minimum image, so no
false wrap-around pairs survive).  1D is embedded in 2D (jax-md's cell list supports
2D and 3D only).  jax-md silently switches to an N×N candidate matrix unless the cutoff
is below a third of the box along every axis; that case raises a ``ValueError``
recommending ``backend='native'``.  It costs tens of µs and ~35 kB of memory per
particle and its candidate count grows with the density contrast; it is kept as a
cross-check.  jax-md is imported lazily, only by this backend.
"""
from __future__ import annotations

import functools
import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import host_ffi
from .box import Box

BACKENDS = ("native", "jaxmd")

# Ratio of the largest to the smallest h inside one level of the native search; the
# candidate volume per level is inflated by at most this ratio to the power ndim.
_LEVEL_RATIO = 1.25
_MAX_LEVELS = 32
# The native search splits the box into slabs searched by parallel threads (one per
# core, at most this many) when each slab holds at least _MIN_SLAB_PARTICLES particles.
_MAX_SEARCH_THREADS = 8
_MIN_SLAB_PARTICLES = 5000
# Block sizes of the host search's pair filter (pairs) and row fill (rows): they bound
# its float64 and index temporaries (the pair arrays themselves are the peak).
_FILTER_BLOCK = 1 << 20
_FILL_BLOCK = 1 << 15
# jax-md bins particles on a float32 grid: widen its cutoff by this relative amount
# (plus the same fraction of the box size) so no pair is lost to rounding.
_JAXMD_GUARD = 1e-6
# (3) is widened by this relative amount, so that a pair inside the supports is never
# judged outside (3) by the rounding of another precision (float32 states)
_NEAR_GUARD = 1e-6


class NeighbourList(eqx.Module):
    """Fixed-capacity neighbour rows (an equinox Module, hence a pytree).

    idx:      (N, K) int32 neighbour indices of each particle, self excluded, padded
              with N (never a valid index).  The entries of (3) come first in each
              row; the rows are not otherwise sorted.
    count:    (N,) int32 true number of neighbours found at the last build (may
              exceed K: overflow; also set above K when the build failed, see the
              module docstring).
    x_build:  (N, ndim) positions at the last build.
    h_build:  (N,) smoothing lengths at the last build.
    near_count: (N,) int32 number of entries of (3), which come first in each row, at
              the last build (module docstring; K + 1 where the build failed).
    aux:      backend state (None for ``native``; the jax-md list and its static
              geometry for ``jaxmd``).  Not part of the public interface.
    """

    idx: jnp.ndarray
    count: jnp.ndarray
    x_build: jnp.ndarray
    h_build: jnp.ndarray
    near_count: jnp.ndarray
    aux: Any = None

    @property
    def capacity(self) -> int:
        """K, the row capacity (a Python int: a static shape)."""
        return int(self.idx.shape[1])

    @property
    def excess(self) -> jnp.ndarray:
        """(N,) entries beyond the capacity, count - K."""
        return self.count - self.capacity

    @property
    def listed(self) -> jnp.ndarray:
        """(N,) entries held in each row, min(count, K)."""
        return jnp.minimum(self.count, self.capacity)

    @property
    def overflow(self) -> jnp.ndarray:
        """True where the last build did not fit (or failed): reallocate outside jit."""
        return jnp.max(self.excess) > 0

    @property
    def mask(self) -> jnp.ndarray:
        """(N, K) bool: True for real entries of ``idx`` (False for the padding N)."""
        return self.idx < self.idx.shape[0]


class _JaxMDAux(eqx.Module):
    """Per-allocation state of the jax-md backend."""

    nbrs: Any                                       # jax_md.partition.NeighborList
    cutoff: float = eqx.field(static=True)          # (1+s) R max(h) at allocation
    open_axes: tuple = eqx.field(static=True)       # axes shifted by their minimum
    pad_1d: bool = eqx.field(static=True)           # 1D embedded in 2D


# ----------------------------------------------------------------------------------
# host (numpy / scipy) side of the native backend
# ----------------------------------------------------------------------------------

def _stable_argsort_rows(rows, n):
    """Stable argsort of non-negative ints < n in O(len) (16-bit radix passes)."""
    if n <= 1 << 16:
        return np.argsort(rows.astype(np.uint16), kind="stable")
    lo = (rows & 0xFFFF).astype(np.uint16)
    hi = (rows >> 16).astype(np.uint16)
    o1 = np.argsort(lo, kind="stable")
    return o1[np.argsort(hi[o1], kind="stable")]


def _tree_coordinates(x, box: Box, rq_max):
    """Coordinates and boxsize for cKDTree (periodic axes wrapped, open axes padded)."""
    xt = np.empty_like(x)
    boxsize = np.empty(box.ndim)
    for k in range(box.ndim):
        if box.periodic[k]:
            L = box.size[k]
            v = np.mod(x[:, k] - box.lo[k], L)
            xt[:, k] = np.where(v >= L, 0.0, v)   # mod may round up to exactly L
            boxsize[k] = L
        else:
            v = x[:, k] - x[:, k].min()
            xt[:, k] = v
            bs = 2.0 * v.max() + 2.0 * rq_max
            boxsize[k] = bs if bs > 0 else 1.0
    return xt, (boxsize if any(box.periodic) else None)


def _index_dtype(n):
    """The host search's particle-index type: int32 unless N needs more."""
    return np.int32 if n < 2**31 - 1 else np.int64


def _pair_distance_squared(x, pi, pj, box: Box):
    """Host: |r_ij|² of the pairs (pi, pj) (intp arrays), minimum image computed as
    ``Box.minimum_image`` does, one axis at a time (the (P, ndim) temporaries would cost
    twice as much)."""
    d2 = None
    for k in range(box.ndim):
        xk = np.ascontiguousarray(x[:, k])
        dk = xk[pj] - xk[pi]
        if box.periodic[k]:
            L = box.size[k]
            dk -= L * np.round(dk / L)
        if d2 is None:
            d2 = dk * dk
        else:
            d2 += dk * dk
    return d2


def _native_pairs(x, h, box: Box, factor, near_factor):
    """All unordered pairs (i, j) with |r_ij| < factor · max(h_i, h_j), each once, and
    for each whether it is outside eq. (3), |r_ij| ≥ near_factor · max(h_i, h_j):
    (pi, pj, far)."""
    from scipy.spatial import cKDTree

    n = x.shape[0]
    r = factor * h
    tol_rel = 1e-9
    tol_abs = 1e-12 * (float(np.max(np.abs(x))) + float(max(box.size)))
    rq_max = float(r.max()) * (1 + tol_rel) + tol_abs
    xt, boxsize = _tree_coordinates(x, box, rq_max)

    hmin, hmax = float(h.min()), float(h.max())
    ratio = _LEVEL_RATIO
    nlev = int(math.floor(math.log(hmax / hmin) / math.log(ratio))) + 1 if hmax > hmin else 1
    if nlev > _MAX_LEVELS:
        ratio = (hmax / hmin) ** (1.0 / _MAX_LEVELS) * (1 + 1e-12)
        nlev = _MAX_LEVELS
    idt = _index_dtype(n)
    if nlev == 1:
        p = cKDTree(xt, boxsize=boxsize).query_pairs(rq_max, output_type="ndarray")
        pi, pj = p[:, 0].astype(idt), p[:, 1].astype(idt)
        del p
    else:
        lev = np.clip(np.floor(np.log(h / hmin) / math.log(ratio)).astype(np.int64), 0, nlev - 1)
        order = np.argsort(lev, kind="stable")
        bounds = np.searchsorted(lev[order], np.arange(nlev + 1))
        pis, pjs = [], []
        for l in range(nlev):
            a0, a1 = bounds[l], bounds[l + 1]
            if a1 == a0:
                continue
            mem = order[a0:a1]
            rl = float(r[mem].max()) * (1 + tol_rel) + tol_abs
            tl = cKDTree(xt[mem], boxsize=boxsize)
            p = tl.query_pairs(rl, output_type="ndarray")
            pis.append(mem[p[:, 0]].astype(idt))
            pjs.append(mem[p[:, 1]].astype(idt))
            del p
            if a0 > 0:
                below = order[:a0]
                q = tl.sparse_distance_matrix(cKDTree(xt[below], boxsize=boxsize), rl,
                                              output_type="ndarray")
                pis.append(mem[q["i"]].astype(idt))
                pjs.append(below[q["j"]].astype(idt))
                del q
        pi = np.concatenate(pis)
        pj = np.concatenate(pjs)
        del pis, pjs
    # exact filter on the untouched positions, in blocks of pairs so that its float64
    # temporaries stay small (the host search's peak memory is the pair arrays)
    keep = np.empty(pi.size, bool)
    far = np.empty(pi.size, bool)
    for b0 in range(0, pi.size, _FILTER_BLOCK):
        bi = pi[b0:b0 + _FILTER_BLOCK].astype(np.intp)   # numpy gathers with intp
        bj = pj[b0:b0 + _FILTER_BLOCK].astype(np.intp)
        d2 = _pair_distance_squared(x, bi, bj, box)
        if hmax == hmin:   # uniform h: the same radius for every pair (bitwise)
            hm = hmax
        else:
            hm = np.maximum(h[bi], h[bj])
        rm, rn = factor * hm, near_factor * hm
        keep[b0:b0 + _FILTER_BLOCK] = d2 < rm * rm
        far[b0:b0 + _FILTER_BLOCK] = d2 >= rn * rn
    return pi[keep], pj[keep], far[keep]


try:  # C++ counting sort (O(nnz + N)); private but long-standing scipy API
    from scipy.sparse._sparsetools import coo_tocsr as _coo_tocsr
except ImportError:  # pragma: no cover
    _coo_tocsr = None


def _group_rows(rows, cols, n):
    """Group ``cols`` by ``rows``: (indptr (n+1,), cols ordered by row)."""
    nnz = rows.size
    it = _index_dtype(max(nnz, n))
    if _coo_tocsr is not None:
        try:
            indptr = np.empty(n + 1, it)
            grouped = np.empty(nnz, it)
            _coo_tocsr(n, n, nnz, rows.astype(it, copy=False), cols.astype(it, copy=False),
                       np.zeros(nnz, np.int8), indptr, grouped, np.empty(nnz, np.int8))
            return indptr, grouped
        except Exception:  # pragma: no cover - fall back to numpy below
            pass
    order = _stable_argsort_rows(rows, n)
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return indptr, cols[order]


def _pad_rows(pi, pj, far, n, K):
    """Symmetric padded rows (n, K), true counts and near counts (n,) from unordered
    pairs (``_fill_rows``)."""
    return _fill_rows(np.concatenate([pi, pj]), np.concatenate([pj, pi]), np.concatenate([far, far]), n, K, n)


def _fill_rows(rows, cols, far, n_rows, K, pad):
    """Padded rows (n_rows, K), counts and near counts (n_rows,) of the directed entries
    (rows[e], cols[e]): each row's entries with ``far[e]`` False first, then the others,
    each group in input order (the first K kept), padded with ``pad``; rows filled in
    blocks, so that the index temporaries stay small.  One counting sort by the key
    2 row + far does both the grouping and the near-first order."""
    indptr2, grouped = _group_rows(2 * rows.astype(np.int64) + far, cols, 2 * n_rows)
    del rows, cols, far
    indptr = indptr2[::2]
    near = (indptr2[1::2] - indptr2[:-1:2]).astype(np.int32)
    count = np.diff(indptr).astype(np.int32)
    idx = np.full((n_rows, K), pad, dtype=np.int32)
    for a0 in range(0, n_rows, _FILL_BLOCK):
        a1 = min(n_rows, a0 + _FILL_BLOCK)
        e0, e1 = int(indptr[a0]), int(indptr[a1])
        c = count[a0:a1]
        # entry e of the grouped array (row a, rank e - indptr[a]) goes to (a, rank)
        rank = np.arange(e1 - e0) - np.repeat(indptr[a0:a1] - e0, c)
        row = np.repeat(np.arange(a0, a1), c)
        ok = rank < K
        idx[row[ok], rank[ok]] = grouped[e0:e1][ok]
    return idx, count, near


def _search_threads() -> int:
    """Cores this process may use (the slabs of ``_native_rows_parallel``), at most 8."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        cores = os.cpu_count() or 1
    return max(1, min(cores, _MAX_SEARCH_THREADS))


def _slabs(x, box: Box, width, n_slabs):
    """Split the particles into ``n_slabs`` slabs of equal count along the box's longest
    axis; returns per slab the indices of its particles and of its halo: the others
    within ``width`` of the slab along that axis, minimum image."""
    extent = [box.size[k] if box.periodic[k] else float(np.ptp(x[:, k])) for k in range(box.ndim)]
    axis = int(np.argmax(extent))
    c = x[:, axis]
    periodic, L = box.periodic[axis], box.size[axis]
    if periodic:
        c = np.mod(c - box.lo[axis], L)
    order = np.argsort(c, kind="stable")
    label = np.empty(len(c), np.int64)
    bounds = np.linspace(0, len(c), n_slabs + 1).astype(np.int64)
    for k in range(n_slabs):
        label[order[bounds[k]:bounds[k + 1]]] = k
    members = []
    for k in range(n_slabs):
        own = order[bounds[k]:bounds[k + 1]]
        a, b = float(c[own[0]]), float(c[own[-1]])
        if periodic:       # distance along the axis to the interval [a, b], minimum image
            u = np.mod(c - a, L)
            dist = np.where(u <= b - a, 0.0, np.minimum(u - (b - a), L - u))
        else:
            dist = np.maximum(np.maximum(a - c, c - b), 0.0)
        halo = np.flatnonzero((dist < width) & (label != k))
        members.append((own, halo))
    return members


def _slab_count(x, box: Box, width, n_threads):
    """Slabs for the parallel search: at most ``n_threads``, each at least four halo
    widths thick along the longest axis and holding _MIN_SLAB_PARTICLES particles."""
    extent = max(box.size[k] if box.periodic[k] else float(np.ptp(x[:, k])) for k in range(box.ndim))
    return min(n_threads, int(extent / (4.0 * width)), x.shape[0] // _MIN_SLAB_PARTICLES)


def _native_rows_parallel(x, h, box: Box, factor, K, n_threads, near_factor):
    """Padded rows (N, K), counts and near counts of the pairs of ``_native_pairs``
    (``_fill_rows``: the entries of eq. (3) first), searched and
    filled in ``n_threads`` slabs in parallel threads (the k-d tree queries and numpy's
    large array operations release the GIL).  Slab k searches its particles plus a halo
    of width factor·max(h) (every partner of its particles is there: a pair has
    |r| < factor·max(h_a, h_b)) and fills the rows of its own particles from every pair
    that has one of them (a pair across two slabs is found by both, so no merge is
    needed; row order: each slab's pair order).  One slab, the one-tree search and
    ``_pad_rows`` bit for bit, when the box is too thin for the halos or N is small."""
    n = x.shape[0]
    width = factor * float(h.max()) * (1 + 1e-6)
    n_slabs = _slab_count(x, box, width, n_threads)
    if n_slabs < 2:
        return _pad_rows(*_native_pairs(x, h, box, factor, near_factor), n, K)
    members = _slabs(x, box, width, n_slabs)
    idt = _index_dtype(n)
    idx = np.empty((n, K), np.int32)
    count = np.empty(n, np.int32)
    near = np.empty(n, np.int32)

    def fill(k):
        own, halo = members[k]
        sub = np.concatenate([own, halo]).astype(idt)
        pi, pj, far = _native_pairs(x[sub], h[sub], box, factor, near_factor)
        rows, cols, far = np.concatenate([pi, pj]), np.concatenate([pj, pi]), np.concatenate([far, far])
        del pi, pj
        mine = rows < len(own)       # sub starts with the slab's own particles
        idx[own], count[own], near[own] = _fill_rows(rows[mine], sub[cols[mine]], far[mine], len(own), K, n)

    with ThreadPoolExecutor(n_slabs) as pool:
        list(pool.map(fill, range(n_slabs)))
    return idx, count, near


def _host_rows(x, h, box: Box, factor, K, near_factor, out=None):
    """Padded rows (N, K), counts of eq. (1) and near counts of eq. (3) (``near_factor``
    = R (1 + δ)), near entries first, on the host (x, h float64): the cell list
    (``cell_list``) where ``cell_list.applies``, else the threaded k-d tree.  ``K = 0``
    gives the counts alone.  ``out``: three arrays to fill (and return) instead."""
    from . import cell_list   # numba is imported by the native search only

    if cell_list.applies(x, h, box, factor):
        return cell_list.rows(x, h, box, factor, K, _search_threads(), near_factor, out)
    found = _native_rows_parallel(x, h, box, factor, K, _search_threads(), near_factor)
    if out is None:
        return found
    for o, f in zip(out, found):
        o[...] = f
    return out


@functools.lru_cache(maxsize=64)
def _host_spec(spec: str):
    """(Box, search factor, near factor) from the string attribute ``NeighbourSearch._spec``."""
    d = json.loads(spec)
    return Box(tuple(d["lo"]), tuple(d["hi"]), tuple(d["periodic"])), d["factor"], d["near_factor"]


def _host_native(args, rets, attrs):
    """Body of the FFI target ``spmhd_native_rows`` (``host_ffi``): fills ``rets`` = (idx
    (N, K), count (N,), near_count (N,)) int32 in place, XLA's own output buffers (a
    ``pure_callback`` would return new arrays that XLA then copies: one more (N, K) array
    at the peak, 0.4 kB per particle), from ``args`` = (x, h) and the search's box and
    radii (the string attribute ``search``)."""
    idx, count, near = rets
    box, factor, near_factor = _host_spec(attrs["search"])
    K = idx.shape[1]
    x = args[0].astype(np.float64, copy=False)
    h = args[1].astype(np.float64, copy=False)
    n = x.shape[0]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h)) and np.all(h > 0)):
        idx[...] = n
        count[...] = K + 1
        near[...] = K + 1
        return
    _host_rows(x, h, box, factor, K, near_factor, (idx, count, near))


host_ffi.register("spmhd_native_rows", _host_native)


# ----------------------------------------------------------------------------------
# the search
# ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class NeighbourSearch:
    """Neighbour search for a box, kernel radius R and fractional skin s.

    Frozen and hashable (a static jit argument).  ``backend`` is ``'native'``
    (host cell list or cKDTree through an FFI call, ``host_ffi``, per-particle radii; the default) or
    ``'jaxmd'`` (jax-md cell list with one global cutoff, filtered to the same
    pair set).  ``near_margin``: δ of eq. (3), at most the skin.  See the module
    docstring for the exact semantics.
    """

    box: Box
    kernel_radius: float
    skin: float = 0.15
    backend: str = "native"
    near_margin: float = 0.0

    def __post_init__(self):
        if not isinstance(self.box, Box):
            raise ValueError(f"NeighbourSearch: box must be a spmhd_jax.box.Box, got {type(self.box).__name__}")
        if self.backend not in BACKENDS:
            raise ValueError(
                f"NeighbourSearch: backend={self.backend!r} is not allowed; "
                f"allowed values are {', '.join(repr(b) for b in BACKENDS)}"
            )
        R = float(self.kernel_radius)
        if not (np.isfinite(R) and R > 0):
            raise ValueError(f"NeighbourSearch: kernel_radius={self.kernel_radius!r}; need a finite value > 0")
        s = float(self.skin)
        if not (np.isfinite(s) and s >= 0):
            raise ValueError(f"NeighbourSearch: skin={self.skin!r}; need a finite value >= 0")
        dn = float(self.near_margin)
        if not (np.isfinite(dn) and 0 <= dn <= s):
            raise ValueError(f"NeighbourSearch: near_margin={self.near_margin!r}; need a finite value "
                             f"in [0, skin={s}]")
        object.__setattr__(self, "kernel_radius", R)
        object.__setattr__(self, "skin", s)
        object.__setattr__(self, "near_margin", dn)

    # -- helpers ---------------------------------------------------------------------
    @property
    def search_factor(self) -> float:
        """(1 + s) R: the build radius in units of max(h_a, h_b)."""
        return (1.0 + self.skin) * self.kernel_radius

    @property
    def near_factor(self) -> float:
        """R (1 + δ) of eq. (3), widened by a relative 1e-6 (``_NEAR_GUARD``)."""
        return (1.0 + self.near_margin) * self.kernel_radius * (1.0 + _NEAR_GUARD)

    def _check_inputs(self, x, h):
        x = np.asarray(x)
        h = np.asarray(h)
        nd = self.box.ndim
        if x.ndim != 2 or x.shape[1] != nd:
            raise ValueError(f"NeighbourSearch: x has shape {x.shape}; need (N, {nd}) for a {nd}D box")
        if h.shape != (x.shape[0],):
            raise ValueError(f"NeighbourSearch: h has shape {h.shape}; need ({x.shape[0]},) to match x")
        if x.shape[0] < 1:
            raise ValueError("NeighbourSearch: need at least one particle")
        if not np.all(np.isfinite(x)):
            raise ValueError("NeighbourSearch: x contains non-finite positions")
        if not (np.all(np.isfinite(h)) and np.all(h > 0)):
            raise ValueError("NeighbourSearch: h must be finite and > 0 for every particle")
        rmax = self.search_factor * float(h.max())
        for k in range(nd):
            L = self.box.size[k]
            if self.box.periodic[k] and not rmax < 0.5 * L:
                raise ValueError(
                    f"NeighbourSearch: the search radius (1+skin)*kernel_radius*max(h) = "
                    f"{rmax:.6g} is not below half the periodic box length L/2 = {0.5 * L:.6g} "
                    f"along axis {k}; the minimum image would miss images of the same particle. "
                    "Use a larger periodic box (more particles), a smaller h or skin."
                )
        return x, h

    def _failure(self, x, h):
        """Traced bool: True when a build at (x, h) cannot give a valid list."""
        rmax = self.search_factor * jnp.max(h)
        bad = ~(jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(h)) & jnp.all(h > 0))
        for k in range(self.box.ndim):
            if self.box.periodic[k]:
                bad = bad | ~(rmax < 0.5 * self.box.size[k])
        return bad

    # -- public API ------------------------------------------------------------------
    def allocate(self, x, h, capacity=None, margin=1.3) -> NeighbourList:
        """Outside jit: build the list, choosing K = ceil(margin · max count), or the
        given ``capacity``.  Raises ValueError for invalid input, including a periodic
        box with L/2 ≤ (1+s) R max(h)."""
        if isinstance(x, jax.core.Tracer) or isinstance(h, jax.core.Tracer):
            raise ValueError("NeighbourSearch.allocate chooses array shapes and cannot run inside jit; "
                             "call it outside and use build/update inside")
        margin = float(margin)
        if not (np.isfinite(margin) and margin >= 1.0):
            raise ValueError(f"NeighbourSearch.allocate: margin={margin!r}; need a finite value >= 1")
        if capacity is not None:
            if int(capacity) != capacity or int(capacity) < 1:
                raise ValueError(f"NeighbourSearch.allocate: capacity={capacity!r}; need an int >= 1")
            capacity = int(capacity)
        xn, hn = self._check_inputs(x, h)
        x = jnp.asarray(x)
        h = jnp.asarray(h)
        if self.backend == "native":
            idx, count, near, aux = self._allocate_native(xn, hn, capacity, margin)
        else:
            idx, count, near, aux = self._allocate_jaxmd(x, h, xn, hn, capacity, margin)
        return NeighbourList(idx=jnp.asarray(idx), count=jnp.asarray(count), x_build=x, h_build=h,
                             near_count=jnp.asarray(near), aux=aux)

    def build(self, x, h, nl: NeighbourList) -> NeighbourList:
        """jit-compatible rebuild keeping nl's capacity K; ``count`` records the true
        counts (and is set above K on failure), so ``nl.overflow`` is detectable."""
        x = jax.lax.stop_gradient(jnp.asarray(x))
        h = jax.lax.stop_gradient(jnp.asarray(h))
        if self.backend == "native":
            idx, count, near = self._native_rows(x, h, nl.capacity)
            aux = nl.aux
            fail = self._failure(x, h)
        else:
            idx, count, near, aux, fail_jm = self._jaxmd_rows(x, h, nl.capacity, nl.aux)
            fail = self._failure(x, h) | fail_jm
        count = jnp.where(fail, jnp.maximum(count, nl.capacity + 1), count)
        return NeighbourList(idx=idx, count=count, x_build=x, h_build=h, near_count=near, aux=aux)

    def needs_rebuild(self, x, h, nl: NeighbourList) -> jnp.ndarray:
        """jit-compatible scalar bool: not [ R(1+s) h⁰_a − R h_a ≥ 2 d_max for all a ]
        (jaxmd also: (1+s) R max(h) above the allocated global cutoff)."""
        ok = self._covers(x, h, nl, self.skin)
        if self.backend == "jaxmd":
            ok = ok & (self.search_factor * jnp.max(h) <= nl.aux.cutoff)
        return ~ok

    def near_covers(self, x, h, nl: NeighbourList) -> jnp.ndarray:
        """jit-compatible scalar bool: (4) of the module docstring,
        R (1 + δ) h⁰_a − R h_a ≥ 2 d_max for every a: the first ``near_count`` entries of
        each row hold every pair inside the kernel supports at (x, h)."""
        return self._covers(x, h, nl, self.near_margin)

    def _covers(self, x, h, nl: NeighbourList, margin):
        """R (1 + margin) h⁰_a − R h_a ≥ 2 d_max for every a: (2) with margin = s, (4)
        with margin = δ."""
        x = jax.lax.stop_gradient(jnp.asarray(x))
        h = jax.lax.stop_gradient(jnp.asarray(h))
        d = self.box.minimum_image(x - nl.x_build)
        dmax = jnp.sqrt(jnp.max(jnp.sum(d * d, axis=-1)))
        R = self.kernel_radius
        return jnp.all(R * (1.0 + margin) * nl.h_build - R * h >= 2.0 * dmax)

    def support_prefix(self, x, h, nl: NeighbourList) -> jnp.ndarray:
        """jit-compatible (N,) int32: per row, the number of leading entries of ``nl.idx``
        that hold every pair inside the kernel supports, |r_ab| < R max(h_a, h_b), at
        (x, h): ``near_count`` where ``near_covers``, else the whole row (min(count,
        K)).  The ``length`` of the pair loops whose terms vanish outside the supports
        (the force pass, the density sums)."""
        full = nl.listed
        return jnp.where(self.near_covers(x, h, nl), jnp.minimum(nl.near_count, full), full)

    def update(self, x, h, nl: NeighbourList) -> NeighbourList:
        """lax.cond(needs_rebuild, build, identity)."""
        return jax.lax.cond(self.needs_rebuild(x, h, nl),
                            lambda: self.build(x, h, nl), lambda: nl)

    # -- native ----------------------------------------------------------------------
    def _native_rows(self, x, h, K):
        n = x.shape[0]
        shapes = (jax.ShapeDtypeStruct((n, K), jnp.int32), jax.ShapeDtypeStruct((n,), jnp.int32),
                  jax.ShapeDtypeStruct((n,), jnp.int32))
        return host_ffi.call("spmhd_native_rows", shapes, x, h, search=self._spec)

    @property
    def _spec(self) -> str:
        """The box and radii of the host search as the FFI call's string attribute (floats
        written with repr: they round-trip exactly)."""
        b = self.box
        return json.dumps(dict(lo=list(b.lo), hi=list(b.hi), periodic=[bool(p) for p in b.periodic],
                               factor=float(self.search_factor), near_factor=float(self.near_factor)))

    def _allocate_native(self, xn, hn, capacity, margin):
        """(idx, count, near_count, aux = None) of a first build on the host."""
        n = xn.shape[0]
        x, h = xn.astype(np.float64), hn.astype(np.float64)
        if capacity is None:
            counts = _host_rows(x, h, self.box, self.search_factor, 0, self.near_factor)[1]
            capacity = _choose_capacity(counts, margin, n)
        idx, count, near = _host_rows(x, h, self.box, self.search_factor, capacity, self.near_factor)
        return idx, count, near, None

    # -- jax-md ----------------------------------------------------------------------
    def _jaxmd_geometry(self, xn, cutoff_jm):
        """Emulated all-periodic box widths and the open axes."""
        box = self.box
        widths, open_axes = [], []
        for k in range(box.ndim):
            if box.periodic[k]:
                widths.append(box.size[k])
            else:
                ext = float(xn[:, k].max() - xn[:, k].min())
                widths.append(max(1.1 * ext + 2.0 * cutoff_jm, 3.5 * cutoff_jm))
                open_axes.append(k)
        pad_1d = box.ndim == 1
        if pad_1d:
            widths.append(3.5 * cutoff_jm)
        return np.asarray(widths, dtype=np.float64), tuple(open_axes), pad_1d

    def _jaxmd_positions(self, x, open_axes, pad_1d):
        box = self.box
        cols = []
        for k in range(box.ndim):
            if box.periodic[k]:
                L = box.size[k]
                v = jnp.mod(x[:, k] - box.lo[k], L)
                cols.append(jnp.where(v >= L, 0.0, v))
            else:
                cols.append(x[:, k] - jnp.min(x[:, k]))
        if pad_1d:
            cols.append(jnp.zeros_like(x[:, 0]))
        return jnp.stack(cols, axis=1)

    def _jaxmd_displacement(self, pad_1d):
        box = self.box

        def displacement(Ra, Rb, **unused):
            d = Ra - Rb
            if pad_1d:
                return jnp.concatenate([box.minimum_image(d[..., :1]), d[..., 1:]], axis=-1)
            return box.minimum_image(d)

        return displacement

    def _jaxmd_filter(self, x, h, cand, K):
        """Filter jax-md candidate rows to (1), the entries of (3) first; compact to K;
        true counts and near counts."""
        n = x.shape[0]
        valid = cand < n
        xb = jnp.take(x, cand, axis=0, mode="fill", fill_value=0.0)
        dx = self.box.minimum_image(xb - x[:, None, :])
        d2 = jnp.sum(dx * dx, axis=-1)
        hb = jnp.take(h, cand, axis=0, mode="fill", fill_value=0.0)
        hm = jnp.maximum(h[:, None], hb)
        rm, rn = self.search_factor * hm, self.near_factor * hm
        mask = valid & (d2 < rm * rm)
        first = mask & (d2 < rn * rn)
        rest = mask & ~first
        count = jnp.sum(mask, axis=1, dtype=jnp.int32)
        near = jnp.sum(first, axis=1, dtype=jnp.int32)
        slot = jnp.where(first, jnp.cumsum(first, axis=1, dtype=jnp.int32) - 1,
                         near[:, None] + jnp.cumsum(rest, axis=1, dtype=jnp.int32) - 1)
        slot = jnp.where(mask & (slot < K), slot, K)
        rows = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], cand.shape)
        idx = jnp.full((n, K + 1), n, dtype=jnp.int32).at[rows, slot].set(cand.astype(jnp.int32))
        return idx[:, :K], count, near

    def _allocate_jaxmd(self, x, h, xn, hn, capacity, margin):
        """(idx, count, near_count, aux) of a first build by jax-md, filtered to (1)."""
        from jax_md import partition  # lazy: importing jax-md costs seconds

        cutoff = self.search_factor * float(hn.max())
        scale = max(max(self.box.size), float(np.ptp(xn, axis=0).max()))
        cutoff_jm = cutoff * (1 + _JAXMD_GUARD) + _JAXMD_GUARD * scale
        widths, open_axes, pad_1d = self._jaxmd_geometry(xn, cutoff_jm)
        # jax-md uses a cell list only if cutoff < box/3 on every axis (compared in
        # float32); otherwise it silently builds an N x N candidate matrix.
        bad = [k for k in range(self.box.ndim)
               if not np.all(np.float32(cutoff_jm) < np.float32(widths[k]) / np.float32(3.0))]
        if bad:
            k = bad[0]
            raise ValueError(
                f"NeighbourSearch(backend='jaxmd'): the search radius (1+skin)*kernel_radius*max(h) = "
                f"{cutoff:.6g} is not below a third of the periodic box length ({widths[k]:.6g}) along "
                f"axis {k}; jax-md would fall back to an N x N candidate matrix. "
                "Use backend='native' for thin slabs and small periodic boxes."
            )
        fns = self._jaxmd_fns(tuple(float(w) for w in widths), float(cutoff_jm), margin, pad_1d)
        xe = self._jaxmd_positions(x, open_axes, pad_1d)
        nbrs = fns.allocate(xe)
        if nbrs.cell_list_fn is None:  # pragma: no cover - guarded above
            raise ValueError("NeighbourSearch(backend='jaxmd'): jax-md did not build a cell list; "
                             "use backend='native'")
        if bool(nbrs.did_buffer_overflow):  # pragma: no cover - jax-md sizes from the data
            raise ValueError("NeighbourSearch(backend='jaxmd'): jax-md buffer overflow at allocation")
        M = nbrs.idx.shape[1]
        idx, count, near = jax.jit(self._jaxmd_filter, static_argnums=3)(x, h, nbrs.idx, M)
        n = xn.shape[0]
        K = capacity if capacity is not None else _choose_capacity(np.asarray(count), margin, n)
        idx = idx[:, :K] if K <= M else jnp.pad(idx, ((0, 0), (0, K - M)), constant_values=n)
        aux = _JaxMDAux(nbrs=nbrs, cutoff=float(cutoff), open_axes=open_axes, pad_1d=pad_1d)
        return idx, count, near, aux

    @functools.lru_cache(maxsize=16)
    def _jaxmd_fns(self, widths, cutoff_jm, margin, pad_1d):
        """jax-md's neighbour functions, cached so that reallocating with the same
        geometry reuses its compiled functions."""
        from jax_md import partition

        return partition.neighbor_list(
            self._jaxmd_displacement(pad_1d), np.asarray(widths), cutoff_jm, dr_threshold=0.0,
            capacity_multiplier=margin, mask_self=True, format=partition.NeighborListFormat.Dense,
        )

    def _jaxmd_rows(self, x, h, K, aux):
        if not isinstance(aux, _JaxMDAux):
            raise ValueError("NeighbourSearch(backend='jaxmd').build needs a list allocated "
                             "by the jaxmd backend")
        xe = self._jaxmd_positions(x, aux.open_axes, aux.pad_1d)
        nbrs = aux.nbrs.update(xe)
        idx, count, near = self._jaxmd_filter(x, h, nbrs.idx, K)
        fail = (self.search_factor * jnp.max(h) > aux.cutoff) | (nbrs.did_buffer_overflow != 0)
        return idx, count, near, eqx.tree_at(lambda a: a.nbrs, aux, nbrs), fail


def _choose_capacity(counts, margin, n):
    cmax = int(np.max(counts)) if len(counts) else 0
    return max(1, min(int(math.ceil(margin * cmax)), max(n - 1, 1)))
