"""Euler potentials and the vector potential (physics.potentials; review §3.3, §3.4)."""
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tight_h

from spmhd_jax import diagnostics, driver, integrate
from spmhd_jax.config import Config, default_params
from spmhd_jax.physics.potentials import potential_field
from spmhd_jax.scene import Scene
from spmhd_jax.setups import make_scene
from spmhd_jax.setups.lattice import make_lattice
from spmhd_jax.state import make_state

TWO_PI = 2 * np.pi


def lattice_scene(ndim, nx, induction, potential, v=None, perturbation=0.0, **config_kwargs):
    """Uniform ρ = 1, P = 1 periodic unit box with the given potentials."""
    lat = make_lattice("cubic", (0.0,) * ndim, (1.0,) * ndim, 1.0 / nx, perturbation=perturbation / nx, seed=3)
    config = Config(box=lat.box, mhd=True, induction=induction, cleaning=False, resistivity="none", **config_kwargs)
    params = default_params(config)
    pot = potential(lat.x)
    v = np.zeros((lat.n, 3)) if v is None else v(lat.x)
    state = make_state(lat.x, v, np.full(lat.n, 1.0 / lat.n), 1.5, float(params.hfact) / nx, potential=pot)
    return Scene(state, config, params)


def reconstructed_field(scene):
    return integrate.prepare(scene)


def ot_potential(x):
    """A_z of the Orszag-Tang field B = (-sin 2πy, sin 4πx, 0) (B0 = 1)."""
    return np.cos(2 * TWO_PI * x[:, 0]) / (2 * TWO_PI) + np.cos(TWO_PI * x[:, 1]) / TWO_PI


def ot_field(x):
    return np.stack([-np.sin(TWO_PI * x[:, 1]), np.sin(2 * TWO_PI * x[:, 0]), 0 * x[:, 0]], 1)


@pytest.mark.parametrize("induction", ["euler_potentials", "vector_potential"])
def test_planar_field_reconstructed_from_A_z_converges(induction):
    """B = ∇α_E × ẑ (α_E = A_z) and B = ∇×(A_z ẑ) reproduce the Orszag-Tang field on a
    square lattice; the max error falls at second order (measured 32²: 3.3e-2,
    64²: 8.6e-3 of |B| ≤ 1)."""
    col = 0 if induction == "euler_potentials" else 2
    errs = []
    for nx in (32, 64):
        def pot(x):
            p = np.zeros((len(x), 3))
            p[:, col] = ot_potential(x)
            return p
        c = reconstructed_field(lattice_scene(2, nx, induction, pot))
        errs.append(float(np.max(np.abs(np.asarray(c.state.B) - ot_field(np.asarray(c.state.x))))))
    assert errs[0] < 0.04
    assert errs[1] < errs[0] / 3.5, errs


def test_euler_background_represents_a_uniform_field_in_a_periodic_box():
    """α_E = B0 y (G_α = (0, B0, 0)) and β_E = z (2D default): B = (B0, 0, 0); the carried
    parts are zero.  On the lattice the difference estimate of the linear part is exact to
    the kernel's normalisation (measured 1.4e-4 relative); in 3D with G_β = ẑ set by hand."""
    B0 = 0.7
    for ndim, background in ((2, ((0.0, B0, 0.0), (0.0, 0.0, 1.0))), (3, ((0.0, B0, 0.0), (0.0, 0.0, 1.0)))):
        scene = lattice_scene(ndim, 12, "euler_potentials", lambda x: np.zeros((len(x), 3)),
                              euler_background=background)
        B = np.asarray(reconstructed_field(scene).state.B)
        np.testing.assert_allclose(B[:, 0], B0, rtol=1e-3)
        assert np.max(np.abs(B[:, 1:])) < 1e-12 * B0


