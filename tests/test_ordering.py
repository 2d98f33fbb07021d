"""Particle order along the Morton curve (``ordering``, ``Config.particle_order``): the
keys interleave the cell bits, the permutation is a stable sort, a relabelled state has
the relabelled rates, runs that reorder give the runs that do not (in the order of the
particles' ids), and every output names a particle by its stable id."""
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import periodic_box_scene, tight_h

from spmhd_jax import diagnostics, driver, ensemble, integrate, io, ordering, setups
from spmhd_jax.box import Box
from spmhd_jax.scene import Scene
from spmhd_jax.setups.lattice import make_lattice


def _reference_cells(x, box):
    """The cells of eq. (1) of ``ordering``, in numpy float64."""
    x = np.asarray(x, dtype=np.float64)
    d = box.ndim
    lo = np.array([box.lo[k] if box.periodic[k] else x[:, k].min() for k in range(d)])
    size = np.array([box.size[k] if box.periodic[k] else np.ptp(x[:, k]) for k in range(d)])
    b = ordering.BITS[d]
    c = size.max() / 2 ** b
    return np.clip(np.floor((x - lo) / c), 0, 2 ** b - 1).astype(np.int64)


def _interleaved(q):
    """Bit j of q[:, k] moved to bit d j + k, one bit at a time."""
    n, d = q.shape
    keys = np.zeros(n, dtype=np.int64)
    for j in range(ordering.BITS[d]):
        for k in range(d):
            keys |= ((q[:, k] >> j) & 1) << (d * j + k)
    return keys


BOXES = [
    Box((0.0,), (1.0,), (True,)),
    Box((-0.5,), (0.5,), (False,)),
    Box((0.0, 0.0), (1.0, 2.0), (True, False)),
    Box((0.0, 0.0, 0.0), (1.0, 1.0, 0.3), (True, True, True)),
    Box((-1.0, 0.0, 0.0), (1.0, 0.2, 0.2), (False, True, True)),
]


@pytest.mark.parametrize("box", BOXES, ids=lambda b: f"{b.ndim}d-{''.join('p' if p else 'o' for p in b.periodic)}")
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_morton_keys_interleave_the_cell_bits(box, dtype):
    """Keys equal the bit-by-bit interleaving of the cells' indices, and the cells those
    of eq. (1) computed in float64 (random points, some of them outside an open box, which
    the particles' extent then covers): exactly for float64 positions, within the float32
    rounding of (x − lo)/c, 2^(b−20) cells, for float32 ones."""
    rng = np.random.default_rng(box.ndim)
    lo, size = np.asarray(box.lo), np.asarray(box.size)
    x = lo + size * rng.random((500, box.ndim))
    for k in range(box.ndim):
        if not box.periodic[k]:
            x[:5, k] = lo[k] + size[k] * np.array([-0.3, 1.2, 0.0, 1.0, 2.0])
    x = np.asarray(x, dtype=dtype)
    keys = np.asarray(ordering.morton_keys(jnp.asarray(x), box)).astype(np.int64)
    q = np.asarray(ordering.cells(jnp.asarray(x), box)).astype(np.int64)
    q_ref = _reference_cells(x, box)
    np.testing.assert_array_equal(keys, _interleaved(q))
    b = ordering.BITS[box.ndim]
    if dtype == jnp.float64:
        np.testing.assert_array_equal(q, q_ref)
    else:
        assert np.max(np.abs(q - q_ref)) <= max(1, 2 ** (b - 20))
    assert keys.max() < 2 ** 30 and q.max() < 2 ** b


def test_cells_are_cubes_in_a_slab():
    """A slab 0.3 thick in z: its cells have the side of the x and y cells, so z uses
    0.3 of the index range."""
    box = BOXES[3]
    x = jnp.asarray(np.random.default_rng(0).random((2000, 3)) * np.asarray(box.size))
    q = np.asarray(ordering.cells(x, box))
    n = 2 ** ordering.BITS[3]
    assert q[:, 0].max() > 0.99 * n and q[:, 1].max() > 0.99 * n
    assert 0.29 * n < q[:, 2].max() < 0.3 * n


