"""The ``cells`` backend: a sort-based cell list written in JAX, searched on the device.

The rows are those of ``neighbours`` eq. (1), every ``b ≠ a`` with

    |r_ab| < f max(h_a, h_b),        f = (1 + s) R,

``r_ab`` the minimum image, the entries of eq. (3) first, padded with ``N``.  The build is
traced into the step (no host call), so on a GPU a step makes no round trip to the host.

Grid.  At each build the cells are at least ``r_q = f max(h) (1 + 10⁻⁶)`` wide along
every axis, so that a partner of ``a`` lies in one of the ``3^d`` cells around ``a``'s own
(every cell of an axis with fewer than 3, each once).  The key space, ``n_k`` cells per
axis, is fixed at allocation (a static shape), for ``r_q / 2`` there (``SHRINK``): the
cells in use follow h and the particles at each build,

* periodic axis of length L: the first ``n'_k = min(⌊L / r_q⌋, n_k)`` cells, ``L / n'_k``
  wide, wrapping (where fewer than 3 are in use, each is visited once);
* open axis: cells ``max(r_q, extent / n_k)`` wide from the smallest coordinate, so the
  grid follows the particles wherever they go;

so h may grow to the limit of ``NeighbourSearch`` (L/2 along a periodic axis) or shrink
to half its allocation maximum before the cells stop following it (they are then wider
than needed: more candidates, the same rows).  While they follow, the rows depend only
on the build's (x, h), not on the allocation (a restart from a snapshot's build
positions gives the same rows).  At most ``MAX_CELLS_PER_PARTICLE`` N + 64
keys: an open box with distant clumps gets fewer, wider cells.  Positions are binned in
float64, the keys sorted (``jnp.argsort``, stable: a cell's particles in index order),
and each cell's range of the sorted order found by ``jnp.searchsorted``.

Search.  The query particles run in blocks of B.  For a block, slot m = 0, 1, … of every
cell of the stencils is visited in turn (a loop up to the block's fullest cell: no
occupancy capacity, nothing to overflow), each candidate tested as the host searches
test it (``rows.pair_distance_squared``): in float64, ``d_k = x_bk − x_ak``, along a
periodic axis ``d_k − L round(d_k / L)`` (``Box.minimum_image``), the squares summed axis
by axis (each square rounded before it is added: ``_rounded`` keeps the compiler from
fusing the multiply and the add), ``d² < (f max(h_a, h_b))²``; so the pair set is the
native search's bit for bit (``L round(d_k / L)`` is exact for the images of particles
within two periods of the box, so the minimum image is the host's there too).  The
partners are appended to a near list (3) and a far list of K each, which make the row:
the near entries first, each list in the order visited (slot by slot, and in a slot the
``3^d`` cells lexicographically, axis 0 first); ``count`` and ``near_count`` count them
all, also where a row is truncated (``count > K``: ``overflow``).

Memory.  A block holds ``B · 3^d ≈ BLOCK_CANDIDATES_CPU`` candidates (on an accelerator
``BLOCK_CANDIDATES_ACCELERATOR``) and its lists (B, 2K), at most ``BLOCK_LIST_ENTRIES``,
whatever N.  The candidate count
per particle is ``3^d`` times the fullest cell's occupancy of its block, which grows with
a density contrast (one cell width for all particles; the native k-d tree does not).

Devices.  On a particle mesh (``devices.axis_size() > 1``) every device bins and sorts
all the particles and searches the rows of its own range of them (``shard_map``), as
the native backend does.  Under ``vmap`` (ensembles) every member has cells of its own,
in the same key space.
"""
from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from .. import devices

# relative widening of the cells against rounding in the binning
GUARD = 1e-6
# the key space holds the cells for r_q / SHRINK of the allocation
SHRINK = 2.0
# the key space has at most this many cells per particle (plus 64)
MAX_CELLS_PER_PARTICLE = 8
# candidates (query particles × 3^d cells, one slot of each cell) tested at once: a
# block that stays in a CPU's caches; on an accelerator all the queries of up to 4 M
# candidates (fewer blocks and loop iterations, each a kernel launch)
BLOCK_CANDIDATES_CPU = 1 << 17
BLOCK_CANDIDATES_ACCELERATOR = 1 << 22
# and at most this many entries in a block's near and far lists (B × 2K int32: 64 MB)
BLOCK_LIST_ENTRIES = 1 << 24


