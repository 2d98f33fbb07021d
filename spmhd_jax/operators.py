"""The one pair-loop pattern every physics term uses.

Neighbours come as dense rows ``idx`` (N, K), padded with N.  ``blocked_neighbour_loop``
visits the K neighbour *slots* in turn: at slot k every particle a meets its k-th
neighbour b = idx[a, k], and the body sees (N,)-vectors of a-side and b-side values
and the pair geometry ``Neighbour`` (minimum-image ``dx = x_a - x_b``, ``r``, ``r̂``).
Padding entries are replaced by the particle itself (r = 0, r̂ = 0, ∂W/∂r = 0, so
every gradient-type pair term vanishes there exactly and stays finite under
autodiff); ``valid`` marks the real pairs for the terms that do not vanish at r = 0
(kernel sums, maxima).  Physics modules express pair terms on these vectors; they
never re-implement gathering, masking or periodic wrapping.

It does so block by block: the slots of a block of particles, whose a-side values the
body receives cut to the block, so that a block's intermediates stay in cache.  Every pass
uses it (forces, density, the field's potentials, non-ideal MHD, the Tricco-Price α_B
gradient, the projection).

Why slots and not (N, K) arrays: XLA on CPU turns several gathers fused into one
(N, K) expression into slow scalar code, while the same gathers per slot are plain
1D gathers of contiguous vectors, several times faster (``docs/performance.md``).  Reverse mode works: the loop has a static trip count (a scan).

With ``∇_a W_ab(h) = r̂_ab F_ab(h)`` (``F = ∂W/∂r``), the two SPH estimates of a
divergence used throughout (Price 2012, review eqs 43–44) are

    difference:  (∇·A)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (A_a - A_b)·r̂_ab F_ab(h_a)
    symmetric:   (∇·A)_a = ρ_a Σ_b m_b [A_a F_ab(h_a)/(Ω_a ρ_a²) + A_b F_ab(h_b)/(Ω_b ρ_b²)]·r̂_ab
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from jax.sharding import PartitionSpec as P

from . import devices
from .box import Box


class Neighbour(NamedTuple):
    """The k-th neighbour of every particle; vectors are component-major (d, N)."""

    j: jnp.ndarray      # (N,) neighbour index (the particle itself for padding)
    valid: jnp.ndarray  # (N,) True for real pairs
    dx: jnp.ndarray     # (d, N) minimum-image x_a - x_b
    r: jnp.ndarray      # (N,)
    rhat: jnp.ndarray   # (d, N), zero where r = 0


def safe_sqrt(x):
    """sqrt(x) for x >= 0 with a finite (zero) derivative at x = 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


# one element per index from a 1D operand (``gather``)
_POINT = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))


def gather(arr, j):
    """``arr[..., j]``: the neighbours' values of a per-particle array.

    ``j`` must lie in [0, N): the pair loop's ``nb.j`` always does (padding is
    replaced by the particle itself), so the gather is told so (``promise_in_bounds``)
    and XLA adds no bounds mask and select per gathered value, nor wraps negative
    indices (XLA would repeat the wrap's compare, add and select in every gather's
    fusion).  It is ``lax.gather`` itself, the primitive NumPy-style indexing lowers to,
    because indexing checks the operand's sharding against the context mesh, which a
    pass inside ``shard_map`` (``devices``) reading whole arrays would fail.
    Scalars are (N,); vectors are passed component-major, (c, N), and gathered one
    component at a time: XLA on CPU gathers and vectorises 1D arrays several times
    faster than rows of an (N, c) array (``docs/performance.md``).
    """
    take = lambda a: jax.lax.gather(a, j[..., None], _POINT, (1,), mode="promise_in_bounds")
    return take(arr) if arr.ndim == 1 else jnp.stack([take(a) for a in arr])


def _pair(x_t_a, x_t, col, a_index, n, box: Box):
    """The ``Neighbour`` of one slot: ``col`` the slot's entries of the rows of the
    particles ``a_index`` (positions ``x_t_a``), padding replaced by the particle itself."""
    L = [float(v) for v in box.size]
    valid = col < n
    j = jnp.where(valid, col, a_index)
    comps = []
    for i in range(x_t.shape[0]):
        d = x_t_a[i] - gather(x_t[i], j)
        if box.periodic[i]:
            d = d - L[i] * jnp.round(d / L[i])
        comps.append(d)
    return _geometry(j, valid, jnp.stack(comps))


