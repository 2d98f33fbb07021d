"""Density summation and the h–ρ solve."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from spmhd_jax.box import Box
from spmhd_jax.density import solve_density
from spmhd_jax.kernels import get_kernel
from spmhd_jax.neighbours import NeighbourSearch
from spmhd_jax.setups.lattice import make_lattice


def _solve(x, m, h0, box, kernel, hfact, tol=1e-10):
    search = NeighbourSearch(box=box, kernel_radius=kernel.radius)
    nl = search.allocate(x, np.full(len(h0), 1.5 * np.max(h0)))  # generous: covers any h the solve visits
    dens = solve_density(jnp.asarray(h0), jnp.asarray(m), jnp.asarray(hfact), jnp.asarray(x), nl.idx,
                         box, kernel, box.ndim, tol, 100)
    assert bool(dens.converged)
    assert not bool(search.needs_rebuild(jnp.asarray(x), dens.h, nl))
    return dens, nl


def _brute_rho(x, m, h, box, kernel):
    """Σ_b m_b W(|r_ab|, h_a) over all pairs (numpy + the kernel), self included."""
    dx = x[:, None, :] - x[None, :, :]
    L = np.asarray(box.size)
    dx = np.where(np.asarray(box.periodic), dx - L * np.round(dx / L), dx)
    r = np.sqrt(np.sum(dx * dx, axis=-1))
    return np.asarray(jnp.sum(m[None, :] * kernel.w(jnp.asarray(r), jnp.asarray(h)[:, None], box.ndim), axis=1))


@pytest.mark.parametrize("kernel_name", ["m4", "m6", "wendland_c4"])
@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_converged_h_satisfies_h_rho_relation(kernel_name, ndim):
    kernel = get_kernel(kernel_name)
    n = {1: 64, 2: 20, 3: 14}[ndim]
    lat = make_lattice("cubic", (0.0,) * ndim, (1.0,) * ndim, 1.0 / n, perturbation=0.2 / n, seed=3)
    m = np.full(lat.n, 1.0 / lat.n)
    # a poor initial guess (±30 %) exercises the step limiter and the bracket
    rng = np.random.default_rng(0)
    h0 = kernel.hfact / n * (1 + 0.3 * rng.uniform(-1, 1, lat.n))
    dens, _ = _solve(lat.x, m, h0, lat.box, kernel, kernel.hfact)
    h = np.asarray(dens.h)
    rho_sum = _brute_rho(lat.x, m, h, lat.box, kernel)
    h_rel = kernel.hfact * (m / rho_sum) ** (1.0 / ndim)
    assert np.max(np.abs(h / h_rel - 1)) < 1e-9
    np.testing.assert_allclose(np.asarray(dens.rho), rho_sum, rtol=1e-8)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_omega_matches_autodiff(ndim):
    kernel = get_kernel("m4")
    n = {1: 64, 2: 16, 3: 10}[ndim]
    lat = make_lattice("cubic", (0.0,) * ndim, (1.0,) * ndim, 1.0 / n, perturbation=0.25 / n, seed=5)
    m = np.full(lat.n, 1.0 / lat.n)
    dens, _ = _solve(lat.x, m, np.full(lat.n, 1.2 / n), lat.box, kernel, 1.2)
    h = np.asarray(dens.h)

    def rho_a(ha, a):
        hh = jnp.asarray(h).at[a].set(ha)
        return jnp.asarray(_brute_rho_jax(lat.x, m, hh, lat.box, kernel))[a]

    for a in (0, lat.n // 3, lat.n - 1):
        drho_dh = float(jax.grad(rho_a)(jnp.asarray(h[a]), a))
        omega = 1 + h[a] * drho_dh / (ndim * float(dens.rho[a]))
        assert abs(omega - float(dens.omega[a])) < 1e-9


def _perturbed_2d_lattice(n, seed):
    """A 2D n² lattice perturbed by 1/4 spacing, equal masses, and an M4 neighbour list
    covering h up to 1.6 spacings (room for any h the solves below visit)."""
    lat = make_lattice("cubic", (0.0, 0.0), (1.0, 1.0), 1.0 / n, perturbation=0.25 / n, seed=seed)
    nl = NeighbourSearch(box=lat.box, kernel_radius=get_kernel("m4").radius).allocate(lat.x, np.full(lat.n, 1.6 / n))
    return lat, np.full(lat.n, 1.0 / lat.n), nl


def test_omega_at_phantom_tolerance_is_the_grad_h_term_at_the_returned_h():
    """At h_tol = 1e-4 Ω comes from Σ m ∂W/∂h at the last pass, at h* - δ (δ the last
    Newton step), extrapolated to the root h* and then to the returned h, both to first
    order in ∂²; at the returned h it equals the exact grad-h term to O(δ²): measured
    1.6e-9 here (1.1e-5 without the first-order term of the extrapolation), asserted
    below 1e-8."""
    kernel = get_kernel("m4")
    n = 16
    lat, m, nl = _perturbed_2d_lattice(n, seed=7)
    rng = np.random.default_rng(1)
    h0 = 1.2 / n * (1 + 0.05 * rng.uniform(-1, 1, lat.n))
    dens = solve_density(jnp.asarray(h0), jnp.asarray(m), jnp.asarray(1.2), jnp.asarray(lat.x), nl.idx,
                         lat.box, kernel, 2, 1e-4, 100)
    h = jnp.asarray(dens.h)
    drho_dh = jax.vmap(lambda a: jax.grad(lambda ha: _brute_rho_jax(lat.x, m, h.at[a].set(ha), lat.box,
                                                                      kernel)[a])(h[a]))(jnp.arange(lat.n))
    omega = 1 + h * drho_dh / (2 * dens.rho)
    assert float(jnp.max(jnp.abs(omega - dens.omega))) < 1e-8


def test_omega_derivative_is_the_derivative_of_the_solve():
    """dΩ/dθ through the solve (θ = h_fact and one particle's position; reverse and forward
    mode) equals central finite differences of the solve: it needs the ∂²ρ/∂h² dh/dθ term."""
    kernel = get_kernel("m4")
    n = 12
    lat, m, nl = _perturbed_2d_lattice(n, seed=4)
    weights = jnp.asarray(np.random.default_rng(3).uniform(0.5, 1.5, lat.n))

    def objective(hfact, shift):
        x = jnp.asarray(lat.x).at[5, 0].add(shift)
        d = solve_density(jnp.full(lat.n, 1.2 / n), jnp.asarray(m), hfact, x, nl.idx,
                          lat.box, kernel, 2, 1e-12, 100)
        return jnp.sum(weights * d.omega)

    theta = (jnp.asarray(1.2), jnp.asarray(0.0))
    rev = jax.grad(objective, argnums=(0, 1))(*theta)
    fwd = [jax.jvp(objective, theta, t)[1] for t in ((1.0, 0.0), (0.0, 1.0))]
    eps = 1e-5
    for k in range(2):
        plus = [float(v) + (eps if i == k else 0.0) for i, v in enumerate(theta)]
        minus = [float(v) - (eps if i == k else 0.0) for i, v in enumerate(theta)]
        fd = (float(objective(*map(jnp.asarray, plus))) - float(objective(*map(jnp.asarray, minus)))) / (2 * eps)
        assert abs(float(rev[k]) / fd - 1) < 1e-6
        assert abs(float(fwd[k]) / fd - 1) < 1e-6


def _brute_rho_jax(x, m, h, box, kernel):
    dx = jnp.asarray(x)[:, None, :] - jnp.asarray(x)[None, :, :]
    dx = box.minimum_image(dx)
    r = jnp.sqrt(jnp.sum(dx * dx, axis=-1) + 0.0)
    return jnp.sum(jnp.asarray(m)[None, :] * kernel.w(r, h[:, None], box.ndim), axis=1)


def _stretched_lattice(n, A):
    """1D equal-mass lattice with ρ(x) ∝ 1 + A cos 2πx (inverse of the cumulative mass)."""
    xi = (np.arange(n) + 0.5) / n
    x = xi.copy()
    for _ in range(50):
        x -= (x + A * np.sin(2 * np.pi * x) / (2 * np.pi) - xi) / (1 + A * np.cos(2 * np.pi * x))
    return x


def _stretched_density(n, A):
    box = Box((0.0,), (1.0,), (True,))
    x = _stretched_lattice(n, A)
    dens, _ = _solve(x[:, None], np.full(n, 1.0 / n), np.full(n, 1.2 / n), box, get_kernel("m4"), 1.2)
    return x, np.asarray(dens.rho)


def test_sinusoidal_lattice_gives_analytic_density():
    """ρ(x) = ρ0 [1 + A cos 2πx] from a stretched 1D lattice (M4, h_fact 1.2, A = 0.1).

    A uniform lattice itself carries a resolution-independent summation error c - 1
    (h/Δx fixed; measured c - 1 = 1.8e-3 here), so the comparison is with c ρ(x).
    Measured L∞ relative errors then fall at second order, from the O(h²) smoothing:
    see the assertion's numbers.
    """
    A = 0.1
    _, rho_uniform = _stretched_density(100, 0.0)
    c = float(np.mean(rho_uniform))
    assert abs(c - 1) < 3e-3 and np.ptp(rho_uniform) < 1e-12
    errs = []
    for n in (100, 200, 400):
        x, rho = _stretched_density(n, A)
        errs.append(np.max(np.abs(rho / (c * (1 + A * np.cos(2 * np.pi * x))) - 1)))
    assert errs[0] < 2e-3, errs
    assert errs[1] < errs[0] / 3 and errs[2] < errs[1] / 3, errs  # second order


def test_lattice_density_in_3d_close_packed():
    """An unperturbed close-packed lattice: the same density at every particle, m n to
    the lattice summation error (measured 2.7e-3 for M4, h_fact 1.2)."""
    lat = make_lattice("close_packed", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1.0 / 10)
    m = np.full(lat.n, 1.0 / lat.n)
    kernel = get_kernel("m4")
    dens, _ = _solve(lat.x, m, np.full(lat.n, 1.2 * lat.number_density ** (-1 / 3)), lat.box, kernel, 1.2)
    rho = np.asarray(dens.rho)
    assert np.max(np.abs(rho / (m[0] * lat.number_density) - 1)) < 5e-3
    assert np.ptp(rho) < 1e-8 * np.mean(rho)


def test_h_derivative_is_the_implicit_function_derivative():
    """d h_a/d h_fact through the solve equals central finite differences of the solve."""
    kernel = get_kernel("m4")
    lat, m, nl = _perturbed_2d_lattice(12, seed=2)
    def total_h(hfact):
        d = solve_density(jnp.full(lat.n, 1.2 / 12), jnp.asarray(m), hfact, jnp.asarray(lat.x), nl.idx,
                          lat.box, kernel, 2, 1e-12, 100)
        return jnp.sum(d.h ** 2)

    g = float(jax.grad(total_h)(jnp.asarray(1.2)))
    eps = 1e-5
    fd = (float(total_h(jnp.asarray(1.2 + eps))) - float(total_h(jnp.asarray(1.2 - eps)))) / (2 * eps)
    assert abs(g / fd - 1) < 1e-7