def test_default_euler_background_is_beta_equals_z_in_2d_only():
    box2 = make_lattice("cubic", (0, 0), (1, 1), 0.25).box
    box3 = make_lattice("cubic", (0, 0, 0), (1, 1, 1), 0.25).box
    kw = dict(mhd=True, induction="euler_potentials", cleaning=False, resistivity="none")
    assert Config(box=box2, **kw).euler_background == ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    assert Config(box=box3, **kw).euler_background == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_euler_potentials_are_advected_with_their_background():
    """dα̃/dt = -G_α·v: with α_E = B0 y the carried part changes as -B0 v_y, so the full
    potential stays on each particle."""
    B0 = 0.5
    scene = lattice_scene(2, 12, "euler_potentials", lambda x: np.zeros((len(x), 3)),
                          v=lambda x: np.stack([0.3 + 0 * x[:, 0], 0.1 * np.sin(TWO_PI * x[:, 0]), 0.2 + 0 * x[:, 0]], 1),
                          euler_background=((0.0, B0, 0.0), (0.0, 0.0, 1.0)))
    c = integrate.prepare(scene)
    v = np.asarray(scene.state.v)
    np.testing.assert_allclose(np.asarray(c.rates.dwdt[:, 0]), -B0 * v[:, 1], atol=1e-15)
    np.testing.assert_allclose(np.asarray(c.rates.dwdt[:, 1]), -v[:, 2], atol=1e-15)   # β_E = z: -v_z
    np.testing.assert_array_equal(np.asarray(c.rates.dwdt[:, 2]), 0.0)


def test_vector_potential_rate_sign():
    """dA^i/dt = -A^j ∂_i v^j: uniform A = (0, A0, 0) in the shear v = (0, V sin kx, 0) gives
    dA_x/dt = -A0 V k cos kx and dA_y/dt = dA_z/dt = 0 (3D lattice, the difference
    estimate of ∂_x v_y, which the kernel smoothing underestimates by 3.1 % at 16 particles
    per wavelength)."""
    A0, V, k = 0.3, 0.2, TWO_PI
    scene = lattice_scene(3, 16, "vector_potential", lambda x: np.tile([0.0, A0, 0.0], (len(x), 1)),
                          v=lambda x: np.stack([0 * x[:, 0], V * np.sin(k * x[:, 0]), 0 * x[:, 0]], 1))
    c = integrate.prepare(scene)
    x = np.asarray(c.state.x)
    dA = np.asarray(c.rates.dwdt)
    scale = A0 * V * k
    assert np.max(np.abs(dA[:, 0] + scale * np.cos(k * x[:, 0]))) < 0.04 * scale
    assert np.max(np.abs(dA[:, 1:])) < 1e-12 * scale


def test_vector_potential_curl_is_the_field_in_3d():
    """B = ∇×A for A = (sin 2πz, sin 2πx, cos 2πy)/(2π): B = (-sin 2πy, cos 2πz, cos 2πx),
    max error < 4 % of |B| ≤ 1 on a 16³ lattice (M4; measured 3.1 %)."""
    def pot(x):
        return np.stack([np.sin(TWO_PI * x[:, 2]), np.sin(TWO_PI * x[:, 0]), np.cos(TWO_PI * x[:, 1])], 1) / TWO_PI

    c = reconstructed_field(lattice_scene(3, 16, "vector_potential", pot))
    x = np.asarray(c.state.x)
    exact = np.stack([-np.sin(TWO_PI * x[:, 1]), np.cos(TWO_PI * x[:, 2]), np.cos(TWO_PI * x[:, 0])], 1)
    assert np.max(np.abs(np.asarray(c.state.B) - exact)) < 0.04


def loop_divergence(scene, t_end):
    """Median ε_divB over the particles inside the loop (|B| > 1 % of its maximum) at 0
    and at ``t_end``, and E_mag(t_end)/E_mag(0)."""
    def eps_and_energy(c):
        eps = np.asarray(diagnostics.divb_error(c.state, c.fluid, c.rates))
        B = np.sqrt(np.sum(np.asarray(c.state.B) ** 2, axis=1))
        return float(np.median(eps[B > 0.01 * B.max()])), float(diagnostics.magnetic_energy(c.state, c.fluid, scene.params))

    e0, E0 = eps_and_energy(integrate.prepare(scene))
    e1, E1 = eps_and_energy(driver.run(scene, t_end, chunk_steps=50).carry)
    return e0, e1, E1 / E0


