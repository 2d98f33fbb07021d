"""Projection divergence cleaning (``spmhd_jax.projection``): B = B* - G(φ), D(G(φ)) = D(B*),
D the difference ∇·B the code measures, G its adjoint symmetric gradient.

Scenes: the 2D Orszag-Tang vortex at 24² (576 particles, no cleaning) run for 3 steps
from its lattice (t = 0.021), and the divergence-advection blob on a 24² lattice.
Norms: ‖f‖ = (Σ V f²/Σ V)^½ with V = m/ρ; "non-uniform part" is f minus its volume mean;
E_mag = Σ m |B|²/(2μ0ρ).  Measured figures (this machine, float64) are in each docstring.
"""
import dataclasses
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tight_h

from spmhd_jax import driver, integrate, operators, ordering, projection, setups

T_OT = 0.021         # 3 steps of the 24² Orszag-Tang run


@pytest.fixture(scope="module")
def ot_runs():
    """The Orszag-Tang run to T_OT in one-step chunks, without and with ``project_every=1``."""
    scene = tight_h(setups.make_scene("orszag-tang", ndim=2, nx=24, cleaning=False))
    return (scene, driver.run(scene, T_OT, chunk_steps=1),
            driver.run(scene, T_OT, chunk_steps=1, project_every=1))


@pytest.fixture(scope="module")
def blob():
    return tight_h(setups.make_scene("divergence-advection", nx=24))


def _vnorm(carry, f):
    vol = carry.state.m / carry.fluid.rho
    return float(jnp.sqrt(jnp.sum(vol * f * f) / jnp.sum(vol)))


def _non_uniform(carry, f):
    vol = carry.state.m / carry.fluid.rho
    return f - jnp.sum(vol * f) / jnp.sum(vol)


def _e_mag(carry, B):
    return float(jnp.sum(carry.state.m / carry.fluid.rho * jnp.sum(B * B, axis=1))) / 2


@partial(jax.jit, static_argnames=("config",))
def _pair_products(f, g, A, m, x, idx, fluid, config):
    vol = m / fluid.rho
    ip = lambda a, b: jnp.sum(vol * a * b)
    D = lambda B_t: projection.difference_divergence(B_t, m, x, idx, fluid, config)
    G = lambda p: projection.symmetric_gradient(p, m, x, idx, fluid, config)
    L = lambda p: projection.laplacian(p, m, x, idx, fluid, config)
    G1 = G(jnp.ones_like(f))
    return dict(divB=D(fluid.B.T[:2]), fDA=ip(f, D(A)), GfA=jnp.sum(vol * jnp.sum(G(f) * A, axis=0)),
                fLg=ip(f, L(g)), Lfg=ip(L(f), g), fLf=ip(f, L(f)),
                G1=jnp.sqrt(jnp.sum(vol * jnp.sum(G1 * G1, axis=0)) / jnp.sum(vol)))


def test_operators_are_adjoint_and_the_laplacian_symmetric(ot_runs):
    """On the evolved (disordered) Orszag-Tang particles, with random f, g, A:
    D is the code's ∇·B (|D(B) - Rates.divB| ≤ 1e-12 max|divB|; measured 0: the same sum);
    <f, D A> = -<G f, A> and <f, L g> = <L f, g> to 1e-12 relative (measured below 1e-16);
    <f, L f> < 0 (-L positive semi-definite); ‖G(1)‖ > 1e-2 off the lattice (measured 0.13,
    against 1/h = 20: the constant is not in ker G)."""
    scene, base, _ = ot_runs
    c = base.carry
    rng = np.random.default_rng(0)
    f, g = (jnp.asarray(rng.standard_normal(c.state.n)) for _ in range(2))
    A = jnp.asarray(rng.standard_normal((2, c.state.n)))
    r = _pair_products(f, g, A, c.state.m, c.state.x, c.nl.idx, c.fluid, scene.config)
    r = {k: np.asarray(v) for k, v in r.items()}
    assert np.max(np.abs(r["divB"] - np.asarray(c.rates.divB))) <= 1e-12 * np.max(np.abs(r["divB"]))
    assert abs(r["fDA"] + r["GfA"]) <= 1e-12 * (abs(r["fDA"]) + abs(r["GfA"])), r
    assert abs(r["fLg"] - r["Lfg"]) <= 1e-12 * (abs(r["fLg"]) + abs(r["Lfg"])), r
    assert r["fLf"] < 0
    assert r["G1"] > 1e-2, r["G1"]


