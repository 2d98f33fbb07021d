"""Gradients through short runs against central finite differences (float64)."""
import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

from spmhd_jax import diagnostics, integrate, setups

N_STEPS = 20


def _objective(scene, checkpoint=False):
    state0 = integrate.prepare(scene).state  # converged h: a good guess for the solve
    nl = integrate.allocate_neighbours(state0, scene.config, margin=1.6)

    @jax.jit
    def final_kinetic_energy(params):
        carry = integrate.run_steps(state0, params, scene.config, nl, N_STEPS, checkpoint=checkpoint)
        return diagnostics.kinetic_energy(carry.state), carry.status.code

    return final_kinetic_energy


def _fd_check(f, params, name, eps, grads=None):
    def at(value):
        return eqx.tree_at(lambda p: getattr(p, name), params, jnp.asarray(value))

    if grads is None:
        grads = jax.grad(lambda p: f(p)[0])(params)
    g = float(getattr(grads, name))
    x0 = float(getattr(params, name))
    fp, code_p = f(at(x0 + eps))
    fm, code_m = f(at(x0 - eps))
    assert int(code_p) == 0 and int(code_m) == 0
    fd = (float(fp) - float(fm)) / (2 * eps)
    return g, fd


@pytest.mark.slow
def test_grad_final_kinetic_energy_sod_1d():
    """d E_kin(20 steps)/dθ on the 1D Sod tube (switch + conductivity on) for θ = h_fact,
    α, γ from one reverse pass: agreement with central differences measured at
    1e-8–1e-7 relative; asserted at 1e-5.  Slow (30 s): in the default run the 1D
    gradients are tests/test_nonideal.py's (η) and the Sod notebook's (α, h_fact)."""
    scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=40)
    f = _objective(scene)
    value, code = f(scene.params)
    assert int(code) == 0 and float(value) > 0
    grads = jax.grad(lambda p: f(p)[0])(scene.params)
    for name in ("hfact", "alpha", "gamma"):
        g, fd = _fd_check(f, scene.params, name, 1e-5, grads)
        assert abs(g - fd) <= 1e-5 * abs(fd), (name, g, fd)


def test_grad_2d_periodic_box_with_checkpointing():
    """2D periodic box with random velocities; checkpointed scan gives the same gradient."""
    from helpers import periodic_box_scene

    scene = periodic_box_scene(ndim=2, n_per_axis=12, v_rms=0.3, viscosity="constant", conductivity=True)
    f = _objective(scene)
    f_ck = _objective(scene, checkpoint=True)
    g, fd = _fd_check(f, scene.params, "alpha", 1e-5)
    assert abs(g - fd) <= 1e-5 * abs(fd), (g, fd)
    g_ck = float(jax.grad(lambda p: f_ck(p)[0])(scene.params).alpha)
    assert abs(g_ck - g) <= 1e-12 * abs(g)