class CellsAux(eqx.Module):
    """Per-allocation state of the ``cells`` backend (``NeighbourList.aux``): the key
    space, cells per axis (static); no arrays."""

    ncell: tuple = eqx.field(static=True)


def search_radius(search, h):
    """r_q = (1 + s) R max(h) (1 + GUARD) in float64 (traced or numpy h)."""
    return search.search_factor * jnp.max(jnp.asarray(h, jnp.float64)) * (1.0 + GUARD)


def cell_counts(search, x, h) -> tuple:
    """The key space for numpy (x, h): cells per axis for r_q / SHRINK (periodic:
    ⌊L SHRINK / r_q⌋; open: ⌊extent SHRINK / r_q⌋ + 1), at most MAX_CELLS_PER_PARTICLE
    N + 64 in all (the axis with the most cells coarsened first)."""
    rq = float(search_radius(search, h)) / SHRINK
    n = []
    for k in range(search.box.ndim):
        if search.box.periodic[k]:
            n.append(max(1, int(math.floor(search.box.size[k] / rq))))
        else:
            n.append(int(float(np.ptp(x[:, k])) / rq) + 1)
    cap = MAX_CELLS_PER_PARTICLE * x.shape[0] + 64
    while math.prod(n) > cap:
        k = int(np.argmax(n))
        n[k] = max(1, n[k] * 3 // 4)
    return tuple(n)


def _bin(search, ncell, x, h):
    """Traced: each particle's cell coordinates (ndim arrays (N,) int32), its flat key,
    and per axis the cells in use (periodic axes: n'_k, traced; open axes: None), from
    float64 positions (periodic axes wrapped, open ones from their minimum)."""
    box = search.box
    rq = search_radius(search, h)
    coords, used = [], []
    key = jnp.zeros(x.shape[0], jnp.int32)
    for k in range(box.ndim):
        nk = ncell[k]
        xk = x[:, k]
        if box.periodic[k]:
            L = box.size[k]
            t = L / rq
            uk = jnp.clip(jnp.floor(jnp.where(jnp.isfinite(t), t, 1.0)), 1, nk).astype(jnp.int32)
            v = jnp.mod(xk - box.lo[k], L)
            w = L / uk
            top = uk - 1
        else:
            uk = None
            v = xk - jnp.min(xk)
            w = jnp.maximum(rq, jnp.max(v) / nk)
            top = nk - 1
        t = v / w
        t = jnp.where(jnp.isfinite(t), t, 0.0)
        c = jnp.clip(jnp.floor(t), 0, top).astype(jnp.int32)
        coords.append(c)
        used.append(uk)
        key = key * nk + c
    return coords, key, used


def _stencil(search, ncell, used, ca):
    """Traced, for a block of particles' cell coordinates ``ca`` (ndim arrays (B,)): the
    flat keys (B, S) of the cells each visits and whether each is to be visited (an open
    axis's neighbour beyond its ends is not; along a periodic axis with n'_k < 3 cells in
    use, each is visited once)."""
    B = ca[0].shape[0]
    flat = jnp.zeros((B, 1), jnp.int32)
    valid = jnp.ones((B, 1), bool)
    for k in range(search.box.ndim):
        nk = ncell[k]
        if nk < 3:
            ck = jnp.broadcast_to(jnp.arange(nk, dtype=jnp.int32), (B, nk))
            vk = jnp.ones((B, nk), bool)
        else:
            offset = jnp.arange(-1, 2, dtype=jnp.int32)[None, :]
            ck = ca[k][:, None] + offset
            if search.box.periodic[k]:
                uk = used[k]
                vk = (offset == 0) | ((offset == 1) & (uk >= 2)) | ((offset == -1) & (uk >= 3))
                vk = jnp.broadcast_to(vk, (B, 3))
                ck = jnp.mod(ck, uk)
            else:
                vk = (ck >= 0) & (ck < nk)
                ck = jnp.clip(ck, 0, nk - 1)
        flat = (flat[:, :, None] * nk + ck[:, None, :]).reshape(B, -1)
        valid = (valid[:, :, None] & vk[:, None, :]).reshape(B, -1)
    return flat, valid


def _rounded(v, zero):
    """v (float64) through an integer identity (``zero`` a traced 0) that the compiler
    cannot see through: XLA contracts ``a·b + c`` into a fused multiply-add (on a CPU at
    its default optimisation level, and on GPUs), which would sum the unrounded square;
    the host searches add the rounded squares."""
    return jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(v, jnp.int64) ^ zero, jnp.float64)