@partial(jax.jit, static_argnames=("config",))
def _weighted_and_loops(phi, m, x, idx, fluid, config):
    f = fluid
    wts = projection.pair_weights(m, x, idx, f, config)
    loops = operators.difference_divergence(operators.symmetric_gradient(phi, m, x, idx, f.h, f.omega, f.rho, config),
                                            m, x, idx, f.h, f.omega, f.rho, config)
    unit = jax.vmap(lambda e: projection.weighted_divergence(wts, projection.weighted_gradient(wts, e)))
    return dict(weighted=projection.weighted_divergence(wts, projection.weighted_gradient(wts, phi)), loops=loops,
                diag_weights=projection.weighted_diagonal(wts, m / f.rho),
                diag_loop=projection.laplacian_diagonal(m, x, idx, f, config),
                diag_unit=jnp.diagonal(unit(jnp.eye(m.shape[0]))), count=wts.count)


def test_pair_weights_operator_and_diagonal(ot_runs):
    """On the evolved Orszag-Tang particles (576): L from the pair weights equals the pair
    loops' D∘G to 1e-12 relative (measured 4e-16), and the diagonal of L from its formula
    (``PairWeights``; from the weights and in a pair loop) equals the diagonal of the
    matrix whose columns are L applied to the unit vectors, to 1e-12 (measured 8e-16)."""
    scene, base, _ = ot_runs
    c = base.carry
    phi = jnp.asarray(np.random.default_rng(1).standard_normal(c.state.n))
    r = {k: np.asarray(v) for k, v in _weighted_and_loops(phi, c.state.m, c.state.x, c.nl.idx, c.fluid,
                                                           scene.config).items()}
    assert 0 < r["count"] <= c.nl.capacity
    assert np.max(np.abs(r["weighted"] - r["loops"])) <= 1e-12 * np.max(np.abs(r["loops"]))
    assert np.all(r["diag_unit"] < 0)
    for key in ("diag_weights", "diag_loop"):
        assert np.max(np.abs(r[key] - r["diag_unit"])) <= 1e-12 * np.max(np.abs(r["diag_unit"])), key


def test_weights_budget_fallback_and_mixed_precision(ot_runs, monkeypatch):
    """Above ``WEIGHTS_BUDGET`` the solve evaluates D and G by their pair loops: the same
    projection as float64 CG on the pair weights (``mixed=False``: B to 1e-8 of max|B|,
    measured 3e-10, round-off carried through CG to 1e-6; the same iteration count).  The
    default float32 iterations with float64 residual updates reach the same tolerance on
    the true residual (measured 3.7e-7 and 4.3e-7 of ‖D(B*)‖'s non-uniform part against
    1e-6) and the same field to 1e-6 of max|B|, in at most 5 % more iterations."""
    scene, base, _ = ot_runs
    c = base.carry
    fluid = eqx.tree_at(lambda f: f.B, c.fluid, c.state.B)
    args = (c.state.m, c.state.x, c.nl.idx, fluid, scene.config, 1e-6, 1000)
    B, _, div0, div1, it = projection.solve(*args, mixed=False)
    B_mixed, _, _, div1_mixed, it_mixed = projection.solve(*args)
    monkeypatch.setattr(projection, "WEIGHTS_BUDGET", 0)
    B_loops, _, _, _, it_loops = projection.solve(*args)
    assert int(it) == int(it_loops)
    assert float(jnp.max(jnp.abs(B - B_loops))) <= 1e-8 * float(jnp.max(jnp.abs(B)))
    for d in (div1, div1_mixed):
        assert _vnorm(c, _non_uniform(c, d)) <= 1e-6 * _vnorm(c, _non_uniform(c, div0))
    assert float(jnp.max(jnp.abs(B_mixed - B))) <= 1e-6 * float(jnp.max(jnp.abs(B)))
    assert int(it_mixed) <= 1.05 * int(it)


