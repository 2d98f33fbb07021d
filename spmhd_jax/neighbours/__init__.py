"""Neighbour search with per-particle search radii: fixed-capacity rows for jit.

Conventions
-----------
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
``length``) gives the sums over the whole rows bit for bit.  The density solve and the
force pass use them (``integrate.locate``).

Capacity and failure.  ``allocate`` (outside jit) chooses the row capacity
``K = ceil(margin · max count)`` (at least 1, at most N − 1) from the true counts of a
first search, or takes the one given.  ``build`` (inside jit) keeps ``K``; ``count`` holds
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
A backend (``Backend``) fills the rows: ``allocate`` outside jit, ``rows`` inside.
``BACKENDS`` maps each name ``NeighbourSearch.backend`` (and ``Config.neighbour_backend``)
accepts to its backend:

``native`` (default, ``neighbours.native``): a host search with per-particle radii called
inside jit as an XLA FFI custom call (so the step stays in JAX's persistent compilation
cache): the numba cell list (``neighbours.cell_list``) where h is nearly uniform, else
the k-d tree with levels of h (``neighbours.kdtree``), whose candidate count does not
grow with a density contrast.  Both give the pair set of (1) bit for bit.

``jaxmd`` (``neighbours.jaxmd``): ``jax_md.partition.neighbor_list`` with one global
cutoff ``(1 + s) R max(h)`` chosen at allocation, each row filtered to (1): the same pair
set, kept as a cross-check.  jax-md is imported only by this backend.

``cells`` (``neighbours.device_cells``): a sort-based cell list written in JAX, traced
into the step, so that a step on a GPU makes no host round trip: per-particle radii,
the same pair set as the native search (bit for bit on a CPU), no limit beyond those of
``NeighbourSearch`` (the grid's key space is fixed at allocation, the cells' widths
follow h and the particles at each build).  Slower than the native search on a CPU; its
candidate count grows with a density contrast (one cell width for all particles).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..box import Box
from ..ordering import inverse, permute
from .device_cells import DeviceCellsBackend
from .jaxmd import JaxMDBackend
from .native import NativeBackend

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
    aux:      backend state (None for ``native``; a ``jaxmd.JaxMDAux`` for ``jaxmd``),
              with a method ``permuted(perm, inv)`` (``NeighbourList.permuted``).
              Not part of the public interface.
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

    def permuted(self, perm) -> NeighbourList:
        """The same list for the particles relabelled by ``perm`` (particle i is old
        particle perm[i], ``ordering.permute``): row i is old row perm[i] with each entry
        b replaced by b's new label (padding stays N), the build data and counts permuted
        alike, the backend state by its own ``permuted(perm, inv)``.  The pairs, the
        order of each row's entries and the validity proof are those of the list given.
        Traceable."""
        n = self.idx.shape[0]
        inv = inverse(perm)
        rows = permute(self.idx, perm)
        idx = jnp.where(rows < n, inv.at[jnp.minimum(rows, n - 1)].get(mode="promise_in_bounds"), n)
        count, x_build, h_build, near_count = permute((self.count, self.x_build, self.h_build, self.near_count), perm)
        aux = None if self.aux is None else self.aux.permuted(perm, inv)
        return NeighbourList(idx=idx.astype(self.idx.dtype), count=count, x_build=x_build, h_build=h_build,
                             near_count=near_count, aux=aux)


class Backend(Protocol):
    """What ``NeighbourSearch`` asks of a backend.  Every method receives the search
    (box, ``search_factor`` = (1 + s) R of eq. (1), ``near_factor`` of eq. (3)); rows are
    int32, padded with N, the entries of (3) first, counts the true ones (above K where
    a row is truncated)."""

    def allocate(self, search: NeighbourSearch, x: np.ndarray, h: np.ndarray,
                 capacity: int | Callable[[np.ndarray], int], margin: float) -> tuple:
        """Outside jit, at validated numpy (x, h): (idx (N, K), count (N,),
        near_count (N,), aux).  ``capacity`` is K, or a function giving K from the (N,)
        true counts of (1); ``margin`` (≥ 1) the relative headroom the backend may give
        its own buffers.  Raises ValueError where the backend cannot search (x, h)."""

    def rows(self, search: NeighbourSearch, x: jnp.ndarray, h: jnp.ndarray, nl: NeighbourList) -> tuple:
        """Inside jit, at stop-gradient (x, h): (idx (N, K), count (N,), near_count (N,),
        aux, failed) with nl's capacity K and state ``nl.aux``; ``failed`` (a traced or
        Python bool) is True where the backend's own limits make the rows incomplete."""

    def covers(self, search: NeighbourSearch, h: jnp.ndarray, nl: NeighbourList):
        """Traced or Python bool: the backend's own limits (set at allocation) admit a
        build at h; ``needs_rebuild`` is True where they do not."""


BACKENDS: dict[str, Backend] = {"native": NativeBackend(), "jaxmd": JaxMDBackend(),
                                "cells": DeviceCellsBackend()}


def _choose_capacity(counts, margin, n):
    """K = ceil(margin · max count), at least 1 and at most max(N − 1, 1)."""
    cmax = int(np.max(counts)) if len(counts) else 0
    return max(1, min(int(math.ceil(margin * cmax)), max(n - 1, 1)))


@dataclass(frozen=True)
class NeighbourSearch:
    """Neighbour search for a box, kernel radius R and fractional skin s.

    Frozen and hashable (a static jit argument).  ``backend`` names one of ``BACKENDS``:
    ``'native'`` (host cell list or k-d tree through an FFI call, per-particle radii; the
    default), ``'jaxmd'`` (jax-md cell list with one global cutoff, filtered to the
    same pair set) or ``'cells'`` (a cell list in JAX, searched on the device).
    ``near_margin``: δ of eq. (3), at most the skin.  See the module docstring for the
    exact semantics.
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
        """R (1 + δ) of eq. (3), widened by a relative 1e-6."""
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
        n = xn.shape[0]
        if capacity is None:
            def capacity(counts):
                return _choose_capacity(counts, margin, n)
        idx, count, near, aux = BACKENDS[self.backend].allocate(self, xn, hn, capacity, margin)
        return NeighbourList(idx=jnp.asarray(idx), count=jnp.asarray(count), x_build=jnp.asarray(x),
                             h_build=jnp.asarray(h), near_count=jnp.asarray(near), aux=aux)

    def build(self, x, h, nl: NeighbourList) -> NeighbourList:
        """jit-compatible rebuild keeping nl's capacity K; ``count`` records the true
        counts (and is set above K on failure), so ``nl.overflow`` is detectable."""
        x = jax.lax.stop_gradient(jnp.asarray(x))
        h = jax.lax.stop_gradient(jnp.asarray(h))
        idx, count, near, aux, failed = BACKENDS[self.backend].rows(self, x, h, nl)
        fail = self._failure(x, h) | failed
        count = jnp.where(fail, jnp.maximum(count, nl.capacity + 1), count)
        return NeighbourList(idx=idx, count=count, x_build=x, h_build=h, near_count=near, aux=aux)

    def needs_rebuild(self, x, h, nl: NeighbourList) -> jnp.ndarray:
        """jit-compatible scalar bool: not [ R(1+s) h⁰_a − R h_a ≥ 2 d_max for all a ]
        (jaxmd also: (1+s) R max(h) above the allocated global cutoff)."""
        ok = self._covers(x, h, nl, self.skin) & BACKENDS[self.backend].covers(self, h, nl)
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
