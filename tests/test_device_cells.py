"""The ``cells`` neighbour backend (a cell list in JAX) against brute force and the native
search: the same pair sets, counts and near counts in float32 and float64; cells that
follow h and the particles inside jit; blocks, vmap, a particle mesh of two devices; a
short MHD run and a driver run equal to the native backend's.

The parametrised tests of tests/test_neighbours.py run it too (exact sets in 1D, 2D, 3D
boxes with a density contrast, rebuilds in jit, overflow, near entries first)."""
import json
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import spmhd_jax  # noqa: F401  (enables x64)
from spmhd_jax import driver, integrate, setups
from spmhd_jax.neighbours import NeighbourSearch, device_cells
from spmhd_jax.scene import Scene

from test_neighbours import R_KERNEL, SKIN, as_matrix, box_of, brute_force, contrast_scene, move

ROOT = Path(__file__).resolve().parents[1]
DELTA = 0.05

_jit_build = jax.jit(lambda search, x, h, nl: search.build(x, h, nl), static_argnums=0)
_jit_needs = jax.jit(lambda search, x, h, nl: search.needs_rebuild(x, h, nl), static_argnums=0)


def _prefix_sets(nl):
    """(N, N) bool of the first near_count entries of each row."""
    idx, near = np.asarray(nl.idx), np.asarray(nl.near_count)
    n = idx.shape[0]
    m = np.zeros((n, n + 1), bool)
    cut = np.where(np.arange(idx.shape[1])[None, :] < near[:, None], idx, n)
    m[np.repeat(np.arange(n), idx.shape[1]), cut.ravel()] = True
    return m[:, :n]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("ndim,kind", [(1, "periodic"), (2, "mixed"), (3, "open")])
