"""The ``jaxmd`` backend: ``jax_md.partition.neighbor_list`` (Dense), filtered to eq. (1).

jax-md searches with one global cutoff ``(1 + s) R max(h)`` chosen at allocation (plus a
relative 1e-6 guard for jax-md's float32 cell grid); each candidate row is then filtered
to (1), the entries of (3) first, and compacted to ``K``.  jax-md's space is periodic
along every axis; open axes are emulated by a box wider than the particle extent plus
twice the cutoff, particles being shifted by their minimum along that axis at each build
(the metric given to jax-md is the true minimum image, so no false wrap-around pairs
survive).  1D is embedded in 2D (jax-md's cell list supports 2D and 3D only).  jax-md
silently switches to an N×N candidate matrix unless the cutoff is below a third of the
box along every axis; that case raises a ``ValueError`` recommending
``backend='native'``.  Its candidate count grows with the density contrast (one cutoff
for all particles); it is kept as a cross-check of the native search.  jax-md is
imported lazily, only by this backend.
"""
from __future__ import annotations

import functools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..box import Box

# jax-md bins particles on a float32 grid: widen its cutoff by this relative amount
# (plus the same fraction of the box size) so no pair is lost to rounding.
_GUARD = 1e-6


class JaxMDAux(eqx.Module):
    """Per-allocation state of the jax-md backend (``NeighbourList.aux``)."""

    nbrs: Any                                       # jax_md.partition.NeighborList
    cutoff: float = eqx.field(static=True)          # (1+s) R max(h) at allocation
    open_axes: tuple = eqx.field(static=True)       # axes shifted by their minimum
    pad_1d: bool = eqx.field(static=True)           # 1D embedded in 2D

    def permuted(self, perm, inv) -> JaxMDAux:
        """The jax-md list for the particles relabelled by ``perm`` (``inv`` its inverse):
        rows and reference positions permuted, entries mapped to their new labels."""
        idx, ref = self.nbrs.idx, self.nbrs.reference_position
        n = ref.shape[0]
        rows = idx[perm]
        rows = jnp.where(rows < n, inv[jnp.minimum(rows, n - 1)], n).astype(idx.dtype)
        return eqx.tree_at(lambda a: a.nbrs, self, self.nbrs.set(idx=rows, reference_position=ref[perm]))


def _geometry(box: Box, xn, cutoff_jm):
    """Emulated all-periodic box widths and the open axes."""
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


def _positions(box: Box, x, open_axes, pad_1d):
    """Positions in jax-md's emulated all-periodic box."""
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


def _displacement(box: Box, pad_1d):
    def displacement(Ra, Rb, **unused):
        d = Ra - Rb
        if pad_1d:
            return jnp.concatenate([box.minimum_image(d[..., :1]), d[..., 1:]], axis=-1)
        return box.minimum_image(d)

    return displacement


def _filter(search, x, h, cand, K):
    """Filter jax-md candidate rows to (1), the entries of (3) first; compact to K;
    true counts and near counts."""
    n = x.shape[0]
    valid = cand < n
    xb = jnp.take(x, cand, axis=0, mode="fill", fill_value=0.0)
    dx = search.box.minimum_image(xb - x[:, None, :])
    d2 = jnp.sum(dx * dx, axis=-1)
    hb = jnp.take(h, cand, axis=0, mode="fill", fill_value=0.0)
    hm = jnp.maximum(h[:, None], hb)
    rm, rn = search.search_factor * hm, search.near_factor * hm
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


@functools.lru_cache(maxsize=16)
def _neighbor_fns(box: Box, widths, cutoff_jm, margin, pad_1d):
    """jax-md's neighbour functions, cached so that reallocating with the same
    geometry reuses its compiled functions."""
    from jax_md import partition

    return partition.neighbor_list(
        _displacement(box, pad_1d), np.asarray(widths), cutoff_jm, dr_threshold=0.0,
        capacity_multiplier=margin, mask_self=True, format=partition.NeighborListFormat.Dense,
    )