def test_warm_start_and_eps_tol(ot_runs):
    """``phi0``: the converged φ as guess needs 0 iterations; a random guess (scaled to its
    optimum, ``solve``) still converges, at most 2× the iterations from none (measured 444
    against 290: the guess's error in the slowly converging modes).  ``eps_tol``: CG stops
    once ‖∇·B‖_V ≤ eps_tol ‖|B|/h‖_V, before the relative tolerance (``exact=True``, so that
    the residual is the whole ∇·B: measured 11 against 378 iterations with eps_tol = 1e-4,
    tol = 1e-10)."""
    scene, base, _ = ot_runs
    c = base.carry
    _, cold = projection.project_carry(c, scene.params, scene.config)
    _, warm = projection.project_carry(c, scene.params, scene.config, phi0=cold.phi)
    assert int(warm.iterations) == 0 and float(warm.residual) <= 1e-9
    noise = jnp.asarray(np.random.default_rng(2).standard_normal(c.state.n))
    _, noisy = projection.project_carry(c, scene.params, scene.config, phi0=noise)
    assert int(noisy.iterations) <= 2 * int(cold.iterations) and float(noisy.residual) <= 1e-9
    # exact=True: the CG residual is the whole D(B)
    _, exact = projection.project_carry(c, scene.params, scene.config, exact=True)
    _, loose = projection.project_carry(c, scene.params, scene.config, exact=True, eps_tol=1e-4)
    st, vol = c.state, c.state.m / c.fluid.rho
    B_h = jnp.sqrt(jnp.sum(vol * jnp.sum(st.B * st.B, axis=1) / c.fluid.h ** 2) / jnp.sum(vol))
    assert 0 < int(loose.iterations) < int(exact.iterations)
    assert float(loose.divB_after) <= 1e-4 * float(B_h) < float(loose.divB_before)


def test_blob_divergence_removed(blob):
    """Divergence-advection blob (24² lattice, ∇·B of the blob real): one ``project``
    (tol 1e-10) brings the CG residual to ≤ 1e-10 (measured 9.7e-11, 88 CG iterations),
    the whole ‖D(B)‖ down by ≥ 1e8 (measured 0.23 → 2.2e-11: on a lattice G(1) = 0 and
    the mean-free projection is the exact one) and the mean ε = h|∇·B|/|B| by ≥ 1e8
    (measured 2.2e-2 → 6.2e-12); E_mag falls (measured by 1.8 %: the gradient part of
    the blob); B_z is untouched (bit for bit) and ψ/c_h reset to zero."""
    scene = blob
    with_psi = dataclasses.replace(scene.state, psi=jnp.full_like(scene.state.m, 0.5))
    state, info = projection.project(with_psi, scene.params, scene.config)
    assert float(info.residual) <= 1e-10
    assert float(info.divB_after) <= 1e-8 * float(info.divB_before), info
    assert float(info.eps_mean_after) <= 1e-8 * float(info.eps_mean_before), info
    assert float(info.E_mag_after) < float(info.E_mag_before)
    assert np.array_equal(np.asarray(state.B[:, 2]), np.asarray(scene.state.B[:, 2]))
    assert not np.any(np.asarray(state.psi))


def test_evolved_orszag_tang(ot_runs):
    """Orszag-Tang after 3 steps (∇·B ≠ 0 from the evolution), ``project_carry`` (tol 1e-10):
    the non-uniform part of D(B) falls by ≥ 1e8 (290 Jacobi-preconditioned CG iterations);
    the whole ‖D(B)‖ by ≥ 2, only down to its volume mean (measured 6.2e-3 → 5.8e-4, the
    mean ε 1.2e-3 → 1.3e-4), at an E_mag loss ≤ 1e-5 (measured 4.4e-6), with E_mag(B*) =
    E_mag(B) + E_mag(B* - B) to 1e-9 relative.  The refreshed carry's Rates.divB is the
    projected field's (uniform to 1e-8 max|D(B*)|).  Projecting again changes B by
    ≤ 1e-9 max|B| (measured 1.2e-12 absolute).  ``exact=True`` makes ‖D(B)‖ fall by ≥ 1e8
    (measured 9.3e-11, 378 iterations, CG deflated by the constant) but removes ≥ 100× more magnetic energy (measured
    2.1 %): the large-scale field along G(1), the reason it is not the default."""
    scene, base, _ = ot_runs
    c = base.carry
    new, info = projection.project_carry(c, scene.params, scene.config)
    div0 = projection.difference_divergence(c.state.B.T[:2], c.state.m, c.state.x, c.nl.idx, c.fluid, scene.config)
    assert float(info.residual) <= 1e-9
    assert _vnorm(c, _non_uniform(c, new.rates.divB)) <= 1e-8 * _vnorm(c, _non_uniform(c, div0))
    assert float(info.divB_after) < 0.5 * float(info.divB_before), info
    assert float(jnp.max(jnp.abs(new.rates.divB - new.rates.divB.mean()))) <= 1e-8 * float(jnp.max(jnp.abs(div0)))
    dE = 1 - float(info.E_mag_after) / float(info.E_mag_before)
    assert 0 <= dE <= 1e-5, dE
    assert int(new.status.code) == 0 and int(new.n_steps) == int(c.n_steps)
    twice, _ = projection.project_carry(new, scene.params, scene.config)
    change = float(jnp.max(jnp.abs(twice.state.B - new.state.B)))
    assert change <= 1e-9 * float(jnp.max(jnp.abs(new.state.B))), change
    exact, info_exact = projection.project_carry(c, scene.params, scene.config, exact=True)
    assert float(info_exact.divB_after) <= 1e-8 * float(info_exact.divB_before), info_exact
    dE_exact = 1 - float(info_exact.E_mag_after) / float(info_exact.E_mag_before)
    assert dE_exact > 100 * dE, (dE_exact, dE)
    for B in (new.state.B, exact.state.B):
        assert abs(_e_mag(c, c.state.B) - _e_mag(c, B) - _e_mag(c, c.state.B - B)) <= 1e-9 * _e_mag(c, c.state.B)


