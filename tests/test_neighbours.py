"""Neighbour search: every backend against a numpy brute-force reference.

The reference takes every pair, the minimum image along periodic axes and the plain
difference along open axes, exactly as ``Box.minimum_image`` does.
"""
import numpy as np
import pytest

import jax
import jax.numpy as jnp

import spmhd_jax  # noqa: F401  (enables x64)
from spmhd_jax.box import Box
from spmhd_jax.config import CONFIG_OPTIONS
from spmhd_jax.neighbours import BACKENDS as REGISTRY
from spmhd_jax.neighbours import NeighbourList, NeighbourSearch, cell_list, kdtree, native, rows

R_KERNEL = 2.0
SKIN = 0.15
BACKENDS = ["native", "jaxmd", "cells"]


# ----------------------------------------------------------------------------------
# reference and helpers
# ----------------------------------------------------------------------------------

def brute_force(x, h, box, factor):
    """(N, N) bool: b ≠ a with minimum-image |r_ab| < factor · max(h_a, h_b)."""
    x = np.asarray(x, np.float64)
    h = np.asarray(h, np.float64)
    dx = x[None, :, :] - x[:, None, :]
    L = np.asarray(box.size)
    per = np.asarray(box.periodic)
    dx = np.where(per, dx - L * np.round(dx / L), dx)
    d2 = np.sum(dx * dx, axis=-1)
    rm = factor * np.maximum(h[:, None], h[None, :])
    m = d2 < rm * rm
    np.fill_diagonal(m, False)
    return m


def as_matrix(nl):
    """(N, N) bool from the padded rows; checks padding, self-exclusion, no duplicates."""
    idx = np.asarray(nl.idx)
    n, K = idx.shape
    assert idx.dtype == np.int32 and np.asarray(nl.count).dtype == np.int32
    assert np.all((idx >= 0) & (idx <= n)), "indices outside [0, N]"
    valid = idx < n
    rows = np.repeat(np.arange(n), K)[valid.ravel()]
    cols = idx.ravel()[valid.ravel()]
    assert not np.any(rows == cols), "self listed as a neighbour"
    m = np.zeros((n, n), bool)
    m[rows, cols] = True
    assert m.sum() == valid.sum(), "duplicate entries in a row"
    return m


def box_of(ndim, kind):
    per = {"periodic": [True] * ndim, "open": [False] * ndim,
           "mixed": [k % 2 == 0 for k in range(ndim)]}[kind]
    if kind == "mixed" and ndim == 1:
        per = [True]
    return Box((0.0,) * ndim, (1.0,) * ndim, tuple(per))


# background number density, clump radius per dimension (100:1 contrast)
_CONTRAST = {1: (100, 0.025), 2: (400, 0.05), 3: (700, 0.09)}


