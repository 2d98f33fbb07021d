"""study.py: reverse- and forward-mode derivatives of diagnostics against central finite
differences (float64), a sweep, and a σ fit on the 2D Orszag-Tang vortex."""
import numpy as np
import pytest

from helpers import periodic_box_scene, tight_h
from spmhd_jax import integrate, setups, study
from spmhd_jax.scene import Scene
from spmhd_jax.setups import shocktube_scene
from spmhd_jax.state import make_state


def _mhd_box(n=8, seed=0):
    """2D periodic box, random v (rms 0.3) and a uniform field plus a random, not
    divergence-free perturbation: cleaning, resistivity and the Børve correction on."""
    base = periodic_box_scene(ndim=2, n_per_axis=n, v_rms=0.3, seed=seed, mhd=True)
    s = base.state
    B = np.array([0.8, 0.4, 0.1])[None, :] + 0.1 * np.random.default_rng(seed + 7).standard_normal((s.n, 3))
    return Scene(make_state(s.x, s.v, s.m, s.u, s.h, alpha=s.alpha, B=B), base.config, base.params)


def _check_against_fd(scene, diagnostics, names, n_steps, rtol, floor):
    """Jacobian of the diagnostics (rows) w.r.t. the parameters (columns) in both modes
    against central differences with ε = 1e-5 max(|θ|, 1); entries with |FD| below
    ``floor`` times the row's largest are compared absolutely at rtol × that largest."""
    f, theta0 = study.objective(tight_h(scene), diagnostics, names, n_steps)
    f_fwd, _ = study.objective(tight_h(scene), diagnostics, names, n_steps, mode="forward")
    forward = study.value_and_jacobian(f_fwd, "forward")   # its primal output gives the FD values too
    (y0, code), jac_rev = study.value_and_jacobian(f, "reverse")(theta0)
    (y1, code_f), jac_fwd = forward(theta0)
    assert int(code) == 0 and int(code_f) == 0
    np.testing.assert_allclose(np.asarray(y1), np.asarray(y0), rtol=1e-13)
    fd = np.zeros((len(diagnostics), len(names)))
    for j in range(len(names)):
        eps = 1e-5 * max(abs(float(theta0[j])), 1.0)
        (yp, cp), _ = forward(theta0.at[j].add(eps))
        (ym, cm), _ = forward(theta0.at[j].add(-eps))
        assert int(cp) == 0 and int(cm) == 0
        fd[:, j] = (np.asarray(yp) - np.asarray(ym)) / (2 * eps)
    scale = np.max(np.abs(fd), axis=1, keepdims=True)
    assert np.all(scale > 0), fd
    tol = rtol * np.maximum(np.abs(fd), floor * scale)
    for jac in (np.asarray(jac_rev), np.asarray(jac_fwd)):
        err = np.abs(jac - fd)
        assert np.all(err <= tol), (err / np.maximum(np.abs(fd), floor * scale), fd, jac)
    return np.max(np.abs(np.asarray(jac_rev) - fd) / np.maximum(np.abs(fd), floor * scale))


@pytest.mark.slow
def test_grad_and_jvp_match_fd_1d_sod():
    """1D Sod (nx = 40, switch + conductivity), 20 steps: E_kin, E_th and the L1 error of
    ρ against the exact solution at the base run's final time, w.r.t. h_fact, γ, α and
    α_u, by jacrev and jacfwd against central FD.  Asserted: worst relative difference
    1e-5 (entries below 1e-3 of a row's largest compared at that level); passes, the
    worst figure itself not yet recorded.
    Slow (80 s on the loaded 2-core machine, mostly compiling)."""
    scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=40)
    names = ("hfact", "gamma", "alpha", "alpha_u")
    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)
    t_end = float(integrate.run_steps(state0, scene.params, scene.config, nl, 20).state.time)
    x_ref = np.linspace(-0.5, 0.5, 2001)
    ref = shocktube_scene.exact_solution(scene, t_end, x_ref)
    l1 = study.l1_profile(x_ref, ref["rho"], "rho", window=(-0.3, 0.3))
    worst = _check_against_fd(scene, ["kinetic_energy", "thermal_energy", l1], names, 20, 1e-5, 1e-3)
    assert worst < 1e-5