def _geometry(j, valid, dx):
    """The ``Neighbour`` of the separations ``dx`` (d, N): r and r̂ (0 where r = 0)."""
    r = safe_sqrt(sum(d * d for d in dx))
    inv_r = 1.0 / jnp.where(r > 0, r, 1.0)
    return Neighbour(j=j, valid=valid, dx=dx, r=r, rhat=jnp.stack([d * inv_r for d in dx]))


def _slot_loop(x_t_a, x_t, idx_t, a_index, n, box: Box, body, carry, length=None):
    """``carry = body(carry, nb)`` over the slots of the slot-major rows ``idx_t`` of the
    particles ``a_index``, skipping the slots that are padding in every one of them
    (``length``: the rows' prefixes to visit, or None for the whole rows)."""
    if length is None:
        used = jnp.any(idx_t < n, axis=1)     # (K,): the slots with at least one real pair
    else:
        used = jnp.arange(idx_t.shape[0]) < jnp.max(length)

    def visit(k, c):
        col = jax.lax.dynamic_index_in_dim(idx_t, k, axis=0, keepdims=False)
        if length is not None:
            col = jnp.where(k < length, col, n)
        return body(c, _pair(x_t_a, x_t, col, a_index, n, box))

    def slot(k, c):
        return jax.lax.cond(used[k], lambda c: visit(k, c), lambda c: c, c)

    return jax.lax.fori_loop(0, idx_t.shape[0], slot, carry)


# particles per block of ``blocked_neighbour_loop``
BLOCK = 6000