def contrast_scene(ndim, box, seed=0, contrast=100.0):
    """Sparse random background + a dense clump (``contrast`` × the number density),
    equal masses, h = 1.2 (m/ρ)^(1/d) by region.  Along open axes a few particles
    are put outside [lo, hi] (nothing may be clipped)."""
    rng = np.random.default_rng(seed)
    nb, rc = _CONTRAST[ndim]
    xb = rng.uniform(0.0, 1.0, (nb, ndim))
    centre = np.full(ndim, 0.5)
    xb = xb[np.linalg.norm(xb - centre, axis=1) > rc]
    unit_ball = {1: 2.0, 2: np.pi, 3: 4.0 * np.pi / 3.0}[ndim]
    nc = int(round(contrast * nb * unit_ball * rc**ndim))
    u = rng.normal(size=(nc, ndim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    xc = centre + u * rc * rng.uniform(0, 1, (nc, 1)) ** (1.0 / ndim)
    hb = 1.2 * nb ** (-1.0 / ndim)
    hc = 1.2 * (contrast * nb) ** (-1.0 / ndim)
    x = np.concatenate([xb, xc])
    h = np.concatenate([np.full(len(xb), hb), np.full(nc, hc)])
    h = h * rng.uniform(0.95, 1.05, h.shape)
    for k in range(ndim):
        if not box.periodic[k]:
            x[:5, k] = np.array([-0.35, -0.1, 1.05, 1.3, 1.6])
    perm = rng.permutation(len(x))
    return x[perm], h[perm]


def lattice_3d(n, jitter=0.0, seed=0):
    dx = 1.0 / n
    g = (np.arange(n) + 0.5) * dx
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x + np.random.default_rng(seed).normal(0, jitter * dx, x.shape)
    return x, np.full(len(x), 1.2 * dx)


def allowed_move(search, h0, h):
    """The largest d_max allowed by R(1+s)h0_a − R h_a ≥ 2 d_max."""
    R, s = search.kernel_radius, search.skin
    return float(np.min(R * (1 + s) * h0 - R * h)) / 2.0


def move(x, box, dist, rng):
    """Each particle by a random vector of length ≤ dist (some exactly dist)."""
    u = rng.normal(size=x.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    lengths = dist * rng.uniform(0.0, 1.0, (len(x), 1))
    lengths[::3] = dist
    return np.asarray(box.wrap(jnp.asarray(x + u * lengths)))


_jit_needs = jax.jit(lambda search, x, h, nl: search.needs_rebuild(x, h, nl), static_argnums=0)
_jit_update = jax.jit(lambda search, x, h, nl: search.update(x, h, nl), static_argnums=0)


# ----------------------------------------------------------------------------------
# exact pair sets, skin validity, rebuild trigger
# ----------------------------------------------------------------------------------

# jax-md compiles for ~10 s per configuration: two of its nine run in the fast
# suite (periodic and 3D coverage come from the lattice, overflow and cutoff tests
# below); the other seven are marked slow.
_JAXMD_FAST = {(1, "open"), (2, "mixed")}
_CASES = [
    pytest.param(backend, ndim, kind,
                 marks=[pytest.mark.slow] if backend == "jaxmd" and (ndim, kind) not in _JAXMD_FAST else [])
    for backend in BACKENDS for ndim in (1, 2, 3) for kind in ("periodic", "open", "mixed")
]


@pytest.mark.parametrize("backend,ndim,kind", _CASES)
def test_pairs_skin_and_rebuild(backend, ndim, kind):
    box = box_of(ndim, kind)
    search = NeighbourSearch(box, R_KERNEL, SKIN, backend)
    x, h = contrast_scene(ndim, box, seed=ndim)
    ref = brute_force(x, h, box, search.search_factor)
    # the scene really has a contrast: dense particles have much smaller h
    assert h.max() / h.min() > 0.9 * 100 ** (1 / ndim)

    nl = search.allocate(x, h)
    assert isinstance(nl, NeighbourList)
    np.testing.assert_array_equal(as_matrix(nl), ref)
    np.testing.assert_array_equal(np.asarray(nl.count), ref.sum(1))
    assert not bool(nl.overflow)

    # moved beyond the skin: update (inside jit) rebuilds, giving the exact set again
    rng = np.random.default_rng(10 + ndim)
    x1 = move(x, box, 0.5 * float(h.min()), rng)
    assert bool(_jit_needs(search, jnp.asarray(x1), jnp.asarray(h), nl))
    nl1 = _jit_update(search, jnp.asarray(x1), jnp.asarray(h), nl)
    np.testing.assert_array_equal(as_matrix(nl1), brute_force(x1, h, box, search.search_factor))
    np.testing.assert_array_equal(np.asarray(nl1.x_build), x1)
    assert nl1.capacity == nl.capacity

    # moves (and h growth) inside the skin: no rebuild, every interacting pair present
    # (max h kept: the jaxmd backend must rebuild when max h passes its global cutoff)
    h2 = np.minimum(h * (1.0 + 0.3 * SKIN * rng.uniform(0, 1, h.shape)), h.max())
    d_ok = allowed_move(search, h, h2)
    assert d_ok > 0
    x2 = move(x, box, 0.999 * d_ok, rng)
    assert not bool(_jit_needs(search, jnp.asarray(x2), jnp.asarray(h2), nl))
    inter = brute_force(x2, h2, box, R_KERNEL)
    listed = as_matrix(nl)
    assert not np.any(inter & ~listed), "an interacting pair is missing inside the skin"
    # the check is not vacuous: some interacting pairs were outside R max(h) at build
    assert np.any(inter & ~brute_force(x, h, box, R_KERNEL))
    nl2 = _jit_update(search, jnp.asarray(x2), jnp.asarray(h2), nl)
    np.testing.assert_array_equal(np.asarray(nl2.x_build), np.asarray(nl.x_build))

    # one particle moved slightly more than allowed: rebuild; update rebuilds
    x3 = x2.copy()
    x3[0] = np.asarray(box.wrap(jnp.asarray(x[0] + 1.001 * d_ok * np.eye(ndim)[0])))
    x3[1:] = x[1:]
    assert bool(_jit_needs(search, jnp.asarray(x3), jnp.asarray(h2), nl))
    x4 = move(x, box, 3.0 * d_ok, rng)
    assert bool(_jit_needs(search, jnp.asarray(x4), jnp.asarray(h2), nl))


def test_lattice_3d_periodic_every_backend_same_set():
    box = Box((0.0,) * 3, (1.0,) * 3, (True,) * 3)
    x, h = lattice_3d(10, jitter=0.02)
    sets = []
    for backend in BACKENDS:
        search = NeighbourSearch(box, R_KERNEL, SKIN, backend)
        nl = search.allocate(x, h)
        sets.append(as_matrix(nl))
    ref = brute_force(x, h, box, (1 + SKIN) * R_KERNEL)
    for got in sets:
        np.testing.assert_array_equal(got, ref)
    assert 60 < ref.sum(1).mean() < 110   # ~ 4π/3 (2.76)^3 = 88


def test_needs_rebuild_is_exactly_the_skin_condition():
    box = box_of(2, "mixed")
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    x, h = contrast_scene(2, box, seed=5)
    nl = search.allocate(x, h)
    d_ok = allowed_move(search, h, h)
    for f, expect in [(1 - 1e-9, False), (1 + 1e-6, True)]:
        x1 = x.copy()
        k = int(np.argmax(h))  # moving any particle counts, not just the smallest-h one
        x1[k, 1] += f * d_ok
        assert bool(_jit_needs(search, jnp.asarray(x1), jnp.asarray(h), nl)) is expect
    # h growth alone: fine up to (1+s) h0, rebuild beyond
    a = int(np.argmin(h))
    for f, expect in [(1 + SKIN * (1 - 1e-9), False), (1 + SKIN * (1 + 1e-9), True)]:
        h1 = h.copy()
        h1[a] *= f
        assert bool(_jit_needs(search, jnp.asarray(x), jnp.asarray(h1), nl)) is expect
    # non-finite positions ask for a rebuild; the build then flags failure
    xn = x.copy()
    xn[3, 0] = np.nan
    assert bool(_jit_needs(search, jnp.asarray(xn), jnp.asarray(h), nl))
    assert bool(_jit_update(search, jnp.asarray(xn), jnp.asarray(h), nl).overflow)


def test_jaxmd_rebuild_when_h_exceeds_global_cutoff_or_half_box():
    box = box_of(2, "periodic")
    x, h = contrast_scene(2, box, seed=6)
    native = NeighbourSearch(box, R_KERNEL, SKIN, "native")
    jm = NeighbourSearch(box, R_KERNEL, SKIN, "jaxmd")
    nl_n, nl_j = native.allocate(x, h), jm.allocate(x, h)
    h1 = h.copy()
    h1[np.argmax(h)] *= 1.01        # within the skin, above the allocated cutoff
    assert not bool(_jit_needs(native, jnp.asarray(x), jnp.asarray(h1), nl_n))
    assert bool(_jit_needs(jm, jnp.asarray(x), jnp.asarray(h1), nl_j))
    assert not bool(_jit_needs(jm, jnp.asarray(x), jnp.asarray(h), nl_j))
    # building there cannot be complete with the allocated cutoff: flagged
    assert bool(_jit_update(jm, jnp.asarray(x), jnp.asarray(h1), nl_j).overflow)
    # h grown to the periodic half-box limit: flagged too; allocate explains
    h_big = np.full_like(h, 0.5 / jm.search_factor)
    assert bool(_jit_update(jm, jnp.asarray(x), jnp.asarray(h_big), nl_j).overflow)
    with pytest.raises(ValueError, match="half the periodic box"):
        jm.allocate(x, h_big)
    # reallocation outside jit gives the complete list
    nl2 = jm.allocate(x, h1)
    assert not bool(nl2.overflow)
    np.testing.assert_array_equal(as_matrix(nl2), brute_force(x, h1, box, jm.search_factor))


# ----------------------------------------------------------------------------------
# overflow, failure, jit/vmap, errors
# ----------------------------------------------------------------------------------

@pytest.mark.parametrize("backend", BACKENDS)
def test_overflow_detected_in_jit_and_fixed_by_reallocation(backend):
    box = box_of(3, "mixed")
    search = NeighbourSearch(box, R_KERNEL, SKIN, backend)
    x, h = contrast_scene(3, box, seed=7)
    ref = brute_force(x, h, box, search.search_factor)
    small = search.allocate(x, h, capacity=4)
    assert small.capacity == 4
    assert bool(small.overflow)

    @jax.jit
    def step(x, h, nl):
        nl = search.build(x, h, nl)
        return nl, nl.overflow

    nl, ovf = step(jnp.asarray(x), jnp.asarray(h), small)
    assert bool(ovf)
    np.testing.assert_array_equal(np.asarray(nl.count), ref.sum(1))   # true counts
    # the truncated rows hold true neighbours only, min(count, K) of them
    got = as_matrix(nl)
    assert not np.any(got & ~ref)
    np.testing.assert_array_equal(got.sum(1), np.minimum(ref.sum(1), 4))

    big = search.allocate(np.asarray(nl.x_build), np.asarray(nl.h_build))
    assert not bool(big.overflow)
    assert big.capacity == int(np.ceil(1.3 * ref.sum(1).max()))
    np.testing.assert_array_equal(as_matrix(big), ref)
    if backend != "jaxmd":   # (jax-md: one compile fewer; its build is tested elsewhere)
        nl_b, ovf_b = step(jnp.asarray(x), jnp.asarray(h), big)
        assert not bool(ovf_b)
        np.testing.assert_array_equal(as_matrix(nl_b), ref)


def test_h_growth_past_half_box_flags_failure_in_jit():
    box = box_of(2, "periodic")
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    rng = np.random.default_rng(8)
    x = rng.uniform(0, 1, (400, 2))
    h = np.full(400, 0.06)
    nl = search.allocate(x, h)
    assert not bool(nl.overflow)
    h_big = np.full(400, 0.5 / search.search_factor)   # (1+s)R h = L/2 exactly
    assert bool(_jit_needs(search, jnp.asarray(x), jnp.asarray(h_big), nl))
    out = _jit_update(search, jnp.asarray(x), jnp.asarray(h_big), nl)
    assert bool(out.overflow)
    assert not bool(_jit_update(search, jnp.asarray(x), jnp.asarray(h * 1.1), nl).overflow)
    with pytest.raises(ValueError, match="half the periodic box"):
        search.allocate(x, h_big)


def test_too_small_periodic_box_raises():
    box = Box((0.0, 0.0), (1.0, 0.2), (True, True))
    x = np.random.default_rng(0).uniform(0, 1, (100, 2)) * np.array([1.0, 0.2])
    with pytest.raises(ValueError, match=r"half the periodic box.*axis 1"):
        NeighbourSearch(box, R_KERNEL, SKIN).allocate(x, np.full(100, 0.05))
    # open axis: no such limit
    box_open = Box((0.0, 0.0), (1.0, 0.2), (True, False))
    nl = NeighbourSearch(box_open, R_KERNEL, SKIN).allocate(x, np.full(100, 0.05))
    np.testing.assert_array_equal(as_matrix(nl), brute_force(x, np.full(100, 0.05), box_open, 2.3))


def test_jaxmd_thin_periodic_slab_raises_recommending_native():
    box = Box((0.0, 0.0, 0.0), (1.0, 1.0, 0.3), (True, True, True))
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, (800, 3)) * np.array([1.0, 1.0, 0.3])
    h = np.full(800, 0.05)   # search radius 0.115: below L/2 = 0.15, not below L/3 = 0.1
    with pytest.raises(ValueError, match="backend='native'"):
        NeighbourSearch(box, R_KERNEL, SKIN, "jaxmd").allocate(x, h)
    nl = NeighbourSearch(box, R_KERNEL, SKIN, "native").allocate(x, h)
    np.testing.assert_array_equal(as_matrix(nl), brute_force(x, h, box, 2.3))


def test_bad_backend_and_inputs_raise():
    box = box_of(2, "periodic")
    with pytest.raises(ValueError, match=r"backend='kdtree'.*'native'.*'jaxmd'"):
        NeighbourSearch(box, R_KERNEL, SKIN, "kdtree")
    s = NeighbourSearch(box, R_KERNEL, SKIN)
    with pytest.raises(ValueError, match=r"x has shape"):
        s.allocate(np.zeros((10, 3)), np.full(10, 0.1))
    with pytest.raises(ValueError, match=r"h has shape"):
        s.allocate(np.zeros((10, 2)), np.full(9, 0.1))
    with pytest.raises(ValueError, match=r"h must be finite and > 0"):
        s.allocate(np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(ValueError, match="kernel_radius"):
        NeighbourSearch(box, -1.0)
    assert hash(s) == hash(NeighbourSearch(box, R_KERNEL, SKIN))


def test_backend_registry_holds_the_config_choices():
    """Config.neighbour_backend's choices are the registry's names, each a Backend."""
    assert tuple(REGISTRY) == tuple(CONFIG_OPTIONS["neighbour_backend"].allowed) == tuple(BACKENDS)
    for backend in REGISTRY.values():
        assert all(callable(getattr(backend, m, None)) for m in ("allocate", "rows", "covers"))


def test_native_build_under_vmap_and_jit():
    box = box_of(2, "mixed")
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    x, h = contrast_scene(2, box, seed=9)
    nl = search.allocate(x, h)
    rng = np.random.default_rng(2)
    xs = np.stack([move(x, box, 0.01, rng) for _ in range(3)])
    batched = jax.jit(jax.vmap(search.build, in_axes=(0, None, None)))(
        jnp.asarray(xs), jnp.asarray(h), nl)
    for i in range(3):
        nli = jax.tree_util.tree_map(lambda a: a[i], batched)
        np.testing.assert_array_equal(as_matrix(nli), brute_force(xs[i], h, box, search.search_factor))


def test_update_in_scan_matches_fresh_lists():
    """A jitted scan moving particles, updating the list each step: every step's
    list covers the interacting pairs."""
    box = box_of(3, "periodic")
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    x, h = lattice_3d(10, jitter=0.1)
    nl = search.allocate(x, h)
    v = np.random.default_rng(3).normal(0, 1, x.shape) * 0.001

    @jax.jit
    def run(x, nl):
        def body(carry, _):
            x, nl, n_build = carry
            x = box.wrap(x + v)
            rebuild = search.needs_rebuild(x, jnp.asarray(h), nl)
            nl = search.update(x, jnp.asarray(h), nl)
            return (x, nl, n_build + rebuild.astype(jnp.int32)), (x, nl.idx)
        (x, nl, nb), (xs, idxs) = jax.lax.scan(body, (x, nl, jnp.int32(0)), None, length=12)
        return xs, idxs, nb

    xs, idxs, nb = run(jnp.asarray(x), nl)
    assert 1 <= int(nb) < 12
    for t in range(12):
        inter = brute_force(np.asarray(xs[t]), h, box, R_KERNEL)
        listed = as_matrix(NeighbourList(idxs[t], nl.count, nl.x_build, nl.h_build, nl.near_count))
        assert not np.any(inter & ~listed)


def test_gradient_flows_through_pair_terms_not_the_search():
    """jax.grad of a pair sum that calls update inside: the search is integer data
    (stop-gradient), so the gradient equals that with the list held fixed."""
    box = box_of(2, "periodic")
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    x, h = contrast_scene(2, box, seed=11)
    nl = search.allocate(x, h)
    xm = move(x, box, 0.5 * float(h.min()), np.random.default_rng(4))  # forces a rebuild

    def energy(x, nl):
        xb = jnp.take(x, nl.idx, axis=0, mode="fill", fill_value=0.0)
        dx = box.minimum_image(xb - x[:, None, :])
        r2 = jnp.sum(dx * dx, axis=-1)
        q2 = r2 / (R_KERNEL * jnp.asarray(h)[:, None]) ** 2
        return jnp.sum(jnp.where(nl.mask & (q2 < 1), (1 - q2) ** 3, 0.0))

    def with_update(x):
        return energy(x, search.update(x, jnp.asarray(h), nl))

    g = jax.jit(jax.grad(with_update))(jnp.asarray(xm))
    fixed = search.allocate(xm, h)
    g_ref = jax.grad(energy)(jnp.asarray(xm), fixed)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.max(jnp.abs(g))) > 0
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-10, atol=1e-12)


def test_row_assembly_fallback_matches_counting_sort():
    """The numpy radix-sort grouping (the fallback if scipy's coo_tocsr is unavailable)
    groups exactly as group_rows does (a stable sort by row), on the keys 2 row + far of
    the padded rows with N > 2^16 (two radix passes); pad_rows gives the true counts and
    near counts and keeps the first K entries of each row in input order, the near ones
    first, also with truncation."""
    rng = np.random.default_rng(0)
    n = 70_000
    pi = rng.integers(0, n, 200_000).astype(np.int32)
    pj = rng.integers(0, n, 200_000).astype(np.int32)
    far = rng.random(200_000) < 0.4
    r, c, f = np.concatenate([pi, pj]), np.concatenate([pj, pi]), np.concatenate([far, far])
    key = 2 * r.astype(np.int64) + f
    a_ptr, a_cols = rows.group_rows(key, c, 2 * n)
    b_ptr, b_cols = rows.group_rows_by_radix(key, c, 2 * n)
    np.testing.assert_array_equal(a_ptr, b_ptr)
    np.testing.assert_array_equal(a_cols, b_cols)
    grouped = c[np.argsort(key, kind="stable")]
    np.testing.assert_array_equal(a_cols, grouped)
    count = np.bincount(r, minlength=n)
    np.testing.assert_array_equal(a_ptr[::2], np.concatenate([[0], np.cumsum(count)]))
    rank = np.arange(len(r)) - np.repeat(a_ptr[:-1:2], count)
    row = np.repeat(np.arange(n), count)
    for K in (40, 3):
        idx, cnt, near = rows.pad_rows(pi, pj, far, n, K)
        np.testing.assert_array_equal(cnt, count)
        np.testing.assert_array_equal(near, np.bincount(r[~f], minlength=n))
        ref = np.full((n, K), n, np.int32)
        ok = rank < K
        ref[row[ok], rank[ok]] = grouped[ok]
        np.testing.assert_array_equal(idx, ref)


@pytest.mark.parametrize("kind", ["periodic", "open", "mixed"])
def test_parallel_row_fill_gives_the_one_tree_rows(kind):
    """``kdtree.rows`` (each slab fills its own particles' rows): every row holds
    the entries of the one-tree rows (as a set: the order is the slabs'), with the true
    counts, for 2, 3 and 4 slabs and h over several levels; with a capacity below the
    largest count the counts stay the true ones and each truncated row is K entries of
    the full row."""
    rng = np.random.default_rng(7)
    n = 24_000
    box = box_of(3, kind)
    x = np.asarray(box.lo) + rng.random((n, 3)) * np.asarray(box.size)
    h = 0.008 * (1.0 + 2.0 * rng.random(n))
    factor = R_KERNEL * (1 + SKIN)
    near_factor = R_KERNEL * 1.05
    pi, pj, far = kdtree.pairs(x, h, box, factor, near_factor)
    counts = np.bincount(np.concatenate([pi, pj]), minlength=n)
    K = int(counts.max())
    ref, ref_count, ref_near = rows.pad_rows(pi, pj, far, n, K)
    # eq. (3)'s pairs (the search at the near radius) counted, and found first in each row
    qi, qj, _ = kdtree.pairs(x, h, box, near_factor, near_factor)
    np.testing.assert_array_equal(ref_near, np.bincount(np.concatenate([qi, qj]), minlength=n))
    first = np.arange(K)[None, :] < ref_near[:, None]
    a = np.broadcast_to(np.arange(n)[:, None], ref.shape)
    listed = ref < n
    b = np.where(listed, ref, a)
    d2 = rows.pair_distance_squared(x, a.ravel(), b.ravel(), box).reshape(ref.shape)
    rn = near_factor * np.maximum(h[a], h[b])
    np.testing.assert_array_equal(listed & (d2 < rn * rn), first)
    for threads in (2, 3, 4):
        assert kdtree.slab_count(x, box, factor * h.max() * (1 + 1e-6), threads) == threads
        idx, count, near = kdtree.rows(x, h, box, factor, K, threads, near_factor)
        np.testing.assert_array_equal(count, ref_count)
        np.testing.assert_array_equal(near, ref_near)
        np.testing.assert_array_equal(np.sort(np.where(first, idx, -1), axis=1), np.sort(np.where(first, ref, -1), axis=1))
        np.testing.assert_array_equal(np.sort(idx, axis=1), np.sort(ref, axis=1))
    K_small = int(np.median(counts))
    idx, count, _ = kdtree.rows(x, h, box, factor, K_small, 2, near_factor)
    np.testing.assert_array_equal(count, ref_count)
    full = np.where(ref < n, ref, -1)
    for a in rng.choice(np.flatnonzero(counts > K_small), 50, replace=False):
        assert np.all(idx[a] < n) and set(idx[a]) <= set(full[a])


# ----------------------------------------------------------------------------------
# the host cell list (neighbours.cell_list)
# ----------------------------------------------------------------------------------

# eq. (3)'s radius in units of max(h_a, h_b) for the cell-list tests
NEAR = R_KERNEL * 1.05


def _cell_list_rows(x, h, box, K=None, threads=2):
    factor = R_KERNEL * (1 + SKIN)
    assert cell_list.applies(x, h, box, factor)
    if K is None:
        K = int(cell_list.rows(x, h, box, factor, 0, threads, NEAR)[1].max())
    idx, count, near = cell_list.rows(x, h, box, factor, K, threads, NEAR)
    return idx, count, near, factor


@pytest.mark.parametrize("ndim", [1, 2, 3])
@pytest.mark.parametrize("kind", ["periodic", "open", "mixed"])
@pytest.mark.parametrize("cells", ["many", "few"])
@pytest.mark.parametrize("images", ["inside", "period_off"])
def test_cell_list_rows_are_the_exact_pairs(ndim, kind, cells, images):
    """The cell list's rows are exactly eq. (1) (brute force, minimum image) with the true
    counts, for h varying by up to 2x, positions inside the periodic box (the runs' shifts
    give the images) or some outside it (one period off: the image of each candidate), and
    boxes with many cells per axis or fewer than the 2m+1 = 5 of a stencil (each cell then
    visited once)."""
    rng = np.random.default_rng(ndim * 10 + len(kind))
    box = box_of(ndim, kind)
    n = {1: 300, 2: 900, 3: 1500}[ndim]
    x = rng.random((n, ndim))
    if images == "period_off":
        x[::7] += np.where(np.asarray(box.periodic), 1.0, 0.0)
    # h from h0 to (1 + spread) h0; "many": 8 or more cells per axis, "few": 4 or 5
    spread = 0.25 if (ndim, cells) == (3, "many") else 1.0
    # "few": search radius 2.3 (2 h0) = 0.42 (periodic: 4 cells), 0.6 in the open box (4)
    few = 0.6 if kind == "open" else 0.42
    h0 = 0.8 * n ** (-1.0 / ndim) if cells == "many" else few / (2.0 * R_KERNEL * (1 + SKIN))
    h = h0 * (1.0 + spread * rng.random(n))
    h[0], h[1] = h0, (1.0 + spread) * h0
    idx, count, near, factor = _cell_list_rows(x, h, box)
    ncell = cell_list.grid(x, h, box, factor)[0][:ndim]
    assert (ncell.min() >= 8) if cells == "many" else (ncell.max() <= 5), ncell
    ref = brute_force(x, h, box, factor)
    assert ref.sum(1).max() > 0
    nl = NeighbourList(idx=jnp.asarray(idx), count=jnp.asarray(count), x_build=jnp.asarray(x),
                       h_build=jnp.asarray(h), near_count=jnp.asarray(near))
    np.testing.assert_array_equal(as_matrix(nl), ref)
    np.testing.assert_array_equal(count, ref.sum(1))
    # eq. (3): the near partners first, then the others
    ref_near = brute_force(x, h, box, NEAR)
    np.testing.assert_array_equal(near, ref_near.sum(1))
    assert 0 < near.sum() < count.sum()
    first = np.arange(idx.shape[1])[None, :] < near[:, None]
    np.testing.assert_array_equal(as_matrix(NeighbourList(
        idx=jnp.asarray(np.where(first, idx, n)), count=jnp.asarray(near), x_build=jnp.asarray(x),
        h_build=jnp.asarray(h), near_count=jnp.asarray(near))),
        ref_near)


def test_cell_list_matches_the_tree_truncates_and_does_not_depend_on_threads():
    """On a jittered 3D lattice (uniform h: the radius of every pair is f max h) the cell
    list and the threaded k-d tree give the same sets and counts; 1 and 2 threads give the
    same rows bit for bit; with K below the largest count the counts stay true and each
    truncated row holds K entries of the full row, its near ones first."""
    box = Box((0.0,) * 3, (1.0,) * 3, (True,) * 3)
    x, h = lattice_3d(24, jitter=0.05)
    idx, count, near, factor = _cell_list_rows(x, h, box)
    K = idx.shape[1]
    t_idx, t_count, t_near = kdtree.rows(x, h, box, factor, K, 2, NEAR)
    np.testing.assert_array_equal(t_near, near)
    np.testing.assert_array_equal(count, t_count)
    np.testing.assert_array_equal(np.sort(idx, 1), np.sort(t_idx, 1))
    one, one_count, one_near, _ = _cell_list_rows(x, h, box, K, threads=1)
    np.testing.assert_array_equal(one, idx)
    np.testing.assert_array_equal(one_count, count)
    np.testing.assert_array_equal(one_near, near)
    K_small = int(np.median(count))
    short, short_count, short_near, _ = _cell_list_rows(x, h, box, K_small)
    np.testing.assert_array_equal(short_count, count)
    np.testing.assert_array_equal(short_near, near)
    over = np.flatnonzero(count > K_small)
    assert over.size > 0
    for a in over[:200]:
        assert np.all(short[a] < len(x)) and set(short[a]) <= set(idx[a][idx[a] < len(x)])
        is_near = np.isin(short[a], idx[a][:near[a]])
        assert not np.any(np.diff(is_near.astype(int)) > 0), a   # no near entry after a far one


def test_native_search_uses_the_tree_where_the_cell_list_would_be_wasteful():
    """``cell_list.applies`` is False when max h > 2 min h (the cells follow the largest
    h) or an open box would need more than 8 cells per particle; the native search then
    runs the k-d tree and still gives the exact pairs."""
    factor = R_KERNEL * (1 + SKIN)
    rng = np.random.default_rng(3)
    box = box_of(3, "periodic")
    x = rng.random((2000, 3))
    h = np.full(2000, 0.05)
    assert cell_list.applies(x, h, box, factor)
    h[0] = 0.101
    assert not cell_list.applies(x, h, box, factor)
    # two small clumps far apart in an open box: most cells would be empty
    open_box = box_of(3, "open")
    y = 0.01 * rng.random((2000, 3))
    y[1000:] += 100.0
    hy = np.full(2000, 0.002)
    assert not cell_list.applies(y, hy, open_box, factor)
    search = NeighbourSearch(open_box, R_KERNEL, SKIN)
    nl = search.allocate(y, hy)
    np.testing.assert_array_equal(as_matrix(nl), brute_force(y, hy, open_box, factor))
    idx, count, _ = native.host_rows(x, h, box, factor, 0, NEAR)
    np.testing.assert_array_equal(count, brute_force(x, h, box, factor).sum(1))


def test_parallel_slab_search_falls_back_for_thin_boxes_and_few_particles():
    """One slab (the plain search, bit for bit) when the box is thinner than four halo
    widths along its longest axis or the slabs would hold fewer than 5000 particles."""
    rng = np.random.default_rng(6)
    box = box_of(3, "periodic")
    for n, h0 in ((3000, 0.05), (10_000, 0.11)):
        x = rng.random((n, 3))
        h = np.full(n, h0)
        a = rows.pad_rows(*kdtree.pairs(x, h, box, 2.3, 2.1), n, 64)
        b = kdtree.rows(x, h, box, 2.3, 64, 4, 2.1)
        for u, v in zip(a, b):
            np.testing.assert_array_equal(u, v)


def _prefix_pairs(idx, length):
    """(N, N) bool of the entries in the first ``length[a]`` slots of each row a."""
    idx, length = np.asarray(idx), np.asarray(length)
    n = idx.shape[0]
    cut = np.where(np.arange(idx.shape[1])[None, :] < length[:, None], idx, n)
    m = np.zeros((n, n + 1), bool)
    m[np.repeat(np.arange(n), idx.shape[1]), cut.ravel()] = True
    return m[:, :n]


@pytest.mark.parametrize("backend,ndim,kind,scene", [
    ("native", 3, "periodic", "lattice"),    # the cell list
    ("native", 2, "mixed", "contrast"),      # the k-d tree (max h > 2 min h)
    ("jaxmd", 2, "mixed", "contrast"),
    ("cells", 3, "periodic", "lattice"),
    ("cells", 2, "mixed", "contrast"),
])
def test_rows_put_the_near_entries_first_and_support_prefix_holds_the_supports(backend, ndim, kind, scene):
    """Every backend orders its rows: the entries of eq. (3) (|r| < R (1 + δ) max(h⁰_a, h⁰_b),
    brute force) first, near_count of them, then the rest of eq. (1).  support_prefix is
    near_count while (4) R (1 + δ) h⁰ − R h ≥ 2 d_max holds, and then holds every pair
    inside the supports at the current (x, h) (brute force): at the build, with h grown
    by δ/2 and particles moved by a quarter of what (4) allows then; it is the whole row
    (min(count, K)) once h grows past (1 + δ) h⁰ anywhere or the particles move too far."""
    box = box_of(ndim, kind)
    delta = 0.05
    search = NeighbourSearch(box, R_KERNEL, SKIN, backend, near_margin=delta)
    if scene == "lattice":
        x, h = lattice_3d(12, jitter=0.05)
    else:
        x, h = contrast_scene(ndim, box, seed=5)
    assert cell_list.applies(x, h, box, search.search_factor) == (scene == "lattice")
    nl = search.allocate(x, h)
    near_ref = brute_force(x, h, box, search.near_factor)
    np.testing.assert_array_equal(np.asarray(nl.near_count), near_ref.sum(1))
    assert 0 < near_ref.sum() < np.asarray(nl.count).sum()
    np.testing.assert_array_equal(_prefix_pairs(nl.idx, nl.near_count), near_ref)   # near entries first
    nl = jax.jit(search.build)(jnp.asarray(x), jnp.asarray(h), nl)                   # and inside jit
    np.testing.assert_array_equal(_prefix_pairs(nl.idx, nl.near_count), near_ref)
    prefix = jax.jit(search.support_prefix)
    full = np.minimum(np.asarray(nl.count), nl.capacity)
    rng = np.random.default_rng(1)
    h1 = h * (1 + 0.5 * delta)
    dist = 0.25 * float(np.min(R_KERNEL * (1 + delta) * h - R_KERNEL * h1)) / 2.0
    for xt, ht in ((x, h), (x, h1), (move(x, box, dist, rng), h1)):
        length = prefix(jnp.asarray(xt), jnp.asarray(ht), nl)
        np.testing.assert_array_equal(np.asarray(length), np.asarray(nl.near_count))
        inside = brute_force(xt, ht, box, R_KERNEL)
        assert not np.any(inside & ~_prefix_pairs(nl.idx, length))
    too_far = 1.01 * float(np.min(R_KERNEL * (1 + delta) * h - R_KERNEL * h)) / 2.0
    for xt, ht in ((x, h.copy()), (move(x, box, too_far, rng), h)):
        if xt is x:
            ht[7] = (1 + 1.01 * delta) * h[7]
        np.testing.assert_array_equal(np.asarray(prefix(jnp.asarray(xt), jnp.asarray(ht), nl)), full)


def test_neighbour_loop_skips_the_slots_that_are_padding_in_every_row():
    """operators.blocked_neighbour_loop visits only the slots with at least one real pair (a
    counter in the carry counts the visits) and the sums over rows padded with 20 more
    all-padding slots are the same bits; forward and reverse derivatives through the
    skipping loop equal those without the extra slots."""
    from spmhd_jax.operators import blocked_neighbour_loop, gather

    box = box_of(3, "periodic")
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.random((600, 3)))
    h = jnp.full(600, 0.09)
    search = NeighbourSearch(box, R_KERNEL, SKIN)
    nl = search.allocate(x, h)
    n, K = nl.idx.shape
    used = int(np.max(np.asarray(nl.count)))
    assert used < K
    padded = jnp.concatenate([nl.idx, jnp.full((n, 20), n, nl.idx.dtype)], axis=1)
    m = jnp.asarray(rng.random(n) + 0.5)

    def sums(m, idx):
        def body(c, nb, a):
            s, visits = c
            w = jnp.where(nb.valid, gather(m, nb.j) * jnp.exp(-nb.r / 0.09), 0.0)
            return s + w, visits + 1
        s, visits = blocked_neighbour_loop(x, idx, box, body, (jnp.zeros(n), jnp.zeros(n, jnp.int32)), ())
        return s, visits[0]   # one block (n < BLOCK): every particle counts the block's visits

    s_list, v_list = jax.jit(sums)(m, nl.idx)
    s_pad, v_pad = jax.jit(sums)(m, padded)
    assert int(v_list) == int(v_pad) == used
    np.testing.assert_array_equal(np.asarray(s_list), np.asarray(s_pad))
    f = lambda idx: lambda m: jnp.sum(sums(m, idx)[0] ** 2)
    np.testing.assert_array_equal(np.asarray(jax.grad(f(nl.idx))(m)), np.asarray(jax.grad(f(padded))(m)))
    t = jnp.ones(n)
    np.testing.assert_array_equal(np.asarray(jax.jvp(f(nl.idx), (m,), (t,))[1]),
                                  np.asarray(jax.jvp(f(padded), (m,), (t,))[1]))