def test_rows_are_the_native_rows_as_sets(dtype, ndim, kind):
    """At float32 and float64 positions (searched in float64 by both backends) the rows
    hold the native rows' sets, with its counts and near counts, the entries of (3)
    first; both equal brute force at the float64 values of the inputs."""
    box = box_of(ndim, kind)
    x, h = contrast_scene(ndim, box, seed=20 + ndim)
    x, h = x.astype(dtype), h.astype(dtype)
    cells = NeighbourSearch(box, R_KERNEL, SKIN, "cells", near_margin=DELTA)
    native = NeighbourSearch(box, R_KERNEL, SKIN, "native", near_margin=DELTA)
    a, b = cells.allocate(x, h), native.allocate(x, h)
    assert a.capacity == b.capacity
    for f in ("count", "near_count"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    np.testing.assert_array_equal(as_matrix(a), as_matrix(b))
    np.testing.assert_array_equal(_prefix_sets(a), _prefix_sets(b))
    np.testing.assert_array_equal(as_matrix(a), brute_force(x, h, box, cells.search_factor))
    np.testing.assert_array_equal(_prefix_sets(a), brute_force(x, h, box, cells.near_factor))
    # the build in jit at the input dtype gives the same rows as the allocation
    rebuilt = _jit_build(cells, jnp.asarray(x), jnp.asarray(h), a)
    assert rebuilt.x_build.dtype == dtype
    np.testing.assert_array_equal(np.asarray(rebuilt.idx), np.asarray(a.idx))


def _pairs_at_the_radius(factor, count, seed=0):
    """``count`` 2D pairs (x_a, x_b, h), 3 apart from each other, whose separation summed
    as the host searches sum it, fl(fl(dx²) + fl(dy²)), is not below the squared radius
    fl(fl(factor h)²) while a fused multiply-add's sum (either square unrounded) is."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        xa = rng.random(2) + np.array([3.0 * len(out), 0.0])
        xb = xa + rng.uniform(-0.05, 0.05, 2)
        dx, dy = xb[0] - xa[0], xb[1] - xa[1]
        host = dx * dx + dy * dy
        fused = max(float(Fraction(dx * dx) + Fraction(dy) ** 2), float(Fraction(dx) ** 2 + Fraction(dy * dy)))
        h = np.sqrt(host) / factor
        for _ in range(50):
            r2 = (factor * h) ** 2
            if fused < r2 <= host:
                out.append((xa, xb, h))
                break
            h = np.nextafter(h, np.inf if r2 <= fused else -np.inf)
    return out


def test_squares_are_rounded_before_they_are_summed():
    """Pairs whose host separation lies at the radius (1), and a fused multiply-add's
    inside it: the compiler may fuse d_x² + d_y² (XLA does on a CPU), so the search
    passes each square through an integer identity; the pairs stay out, as in the native
    search and in brute force."""
    search = NeighbourSearch(box_of(2, "open"), R_KERNEL, SKIN, "cells")
    pairs = _pairs_at_the_radius(search.search_factor, 30)
    x = np.concatenate([np.stack([xa, xb]) for xa, xb, _ in pairs])
    h = np.repeat([hh for _, _, hh in pairs], 2)
    assert brute_force(x, h, search.box, search.search_factor).sum() == 0
    native = NeighbourSearch(search.box, R_KERNEL, SKIN, "native").allocate(x, h, capacity=1)
    assert int(np.asarray(native.count).sum()) == 0
    nl = search.allocate(x, h, capacity=1)
    assert int(np.asarray(nl.count).sum()) == 0
    assert int(np.asarray(_jit_build(search, jnp.asarray(x), jnp.asarray(h), nl).count).sum()) == 0


def test_rows_do_not_depend_on_the_block_size(monkeypatch):
    """Several query blocks, the last one partly padding, give the rows of one block bit
    for bit; a particle far out along an open axis (the grid coarsened to its cap) too."""
    box = box_of(3, "mixed")
    x, h = contrast_scene(3, box, seed=4)
    x[7, 1] = 40.0
    search = NeighbourSearch(box, R_KERNEL, SKIN, "cells", near_margin=DELTA)
    one = search.allocate(x, h)
    ncell = one.aux.ncell
    assert np.prod(ncell) <= device_cells.MAX_CELLS_PER_PARTICLE * len(x) + 64
    np.testing.assert_array_equal(as_matrix(one), brute_force(x, h, box, search.search_factor))
    monkeypatch.setattr(device_cells, "BLOCK_CANDIDATES_CPU", 27 * 97)
    many = jax.jit(lambda x, h: search.build(x, h, one))(jnp.asarray(x), jnp.asarray(h))  # traced afresh
    for f in ("idx", "count", "near_count"):
        np.testing.assert_array_equal(np.asarray(getattr(many, f)), np.asarray(getattr(one, f)))


def test_open_grid_follows_the_particles():
    """Along open axes the grid starts at the smallest coordinate and widens with the
    extent at each build: particles spread to 3x the allocation's extent still give the
    exact pairs, without a failed build."""
    box = box_of(2, "open")
    rng = np.random.default_rng(5)
    x = rng.random((600, 2))
    h = np.full(600, 0.04)
    search = NeighbourSearch(box, R_KERNEL, SKIN, "cells")
    nl = search.allocate(x, h, capacity=150)
    x1 = 3.0 * x - 1.0
    out = _jit_build(search, jnp.asarray(x1), jnp.asarray(h), nl)
    assert not bool(out.overflow)
    np.testing.assert_array_equal(as_matrix(out), brute_force(x1, h, box, search.search_factor))


def test_cells_follow_h_grown_and_shrunk_in_jit():
    """The key space is fixed at allocation, the cells in use follow h at each build:
    h grown 1.5x past the allocation's cell width (periodic axes: fewer cells in use, down
    to 3 and 2, each visited once), or shrunk to 0.6x, gives the exact pairs inside jit,
    with no failure; a crowded cell is no limit either (the loop over a cell's particles
    runs to the fullest cell).  Growth of h within the skin asks for no rebuild."""
    box = box_of(2, "mixed")
    rng = np.random.default_rng(6)
    x = rng.random((700, 2))
    h = 0.03 * (1 + 0.2 * rng.random(700))
    search = NeighbourSearch(box, R_KERNEL, SKIN, "cells")
    nl = search.allocate(x, h, capacity=699)
    assert nl.aux.ncell[0] >= 3
    crowded = x.copy()
    crowded[:300] = 0.5 + 0.01 * rng.random((300, 2))
    L_half = 0.5 / (search.search_factor * (1 + device_cells.GUARD))
    for xt, ht in ((x, 1.5 * h), (x, 0.6 * h), (crowded, h),
                   (x, np.full(700, 0.62 * L_half)),    # periodic axis: 3 cells in use
                   (x, np.full(700, 0.9 * L_half))):    # 2 cells, each visited once
        out = _jit_build(search, jnp.asarray(xt), jnp.asarray(ht), nl)
        ref = brute_force(xt, ht, box, search.search_factor)
        assert ref.sum(1).max() <= nl.capacity and not bool(out.overflow)
        np.testing.assert_array_equal(as_matrix(out), ref)
        np.testing.assert_array_equal(np.asarray(out.near_count),
                                      brute_force(xt, ht, box, search.near_factor).sum(1))
    assert not bool(_jit_needs(search, jnp.asarray(x), jnp.asarray(h * (1 + 0.5 * SKIN)), nl))


def test_build_under_vmap_and_jit():
    box = box_of(3, "periodic")
    search = NeighbourSearch(box, R_KERNEL, SKIN, "cells")
    rng = np.random.default_rng(8)
    x = rng.random((700, 3))
    h = 0.09 * (1 + 0.3 * rng.random(700))
    nl = search.allocate(x, h)
    xs = np.stack([move(x, box, 0.02, rng) for _ in range(3)])
    hs = np.stack([h * f for f in (1.0, 1.05, 0.97)])
    batched = jax.jit(jax.vmap(search.build, in_axes=(0, 0, None)))(jnp.asarray(xs), jnp.asarray(hs), nl)
    for i in range(3):
        nli = jax.tree_util.tree_map(lambda a: a[i], batched)
        assert not bool(nli.overflow)
        np.testing.assert_array_equal(as_matrix(nli), brute_force(xs[i], hs[i], box, search.search_factor))


_MESH_SCRIPT = r"""
import json
from spmhd_jax import devices
devices.use_cpu_devices(2)
import jax, jax.numpy as jnp, numpy as np
from spmhd_jax.box import Box
from spmhd_jax.neighbours import NeighbourSearch
rng = np.random.default_rng(0)
n = 1001                     # odd: the second device's range is padded
box = Box((0.0,) * 3, (1.0, 1.0, 0.5), (True, False, True))
x = rng.random((n, 3)) * np.array([1.0, 1.0, 0.5])
h = 0.05 * (1 + 0.5 * rng.random(n))
search = NeighbourSearch(box, 2.0, 0.15, "cells", near_margin=0.02)
nl = search.allocate(x, h)
one = jax.jit(search.build)(jnp.asarray(x), jnp.asarray(h), nl)
with devices.on(2):
    two = jax.jit(search.build)(jnp.asarray(x), jnp.asarray(h), nl)
