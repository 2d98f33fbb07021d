"""The chunked driver: exact end times, snapshots, overflow recovery, failures that stop loudly."""
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import periodic_box_scene

from spmhd_jax import driver, integrate, io, setups
from spmhd_jax.carry import DT_COLLAPSE, NONFINITE, SimulationError
from spmhd_jax.scene import Scene
from spmhd_jax.state import make_state


def _small_sod():
    return setups.make_scene("shocktube", preset="sod", ndim=1, nx=30)


def test_run_reaches_t_end_exactly_and_writes_snapshots(tmp_path):
    scene = _small_sod()
    result = driver.run(scene, 0.05, chunk_steps=7, snapshot_times=(0.01, 0.03), out_dir=tmp_path)
    assert float(result.state.time) == pytest.approx(0.05, abs=1e-14)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["snap_00000.npz", "snap_00001.npz", "snap_00002.npz", "snap_final.npz"]
    times = [io.load_snapshot(tmp_path / n)["time"] for n in names]
    np.testing.assert_allclose(times, [0.0, 0.01, 0.03, 0.05], atol=1e-14)
    assert not any(p.name.startswith(".tmp_") for p in tmp_path.iterdir())  # atomic writes leave nothing
    assert len(result.history) >= 3 and result.history[-1]["time"] == pytest.approx(0.05)


def test_snapshot_round_trip_and_validation(tmp_path):
    scene = _small_sod()
    carry = integrate.prepare(scene)
    path = io.write_snapshot(tmp_path / "s.npz", carry, scene)
    snap = io.load_snapshot(path)
    np.testing.assert_array_equal(snap["x"], np.asarray(carry.state.x))
    np.testing.assert_array_equal(snap["rho"], np.asarray(carry.fluid.rho))
    assert snap["v"].shape == (scene.state.n, 3)
    assert "psi" not in snap and "B" not in snap   # a hydrodynamics snapshot holds no field
    cfg = io.config_from_dict(snap["meta"]["config"])
    assert cfg == scene.config
    assert snap["meta"]["params"]["gamma"] == pytest.approx(1.4)
    # a truncated field is reported by name
    with np.load(path) as d:
        fields = {k: d[k] for k in d.files}
    fields["rho"] = fields["rho"][:-1]
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(ValueError, match="field rho has shape"):
        io.load_snapshot(tmp_path / "bad.npz")
    del fields["h"]
    np.savez(tmp_path / "bad2.npz", **fields)
    with pytest.raises(ValueError, match=r"missing field\(s\) \['h'\]"):
        io.load_snapshot(tmp_path / "bad2.npz")