def test_current_loop_euler_potentials_keep_divB_at_truncation_level():
    """Current loop (32 × 16, t = 0.5, advected with v = (2, 1)).  With Euler potentials the
    difference-estimate ∇·B of ∇α_E × ẑ is zero by the lattice's symmetry at t = 0 and stays
    at the level set by the particles' small displacements by the loop's own forces
    (measured median ε_divB 7e-17 → 5.8e-9; E_mag kept to 1e-6); the induction equation
    without cleaning carries the SPH divergence of the analytic field, 2.2e-2 from the start."""
    e0, e1, ratio = loop_divergence(make_scene("current-loop", nx=32, induction="euler_potentials"), 0.5)
    assert e0 < 1e-12
    assert e1 < 1e-6
    assert abs(ratio - 1) < 1e-5
    b0, b1, _ = loop_divergence(make_scene("current-loop", nx=32, cleaning=False), 0.5)
    assert b0 > 1e-2 and b1 > 1e-2


def test_euler_potentials_cannot_represent_resistive_diffusion():
    """The documented limitation (Brandenburg 2010; review §3.3).  α_E = sin(kx)/k and
    β_E = z + sin(k(x+y))/k give B_z = cos kx cos(kx+ky) = ½[cos(2kx+ky) + cos ky].  Resistive
    diffusion of B for ηk²t = ½ damps the two modes by e^{-5/2} and e^{-1/2}; diffusing the
    potentials instead (α by e^{-1/2}, β̃ by e^{-1}) damps both by e^{-3/2}.  The field the
    code reconstructs from the diffused potentials (32² lattice) matches that product
    (the representation is right) and misses the resistive field by far more than its
    truncation error (measured: 5.6e-3 against the product, 0.27 max against resistive)."""
    k = TWO_PI
    decay = 0.5   # η k² t

    def pot(a_damp, b_damp):
        return lambda x: np.stack([a_damp * np.sin(k * x[:, 0]) / k, b_damp * np.sin(k * (x[:, 0] + x[:, 1])) / k,
                                   0 * x[:, 0]], 1)

    c = reconstructed_field(lattice_scene(2, 32, "euler_potentials", pot(np.exp(-decay), np.exp(-2 * decay))))
    x = np.asarray(c.state.x)
    Bz = np.asarray(c.state.B[:, 2])
    modes = np.cos(2 * k * x[:, 0] + k * x[:, 1]), np.cos(k * x[:, 1])
    from_potentials = 0.5 * np.exp(-3 * decay) * (modes[0] + modes[1])
    resistive = 0.5 * (np.exp(-5 * decay) * modes[0] + np.exp(-decay) * modes[1])
    truncation = np.max(np.abs(Bz - from_potentials))
    mismatch = np.max(np.abs(Bz - resistive))
    assert truncation < 1e-2
    assert mismatch > 0.2 and mismatch > 20 * truncation


def shear_3d_scene(nx, induction):
    """A 3D periodic cube with a genuinely 3D field, B = ∇×A,
    A = B0 (sin 2πz, sin 2πx, cos 4πx/2 + cos 2πy)/(2π) (so B = B0 (-sin 2πy,
    cos 2πz + sin 4πx, cos 2πx)), and the Orszag-Tang flow with v_z = ½ sin 2π(x+y);
    the Orszag-Tang ρ, P and B0 = 1/√(4π)."""
    lat = make_lattice("cubic", (0.0,) * 3, (1.0,) * 3, 1.0 / nx)
    x = lat.x
    rho0, P0, B0, gamma = 25 / (36 * np.pi), 5 / (12 * np.pi), 1 / np.sqrt(4 * np.pi), 5 / 3
    v = np.stack([-np.sin(TWO_PI * x[:, 1]), np.sin(TWO_PI * x[:, 0]), 0.5 * np.sin(TWO_PI * (x[:, 0] + x[:, 1]))], 1)
    A = B0 / TWO_PI * np.stack([np.sin(TWO_PI * x[:, 2]), np.sin(TWO_PI * x[:, 0]),
                                0.5 * np.cos(2 * TWO_PI * x[:, 0]) + np.cos(TWO_PI * x[:, 1])], 1)
    B = B0 * np.stack([-np.sin(TWO_PI * x[:, 1]), np.cos(TWO_PI * x[:, 2]) + np.sin(2 * TWO_PI * x[:, 0]),
                       np.cos(TWO_PI * x[:, 0])], 1)
    config = Config(box=lat.box, mhd=True, induction=induction, cleaning=False, resistivity="none")
    params = default_params(config, gamma=gamma)
    field = dict(B=B) if induction == "B/rho" else dict(potential=A)
    state = make_state(x, v, np.full(lat.n, rho0 / lat.n), P0 / ((gamma - 1) * rho0), float(params.hfact) / nx,
                       alpha=0.1, **field)
    return Scene(state, config, params)