def search_rows(search, ncell, K, x, h, first=0, n_rows=None):
    """Traced: (idx (n_rows, K) int32, count, near_count (n_rows,) int32) of the query
    particles first … first + n_rows − 1 (rows past N are padding with count 0) among
    all N particles at (x, h), in the key space ``ncell``; ``K = 0`` gives the counts
    alone (module docstring)."""
    box = search.box
    n, d = x.shape
    n_rows = n if n_rows is None else n_rows
    x = x.astype(jnp.float64)
    h = h.astype(jnp.float64)
    coords, key, used = _bin(search, ncell, x, h)
    order = jnp.argsort(key, stable=True).astype(jnp.int32)
    starts = jnp.searchsorted(key[order], jnp.arange(math.prod(ncell) + 1, dtype=jnp.int32),
                              side="left").astype(jnp.int32)
    # 0, but not known to the compiler (h > 0 in every build that does not fail)
    zero = (jnp.max(h) < 0).astype(jnp.int64)
    xs = [x[order, k] for k in range(d)]
    hs = h[order]
    factor, near_factor = float(search.search_factor), float(search.near_factor)
    S = math.prod(3 if c >= 3 else c for c in ncell)
    per_block = BLOCK_CANDIDATES_CPU if jax.default_backend() == "cpu" else BLOCK_CANDIDATES_ACCELERATOR
    width = max(K, 1)
    B = max(1, min(n_rows, per_block // S, BLOCK_LIST_ENTRIES // (2 * width)))
    n_blocks = -(-n_rows // B)

    def block(q):
        """Rows, counts and near counts of the queries q (B,)."""
        live = q < n
        a = jnp.minimum(q, n - 1)
        cells, exists = _stencil(search, ncell, used, [c[a] for c in coords])
        start = starts[cells]
        length = jnp.where(exists & live[:, None], starts[cells + 1] - start, 0)
        xa = [x[a, k][:, None] for k in range(d)]
        ha = h[a][:, None]
        row_base = jnp.arange(B, dtype=jnp.int32)[:, None] * (2 * width)
        drop = B * 2 * width + jnp.arange(B * S, dtype=jnp.int32).reshape(B, S)

        def body(carry):
            m, lists, nn, nf = carry
            ok = m < length
            pos = jnp.where(ok, start + m, 0)
            b = order[pos]
            d2 = None
            for k in range(d):
                dk = xs[k][pos] - xa[k]
                if box.periodic[k]:
                    L = box.size[k]
                    dk = dk - L * jnp.round(dk / L)
                sq = _rounded(dk * dk, zero)
                d2 = sq if d2 is None else d2 + sq
            hm = jnp.maximum(ha, hs[pos])
            rm, rn = factor * hm, near_factor * hm
            kept = ok & (b != a[:, None]) & (d2 < rm * rm)
            near = kept & (d2 < rn * rn)
            far = kept & ~near
            if K > 0:
                # one running sum counts both: near ones in the low 16 bits, far ones above
                both = jnp.cumsum(near.astype(jnp.int32) + (far.astype(jnp.int32) << 16), axis=1)
                at_near = nn[:, None] + (both & 0xFFFF) - 1
                at_far = nf[:, None] + (both >> 16) - 1
                slot = jnp.where(near, at_near, width + at_far)
                # every update its own index (the dropped ones past the end)
                slot = jnp.where((near & (at_near < K)) | (far & (at_far < K)), row_base + slot, drop)
                lists = lists.at[slot.reshape(-1)].set(b.reshape(-1), mode="drop", unique_indices=True)
            nn = nn + jnp.sum(near, axis=1, dtype=jnp.int32)
            nf = nf + jnp.sum(far, axis=1, dtype=jnp.int32)
            return m + 1, lists, nn, nf

        zeros = jnp.zeros(B, jnp.int32)
        lists = jnp.full(B * 2 * width, n, jnp.int32)
        fullest = jnp.max(length)
        _, lists, nn, nf = jax.lax.while_loop(lambda c: c[0] < fullest, body, (jnp.int32(0), lists, zeros, zeros))
        count = nn + nf
        if K == 0:
            return count, nn
        lists = lists.reshape(B, 2 * width)
        j = jnp.arange(K, dtype=jnp.int32)[None, :]
        from_far = width + j - nn[:, None]
        at = jnp.where(j < nn[:, None], j, jnp.minimum(from_far, 2 * width - 1))
        row = jnp.take_along_axis(lists, at, axis=1)
        return jnp.where(j < jnp.minimum(count, K)[:, None], row, n), count, nn

    queries = (first + jnp.arange(n_blocks * B, dtype=jnp.int32)).reshape(n_blocks, B)
    queries = jnp.where(queries < first + n_rows, queries, n)
    out = jax.lax.map(block, queries)
    if K == 0:
        count, near = (o.reshape(-1)[:n_rows] for o in out)
        return jnp.zeros((n_rows, 0), jnp.int32), count, near
    idx, count, near = out
    return idx.reshape(-1, K)[:n_rows], count.reshape(-1)[:n_rows], near.reshape(-1)[:n_rows]


_search_jit = jax.jit(search_rows, static_argnums=(0, 1, 2))


class DeviceCellsBackend:
    """The ``cells`` backend (``neighbours.Backend``); ``aux`` is a ``CellsAux``."""

    def allocate(self, search, x, h, capacity, margin):
        """(idx, count, near_count, aux) of a first build on the device at numpy (x, h),
        the key space chosen from them (``cell_counts``); ``capacity`` K, or a function
        giving K from the true counts (found by a first, count-only search).  ``margin``
        is not used: the search has no buffer of its own."""
        ncell = cell_counts(search, x, h)
        xj, hj = jnp.asarray(x), jnp.asarray(h)
        if callable(capacity):
            capacity = capacity(np.asarray(_search_jit(search, ncell, 0, xj, hj)[1]))
        idx, count, near = _search_jit(search, ncell, capacity, xj, hj)
        return idx, count, near, CellsAux(ncell=ncell)

    def rows(self, search, x, h, nl):
        """(idx, count, near_count, aux, False) of the search at (x, h) in the key space
        of ``nl.aux`` with nl's capacity; on a particle mesh (``devices``) every device
        searches the rows of its own range of particles among all of them."""
        aux = nl.aux
        if not isinstance(aux, CellsAux):
            raise ValueError("NeighbourSearch(backend='cells').build needs a list allocated "
                             "by the cells backend")
        n, K = x.shape[0], nl.capacity
        D = devices.axis_size()
        if D == 1:
            idx, count, near = search_rows(search, aux.ncell, K, x, h)
            return idx, count, near, aux, False
        n_own = -(-n // D)

        def own(x, h):
            first = jax.lax.axis_index(devices.AXIS).astype(jnp.int32) * n_own
            return search_rows(search, aux.ncell, K, x, h, first, n_own)

        found = jax.shard_map(own, in_specs=(P(), P()), out_specs=P(devices.AXIS), check_vma=False)(x, h)
        idx, count, near = (f[:n] for f in found)
        return idx, count, near, aux, False

    def covers(self, search, h, nl):
        """True: every h that ``NeighbourSearch`` admits can be searched (the cells follow
        h)."""
        return True