def test_curve_order_is_a_stable_permutation():
    """A permutation; particles in one cell keep their order; in 1D it is the x order."""
    box = Box((0.0,), (1.0,), (True,))
    x = np.random.default_rng(1).random((300, 1))
    x[100:110] = 0.25   # ten particles in one cell
    perm = np.asarray(ordering.curve_order(jnp.asarray(x), box))
    assert perm.dtype == np.int32 and np.array_equal(np.sort(perm), np.arange(300))
    np.testing.assert_array_equal(perm, np.argsort(x[:, 0], kind="stable"))
    inv = np.asarray(ordering.inverse(jnp.asarray(perm)))
    np.testing.assert_array_equal(inv[perm], np.arange(300))


def test_curve_order_brings_neighbours_together():
    """A 3D lattice in random order: after the sort, a particle's neighbours lie 20× or
    more closer in memory (median |a − b| over the neighbour pairs: measured 4052 → 91 at
    N = 13,824)."""
    lat = make_lattice("cubic", (0.0,) * 3, (1.0,) * 3, 1.0 / 24)
    x = lat.x[np.random.default_rng(2).permutation(lat.n)]
    search = integrate.NeighbourSearch(box=lat.box, kernel_radius=2.0)
    h = np.full(lat.n, 1.2 / 24)

    def spread(x):
        nl = search.allocate(x, h)
        a = np.broadcast_to(np.arange(lat.n)[:, None], nl.idx.shape)
        real = np.asarray(nl.mask)
        return float(np.median(np.abs(a - np.asarray(nl.idx))[real]))

    perm = np.asarray(ordering.curve_order(jnp.asarray(x), lat.box))
    before, after = spread(x), spread(x[perm])
    assert after < before / 20, (before, after)


def test_permute_refuses_an_array_that_is_not_per_particle():
    with pytest.raises(ValueError, match="not per particle"):
        ordering.permute((jnp.zeros(4), jnp.zeros(5)), jnp.arange(4))


def _scenes():
    return {
        "2d-hydro-box": periodic_box_scene(ndim=2, n_per_axis=12, v_rms=0.3),
        "2d-orszag-tang": setups.make_scene("orszag-tang", ndim=2, nx=16, resistivity="price_monaghan2005"),
        "1d-toro5-boundaries": setups.make_scene("shocktube", preset="toro-5", nx=40),
        "3d-hydro-box-f32": periodic_box_scene(ndim=3, n_per_axis=8, v_rms=0.2).astype(jnp.float32),
    }


@pytest.mark.parametrize("name", list(_scenes()))
def test_rates_of_a_permuted_state_are_the_permuted_rates(name):
    """The rates, derived quantities and Δt at a randomly relabelled state equal those at
    the state, relabelled: max |Δ| within 1e-13 of max(max |q|, 1) (float64; 1e-5 in
    float32; the floor of 1 for fields that vanish up to round-off, ∇·B at t = 0), the
    summation order being the only difference."""
    scene = _scenes()[name]
    perm = jnp.asarray(np.random.default_rng(3).permutation(scene.state.n), jnp.int32)
    carry = integrate.prepare(scene)
    moved = integrate.prepare(Scene(ordering.permute(scene.state, perm), scene.config, scene.params, scene.meta))
    tol = 1e-5 if scene.state.x.dtype == jnp.float32 else 1e-13
    expect = carry.permuted(perm)
    np.testing.assert_array_equal(np.asarray(moved.state.id), np.asarray(perm))
    for part in ("fluid", "rates"):
        for a, b in zip(jax.tree.leaves(getattr(moved, part)), jax.tree.leaves(getattr(expect, part))):
            scale = max(float(np.max(np.abs(np.asarray(b)))), 1.0)
            assert float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) <= tol * scale, part
    assert float(moved.dt) == pytest.approx(float(carry.dt), rel=tol)