def test_neighbour_overflow_is_reallocated_and_nothing_is_lost(monkeypatch):
    """A converging flow raises neighbour counts; with no spare capacity the list
    overflows inside the scan, the driver reallocates and continues from the last
    good state.  The result equals a run with ample capacity."""
    def converging_scene():
        scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.0, perturbation=0.0)
        x = np.asarray(scene.state.x)
        v = np.zeros((scene.state.n, 3))
        v[:, 0] = -0.5 * np.sin(2 * np.pi * x[:, 0])  # converges onto x = 0
        s = scene.state
        return Scene(make_state(x, v, s.m, s.u, s.h, alpha=s.alpha), scene.config, scene.params)

    reference = driver.run(converging_scene(), 0.06, chunk_steps=200)

    calls = []
    original = integrate.allocate_neighbours

    def tight(state, config, margin=1.3):
        calls.append(margin)
        return original(state, config, margin=1.0)  # exactly the current maximum count

    monkeypatch.setattr(integrate, "allocate_neighbours", tight)
    search_allocate = integrate.NeighbourSearch.allocate
    reallocations = []

    def counting_allocate(self, x, h, capacity=None, margin=1.3):
        nl = search_allocate(self, x, h, capacity=capacity, margin=margin)
        reallocations.append(nl.capacity)
        return nl

    monkeypatch.setattr(integrate.NeighbourSearch, "allocate", counting_allocate)
    result = driver.run(converging_scene(), 0.06, chunk_steps=200)
    assert len(reallocations) >= 2 and reallocations[-1] > reallocations[0]  # it overflowed and grew
    np.testing.assert_allclose(np.asarray(result.state.x), np.asarray(reference.state.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(result.state.u), np.asarray(reference.state.u), rtol=1e-12)


def test_nonfinite_state_stops_with_last_good_state(tmp_path, monkeypatch):
    """Inject a NaN into du/dt of particle 7 once the flow has started (Σv² > 1)."""
    original = integrate.compute_rates

    def poisoned(*args, **kwargs):
        r = original(*args, **kwargs)
        v = args[0]
        nan = jnp.where(jnp.sum(v * v) > 1.0, jnp.nan, 0.0)
        return eqx.tree_at(lambda q: q.dudt, r, r.dudt.at[7].add(nan))

    monkeypatch.setattr(integrate, "compute_rates", poisoned)
    scene = _small_sod()
    with pytest.raises(SimulationError) as info:
        driver.run(scene, 0.05, out_dir=tmp_path)
    err = info.value
    assert int(err.status.code) == NONFINITE
    assert int(err.status.particle) == 7 and int(err.status.step) > 1
    assert "non-finite" in str(err) and "particle 7" in str(err)
    last = err.last_good
    assert float(last.time) == pytest.approx(float(err.status.time)) and float(last.time) > 0
    assert all(np.all(np.isfinite(np.asarray(a))) for a in (last.x, last.v, last.u, last.h))
    snap = io.load_snapshot(err.snapshot)
    assert snap["time"] == pytest.approx(float(last.time))
    np.testing.assert_array_equal(snap["u"], np.asarray(last.u))


def test_time_step_collapse_is_reported():
    scene = _small_sod()
    with pytest.raises(SimulationError, match="time step fell below dt_min"):
        driver.run(scene, 0.05, dt_min=1.0)


def test_hooks_run_in_order_after_on_chunk_and_their_carry_is_continued():
    """A user hook sees init, every chunk after on_chunk, close; the carry it returns is
    the one the run continues from (here: n_builds raised by 1000 per chunk); on a failed
    check it gets ``fail`` with the last good state."""
    events, seen = [], []

    class Record(driver.Hook):
        def init(self, carry, scene):
            events.append(("init", float(carry.state.time)))

        def after_chunk(self, carry, scene):
            events.append(("chunk", float(carry.state.time)))
            return eqx.tree_at(lambda c: c.n_builds, carry, carry.n_builds + 1000)

        def close(self, carry, scene):
            events.append(("close", float(carry.state.time)))

        def fail(self, carry, scene):
            events.append(("fail", int(carry.status.code)))

    result = driver.run(_small_sod(), 0.02, chunk_steps=2, hooks=[Record()],
                        on_chunk=lambda c: seen.append((float(c.state.time), len(events))))
    chunks = [t for e, t in events if e == "chunk"]
    assert events[0] == ("init", 0.0) and events[-1] == ("close", float(result.state.time))
    assert len(chunks) == len(result.history) >= 2
    assert [t for t, _ in seen] == chunks
    assert [n for _, n in seen] == list(range(1, len(chunks) + 1))   # on_chunk before the hook
    assert int(result.carry.n_builds) >= 1000 * len(chunks)
    events.clear()
    with pytest.raises(SimulationError):
        driver.run(_small_sod(), 0.05, dt_min=1.0, hooks=[Record()])
    assert events == [("init", 0.0), ("fail", DT_COLLAPSE)]
    with pytest.raises(ValueError, match="hooks"):
        driver.run(_small_sod(), 0.02, hooks=[object()])


def test_run_rejects_bad_arguments_before_compiling():
    scene = _small_sod()
    with pytest.raises(ValueError, match="t_end"):
        driver.run(scene, -1.0)
    with pytest.raises(ValueError, match="chunk_steps"):
        driver.run(scene, 0.1, chunk_steps=0)


@pytest.mark.slow
def test_jaxmd_backend_gives_the_native_result():
    """The same 2D run with both neighbour backends: identical physics to round-off.
    Slow (25 s); the lists themselves are compared in the default run (test_neighbours.py)."""
    runs = []
    for backend in ("native", "jaxmd"):
        scene = periodic_box_scene(ndim=2, n_per_axis=12, v_rms=0.3, neighbour_backend=backend)
        runs.append(driver.run(scene, 0.03, chunk_steps=100))
    a, b = runs
    assert int(a.carry.n_steps) == int(b.carry.n_steps)
    np.testing.assert_allclose(np.asarray(b.state.x), np.asarray(a.state.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.state.u), np.asarray(a.state.u), rtol=1e-11)


@pytest.mark.slow
def test_jaxmd_run_continues_after_a_reallocation_with_a_new_cutoff():
    """h grows past the jax-md list's global cutoff within the first chunks (a 2D box
    with random velocities, 5-step chunks): the reallocated list has another cutoff, a
    static part of the carry, and the run compiles a chunk for it and ends as the native
    run does.  Slow (30-50 s: jax-md compiles its search)."""
    runs = {}
    for backend in ("native", "jaxmd"):
        scene = periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.3, neighbour_backend=backend)
        runs[backend] = driver.run(scene, 0.03, chunk_steps=5)
    assert runs["jaxmd"].carry.nl.aux.cutoff > integrate.prepare(scene).nl.aux.cutoff
    np.testing.assert_allclose(np.asarray(runs["jaxmd"].state.x), np.asarray(runs["native"].state.x), rtol=0,
                               atol=1e-12)