def test_grad_and_jvp_match_fd_2d_mhd_cleaning_resistivity():
    """2D MHD box (8², cleaning, Price et al. 2018 resistivity, Børve correction), 10
    steps: mean ε_divB, E_mag and E_kin w.r.t. σ, the over-cleaning factor, α_B and β̂,
    by jacrev and jacfwd against central FD.  Asserted: worst relative difference 1e-5
    (entries below 1e-3 of a row's largest compared at that level); passes (135 s
    loaded, 67 s less loaded: three compiles), the worst figure itself not yet recorded."""
    names = ("sigma_clean", "overclean", "alpha_B", "beta_hat")
    worst = _check_against_fd(_mhd_box(), ["mean_divb", "magnetic_energy", "kinetic_energy"], names, 10,
                              1e-5, 1e-3)
    assert worst < 1e-5


@pytest.mark.slow
def test_sigma_fit_on_orszag_tang_decreases_the_time_averaged_divergence_error():
    """σ fit on the 2D Orszag-Tang vortex at CI size (16², 20 steps, t ≈ 0.04): the
    time average of mean ε_divB minimised over σ by optax.adam(0.3) from σ = 0.2,
    3 iterations, σ kept in [0, 10].  Measured: dF/dσ = +7.6e-4 at σ = 0.2, so over so
    short a run less damping is better and σ goes to the bound 0 (F 7.84e-3 -> 7.68e-3):
    the damping has had no time to pay off (README, "The σ fit").  Asserted: F never increases
    (it stays put once σ sits on the bound) and ends lower, σ ends below 0.2, and a forward-mode sweep at the first two iterates
    reproduces the fit's values (1e-12) and gradients (1e-8).  Slow (50 s loaded)."""
    import optax

    scene = setups.make_scene("orszag-tang", ndim=2, nx=16)
    rows = study.fit(scene, "mean_divb", "sigma_clean", init=0.2, optimiser=optax.adam(0.3), steps=3,
                     n_steps=20, bounds={"sigma_clean": (0.0, 10.0)}, time_average=True)
    values = [r["value"] for r in rows]
    assert rows[0]["grad_sigma_clean"] > 0 and rows[-1]["sigma_clean"] < 0.2, rows
    assert all(b <= a for a, b in zip(values, values[1:])) and values[-1] < values[0], rows
    # the sweep's rows at the fit's first two iterates reproduce their values and gradients
    table = study.sweep(scene, "mean_divb", "sigma_clean", [rows[0]["sigma_clean"], rows[1]["sigma_clean"]],
                        n_steps=20, time_average=True, mode="forward")
    for r, t in zip(rows, table):
        assert t["status"] == 0 and abs(t["value"] - r["value"]) <= 1e-12 * r["value"], (r, t)
        assert abs(t["grad"] - r["grad_sigma_clean"]) <= 1e-8 * abs(r["grad_sigma_clean"]), (r, t)


def test_bad_study_input_raises():
    """A bad parameter name, mode, diagnostic or checkpoint raises before compiling."""
    with pytest.raises(ValueError, match="parameter names"):
        study.objective(_mhd_box(), "mean_divb", ("sigma",), 5)
    with pytest.raises(ValueError, match="mode"):
        study.value_and_jacobian(lambda t: (t.sum(), 0), "sideways")
    with pytest.raises(ValueError, match="diagnostic"):
        study.objective(_mhd_box(), "divb", ("sigma_clean",), 5)
    with pytest.raises(ValueError, match="checkpoint"):
        study.objective(_mhd_box(), "mean_divb", ("sigma_clean",), 5, checkpoint="sqrt")


@pytest.mark.slow
def test_nested_checkpointing_gives_the_same_gradient():
    """Reverse-mode gradient of E_kin after 14 steps (nested: segments of 4, 3 of them,
    then 2 steps) and of its time average, with checkpoint='nested' against no
    checkpointing, 2D MHD box 8²: equal to 1e-12 relative (the same arithmetic,
    recomputed).  Slow (about 90 s loaded: four gradient compiles)."""
    scene = _mhd_box()
    names = ("sigma_clean", "alpha_B")
    for time_average in (False, True):
        grads = []
        for checkpoint in (False, "nested"):
            f, theta = study.objective(scene, "kinetic_energy", names, 14, checkpoint=checkpoint,
                                       time_average=time_average)
            (y, code), g = study.value_and_jacobian(f, "reverse")(theta)
            assert int(code) == 0
            grads.append(np.asarray(g))
        np.testing.assert_allclose(grads[1], grads[0], rtol=1e-12)