JAXMD_SLOW = pytest.param("jaxmd", marks=pytest.mark.slow)   # 30-45 s: jax-md compiles its own search


@pytest.mark.parametrize("backend", ["native", JAXMD_SLOW])
def test_permuted_neighbour_list_holds_the_same_pairs(backend):
    """NeighbourList.permuted: each relabelled row holds the pairs of a fresh search at the
    relabelled positions, near entries first, and needs no rebuild."""
    scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, neighbour_backend=backend)
    carry = integrate.prepare(scene)
    perm = jnp.asarray(np.random.default_rng(4).permutation(scene.state.n), jnp.int32)
    moved = carry.permuted(perm)
    fresh = integrate.neighbour_search(scene.config).allocate(moved.nl.x_build, moved.nl.h_build,
                                                              capacity=moved.nl.capacity)
    n = scene.state.n
    for a in range(n):
        row, ref = np.asarray(moved.nl.idx[a]), np.asarray(fresh.idx[a])
        assert set(row[row < n]) == set(ref[ref < n])
        k = int(moved.nl.near_count[a])
        assert set(row[:k]) == set(ref[:int(fresh.near_count[a])])
    search = integrate.neighbour_search(scene.config)
    assert not bool(search.needs_rebuild(moved.state.x, moved.state.h, moved.nl))


@pytest.mark.parametrize("backend", ["native", JAXMD_SLOW])
def test_runs_that_reorder_equal_runs_that_do_not(backend):
    """A 2D box with random velocities to t = 0.03 (a rebuild in every step or two; the
    jax-md list reallocated when h outgrows its cutoff) with and without Morton
    reordering, each backend: the run reorders (the carries its chunks hand on hold the
    particles in another order), and in the order of the ids its end state agrees with
    the unordered run's to 1e-12 (the summation order differs)."""
    scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, neighbour_backend=backend)
    ends, held = {}, {}
    for order in ("morton", "none"):
        config = scene.config.replace(particle_order=order)
        ids = []
        ends[order] = driver.run(Scene(scene.state, config, scene.params), 0.03, chunk_steps=5,
                                 on_chunk=lambda c: ids.append(np.asarray(c.state.id)))
        held[order] = ids[-1]
        assert int(ends[order].carry.n_builds) >= 2
    assert not np.array_equal(held["morton"], np.arange(scene.state.n))
    np.testing.assert_array_equal(held["none"], np.arange(scene.state.n))
    for f in ("x", "v", "u", "h"):
        ref = np.asarray(getattr(ends["none"].state, f))
        np.testing.assert_allclose(np.asarray(getattr(ends["morton"].state, f)), ref, rtol=0,
                                   atol=1e-12 * np.max(np.abs(ref)))