def test_progress_bar_reports_time_step_and_rate(capsys):
    driver.run(_small_sod(), 0.02, chunk_steps=5, progress=True)
    err = capsys.readouterr().err
    assert "particles_per_s" in err and "dt=" in err and "step=" in err


def test_runs_are_bit_identical_run_to_run():
    """Same inputs, same machine: the same bits (MHD with every term on, 2D)."""
    from spmhd_jax import setups

    def final():
        scene = setups.make_scene("orszag-tang", ndim=2, nx=16)
        s = driver.run(scene, 0.05, chunk_steps=7).state
        return [np.asarray(a) for a in (s.x, s.v, s.u, s.B, s.psi, s.h, s.alpha)]

    for a, b in zip(final(), final()):
        np.testing.assert_array_equal(a, b)


def test_donated_chunks_leave_the_scene_and_the_initial_carry_intact():
    """run's chunks reuse the carry's buffers (integrate.advance_in_place) but never the
    caller's: after a run from ``initial``, that carry and the scene are still readable,
    and the scene runs again to the same bits as the non-donating path (on_chunk given),
    across chunks with neighbour rebuilds (where XLA may return state.x and nl.x_build
    in one buffer)."""
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16)
    c0 = integrate.prepare(scene)
    donated = driver.run(scene, 0.05, chunk_steps=3, initial=c0)
    assert int(donated.carry.n_builds) > int(c0.n_builds) + 1
    for a in (c0.state.x, c0.nl.x_build, scene.state.x, scene.state.m):
        assert np.all(np.isfinite(np.asarray(a)))
    kept = driver.run(scene, 0.05, chunk_steps=3, on_chunk=lambda carry: None)
    for a, b in zip(jax.tree_util.tree_leaves(donated.carry), jax.tree_util.tree_leaves(kept.carry)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_run_does_not_depend_on_the_neighbour_skin():
    """The skin only decides when the list is rebuilt: every pair term vanishes beyond the
    kernel support, and the Courant signal speed takes only pairs inside it.  The 2D
    Orszag-Tang vortex (16², MHD) with skins 0.15 and 0.4: the same first Δt and the same
    state at t = 0.05 to round-off (measured 2e-16; before the signal speed was restricted
    to the support, Δt at t = 0 differed by 17 %)."""
    from spmhd_jax.setups import make_scene

    scene = make_scene("orszag-tang", ndim=2, nx=16)
    out = []
    for skin in (0.15, 0.4):
        s = Scene(scene.state, scene.config.replace(neighbour_skin=skin), scene.params, scene.meta)
        dt0 = float(integrate.prepare(s).dt)
        r = driver.run(s, 0.05, chunk_steps=10)
        out.append((dt0, int(r.carry.n_steps), np.asarray(r.state.x), np.asarray(r.state.B)))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-13)
    assert out[0][1] == out[1][1]
    np.testing.assert_allclose(out[0][2], out[1][2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0][3], out[1][3], rtol=0, atol=1e-12)


