"""Orszag-Tang vortex (review §5.1.1, Figs 6–7): the shock pattern and the divergence
error with and without constrained hyperbolic/parabolic cleaning.

Measured ε_divB = h|∇·B|/|B| at t = 0.5 (median [25 %, 75 %]), M4, project defaults:

  2D  64²:   cleaned 6.3e-3 [2.7e-3, 1.4e-2]   uncleaned 1.60e-2 [7.0e-3, 3.7e-2]   ratio 2.5
  2D 128²:   cleaned 3.2e-3 [1.4e-3, 6.7e-3]   uncleaned 1.02e-2 [4.2e-3, 2.2e-2]   ratio 3.2
  2D 256²:   cleaned 1.8e-3 [7.7e-4, 3.7e-3]   uncleaned 7.7e-3 [3.2e-3, 1.6e-2]    ratio 4.3
  2D 256², overclean = 2:
             cleaned 1.32e-3 [5.5e-4, 2.7e-3]  uncleaned 7.78e-3 [3.3e-3, 1.6e-2]  ratio 5.9
  3D 32²×12: cleaned 1.5e-2 [7.5e-3, 3.2e-2]   uncleaned 3.0e-2 [1.3e-2, 6.8e-2]   ratio 2.0

The cleaned median lies below the uncleaned 25th percentile in 2D (review Fig. 7), and
the gain grows with resolution (2.5, 3.2, 4.3 at 64², 128², 256²: about ×1.3 per
doubling, so ≈ 5.5 at the review's 512²; 256² takes 24 min for the pair on 2 cores).  At 64² the
cleaning speed matters: overclean = 2 gives a median of 4.6e-3 (ratio 3.5); σ = 0.3 and
0.1 give 7.6e-3 and 1.4e-2 (σ = 1 is the best of the three, as in Tricco & Price 2012).
Density at t = 0.5: min 0.10, max 0.48 at 64² (0.50 at 128²), the two dense
shock fronts crossing the centre as in the review's Fig. 6.  Against the Athena++ map
(1024², ``grid_reference``) the cleaned 64² run has a relative L1 of 0.092 in ρ and
0.209 in B²/2 over the box (docs/validation.md: 128², 256²).
"""
import numpy as np
import pytest

from spmhd_jax import driver, grid_reference, setups
from spmhd_jax.setups import orszag_tang


def _run(cleaning, ndim=2, nx=64, **values):
    scene = setups.make_scene("orszag-tang", ndim=ndim, nx=nx, cleaning=cleaning, **values)
    result = driver.run(scene, 0.5, chunk_steps=50)
    return scene, result, orszag_tang.divb_summary(result)


@pytest.fixture(scope="module")
def runs_2d():
    return {clean: _run(clean) for clean in (True, False)}


def test_cleaning_lowers_the_divergence_error(runs_2d):
    on, off = runs_2d[True][2], runs_2d[False][2]
    assert off["eps_divB_median"] > 2.0 * on["eps_divB_median"], (on, off)
    assert on["eps_divB_median"] < off["eps_divB_q25"], (on, off)
    assert on["eps_divB_mean"] < 0.6 * off["eps_divB_mean"], (on, off)


def test_density_shows_the_shock_pattern(runs_2d, tmp_path):
    """At t = 0.5 the densest gas (2.2 ρ0 at 64²) sits where the two shocks meet at
    (0.5, 0) ≡ (0.5, 1); 7 % of the particles are above 1.5 ρ0; the solution keeps the
    problem's point symmetry ρ(x) = ρ(1 - x) (v and B are odd under it)."""
    scene, result, summary = runs_2d[True]
    rho0 = orszag_tang.RHO0
    assert 0.3 * rho0 < summary["rho_min"] < 0.8 * rho0 and summary["rho_max"] > 1.9 * rho0, summary
    x = np.asarray(result.state.x)
    rho = np.asarray(result.fluid.rho)
    top = x[np.argmax(rho)]
    assert abs(top[0] - 0.5) < 0.1 and min(top[1], 1 - top[1]) < 0.1, top
    assert 0.02 < np.mean(rho > 1.5 * rho0) < 0.2
    from scipy.spatial import cKDTree
    _, j = cKDTree(x, boxsize=1.0).query((1.0 - x) % 1.0)
    assert np.median(np.abs(rho - rho[j]) / rho) < 0.02
    table = orszag_tang.figure(result, scene, tmp_path / "ot.png")
    assert (tmp_path / "ot.png").stat().st_size > 10_000 and table["eps_divB_median"] > 0


@pytest.mark.slow
def test_thin_3d_slab_cleaning():
    """The review's 3D slab at 32² × 12 (12,288 particles)."""
    on, off = _run(True, ndim=3, nx=32)[2], _run(False, ndim=3, nx=32)[2]
    assert off["eps_divB_median"] > 1.5 * on["eps_divB_median"], (on, off)
    assert on["eps_divB_mean"] < 0.7 * off["eps_divB_mean"], (on, off)


@pytest.mark.slow
def test_cleaning_gain_grows_with_resolution():
    """At 128² the cleaned median is more than 3× below the uncleaned one (2.5× at 64²)."""
    on, off = _run(True, nx=128)[2], _run(False, nx=128)[2]
    assert off["eps_divB_median"] > 3.0 * on["eps_divB_median"], (on, off)
    assert on["eps_divB_median"] < off["eps_divB_q25"], (on, off)


@pytest.mark.slow
def test_overcleaning_gives_five_times_lower_divergence_at_256():
    """2D 256², over-cleaning factor 2 (c_h = 2 × the fast speed, Tricco, Price & Bate
    2016; Phantom's overcleanfac; the Courant step halves): the cleaned median ε_divB at
    t = 0.5 is more than 5× below the uncleaned one (measured 5.9×: 1.32e-3 against
    7.78e-3, 1996 and 1337 steps, 38 and 21 min on this project's 2-core machine) and
    below the uncleaned 25th percentile (3.3e-3). About 1 h on 2 cores; the same runs
    from the CLI: ``spmhd run orszag-tang --set ndim=2 --set nx=256 --set overclean=2``
    and ``... --set cleaning=false``."""
    on, off = _run(True, nx=256, overclean=2.0)[2], _run(False, nx=256)[2]
    assert off["eps_divB_median"] > 5.0 * on["eps_divB_median"], (on, off)
    assert on["eps_divB_median"] < off["eps_divB_q25"], (on, off)


def test_l1_against_the_athena_map(runs_2d):
    """The cleaned 64² run against the Athena++ map at t = 0.5: below 1.2 times the
    measured relative L1 (ρ 0.092, B²/2 0.209)."""
    scene, result, _ = runs_2d[True]
    cmp = grid_reference.compare(result, scene)
    assert cmp["reference"] == "orszag_tang_t0.5.npz" and cmp["region"] == ((0.0, 0.0), (1.0, 1.0))
    assert cmp["L1"]["rho"] < 1.2 * 0.092 and cmp["L1"]["pmag"] < 1.2 * 0.209, cmp["L1"]