out = {f: bool(np.array_equal(np.asarray(getattr(one, f)), np.asarray(getattr(two, f))))
       for f in ("idx", "count", "near_count")}
out["overflow"] = bool(two.overflow)
print("RESULT " + json.dumps(out))
"""


def test_rows_on_two_devices_are_the_rows_on_one():
    """On a particle mesh of two CPU devices (a process of its own) every device
    searches its own range of query particles: the rows, counts and near counts are
    those of one device bit for bit, also with N odd."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _MESH_SCRIPT], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    assert json.loads(line[len("RESULT "):]) == dict(idx=True, count=True, near_count=True, overflow=False)


def _relative(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))


def test_orszag_tang_run_gives_the_native_state():
    """2D Orszag-Tang at 32², 8 steps (MHD, cleaning, resistivity), with the cells and
    the native backend: every field equal to 1e-12 of its largest value (the rows hold
    the same pairs in another order, so the sums differ in the last bits)."""
    scene = setups.make_scene("orszag-tang", ndim=2, nx=32)
    finals = []
    for backend in ("native", "cells"):
        config = scene.config.replace(neighbour_backend=backend)
        sc = Scene(scene.state, config, scene.params, scene.meta)
        carry = integrate.prepare(sc)
        finals.append(integrate.advance(carry, sc.params, np.inf, 0.0, config, 8))
    a, b = finals
    assert int(a.n_steps) == int(b.n_steps) == 8 and int(a.status.code) == int(b.status.code) == 0
    assert int(b.n_builds) >= 2
    for f in ("x", "v", "u", "h", "B", "psi", "alpha"):
        assert _relative(getattr(a.state, f), getattr(b.state, f)) <= 1e-12, f


