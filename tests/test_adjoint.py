"""The gather adjoint of the neighbour passes (``Config.adjoint = 'gather'``,
``operators.pair_sums``) against the JAX autodiff it replaces, and against central
differences through short runs.

The VJP of ``compute_rates`` (every rate, Δt's signal speed included, weighted by fixed
random cotangents) with respect to x, v, u, B, ψ, ρ, h, Ω and every Params leaf, and
the VJP of the density solve with respect to x, m and h_fact, agree with autodiff to
1e-12 relative (max |gather - autodiff| / max |autodiff| per input).  The cases are the
perturbed periodic scenes of ``rates_cases`` (non-uniform α, α_B, ψ, u; noisy v, B).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import magnetic_energy_grad_and_fd, periodic_box_scene, tight_h
from rates_cases import scene_of

from spmhd_jax import integrate
from spmhd_jax.density import Density, solve_density
from spmhd_jax.rates import compute_rates, fluid_state
from spmhd_jax.scene import Scene
from spmhd_jax.state import make_state

TOLERANCE = 1e-12
RATES = ("dvdt", "dudt", "dwdt", "dpsidt", "divv", "divB", "divB_sym", "vsig", "dalphaBdt", "dalphadt", "alphaB")


def _worst(a_tree, b_tree):
    """max over the leaves of max |a - b| / max |a| (absolute where a vanishes)."""
    worst = 0.0
    for a, b in zip(jax.tree.leaves(a_tree), jax.tree.leaves(b_tree)):
        a, b = np.asarray(a), np.asarray(b)
        scale = np.max(np.abs(a))
        err = np.max(np.abs(a - b))
        worst = max(worst, err / scale if scale > 0 else err)
    return worst


def _start(case):
    scene = scene_of(case)
    carry = integrate.prepare(scene)
    length = integrate.neighbour_search(scene.config).support_prefix(carry.state.x, carry.state.h, carry.nl)
    return scene, carry, length


def _rates_vjps(case):
    scene, carry, length = _start(case)
    s, f = carry.state, carry.fluid

    def weighted_rates(x, v, u, B, psi, rho, h, omega, params, config):
        dens = Density(h=h, rho=rho, omega=omega, n_iter=0, converged=True)
        w = None if B is None else B / rho[:, None]
        fluid = fluid_state(u, w, dens, config, params)
        r = compute_rates(v, u, s.alpha, s.alpha_B, psi, s.m, x, carry.nl.idx, fluid, config, params, length=length)
        total, key = 0.0, jax.random.PRNGKey(1)
        for name in RATES:
            a = getattr(r, name)
            if a is not None:
                key, k = jax.random.split(key)
                total = total + jnp.sum(jax.random.normal(k, a.shape, a.dtype) * a)
        return total

    args = (s.x, s.v, s.u, s.B, s.psi, f.rho, f.h, f.omega, scene.params)
    return [jax.jit(jax.grad(lambda *a: weighted_rates(*a, scene.config.replace(adjoint=mode)),
                             argnums=tuple(range(len(args)))))(*args) for mode in ("autodiff", "gather")]


@pytest.mark.parametrize("case", ["hydro_2d_box", "mhd_2d_ot_default", "mhd_2d_ot_all_nonideal",
                                  pytest.param("hydro_3d_box", marks=pytest.mark.slow),
                                  pytest.param("mhd_3d_ot_default", marks=pytest.mark.slow),
                                  pytest.param("mhd_3d_ot_all_nonideal", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_price_monaghan", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_tricco_price", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_morris", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_geometric", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_local_cleaning", marks=pytest.mark.slow),
                                  pytest.param("mhd_2d_ot_isothermal", marks=pytest.mark.slow),
                                  pytest.param("hydro_1d_sod", marks=pytest.mark.slow)])
def test_rates_vjp_matches_autodiff(case):
    """VJP of every rate: hydro (viscosity switch, conductivity), MHD with cleaning and
    artificial resistivity (the three switches), the Morris force, the geometric
    average, the non-ideal terms (Ohmic, ambipolar, Hall), in 1D, 2D and 3D periodic
    boxes; measured at 2e-15 to 5e-14."""
    autodiff, gather = _rates_vjps(case)
    assert _worst(autodiff, gather) <= TOLERANCE


@pytest.mark.parametrize("case", ["hydro_2d_box", "mhd_3d_ot_default"])
def test_density_vjp_matches_autodiff(case):
    """VJP of (h, ρ, Ω) of the density solve w.r.t. x, m and h_fact: measured at 6e-16."""
    scene, carry, length = _start(case)
    s, config = carry.state, scene.config

    def weighted_density(x, m, hfact, adjoint):
        d = solve_density(s.h, m, hfact, x, carry.nl.idx, config.box, config.kernel_fn, config.ndim, config.h_tol,
                          config.h_max_iter, length=length, adjoint=adjoint)
        keys = jax.random.split(jax.random.PRNGKey(3), 3)
        return sum(jnp.sum(jax.random.normal(k, a.shape, a.dtype) * a) for k, a in zip(keys, (d.h, d.rho, d.omega)))

    grads = [jax.jit(jax.grad(lambda *a: weighted_density(*a, mode), argnums=(0, 1, 2)))(s.x, s.m, scene.params.hfact)
             for mode in ("autodiff", "gather")]
    assert _worst(*grads) <= TOLERANCE


def test_visited_rows_are_symmetric():
    """The premise of the gather adjoint: on the support prefixes the force pass visits,
    b is in the row of a exactly when a is in the row of b (perturbed 2D box)."""
    scene, carry, length = _start("hydro_2d_box")
    idx, length = np.asarray(carry.nl.idx), np.asarray(length)
    n = idx.shape[0]
    pairs = {(a, int(b)) for a in range(n) for b in idx[a, :length[a]] if b < n}
    assert pairs and all((b, a) in pairs for a, b in pairs)


def test_forward_mode_of_the_gather_adjoint_is_refused():
    """A custom VJP admits no jvp: 'gather' is for reverse mode (``study`` picks it)."""
    scene, carry, length = _start("hydro_2d_box")
    s, f = carry.state, carry.fluid
    config = scene.config.replace(adjoint="gather")

    def dvdt(v):
        return compute_rates(v, s.u, s.alpha, s.alpha_B, s.psi, s.m, s.x, carry.nl.idx, f, config, scene.params,
                             length=length).dvdt

    with pytest.raises(TypeError, match="forward-mode"):
        jax.jvp(dvdt, (s.v,), (jnp.ones_like(s.v),))


def _mhd_box(nonideal=()):
    base = periodic_box_scene(ndim=2, n_per_axis=8, v_rms=0.3, seed=3, mhd=True, nonideal=nonideal)
    s = base.state
    B = np.array([0.8, 0.4, 0.1])[None, :] + 0.1 * np.random.default_rng(10).standard_normal((s.n, 3))
    params = base.params
    if nonideal:
        params = type(params)(**{**{k: getattr(params, k) for k in type(params).__dataclass_fields__},
                                 "eta_ohm": jnp.asarray(0.02), "eta_ambi": jnp.asarray(0.03),
                                 "eta_hall": jnp.asarray(0.01)})
    return Scene(make_state(s.x, s.v, s.m, s.u, s.h, alpha=s.alpha, B=B), base.config.replace(adjoint="gather"),
                 params)


@pytest.mark.parametrize("nonideal", [(), ("ohmic", "ambipolar", "hall")])
def test_gather_gradient_through_a_run_matches_finite_differences(nonideal):
    """d E_mag(5 steps)/dθ with the gather adjoint, 2D MHD box 8² with cleaning,
    artificial resistivity, the Børve correction (and the three non-ideal terms), h
    solved to 1e-12 (``helpers.tight_h``),
    against central differences with ε = 1e-5 θ (1e-4 θ for the η, of 0.01 to 0.03: a
    smaller step reaches the rounding floor of E_mag): rel. 1e-5."""
    names = ("sigma_clean", "alpha_B", "beta_hat") + (("eta_ohm", "eta_hall") if nonideal else ())
    pairs = magnetic_energy_grad_and_fd(tight_h(_mhd_box(nonideal)), names,
                                        lambda x0: (1e-4 if x0 < 0.1 else 1e-5) * x0)
    for name, (g, fd) in pairs.items():
        assert abs(fd) > 0 and abs(g - fd) <= 1e-5 * abs(fd), (name, g, fd)


@pytest.mark.parametrize("case", ["mhd_2d_ot_euler_potentials", "mhd_2d_ot_vector_potential", "mhd_2d_ot_sts"])
@pytest.mark.slow
def test_run_gradient_matches_autodiff(case):
    """The gradient of E_mag + Σ|v|² after 3 steps w.r.t. every Params leaf, gather
    against autodiff: the field passes of the potentials and the super-time-stepping
    cycle's passes (measured 2e-15 to 3e-15 for the potentials).  Slow: two gradient
    compiles per case."""
    from spmhd_jax import diagnostics

    scene = scene_of(case)
    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)
    grads = []
    for mode in ("autodiff", "gather"):
        config = scene.config.replace(adjoint=mode)

        def objective(params, config=config):
            c = integrate.run_steps(state0, params, config, nl, 3)
            return diagnostics.magnetic_energy(c.state, c.fluid, params) + jnp.sum(c.state.v ** 2)

        grads.append(jax.jit(jax.grad(objective))(scene.params))
    assert _worst(*grads) <= TOLERANCE