def energy_history(scene, t_end):
    c0 = integrate.prepare(scene)
    E0 = float(diagnostics.total_energy(c0.state, scene.config, c0.fluid, scene.params))
    r = driver.run(scene, t_end, chunk_steps=20)
    return np.array([h["time"] for h in r.history]), np.array([h["E_tot"] / E0 - 1 for h in r.history])


@pytest.mark.slow
def test_vector_potential_energy_runs_away_in_3d():
    """The known failure of the hybrid vector-potential scheme (Price 2010; review §3.4),
    shown, not hidden: on the 3D field of ``shear_3d_scene`` (12³) the total energy of the
    vector-potential run grows without bound (measured dE/E at 12³: -4.6e-2 at t = 0.46,
    +2.0e-2 at 0.71, +0.18 at 0.89, +0.32 at 1; at 16³ +1.1 at t = 1 with E_mag × 4.3),
    while evolving B/ρ on the same problem keeps it to 5e-3 (the Børve correction's work)."""
    t, dE = energy_history(shear_3d_scene(12, "vector_potential"), 1.0)
    assert dE[-1] > 0.2
    assert dE[-1] - np.min(dE) > 0.25          # a growth, not an offset
    t, dE = energy_history(shear_3d_scene(12, "B/rho"), 1.0)
    assert np.max(np.abs(dE)) < 1e-2


def test_energy_of_the_2d_potential_forms_is_not_conserved():
    """In 2D the two potential forms are the same scheme (dA_z/dt = 0: α_E = A_z), and the
    hybrid force's work is not the change of the reconstructed field's energy: on the 2D
    Orszag-Tang vortex (24², t = 0.15, no dissipation on the field) both lose the same
    energy (measured at 32²: dE/E -1.6e-3 at t = 0.13, bit-identical runs, 7.6 times the
    error of the B/ρ run, whose artificial resistivity's heating balances its loss)."""
    out = {}
    for ind in ("euler_potentials", "vector_potential", "B/rho"):
        scene = make_scene("orszag-tang", ndim=2, nx=24, induction=ind, cleaning=False)
        out[ind] = energy_history(scene, 0.15)[1]
    np.testing.assert_allclose(out["euler_potentials"], out["vector_potential"], rtol=1e-10, atol=1e-14)
    assert abs(out["euler_potentials"][-1]) > 3 * abs(out["B/rho"][-1])


@pytest.mark.parametrize("induction", ["euler_potentials", "vector_potential"])
def test_gradient_through_a_potential_run_matches_finite_differences(induction):
    """d E_mag(after 5 steps)/d(field amplitude s) and d/dγ through a run with the potentials
    (the potentials scaled by s; a 3D 8³ box for the vector potential so that dA/dt ≠ 0):
    reverse mode against central differences, 1e-6 relative."""
    if induction == "vector_potential":
        scene = tight_h(shear_3d_scene(8, "vector_potential"))
    else:
        scene = tight_h(make_scene("orszag-tang", ndim=2, nx=16, induction=induction))
    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)

    @jax.jit
    def e_mag(s, gamma):
        st = eqx.tree_at(lambda q: q.potential, state0, s * state0.potential)
        params = eqx.tree_at(lambda p: p.gamma, scene.params, gamma)
        c = integrate.run_steps(st, params, scene.config, nl, 5)
        return diagnostics.magnetic_energy(c.state, c.fluid, params), c.status.code

    s0, g0 = jnp.asarray(1.0), scene.params.gamma
    assert int(e_mag(s0, g0)[1]) == 0
    grad = jax.grad(lambda s, g: e_mag(s, g)[0], argnums=(0, 1))(s0, g0)
    eps = 1e-5
    fd_s = (float(e_mag(s0 + eps, g0)[0]) - float(e_mag(s0 - eps, g0)[0])) / (2 * eps)
    fd_g = (float(e_mag(s0, g0 + eps)[0]) - float(e_mag(s0, g0 - eps)[0])) / (2 * eps)
    assert abs(float(grad[0]) - fd_s) < 1e-6 * abs(fd_s)
    assert abs(float(grad[1]) - fd_g) < 1e-6 * abs(fd_g) + 1e-12 * abs(fd_s)