@pytest.mark.slow
def test_driver_run_with_cells_gives_the_native_result():
    """driver.run of the 2D Orszag-Tang vortex at 32² to t = 0.05 with either backend:
    the same number of steps, states equal to 1e-10."""
    results = []
    for backend in ("native", "cells"):
        scene = setups.make_scene("orszag-tang", ndim=2, nx=32)
        scene = Scene(scene.state, scene.config.replace(neighbour_backend=backend), scene.params, scene.meta)
        results.append(driver.run(scene, 0.05, chunk_steps=20))
    a, b = results
    assert int(a.carry.n_steps) == int(b.carry.n_steps)
    for f in ("x", "v", "u", "B"):
        assert _relative(getattr(a.state, f), getattr(b.state, f)) <= 1e-10, f


@pytest.mark.slow
def test_ensemble_with_cells_gives_the_native_ensemble():
    """A 2-member ensemble (1D Sod, nx = 40, α = 1 | 0.5, seeded 5 % velocity
    perturbations; h varies 8x) for 30 steps under vmap with the cells and the native
    backend: the same rebuilds, x, v, u equal to 1e-12 of their largest values."""
    from spmhd_jax import ensemble

    runs = []
    for backend in ("native", "cells"):
        scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=40)
        scene = Scene(scene.state, scene.config.replace(neighbour_backend=backend), scene.params, scene.meta)
        ens = ensemble.make_ensemble(scene, params=[{"alpha": 1.0}, {"alpha": 0.5}], seeds=[0, 1], v_noise=0.05)
        runs.append(ensemble.run(ens, 30))
    a, b = runs
    assert np.asarray(a.status.code).tolist() == np.asarray(b.status.code).tolist() == [0, 0]
    assert np.asarray(a.n_builds).tolist() == np.asarray(b.n_builds).tolist()
    for f in ("x", "v", "u"):
        assert _relative(getattr(a.state, f), getattr(b.state, f)) <= 1e-12, f


@pytest.mark.slow
def test_restart_with_cells_continues_bit_for_bit(tmp_path):
    """The rows depend on the build's positions and h, not on the allocation's key space
    (while h stays above half its allocation value): a run of the 2D Orszag-Tang vortex
    at 16² to t = 0.1 and its restart from the snapshot at t = 0.05 end with the same
    bits in every leaf of the carry."""
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16, resistivity="price_monaghan2005")
    scene = Scene(scene.state, scene.config.replace(neighbour_backend="cells"), scene.params, scene.meta)
    full = driver.run(scene, 0.1, snapshot_times=[0.05], out_dir=tmp_path / "full", chunk_steps=20)
    cont = driver.restart(tmp_path / "full" / "snap_00001.npz", 0.1, out_dir=tmp_path / "cont", chunk_steps=20)
    assert int(cont.carry.n_steps) == int(full.carry.n_steps) == 16
    for x, y in zip(jax.tree_util.tree_leaves(full.carry), jax.tree_util.tree_leaves(cont.carry)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
