"""Sod shock tube against the exact Riemann solution at t = 0.2.

Norm: mean |ρ - ρ_exact| over the particles in the region of interest
-0.5 < x < 0.5 (exact solution from ``spmhd_jax.riemann``).  Defaults: M4, h_fact 1.2,
Morris & Monaghan switch (α ∈ [0.1, 1]), β_AV = 2, conductivity α_u = 1.
"""
import numpy as np
import pytest

from spmhd_jax import driver, setups
from spmhd_jax.setups import shocktube_scene


def _sod_l1(**kw):
    scene = setups.make_scene("shocktube", preset="sod", **kw)
    result = driver.run(scene, 0.2, chunk_steps=200)
    assert abs(float(result.state.time) - 0.2) < 1e-12
    return shocktube_scene.l1_errors(result, scene), result, scene


def test_sod_1d_converges_with_resolution():
    """Measured L1(ρ): 1.11e-2, 6.11e-3, 3.24e-3 at nx = 100, 200, 400 (order ≈ 0.9,
    as expected for a solution with discontinuities, between first order for the
    contact/shock and better in the rarefaction)."""
    errs = [_sod_l1(ndim=1, nx=nx)[0]["rho"] for nx in (100, 200, 400)]
    assert errs[0] < 1.3e-2 and errs[1] < 7.5e-3 and errs[2] < 4.5e-3, errs
    assert errs[1] < 0.7 * errs[0] and errs[2] < 0.7 * errs[1], errs


def test_sod_1d_plateaus_and_shock_position():
    """Post-shock plateau ρ and v within 1 % of the exact star state, and the shock in place."""
    _, result, scene = _sod_l1(ndim=1, nx=400)
    x = np.asarray(result.state.x[:, 0])
    rho = np.asarray(result.fluid.rho)
    vx = np.asarray(result.state.v[:, 0])
    plateau = (x > 0.22) & (x < 0.32)           # between contact (0.186) and shock (0.350)
    assert abs(np.mean(rho[plateau]) / 0.26557 - 1) < 0.01
    assert abs(np.mean(vx[plateau]) / 0.92745 - 1) < 0.01
    # the shock: where ρ crosses the mid value between 0.26557 and 0.125
    sel = (x > 0.3) & (x < 0.42)
    xs, rs = x[sel], rho[sel]
    order = np.argsort(xs)
    x_shock = np.interp(-0.5 * (0.26557 + 0.125), -rs[order], xs[order])
    assert abs(x_shock - 0.3504) < 0.005, x_shock


def _star(result):
    """Mean ρ over the middle half of the exact left star plateau at t = 0.2
    (rarefaction tail -0.014, contact 0.186), and the mean pressure left and right of
    the contact (0.10-0.17 | 0.21-0.30; exact 0.3031 on both)."""
    x = np.asarray(result.state.x[:, 0])
    rho = np.asarray(result.fluid.rho)
    P = 0.4 * rho * np.asarray(result.state.u)
    return (float(np.mean(rho[(x > 0.04) & (x < 0.14)])), float(np.mean(P[(x > 0.10) & (x < 0.17)])),
            float(np.mean(P[(x > 0.21) & (x < 0.30)])))


STAR_RHO = 0.42632


def test_sod_3d_default_lattice_holds_the_contact():
    """3D, M4 with Phantom's h_fact 1.2, the default close_packed_x lattice at CI size
    (nx = 12: 24 x 12 x 16 | 12 x 6 x 8, 5,184 particles).  Measured: contact pressures
    0.290 | 0.289, star ρ 0.396 (-7 %, smeared at this resolution), L1(ρ) over
    -0.4 < x < 0.4 2.88e-2.  A cubic lattice fails: pressures 0.413 | 0.265, star ρ
    0.487 (on the right state's isentrope), L1 3.30e-2 (its x-planes are 1.36 h apart
    in the star state, so the contact cannot hold pressure balance).  The resolved
    figures are the slow test's."""
    _, result, scene = _sod_l1(ndim=3, nx=12)
    l1 = shocktube_scene.l1_errors(result, scene, window=(-0.4, 0.4))["rho"]
    star, p_left, p_right = _star(result)
    assert abs(p_left / p_right - 1) < 0.1, (p_left, p_right)
    assert 0.9 * STAR_RHO < star < 1.03 * STAR_RHO, star
    assert l1 < 3.1e-2, l1


@pytest.mark.slow
def test_sod_3d_converges_like_phantom():
    """nx = 50, 100 (21,600 and 43,200 particles; 1 and 4 min on 2 cores).  Measured
    L1(ρ) over -0.4 < x < 0.4: 1.03e-2, 6.60e-3 (Phantom with its own lattice: 1.14e-2,
    7.5e-3); star ρ 0.4231 (-0.76 %), 0.4270 (+0.15 %) (Phantom 0.4225, 0.4245)."""
    rows = []
    for nx in (50, 100):
        _, result, scene = _sod_l1(ndim=3, nx=nx)
        rows.append((shocktube_scene.l1_errors(result, scene, window=(-0.4, 0.4))["rho"], _star(result)[0]))
    (l1_50, star_50), (l1_100, star_100) = rows
    assert l1_50 < 1.2 * 1.14e-2 and l1_100 < 1.2 * 7.5e-3, rows
    assert l1_100 < 0.8 * l1_50, rows
    assert abs(star_50 / STAR_RHO - 1) < 0.01 and abs(star_100 / STAR_RHO - 1) < 0.01, rows