@pytest.mark.parametrize("kwargs, message", [
    (dict(induction="euler_potentials"), "cleaning"),
    (dict(induction="euler_potentials", cleaning=False), "resistivity"),
    (dict(induction="vector_potential", cleaning=False, resistivity="none", nonideal="ohmic"), "nonideal"),
    (dict(induction="euler_potentials", cleaning=False, resistivity="none", euler_background=((0, 1), (0, 0, 1))),
     "euler_background"),
    (dict(induction="vector_potential", cleaning=False, resistivity="none", euler_background=((0, 0, 0), (0, 0, 1))),
     "euler_background"),
    (dict(induction="B/rho", euler_background=((0, 0, 0), (0, 0, 1))), "euler_background"),
    (dict(induction="euler_potentials", mhd=False, cleaning=False, resistivity="none"), "mhd=True"),
])
def test_bad_potential_config(kwargs, message):
    box = make_lattice("cubic", (0, 0), (1, 1), 0.25).box
    kwargs = dict(mhd=True) | kwargs
    with pytest.raises(ValueError, match=message):
        Config(box=box, **kwargs)


def test_scene_needs_potentials_exactly_when_the_config_derives_B():
    lat = make_lattice("cubic", (0, 0), (1, 1), 0.125)
    kw = dict(mhd=True, cleaning=False, resistivity="none")
    ep = Config(box=lat.box, induction="euler_potentials", **kw)
    plain = make_state(lat.x, None, 1.0 / lat.n, 1.0, 0.15, B=np.ones((lat.n, 2)))
    with pytest.raises(ValueError, match="potential"):
        Scene(plain, ep, default_params(ep))
    with_pot = make_state(lat.x, None, 1.0 / lat.n, 1.0, 0.15, potential=np.ones((lat.n, 2)))
    br = Config(box=lat.box, **kw)
    with pytest.raises(ValueError, match="potential"):
        Scene(with_pot, br, default_params(br))
    with pytest.raises(ValueError, match="either B or potential"):
        make_state(lat.x, None, 1.0 / lat.n, 1.0, 0.15, B=np.ones((lat.n, 2)), potential=np.ones((lat.n, 2)))


def test_potential_run_restarts_bit_for_bit(tmp_path):
    """The potentials are written to snapshots and a restart continues the run exactly."""
    scene = make_scene("current-loop", nx=16, induction="vector_potential")
    full = driver.run(scene, 0.2, snapshot_times=[0.1], out_dir=tmp_path, chunk_steps=10)
    cont = driver.restart(tmp_path / "snap_00001.npz", 0.2, chunk_steps=10)
    np.testing.assert_array_equal(np.asarray(cont.state.potential), np.asarray(full.state.potential))
    np.testing.assert_array_equal(np.asarray(cont.state.B), np.asarray(full.state.B))


def test_potential_field_pass_is_the_prepared_field():
    """``physics.potentials.potential_field`` on the solved density gives the State's B (the pass the
    step uses for the corrected potentials)."""
    scene = tight_h(make_scene("orszag-tang", ndim=2, nx=16, induction="euler_potentials"))
    c = integrate.prepare(scene)
    _, _, dens, _, _ = integrate.locate(c.state.x, c.state.h, c.state.m, c.nl, scene.config, scene.params)
    B = potential_field(c.state.potential, c.state.m, c.state.x, c.nl.idx, dens, scene.config)
    np.testing.assert_allclose(np.asarray(B), np.asarray(c.state.B), rtol=0, atol=1e-13)