def test_divergence_free_field_unchanged(ot_runs):
    """The lattice Orszag-Tang field is divergence-free to round-off (‖D(B*)‖ = 3.6e-16):
    ``project_carry`` returns it bit for bit, after 0 CG iterations (the round-off floor)."""
    scene, _, _ = ot_runs
    carry0 = integrate.prepare(scene)
    new, info = projection.project_carry(carry0, scene.params, scene.config)
    assert np.array_equal(np.asarray(new.state.B), np.asarray(carry0.state.B))
    assert float(info.divB_before) < 1e-14
    assert int(info.iterations) == 0


def test_run_with_project_every(ot_runs):
    """Orszag-Tang to t = 0.021 (3 one-step chunks) with ``project_every=1``: the mean ε
    after each step (history rows, taken before that chunk's projection) averages ≤ 0.6 of
    the run without projection after the first step (measured 6.2e-4 against 1.25e-3:
    0.50; equal at the first: the lattice start is divergence-free); the steps and times
    are the same and E_mag stays within 1e-3 of the unprojected run's (measured +2.4e-4).
    ``RunResult.projections`` has one row per chunk, each lowering the mean ε (measured
    8.4e-4 → 2.7e-4 at the first; ``driver.PROJECTION_OPTIONS``: tol 1e-3, mean-free)."""
    _, base, proj = ot_runs
    eps = lambda r: np.array([h["divB_mean"] for h in r.history])
    e0, e1 = eps(base), eps(proj)
    assert len(e0) == len(e1) == int(base.carry.n_steps) == int(proj.carry.n_steps)
    assert e1[0] == pytest.approx(e0[0], rel=1e-12)
    assert e1[1:].mean() <= 0.6 * e0[1:].mean(), (e0, e1)
    assert float(proj.state.time) == float(base.state.time)
    E0, E1 = base.history[-1]["E_mag"], proj.history[-1]["E_mag"]
    assert abs(E1 / E0 - 1) < 1e-3, (E0, E1)
    assert [p["step"] for p in proj.projections] == [h["step"] for h in proj.history]
    for p in proj.projections[1:]:
        assert p["iterations"] > 0 and p["eps_mean_after"] < p["eps_mean_before"]


def test_projection_hook_carries_phi_by_id(ot_runs):
    """``driver.Projection`` starts CG from the last projection's φ, matched by particle
    id: projecting the same state again with its particles in reverse order takes 0
    iterations (the guess is the solution, and ‖∇·B‖ after is the first projection's to
    1e-6) where the first took 100 or more (measured 214, tol 1e-6)."""
    scene, base, _ = ot_runs
    c = base.carry
    hook = driver.Projection(dict(tol=1e-6))
    hook.after_chunk(c, scene)
    state = ordering.permute(c.state, jnp.arange(c.state.n - 1, -1, -1, dtype=jnp.int32))
    reversed_carry = integrate.start_compiled(state, scene.params, scene.config,
                                              integrate.allocate_neighbours(state, scene.config))
    hook.after_chunk(reversed_carry, scene)
    first, second = hook.rows
    assert first["iterations"] >= 100, first
    assert second["iterations"] == 0, second
    assert second["divB_after"] == pytest.approx(first["divB_after"], rel=1e-6)