def test_a_run_that_reorders_equals_one_that_does_not_in_id_order(tmp_path):
    """A 2D box with random velocities to t = 0.05 with and without Morton reordering: the
    run reorders (its snapshots hold the particles in another order than their ids),
    and in the order of the ids every field of the final state agrees to 1e-12; the
    snapshots' ``snapshot_arrays`` agree with each other and with the result."""
    scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, particle_order="morton")
    plain = Scene(scene.state, scene.config.replace(particle_order="none"), scene.params)
    a = driver.run(scene, 0.05, out_dir=tmp_path / "morton", chunk_steps=7)
    b = driver.run(plain, 0.05, out_dir=tmp_path / "none", chunk_steps=7)
    assert int(a.carry.n_builds) > 0
    snap_a = io.load_snapshot(tmp_path / "morton" / "snap_final.npz")
    assert not np.array_equal(snap_a["id"], np.arange(scene.state.n))       # held in curve order
    np.testing.assert_array_equal(np.asarray(a.state.id), np.arange(scene.state.n))
    for f in ("x", "v", "u", "h", "alpha"):
        ref = np.asarray(getattr(b.state, f))
        np.testing.assert_allclose(np.asarray(getattr(a.state, f)), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    arr_a = io.snapshot_arrays(tmp_path / "morton" / "snap_final.npz")
    arr_b = io.snapshot_arrays(tmp_path / "none" / "snap_final.npz")
    np.testing.assert_allclose(arr_a["x"], arr_b["x"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(arr_a["x"], np.asarray(a.state.x))
    np.testing.assert_array_equal(arr_a["id"], np.arange(scene.state.n))


def test_particle_i_is_the_same_particle_at_the_start_and_the_end(tmp_path):
    """Particle i of the result, of the restarted result and of every snapshot's
    ``snapshot_arrays`` is particle i of the scene: it has the scene's mass and lies
    within max|v| t of its start (masses differ by particle here), although the run
    held the particles in curve order."""
    scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, particle_order="morton")
    m = np.asarray(scene.state.m) * (1.0 + 0.01 * np.arange(scene.state.n) / scene.state.n)
    scene = Scene(dataclasses.replace(scene.state, m=jnp.asarray(m)), scene.config, scene.params)
    result = driver.run(scene, 0.05, snapshot_times=[0.025], out_dir=tmp_path, chunk_steps=5)
    cont = driver.restart(tmp_path / "snap_00001.npz", 0.05, chunk_steps=5)
    box = scene.config.box
    x0, vmax = np.asarray(scene.state.x), float(np.max(np.abs(np.asarray(scene.state.v))))
    for x, mass in [(result.state.x, result.state.m), (cont.state.x, cont.state.m),
                    *[(a["x"], a["m"]) for a in map(io.snapshot_arrays, result.snapshots)]]:
        np.testing.assert_array_equal(np.asarray(mass), m)
        d = np.asarray(box.minimum_image(jnp.asarray(x) - x0))
        assert float(np.max(np.abs(d))) < 2 * vmax * 0.05
    assert not np.array_equal(io.load_snapshot(tmp_path / "snap_00001.npz")["id"], np.arange(scene.state.n))


def test_snapshot_without_ids_loads_numbered_in_file_order(tmp_path):
    """A file of format 3 (no ``id``) loads with id = 0..N-1 and restarts; an ``id`` that
    is not a permutation is refused by name."""
    scene = periodic_box_scene(ndim=2, n_per_axis=8)
    carry = integrate.prepare(scene)
    path = io.write_snapshot(tmp_path / "s.npz", carry, scene)
    with np.load(path) as data:
        fields = {k: data[k] for k in data.files if k != "id"}
    fields["version"] = np.asarray(3)
    np.savez(tmp_path / "old.npz", **fields)
    snap = io.load_snapshot(tmp_path / "old.npz")
    np.testing.assert_array_equal(snap["id"], np.arange(scene.state.n))
    loaded, restored, _ = io.restart(tmp_path / "old.npz")
    np.testing.assert_array_equal(np.asarray(loaded.state.id), np.arange(scene.state.n))
    fields["version"] = np.asarray(io.FORMAT_VERSION)
    fields["id"] = np.zeros(scene.state.n, np.int32)
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(ValueError, match="field id is not a permutation"):
        io.load_snapshot(tmp_path / "bad.npz")


def test_scene_refuses_ids_that_are_not_a_permutation():
    scene = periodic_box_scene(ndim=2, n_per_axis=8)
    with pytest.raises(ValueError, match="id must be a permutation"):
        Scene(dataclasses.replace(scene.state, id=jnp.zeros(scene.state.n, jnp.int32)), scene.config, scene.params)
    state = dataclasses.replace(scene.state, id=None)
    np.testing.assert_array_equal(np.asarray(Scene(state, scene.config, scene.params).state.id),
                                  np.arange(scene.state.n))


def test_a_failed_step_names_the_particle_by_its_id(monkeypatch):
    """A NaN put into du/dt of the particle with id 40 once the run has reordered: the
    Status names particle 40, and the last good state is in the order of the ids."""
    scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, particle_order="morton")
    original = integrate.rates_at

    def poisoned(x, q, fixed, *args, **kwargs):
        fluid, r = original(x, q, fixed, *args, **kwargs)
        hit = (fixed.id == 40) & (fixed.time > 0.02)
        return fluid, eqx.tree_at(lambda z: z.dudt, r, jnp.where(hit, jnp.nan, r.dudt))

    monkeypatch.setattr(integrate, "rates_at", poisoned)
    jax.clear_caches()
    try:
        with pytest.raises(driver.SimulationError) as info:
            driver.run(scene, 0.05, chunk_steps=5)
    finally:
        jax.clear_caches()
    assert int(info.value.status.particle) == 40 and "particle 40" in str(info.value)
    np.testing.assert_array_equal(np.asarray(info.value.last_good.id), np.arange(scene.state.n))


def _final_kinetic_energy(scene, n_steps):
    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)

    @jax.jit
    def f(params):
        c, ids = integrate.run_steps(state0, params, scene.config, nl, n_steps, observe=lambda c: c.state.id)
        return diagnostics.kinetic_energy(c.state), (c.status.code, ids[-1])

    return f


