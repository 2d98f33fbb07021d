"""Small scenes shared by the tests."""
import numpy as np

from spmhd_jax.config import Config, default_params
from spmhd_jax.scene import Scene
from spmhd_jax.setups.lattice import make_lattice
from spmhd_jax.state import make_state


def tight_h(scene, h_tol=1e-6):
    """``scene`` with the h solve to h_tol² = 1e-12 (``density.step_tolerance``), for the
    tests that compare with central differences or check conservation below 1e-9: at the
    default h_tol = 1e-4 h is within ~1e-9 of the root, which moves a difference
    quotient with ε = 1e-5 by ~1e-4 relative."""
    return Scene(scene.state, scene.config.replace(h_tol=h_tol), scene.params, scene.meta)


def periodic_box_scene(ndim=2, n_per_axis=16, v_rms=0.1, perturbation=0.1, seed=0, u=1.0,
                       **config_kwargs):
    """Perturbed cubic lattice in the unit box, periodic, random velocities (zero mean)."""
    lo, hi = (0.0,) * ndim, (1.0,) * ndim
    dx = 1.0 / n_per_axis
    lat = make_lattice("cubic", lo, hi, dx, perturbation=perturbation * dx, seed=seed)
    n = lat.n
    rng = np.random.default_rng(seed + 1)
    v = v_rms * rng.standard_normal((n, 3))
    v[:, ndim:] = 0.0
    v -= v.mean(axis=0)
    u_arr = u * (1.0 + 0.2 * rng.random(n))
    config = Config(box=lat.box, **config_kwargs)
    params = default_params(config, gamma=1.4)
    alpha = 1.0 if config.viscosity != "none" else 0.0
    state = make_state(lat.x, v, np.full(n, 1.0 / n), u_arr, float(params.hfact) * dx, alpha=alpha)
    return Scene(state=state, config=config, params=params)


def magnetic_energy_grad_and_fd(scene, names, eps_of, n_steps=5):
    """{name: (reverse-mode derivative, central difference)} of E_mag after ``n_steps``
    steps from the scene's converged state, w.r.t. the scalar Params ``names``;
    ``eps_of(p0)`` is the finite-difference step for a parameter of value p0."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from spmhd_jax import diagnostics, integrate

    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)

    @jax.jit
    def e_mag(params):
        c = integrate.run_steps(state0, params, scene.config, nl, n_steps)
        return diagnostics.magnetic_energy(c.state, c.fluid, params), c.status.code

    assert int(e_mag(scene.params)[1]) == 0
    grads = jax.grad(lambda p: e_mag(p)[0])(scene.params)
    out = {}
    for name in names:
        p0 = float(getattr(scene.params, name))
        eps = eps_of(p0)
        at = lambda v: eqx.tree_at(lambda p: getattr(p, name), scene.params, jnp.asarray(v))
        fd = (float(e_mag(at(p0 + eps))[0]) - float(e_mag(at(p0 - eps))[0])) / (2 * eps)
        out[name] = (float(getattr(grads, name)), fd)
    return out