def test_rates_on_the_support_prefixes_equal_those_on_the_full_rows_bit_for_bit(monkeypatch):
    """The force pass visits each row's prefix of NeighbourSearch.support_prefix: just
    after a rebuild its near entries, eq. (3) of neighbours (here 56 of the 80 entries).
    The pairs left out lie outside the kernel supports and contribute exact zeros, so the
    rates of 3D MHD with cleaning, resistivity and the Borve correction, and the signal
    speed, are the same bits as on the full rows (skin pairs included).  Five steps of
    the integrator (rebuilding at most steps, the near prefixes used at least 3 times)
    give the state of a run on full rows to rounding: the two programs differ, and XLA's
    code for them may round a last bit differently (seen with the test suite's -O0 code
    generation: 4e-16 relative; bit for bit at the default -O3)."""
    from spmhd_jax import neighbours
    from spmhd_jax.rates import compute_rates, fluid_state

    scene = setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6)
    carry = integrate.prepare(scene)
    config, params, s = scene.config, scene.params, carry.state
    search = integrate.neighbour_search(config)
    assert search.near_margin == config.h_margin > 0
    nl = jax.jit(search.build)(s.x, s.h, carry.nl)
    nl, length, dens, _, _ = integrate.locate(s.x, s.h, s.m, nl, config, params)
    np.testing.assert_array_equal(np.asarray(length), np.asarray(nl.near_count))
    assert float(jnp.sum(length)) <= 0.7 * float(jnp.sum(nl.count))
    assert config.cleaning and config.resistivity != "none"
    fluid = fluid_state(s.u, s.B / dens.rho[:, None], dens, config, params)
    args = (s.v, s.u, s.alpha, s.alpha_B, s.psi, s.m, s.x, nl.idx, fluid, config, params)
    on_prefix = compute_rates(*args, length=length)
    on_full = compute_rates(*args)
    for name in ("dvdt", "dudt", "dwdt", "dpsidt", "divv", "divB", "divB_sym", "vsig"):
        np.testing.assert_array_equal(np.asarray(getattr(on_prefix, name)), np.asarray(getattr(on_full, name)),
                                      err_msg=name)

    def five_steps():
        # a fresh function: no trace cached before the monkeypatch is reused
        c = jax.jit(lambda st, nl0: integrate.run_steps(st, params, config, nl0, 5))(s, carry.nl)
        assert int(c.status.code) == 0 and int(c.n_builds) >= 3
        return [np.asarray(a) for a in (c.state.x, c.state.v, c.state.u, c.state.B, c.state.psi, c.state.h)]

    original = neighbours.NeighbourSearch.support_prefix
    used = []

    def spy(self, x, h, nl):   # records the steps that visit the near prefixes only
        length = original(self, x, h, nl)
        jax.debug.callback(lambda v: used.append(bool(v)), jnp.all(length == nl.near_count))
        return length

    monkeypatch.setattr(neighbours.NeighbourSearch, "support_prefix", spy)
    on_prefixes = five_steps()
    assert sum(used) >= 3, used
    monkeypatch.setattr(neighbours.NeighbourSearch, "support_prefix",
                        lambda self, x, h, nl: nl.listed)
    on_rows = five_steps()
    for a, b, name in zip(on_prefixes, on_rows, ("x", "v", "u", "B", "psi", "h")):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(a))), err_msg=name)


def test_density_solve_on_the_near_prefixes_and_its_fallback_to_the_whole_rows():
    """locate solves for h on the rows' near prefixes where (4) of neighbours holds at the
    guess: just after a build the same sums as on the whole rows (to 1e-13: the test
    suite's -O0 code generation rounds the two programs apart, at -O3 they agree bit for
    bit).  A list built at 0.9 h
    still covers the supports at h with its skin (1.15 × 0.9 > 1), but its near prefixes
    do not: the solve on them alone converges to a wrong h (off by 1e-3, 10 h_tol); locate
    sees that the solved h left the prefixes and solves again on the whole rows, giving
    the whole rows' h to rounding (the two solves are different programs)."""
    from spmhd_jax.density import solve_density

    scene = setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6)
    carry = integrate.prepare(scene)
    config, params, s = scene.config, scene.params, carry.state
    search = integrate.neighbour_search(config)
    locate = jax.jit(lambda x, h, nl: integrate.locate(x, h, s.m, nl, config, params))

    def solve(h0, nl, length=None):
        return solve_density(h0, s.m, params.hfact, s.x, nl.idx, config.box, config.kernel_fn, config.ndim,
                             config.h_tol, config.h_max_iter, length=length)

    nl = jax.jit(search.build)(s.x, s.h, carry.nl)
    nl, _, dens, _, rebuilt = locate(s.x, s.h, nl)
    assert not bool(rebuilt) and bool(search.near_covers(s.x, s.h, nl))
    whole = solve(s.h, nl)
    for name in ("h", "rho", "omega"):   # the same sums; the two programs may round a last bit apart
        np.testing.assert_allclose(np.asarray(getattr(dens, name)), np.asarray(getattr(whole, name)), rtol=1e-13,
                                   err_msg=name)

    h0 = 0.9 * s.h
    nl = jax.jit(search.build)(s.x, h0, carry.nl)
    nl, _, dens, stale, rebuilt = locate(s.x, h0, nl)
    assert not bool(rebuilt) and not bool(stale) and bool(dens.converged)
    whole = solve(h0, nl)
    np.testing.assert_allclose(np.asarray(dens.h), np.asarray(whole.h), rtol=1e-12)
    assert float(jnp.max(whole.h / h0)) > 1.05
    on_prefix = solve(h0, nl, nl.near_count)
    assert float(jnp.max(jnp.abs(on_prefix.h / whole.h - 1))) > 5e-4   # 10 h_tol (measured 9.8e-4)


