"""Particle order along a space-filling curve, and the relabelling of per-particle arrays.

Cells.  The particles are binned on cubic cells of side

    c = max_k L_k / 2^b,     q_k = ⌊(x_k − lo_k) / c⌋ ∈ [0, 2^b)               (1)

with b = ``BITS[ndim]`` (30, 15 and 10 bits per axis in 1D, 2D and 3D: keys of at most 30
bits), ``lo_k`` and ``L_k`` the box's lower edge and length along a periodic axis and the
particles' own minimum and extent along an open one (particles may leave an open box).
The cells are cubes whatever the box's aspect ratio, so a thin slab is cut into cubes,
not into flat tiles.  The far face of the extent, x_k = lo_k + L_k, belongs to the last
cell.

Key.  The Morton (Z-order) key interleaves the bits of the cell indices (Morton 1966):
bit j of q_k is bit d j + k of the key, so a key prefix of d l bits names one cube of
side 2^(b − l) c.  Sorting by key walks the cells along the Z-order curve: the particles
of one cube are contiguous, at every level, and particles near each other in space are
mostly near each other in the order.

Permutation.  ``curve_order`` is the stable sort of the keys: particles in one cell keep
their current order.  ``permute(tree, perm)`` relabels every per-particle array of a
pytree, new[i] = old[perm[i]], and ``inverse(perm)`` maps an old label to its new one.
Everything here is traceable (jit, vmap, grad: the permutation is integer data, the
gathers carry the gradient); the keys are computed at stop-gradient positions.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

# bits per axis of the cell index (1): d · BITS[d] ≤ 30
BITS = {1: 30, 2: 15, 3: 10}


def cells(x, box):
    """(N, d) uint32 cell indices q_k of eq. (1) of positions ``x`` (N, d) in ``box``."""
    x = jax.lax.stop_gradient(jnp.asarray(x))
    d = box.ndim
    if x.ndim != 2 or x.shape[1] != d:
        raise ValueError(f"ordering: x has shape {x.shape}; need (N, {d}) for a {d}D box")
    lo, size = [], []
    for k in range(d):
        if box.periodic[k]:
            lo.append(jnp.asarray(box.lo[k], x.dtype))
            size.append(jnp.asarray(box.size[k], x.dtype))
        else:
            a = jnp.min(x[:, k])
            lo.append(a)
            size.append(jnp.max(x[:, k]) - a)
    lo, size = jnp.stack(lo), jnp.stack(size)
    n_cells = 2 ** BITS[d]
    c = jnp.max(size) / n_cells
    c = jnp.where(c > 0, c, jnp.ones_like(c))       # all particles at one point: one cell
    # clipped to [0, 2^b] while a float (2^b is exact in any precision, 2^b - 1 is not
    # in float32), then to the last cell as an integer
    q = jnp.clip(jnp.floor((x - lo) / c), 0, n_cells).astype(jnp.int32)
    return jnp.minimum(q, n_cells - 1).astype(jnp.uint32)


def _spread(q, d):
    """The bits of ``q`` (uint32, < 2^BITS[d]) moved to every d-th place: bit j to bit d j."""
    if d == 2:
        q = (q | (q << 8)) & jnp.uint32(0x00FF00FF)
        q = (q | (q << 4)) & jnp.uint32(0x0F0F0F0F)
        q = (q | (q << 2)) & jnp.uint32(0x33333333)
        q = (q | (q << 1)) & jnp.uint32(0x55555555)
    elif d == 3:
        q = (q | (q << 16)) & jnp.uint32(0x030000FF)
        q = (q | (q << 8)) & jnp.uint32(0x0300F00F)
        q = (q | (q << 4)) & jnp.uint32(0x030C30C3)
        q = (q | (q << 2)) & jnp.uint32(0x09249249)
    return q


def morton_keys(x, box):
    """(N,) uint32 Morton keys of the cells (1) of positions ``x``: bit j of q_k is bit
    d j + k of the key."""
    q = cells(x, box)
    d = box.ndim
    key = jnp.zeros(q.shape[0], jnp.uint32)
    for k in range(d):
        key = key | (_spread(q[:, k], d) << k)
    return key


def curve_order(x, box):
    """(N,) int32 permutation that puts the particles at ``x`` in Morton order: the
    stable argsort of ``morton_keys`` (particles in one cell keep their order).

    Computed as one sort of the 64-bit words key · 2^32 + index, whose low half is then
    the permutation (the same result as a stable argsort, several times faster on the
    CPU than XLA's sort of a key and an index); without 64-bit types
    (``jax_enable_x64`` off), by the stable argsort itself."""
    key = morton_keys(x, box)
    n = key.shape[0]
    if not jax.config.jax_enable_x64:
        return jnp.argsort(key, stable=True).astype(jnp.int32)
    words = (key.astype(jnp.uint64) << 32) | jnp.arange(n, dtype=jnp.uint64)
    return (jnp.sort(words) & jnp.uint64(0xFFFFFFFF)).astype(jnp.int32)


def inverse(perm):
    """The inverse permutation: inverse(perm)[perm[i]] = i."""
    n = perm.shape[0]
    return jnp.zeros_like(perm).at[perm].set(jnp.arange(n, dtype=perm.dtype), unique_indices=True)


def id_order(ids):
    """(N,) int32 permutation that sorts the particle identities ``ids`` (``State.id``):
    ``permute(tree, id_order(ids))`` holds the particles in the order of their ids."""
    return jnp.argsort(ids).astype(jnp.int32)


def permute(tree, perm):
    """``tree`` with every array leaf of one or more dimensions relabelled along its
    leading axis, new[i] = old[perm[i]]; scalar leaves (a time, a step count) are kept.
    Every such leaf must be per particle: a leading axis of another length than
    ``perm``'s raises ``ValueError``."""
    n = perm.shape[0]

    def take(a):
        if a.ndim == 0:
            return a
        if a.shape[0] != n:
            raise ValueError(f"ordering.permute: a leaf of shape {a.shape} is not per particle (N = {n})")
        return a.at[perm].get(mode="promise_in_bounds", unique_indices=True, wrap_negative_indices=False)

    return jax.tree.map(take, tree)