def test_gradient_of_projected_magnetic_energy(blob):
    """d E_mag(projected B) / d(amplitude a of the blob's B_x, h_fact) by jax.grad through the
    density solve and the CG solve (implicit differentiation), against central differences
    (steps 1e-3 in a, 1e-5 in h_fact; float64; CG tol 1e-12): agreement to 1e-6 relative
    in a (measured 5.8e-13: E_mag is quadratic in a) and 1e-7 in h_fact (measured 2.9e-9,
    the O(δ²) truncation: 2.5e-7 at δ = 1e-4)."""
    scene = blob
    state0 = scene.state
    nl = integrate.allocate_neighbours(state0, scene.config)
    Bx = state0.B[:, 0]

    def e_after(a, hfact):
        params = eqx.tree_at(lambda p: p.hfact, scene.params, hfact)
        state = eqx.tree_at(lambda s: s.B, state0, state0.B.at[:, 0].set(a * Bx))
        return projection.project(state, params, scene.config, nl, tol=1e-12)[1].E_mag_after

    a0, hf0 = 1.0, float(scene.params.hfact)
    ga, gh = jax.grad(e_after, argnums=(0, 1))(jnp.asarray(a0), scene.params.hfact)
    fd_a = (float(e_after(a0 + 1e-3, hf0)) - float(e_after(a0 - 1e-3, hf0))) / 2e-3
    fd_h = (float(e_after(a0, hf0 + 1e-5)) - float(e_after(a0, hf0 - 1e-5))) / 2e-5
    assert float(ga) == pytest.approx(fd_a, rel=1e-6)
    assert float(gh) == pytest.approx(fd_h, rel=1e-7)


def test_bad_inputs_raise(blob, ot_runs):
    """tol outside (0, 1), maxiter not a positive int, a config without MHD, a bad
    ``project_every`` and bad ``projection_options`` (an unknown key, a bad value, given
    without ``project_every``) raise ValueError naming the parameter, before any
    compilation."""
    scene = blob
    ot_scene, base, _ = ot_runs
    for kwargs, name in ((dict(tol=0.0), "tol"), (dict(tol=1.5), "tol"), (dict(tol=float("nan")), "tol"),
                         (dict(maxiter=0), "maxiter"), (dict(maxiter=2.5), "maxiter"),
                         (dict(eps_tol=-1.0), "eps_tol"), (dict(phi0=jnp.zeros(3)), "phi0")):
        with pytest.raises(ValueError, match=name):
            projection.project(scene.state, scene.params, scene.config, **kwargs)
        with pytest.raises(ValueError, match=name):
            projection.project_carry(base.carry, ot_scene.params, ot_scene.config, **kwargs)
    with pytest.raises(ValueError, match="mhd"):
        projection.project(scene.state, scene.params, scene.config.replace(mhd=False))
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="project_every"):
            driver.run(scene, 0.1, project_every=bad)
    for kwargs, name in ((dict(project_every=1, projection_options=dict(tolerance=1e-3)), "tolerance"),
                         (dict(project_every=1, projection_options=dict(tol=2.0)), "tol"),
                         (dict(project_every=1, projection_options=dict(exact=1)), "exact"),
                         (dict(projection_options=dict(tol=1e-3)), "project_every")):
        with pytest.raises(ValueError, match=name):
            driver.run(scene, 0.1, **kwargs)


def test_benchmark_quick(tmp_path, monkeypatch, capsys):
    """``python -m benchmarks.projection --quick`` runs, prints its table and writes rows
    with the figures of each size and mode (measured, not asserted, but consistent)."""
    import json

    from benchmarks import projection as bench

    monkeypatch.setenv("SPMHD_BENCH_RESULTS", str(tmp_path))
    assert bench.main(["--quick"]) == 0
    assert "divB after/before" in capsys.readouterr().out
    rows = json.loads((tmp_path / "projection.json").read_text())["rows"]
    assert [(r["n"], r["exact"]) for r in rows] == [(16, False), (16, True)]
    for r in rows:
        assert r["iterations"] > 0 and r["cost_in_steps"] > 0
        assert 0 < r["divb_reduction"] < 1 and 0 < r["emag_ratio"] <= 1