@pytest.mark.slow
def test_blocked_pair_loops_give_the_same_bits_and_gradients(monkeypatch):
    """The force and density passes visit the particles in blocks
    (operators.blocked_neighbour_loop; one block below operators.BLOCK particles).  With
    blocks of 500 (three and a shifted last one overlapping its neighbour) three steps of
    3D MHD with cleaning and resistivity give the one-block state to rounding (1e-12
    relative to each field's scale), and so does the reverse-mode derivative of the
    magnetic energy with respect to alpha_B.  (Forward mode is left out: the time step's
    minimum over the lattice's tied particles makes a directional derivative depend on
    which of them a last bit picks.)"""
    from spmhd_jax import diagnostics, operators

    scene = setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6)
    state0 = integrate.prepare(scene).state
    config = scene.config
    nl = integrate.allocate_neighbours(state0, config)
    assert state0.n == 1536 and state0.n < operators.BLOCK

    def e_mag(params):
        c = integrate.run_steps(state0, params, config, nl, 3)
        return diagnostics.magnetic_energy(c.state, c.fluid, params), c

    def measured():
        (e, c), g = jax.jit(jax.value_and_grad(e_mag, has_aux=True))(scene.params)
        assert int(c.status.code) == 0
        return [np.asarray(a) for a in (c.state.x, c.state.v, c.state.u, c.state.B, c.state.psi, c.state.h,
                                        e, g.alpha_B)]

    one = measured()
    monkeypatch.setattr(operators, "BLOCK", 500)
    blocked = measured()
    # the same sums term by term; XLA's code for another array length may round a last
    # bit differently (seen: 6.5e-16 relative in x)
    for a, b, name in zip(one, blocked, ("x", "v", "u", "B", "psi", "h", "E_mag", "dE/dalpha_B")):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(a))), err_msg=name)
    assert float(one[7]) != 0.0


def test_density_guess_from_the_continuity_equation():
    """The density solve starts each step from ``integrate.predicted_h``: h exp(Δt ∇·v/d),
    ∇·v of the step's first rates.  On the 2D Orszag-Tang vortex (32², a few steps in)
    that guess is more than 5x closer to the solved h at the drifted positions than the
    old h, the solve from it needs fewer Newton iterations, and it ends at the same h to
    the solve's accuracy h_tol² (the root does not depend on the guess; measured 1.4e-9
    relative).  The exponent is
    bounded by ±0.2 and a non-finite ∇·v leaves h as it is (the guess is not where a
    failure is reported)."""
    from spmhd_jax.density import solve_density

    scene = setups.make_scene("orszag-tang", ndim=2, nx=32)
    config, params = scene.config, scene.params
    carry = integrate.advance(integrate.prepare(scene), params, 1e9, 0.0, config, 4)
    s, r, dt = carry.state, carry.rates, carry.dt
    x_new = config.box.wrap(s.x + dt * (s.v + 0.5 * dt * r.dvdt)[:, :2])

    def solve(h0):
        return solve_density(h0, s.m, params.hfact, x_new, carry.nl.idx, config.box, config.kernel_fn, 2,
                             config.h_tol, config.h_max_iter)

    guess = integrate.predicted_h(s.h, r.divv, dt, 2)
    from_old, from_guess = solve(s.h), solve(guess)
    err = lambda h0: float(jnp.max(jnp.abs(h0 - from_old.h) / from_old.h))
    assert err(guess) < 0.2 * err(s.h), (err(guess), err(s.h))
    assert int(from_guess.n_iter) < int(from_old.n_iter)
    np.testing.assert_allclose(np.asarray(from_guess.h), np.asarray(from_old.h), rtol=config.h_tol ** 2)
    h = jnp.ones(3)
    bounded = integrate.predicted_h(h, jnp.array([1e3, -1e3, jnp.nan]), 1.0, 2)
    np.testing.assert_allclose(np.asarray(bounded), [np.exp(0.2), np.exp(-0.2), 1.0], rtol=1e-15)