def blocked_neighbour_loop(x, idx, box: Box, body, carry, a_side, *, block=None, length=None):
    """``carry = body(carry, nb, a)`` for each of the K neighbour slots of ``idx``, over
    blocks of ``block`` particles: the slots of one block are all visited before the next
    block starts, so the block's accumulators and intermediates stay in cache (a slot loop
    over all N particles at once streams every (N,) intermediate through memory once per
    slot, so its cost per pair grows with N).  ``x`` is (N, d); inside the loop vectors are
    component-major (d, N).

    ``body(carry, nb, a)``: ``a`` is the pytree ``a_side`` of per-particle arrays (last
    axis N) cut to the block, the a-side values; the neighbours' values are gathered from
    the full arrays with ``nb.j`` (global indices).  ``carry``
    leaves have N as their last axis and are cut and reassembled the same way.  The last
    block is shifted back to end at N (it overlaps the one before; its particles are
    computed again, with the same inputs, and written last), so every block has the same
    shape.  One block when N ≤ ``block``
    (default ``BLOCK``; not a power of two, which makes the block's arrays alias in the
    cache sets).  The sums are the same for any block size to rounding: a particle's
    slots are visited in the same order with the same operations (XLA's code for another
    array length may round a last bit differently).

    ``length``: (N,) or None.  Given, only the first ``length[a]`` entries of row a are
    visited (the later ones are treated as padding), and a block's slots from its longest
    prefix on are skipped without looking at them: the rows cut to a prefix that holds
    every pair the body needs (``NeighbourSearch.support_prefix``).

    A slot that is padding in every row of a block (or past every prefix) is skipped
    (``lax.cond``): the capacity is chosen above the largest count
    (``NeighbourSearch.allocate``'s margin), so the last slots are padding until some row
    grows into them, and padding adds exact zeros, so skipping it
    changes no sum.  Under ``vmap`` with batched rows the cond becomes a select and every
    slot is visited, as without the test.
    """
    n = idx.shape[0]
    x_t = x.T
    D = devices.axis_size()
    if D == 1:
        return _blocks(x_t, x_t, idx, body, carry, a_side, length, jnp.asarray(0, idx.dtype), n, box, block)
    # each device visits the blocks of its own range of n_own particles (the last range
    # padded with rows of padding), gathering the b-side values from the whole arrays
    n_own = -(-n // D)
    pad = n_own * D - n
    ext = lambda tree: jax.tree.map(lambda v: jnp.concatenate([v, v[..., -pad:]], axis=-1) if pad else v, tree)
    spec = lambda tree: jax.tree.map(lambda v: P(*([None] * (v.ndim - 1)), devices.AXIS), tree)
    rows = jnp.concatenate([idx, jnp.full((pad, idx.shape[1]), n, idx.dtype)]) if pad else idx

    def own(x_t_own, rows, carry, a_side, length):
        offset = jax.lax.axis_index(devices.AXIS).astype(idx.dtype) * n_own
        return _blocks(x_t_own, x_t, rows, body, carry, a_side, length, offset, n, box, block)

    out = jax.shard_map(own, in_specs=(spec(x_t), P(devices.AXIS), spec(carry), spec(a_side),
                                       None if length is None else P(devices.AXIS)),
                        out_specs=spec(carry), check_vma=False)(
        ext(x_t), rows, ext(carry), ext(a_side), None if length is None else ext(length))
    return jax.tree.map(lambda v: v[..., :n], out) if pad else out


def _blocks(x_t_own, x_t, idx, body, carry, a_side, length, offset, n, box: Box, block):
    """The block loop of ``blocked_neighbour_loop`` over the rows ``idx`` of the
    particles ``offset + [0, len(idx))`` (positions ``x_t_own``, a-side values ``a_side``,
    accumulators ``carry``), b-side positions ``x_t`` of all ``n`` particles."""
    n_own = idx.shape[0]
    B = min(BLOCK if block is None else block, n_own)
    n_blocks = -(-n_own // B)
    cut = lambda tree, s: jax.tree.map(lambda v: jax.lax.dynamic_slice_in_dim(v, s, B, axis=-1), tree)

    def one(k, out):
        s = jnp.minimum(k * B, n_own - B)
        a_index = offset + s + jnp.arange(B, dtype=idx.dtype)
        a = cut(a_side, s)
        # (N, K) rows are cut and turned slot-major block by block: no transposed copy
        # of the whole list
        rows = jax.lax.dynamic_slice_in_dim(idx, s, B, axis=0).T
        c = _slot_loop(cut(x_t_own, s), x_t, rows, a_index, n, box,
                       lambda c, nb: body(c, nb, a), cut(carry, s), None if length is None else cut(length, s))
        return jax.tree.map(lambda o, v: jax.lax.dynamic_update_slice_in_dim(o, v, s, axis=-1), out, c)

    return jax.lax.fori_loop(0, n_blocks, one, carry)


# ----------------------------------------------------------------------------------
# pair sums over symmetric rows, with their reverse-mode derivative as a gather pass
# ----------------------------------------------------------------------------------

def _gather_tree(tree, j):
    return jax.tree.map(lambda v: gather(v, j), tree)


class _Rows(tuple):
    """The rows of a component-major (c, N) array (``_rows``)."""


jax.tree_util.register_pytree_node(_Rows, lambda r: (tuple(r), None), lambda _, rows: _Rows(rows))


def _rows(tree):
    """``tree`` with each (c, N) leaf as the tuple of its c rows."""
    return jax.tree.map(lambda v: _Rows(v[i] for i in range(v.shape[0])) if v.ndim == 2 else v, tree)


def _stacked(tree):
    """The inverse of ``_rows``."""
    return jax.tree.map(lambda v: jnp.stack(v) if isinstance(v, _Rows) else v, tree,
                        is_leaf=lambda v: isinstance(v, _Rows))


def _contract(g, s):
    """Σ over the leading (component) axes of g s: (N,)."""
    w = g * s
    if w.ndim == 1:
        return w
    w = w.reshape(-1, w.shape[-1])
    return sum(w[i] for i in range(w.shape[0]))


def _evaluate(pair, context, a, b, nb, params):
    """``pair``'s (sums, candidates) of one slot (``pair_sums``' two forms)."""
    return pair(a, b, nb, params) if context is None else pair(context[0](a, b, nb), params)


def _pass(pair, context, fields, params, x, idx, length, sums, maxima, box: Box, block, track):
    """The forward pass of ``pair_sums``; with ``track`` also the neighbour index of each
    maximum (-1 where the start value stayed the maximum)."""
    n = idx.shape[0]
    carry = dict(s=sums, m=maxima)
    if track:
        carry["arg"] = jax.tree.map(lambda v: jnp.full(v.shape, -1, idx.dtype), maxima)

    def body(c, nb, a):
        s, cand = _evaluate(pair, context, a, _gather_tree(fields, nb.j), nb, params)
        out = dict(s={k: c["s"][k] + s[k] for k in c["s"]},
                   m={k: jnp.where(nb.valid, jnp.maximum(c["m"][k], cand[k]), c["m"][k]) for k in c["m"]})
        if track:
            out["arg"] = {k: jnp.where(nb.valid & (cand[k] > c["m"][k]), nb.j, c["arg"][k]) for k in c["m"]}
        return out

    return blocked_neighbour_loop(x, idx, box, body, carry, fields, block=block, length=length)


def pair_sums_vjp(pair, fields, params, x, idx, box: Box, ct_sums, *, ct_maxima=None, arg=None, length=None,
                  block=None, context=None):
    """The cotangents (fields, params, x) of the pair sums of ``pair_sums`` for the
    cotangents ``ct_sums`` of its sums (and ``ct_maxima`` of its maxima, whose pairs
    ``arg`` holds), by one gather pass over the same rows (``pair_sums``' docstring); the
    cotangents of the start values are ``ct_sums`` themselves and ``ct_maxima`` where
    ``arg`` is -1."""
    n = idx.shape[0]
    ct_maxima = {} if ct_maxima is None else ct_maxima
    arg = {} if arg is None else arg
    index = jnp.arange(n, dtype=idx.dtype)
    floats = lambda t: jax.tree.map(lambda v: v if jnp.issubdtype(v.dtype, jnp.inexact) else None, t)
    theta = floats(params)
    a_side = dict(f=fields, g=ct_sums, gm=ct_maxima, arg=arg, i=index)
    carry = dict(f=_rows(jax.tree.map(jnp.zeros_like, fields)),
                 x=tuple(jnp.zeros(x.shape[:1], x.dtype) for _ in range(x.shape[1])),
                 th=jax.tree.map(lambda v: jnp.zeros(index.shape, v.dtype), theta))

    def body(c, nb, a):
        b, g_b = _gather_tree(fields, nb.j), _gather_tree(ct_sums, nb.j)
        gm_b, arg_b = _gather_tree(ct_maxima, nb.j), _gather_tree(arg, nb.j)
        th = jax.tree.map(lambda v: jnp.broadcast_to(v, a["i"].shape), theta)

        def weighted(f_rows, dx_rows, th):
            f_c, dx = _stacked(f_rows), jnp.stack(dx_rows)
            # <g_c, f(c, b)> + <g_b, f(b, c)>, the maxima's candidates where their pair holds the maximum;
            # θ through f(c, b) only (f(b, c) is b's own pair: its θ part is summed where b is the a side)
            p = eqx.combine(th, params)
            if context is None:
                s1, m1 = pair(f_c, b, _geometry(nb.j, nb.valid, dx), p)
                s2, m2 = pair(b, f_c, _geometry(a["i"], nb.valid, -dx), jax.lax.stop_gradient(p))
            else:   # the reversed pair from the same context values
                ctx = context[0](f_c, b, _geometry(nb.j, nb.valid, dx))
                s1, m1 = pair(ctx, p)
                s2, m2 = pair(context[1](ctx), jax.lax.stop_gradient(p))
            total = sum(_contract(a["g"][k], s1[k]) + _contract(g_b[k], s2[k]) for k in s1)
            for k in m1:
                total = total + jnp.where(a["arg"][k] == nb.j, a["gm"][k] * m1[k], 0.0)
                total = total + jnp.where(arg_b[k] == a["i"], gm_b[k] * m2[k], 0.0)
            return jnp.sum(jnp.where(nb.valid, total, 0.0))

        # rows (N,) in and out: XLA's CPU loops over (c, N) cotangents are several times slower
        d_f, d_x, d_th = jax.grad(weighted, argnums=(0, 1, 2))(_rows(a["f"]), tuple(nb.dx), th)
        add = lambda u, v: jax.tree.map(jnp.add, u, v)
        return dict(f=add(c["f"], d_f), x=add(c["x"], d_x), th=add(c["th"], d_th))

    out = blocked_neighbour_loop(x, idx, box, body, carry, a_side, block=block, length=length)
    return _stacked(out["f"]), jax.tree.map(jnp.sum, out["th"]), jnp.stack(out["x"], axis=1)


def pair_sums(pair, fields, params, x, idx, box: Box, sums, maxima=None, *, length=None, block=None,
              adjoint="autodiff", context=None):
    """Sums and maxima of a pair function over the rows ``idx``:

        S_a = S⁰_a + Σ_{b in row a} s(a, b),      M_a = max(M⁰_a, max_{b in row a} m(a, b))

    (a dict of each; the maxima over the real pairs), with ``s, m = pair(f_a, f_b, nb,
    params)``: ``f_a`` the per-particle ``fields`` (a pytree, last axis N) cut to a block,
    ``f_b`` the same fields gathered at the neighbours, ``nb`` the pair geometry
    (``Neighbour``), ``params`` a pytree of scalars.  ``pair`` must be a function of those
    alone (no per-particle arrays closed over, and not of ``nb.j``), so that the same
    function evaluated on swapped sides, ``pair(f_b, f_a, nb(-dx), params)``, is the pair
    (b, a).  One ``blocked_neighbour_loop`` (``length``, ``block``: its own).

    ``adjoint``: how reverse mode differentiates the pass.  'autodiff': JAX's own (the
    transpose of every gather is a scatter-add, and the slot loop stores per-slot
    residuals); forward and reverse mode.  'gather': a custom VJP (reverse mode only,
    one device: on several, ``devices.axis_size() > 1``, it raises ValueError).
    The rows are symmetric: b is in the row of a exactly when a is in the row of b
    (the search criterion is symmetric in a and b, ``neighbours``; the support prefixes
    of ``length`` are the near entries of (3) there, also symmetric, or the whole rows;
    a truncated row is a neighbour overflow, which fails the step).  So with the
    cotangents Ḡ of the outputs, the cotangent of particle c's fields is a sum over its
    own row,

        f̄_c = Σ_{b in row c} [ (∂s(c, b)/∂f_c)ᵀ Ḡ_c + (∂s(b, c)/∂f_c)ᵀ Ḡ_b ],

    x̄_c likewise with ∂/∂(x_c - x_b) (the minimum image is antisymmetric to the bit),
    θ̄ = Σ_c Σ_b (∂s(c, b)/∂θ)ᵀ Ḡ_c, s(b, c) recomputed from the fields of b and c: one
    gather pass (``pair_sums_vjp``), no scatter, nothing stored per slot.  A maximum's
    cotangent goes to the candidate of the first pair in slot order that reached it
    (JAX's own ``max`` splits a tie evenly; the two agree wherever the maximum is
    unique), or to M⁰ where no pair exceeded it.

    ``context``: None, or (build, swap) for a pair function in two stages,
    ``s, m = pair(build(f_a, f_b, nb), params)``, where ``swap(build(f_a, f_b, nb))`` is
    ``build(f_b, f_a, nb(-dx))`` computed from the first's values (the sides exchanged,
    r̂ and the differences negated): the gather pass then evaluates the reversed pair
    from the shared values, and differentiates them once.
    """
    maxima = {} if maxima is None else maxima
    if adjoint != "gather" and adjoint != "autodiff":
        raise ValueError(f"pair_sums: adjoint={adjoint!r}; choose 'autodiff' or 'gather'")
    if adjoint == "gather" and devices.axis_size() > 1:
        raise ValueError(f"pair_sums: adjoint='gather' runs on one device, not {devices.axis_size()}; "
                         "differentiate on one device")
    if adjoint == "autodiff":
        out = _pass(pair, context, fields, params, x, idx, length, sums, maxima, box, block, False)
        return {**out["s"], **out["m"]}
    return _gathered(pair, context, box, block, fields, params, x, idx, length, sums, maxima)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def _gathered(pair, context, box, block, fields, params, x, idx, length, sums, maxima):
    out = _pass(pair, context, fields, params, x, idx, length, sums, maxima, box, block, False)
    return {**out["s"], **out["m"]}


def _gathered_fwd(pair, context, box, block, fields, params, x, idx, length, sums, maxima):
    out = _pass(pair, context, fields, params, x, idx, length, sums, maxima, box, block, True)
    return {**out["s"], **out["m"]}, (fields, params, x, idx, length, out["arg"])


def _gathered_bwd(pair, context, box, block, res, ct):
    fields, params, x, idx, length, arg = res
    ct_s = {k: v for k, v in ct.items() if k not in arg}
    ct_m = {k: ct[k] for k in arg}
    d_f, d_p, d_x = pair_sums_vjp(pair, fields, params, x, idx, box, ct_s, ct_maxima=ct_m, arg=arg, length=length,
                                  block=block, context=context)
    d_start = {k: jnp.where(arg[k] < 0, ct_m[k], 0.0) for k in arg}
    return d_f, d_p, d_x, None, None, ct_s, d_start


_gathered.defvjp(_gathered_fwd, _gathered_bwd)


def dot(a, b):
    """Dot product of component-major vectors (c, N) → (N,) (an explicit sum of
    products: a reduce over the short axis is slower in XLA's CPU loops)."""
    return sum(a[i] * b[i] for i in range(a.shape[0]))


def cross(a, b):
    """Cross product of component-major 3-vectors (3, N)."""
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def pad3(v):
    """Component-major (d, N) → (3, N) with zeros."""
    if v.shape[0] == 3:
        return v
    return jnp.concatenate([v, jnp.zeros((3 - v.shape[0],) + v.shape[1:], v.dtype)])


# SPH estimates of first derivatives (module docstring), with w_a = m_b F_ab(h_a) and
# c_a = F_ab(h_a)/(Ω_a ρ_a²), c_b = F_ab(h_b)/(Ω_b ρ_b²).  The pair helpers give one
# slot's contribution inside a fused loop (the caller applies the prefactor after the
# loop: -1/(Ω_a ρ_a) for the difference forms, ρ_a for the symmetric ones); the one-pass
# functions below run a loop of their own and apply it.

def difference_divergence_pair(A_ab, rhat, w_a):
    """Σ_b term of the difference ∇·A: (A_a - A_b)·r̂_ab m_b F_ab(h_a) (A_ab (≥ d, N))."""
    return w_a * dot(A_ab[:rhat.shape[0]], rhat)


def difference_curl_pair(A_ab, rhat, w_a):
    """Σ_b term of the difference ∇×A: m_b F_ab(h_a) (A_a - A_b) × r̂_ab, (3, N); the
    estimate is (∇×A)_a = +(1/(Ω_a ρ_a)) Σ_b of it."""
    return w_a * cross(A_ab, pad3(rhat))


def symmetric_gradient_pair(q_a, q_b, rhat, m_b):
    """Σ_b term of the symmetric ∇φ: m_b (φ_a c_a + φ_b c_b) r̂_ab, given q_a = φ_a c_a
    and q_b = φ_b c_b."""
    return (m_b * (q_a + q_b)) * rhat


def symmetric_curl_pair(Q_a, Q_b, rhat, m_b):
    """Σ_b term of the symmetric ∇×E: m_b r̂_ab × (E_a c_a + E_b c_b), given Q_a = E_a c_a
    and Q_b = E_b c_b, (3, N)."""
    return m_b * cross(pad3(rhat), Q_a + Q_b)


def _one_pass(pair, fields, x, nl_idx, zeros, config, length):
    """The sum of ``pair(a, b, nb) -> (c, N) or (N,)`` over the rows: one ``pair_sums``
    pass (its gather adjoint where ``config.adjoint`` is 'gather')."""
    out = pair_sums(lambda a, b, nb, params: (dict(s=pair(a, b, nb)), {}), fields, None, x, nl_idx, config.box,
                    dict(s=zeros), length=length, adjoint=config.adjoint)
    return out["s"]


def difference_divergence(A_t, m, x, nl_idx, h, omega, rho, config, length=None):
    """(∇·A)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (A_a - A_b)·r̂_ab F_ab(h_a) of a component-major
    (d, N) field, (N,): one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn

    def pair(a, b, nb):
        return b["m"] * dot(a["A"] - b["A"], nb.rhat) * kernel.dw_dr(nb.r, a["h"], d)

    c = _one_pass(pair, dict(h=h, A=A_t, m=m), x, nl_idx, jnp.zeros_like(m), config, length)
    return -c / (omega * rho)


def difference_curl(V_t, m, x, nl_idx, h, omega, rho, config, length=None):
    """(∇×V)_a = (1/(Ω_a ρ_a)) Σ_b m_b (V_a - V_b) × r̂_ab F_ab(h_a) of a component-major
    (3, N) field, (3, N): one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn

    def pair(a, b, nb):
        return difference_curl_pair(a["V"] - b["V"], nb.rhat, b["m"] * kernel.dw_dr(nb.r, a["h"], d))

    C = _one_pass(pair, dict(h=h, V=V_t, m=m), x, nl_idx, jnp.zeros((3,) + m.shape, m.dtype), config, length)
    return C / (omega * rho)


def symmetric_gradient(phi, m, x, nl_idx, h, omega, rho, config, length=None):
    """(∇φ)_a = ρ_a Σ_b m_b [φ_a F_ab(h_a)/(Ω_a ρ_a²) + φ_b F_ab(h_b)/(Ω_b ρ_b²)] r̂_ab,
    component-major (d, N): one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn
    q = phi / (omega * rho * rho)

    def pair(a, b, nb):
        return (b["m"] * (a["q"] * kernel.dw_dr(nb.r, a["h"], d) + b["q"] * kernel.dw_dr(nb.r, b["h"], d))) * nb.rhat

    return rho * _one_pass(pair, dict(h=h, q=q, m=m), x, nl_idx, jnp.zeros((d,) + m.shape, m.dtype), config, length)


def symmetric_curl(E_t, m, x, nl_idx, h, omega, rho, config, length=None):
    """(∇×E)_a = ρ_a Σ_b m_b r̂_ab × [E_a F_ab(h_a)/(Ω_a ρ_a²) + E_b F_ab(h_b)/(Ω_b ρ_b²)]
    of a component-major (3, N) field, (3, N): one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn

    def pair(a, b, nb):
        ca = kernel.dw_dr(nb.r, a["h"], d) / (a["om"] * a["rho"] * a["rho"])
        cb = kernel.dw_dr(nb.r, b["h"], d) / (b["om"] * b["rho"] * b["rho"])
        return symmetric_curl_pair(a["E"] * ca, b["E"] * cb, nb.rhat, b["m"])

    return rho * _one_pass(pair, dict(h=h, om=omega, rho=rho, E=E_t, m=m), x, nl_idx,
                           jnp.zeros((3,) + m.shape, m.dtype), config, length)


def difference_vector_gradient(V_t, m, x, nl_idx, h, omega, rho, config, length=None):
    """(∂_j V^i)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (V^i_a - V^i_b) r̂^j_ab F_ab(h_a) of a
    component-major (3, N) field, as (3 d, N), row i d + j: one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn

    def pair(a, b, nb):
        w = b["m"] * kernel.dw_dr(nb.r, a["h"], d)
        V_ab = a["V"] - b["V"]
        return jnp.stack([V_ab[i] * nb.rhat[j] * w for i in range(3) for j in range(d)])

    G = _one_pass(pair, dict(h=h, V=V_t, m=m), x, nl_idx, jnp.zeros((3 * d,) + m.shape, m.dtype), config, length)
    return -G / (omega * rho)


def slot_pairs(x, idx, box: Box) -> Neighbour:
    """The ``Neighbour`` of every slot of the rows ``idx`` (N, K) at once, slot-major:
    ``j``, ``valid`` and ``r`` (K, N), ``dx`` and ``rhat`` (d, K, N); padding is replaced by
    the particle itself, as in ``blocked_neighbour_loop``.  For passes that store per-pair
    quantities (``projection.PairWeights``) instead of summing them."""
    n = idx.shape[0]
    x_t = x.T
    return _pair(x_t, x_t, idx.T, jnp.arange(n, dtype=idx.dtype), n, box)