@pytest.mark.slow
def test_gradient_through_a_run_that_reorders_matches_finite_differences():
    """d E_kin(15 steps)/dα on a 2D box whose particles are put in curve order at its
    rebuilds: reverse mode against central differences (1e-5 relative), and equal to
    the gradient of the run without reordering to 1e-9.  Slow (40-90 s: two gradients
    compiled)."""
    scene = tight_h(periodic_box_scene(ndim=2, n_per_axis=12, v_rms=0.3, viscosity="constant",
                                       particle_order="morton"))
    f = _final_kinetic_energy(scene, 15)
    value, (code, ids) = f(scene.params)
    assert int(code) == 0 and not np.array_equal(np.asarray(ids), np.arange(scene.state.n))
    g = float(jax.grad(lambda p: f(p)[0])(scene.params).alpha)
    eps, a0 = 1e-5, float(scene.params.alpha)
    at = lambda v: eqx.tree_at(lambda p: p.alpha, scene.params, jnp.asarray(v))
    fd = (float(f(at(a0 + eps))[0]) - float(f(at(a0 - eps))[0])) / (2 * eps)
    assert abs(g - fd) <= 1e-5 * abs(fd), (g, fd)
    plain = Scene(scene.state, scene.config.replace(particle_order="none"), scene.params)
    fp = _final_kinetic_energy(plain, 15)
    g_plain = float(jax.grad(lambda p: fp(p)[0])(plain.params).alpha)
    assert abs(g - g_plain) <= 1e-9 * abs(g_plain), (g, g_plain)


def test_ensemble_members_reorder_each_in_their_own_way():
    """Two members of a 2D box with different velocity perturbations: each vmapped member,
    returned in the order of its ids, equals its sequential run to 1e-12, though the
    members held their particles in different orders."""
    scene = periodic_box_scene(ndim=2, n_per_axis=12, v_rms=0.3, particle_order="morton")
    ens = ensemble.make_ensemble(scene, seeds=[0, 1], v_noise=0.3)
    c = ensemble.run(ens, 10)
    run = jax.jit(lambda s, p, nl: integrate.run_steps(s, p, ens.config, nl, 10, observe=lambda c: c.state.id))
    orders = []
    for i in range(ens.size):
        s, p, nl = ensemble.member(ens, i)
        ci, ids = run(s, p, nl)
        orders.append(np.asarray(ids[-1]))
        for f in ("x", "v", "u"):
            ref = np.asarray(getattr(ci.state, f))
            np.testing.assert_allclose(np.asarray(getattr(c.state, f)[i]), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
        np.testing.assert_array_equal(np.asarray(c.state.id[i]), np.arange(scene.state.n))
    assert not np.array_equal(orders[0], orders[1])