class JaxMDBackend:
    """The ``jaxmd`` backend (``neighbours.Backend``); ``aux`` is a ``JaxMDAux``."""

    def allocate(self, search, x, h, capacity, margin):
        """(idx, count, near_count, aux) of a first build by jax-md, filtered to (1);
        ``capacity`` K, or a function giving K from the true counts; ``margin``: jax-md's
        own capacity multiplier.  Raises ValueError where jax-md would not use a cell
        list."""
        box = search.box
        cutoff = search.search_factor * float(h.max())
        scale = max(max(box.size), float(np.ptp(x, axis=0).max()))
        cutoff_jm = cutoff * (1 + _GUARD) + _GUARD * scale
        widths, open_axes, pad_1d = _geometry(box, x, cutoff_jm)
        # jax-md uses a cell list only if cutoff < box/3 on every axis (compared in
        # float32); otherwise it silently builds an N x N candidate matrix.
        bad = [k for k in range(box.ndim)
               if not np.all(np.float32(cutoff_jm) < np.float32(widths[k]) / np.float32(3.0))]
        if bad:
            k = bad[0]
            raise ValueError(
                f"NeighbourSearch(backend='jaxmd'): the search radius (1+skin)*kernel_radius*max(h) = "
                f"{cutoff:.6g} is not below a third of the periodic box length ({widths[k]:.6g}) along "
                f"axis {k}; jax-md would fall back to an N x N candidate matrix. "
                "Use backend='native' for thin slabs and small periodic boxes."
            )
        fns = _neighbor_fns(box, tuple(float(w) for w in widths), float(cutoff_jm), margin, pad_1d)
        xj, hj = jnp.asarray(x), jnp.asarray(h)
        nbrs = fns.allocate(_positions(box, xj, open_axes, pad_1d))
        if nbrs.cell_list_fn is None:  # pragma: no cover - guarded above
            raise ValueError("NeighbourSearch(backend='jaxmd'): jax-md did not build a cell list; "
                             "use backend='native'")
        if bool(nbrs.did_buffer_overflow):  # pragma: no cover - jax-md sizes from the data
            raise ValueError("NeighbourSearch(backend='jaxmd'): jax-md buffer overflow at allocation")
        M = nbrs.idx.shape[1]
        idx, count, near = jax.jit(_filter, static_argnums=(0, 4))(search, xj, hj, nbrs.idx, M)
        n = x.shape[0]
        K = capacity(np.asarray(count)) if callable(capacity) else capacity
        idx = idx[:, :K] if K <= M else jnp.pad(idx, ((0, 0), (0, K - M)), constant_values=n)
        aux = JaxMDAux(nbrs=nbrs, cutoff=float(cutoff), open_axes=open_axes, pad_1d=pad_1d)
        return idx, count, near, aux

    def rows(self, search, x, h, nl):
        """(idx, count, near_count, aux, failed) from jax-md's update at (x, h); failed
        where (1 + s) R max(h) passed the allocated cutoff or a jax-md buffer overflowed."""
        aux = nl.aux
        if not isinstance(aux, JaxMDAux):
            raise ValueError("NeighbourSearch(backend='jaxmd').build needs a list allocated "
                             "by the jaxmd backend")
        nbrs = aux.nbrs.update(_positions(search.box, x, aux.open_axes, aux.pad_1d))
        idx, count, near = _filter(search, x, h, nbrs.idx, nl.capacity)
        failed = (search.search_factor * jnp.max(h) > aux.cutoff) | (nbrs.did_buffer_overflow != 0)
        return idx, count, near, eqx.tree_at(lambda a: a.nbrs, aux, nbrs), failed

    def covers(self, search, h, nl):
        """(1 + s) R max(h) within the global cutoff chosen at allocation."""
        return search.search_factor * jnp.max(h) <= nl.aux.cutoff
