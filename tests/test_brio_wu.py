"""Brio-Wu shock tube (γ = 5/3, t = 0.1) against the Athena++ reference shipped in spmhd_jax/data.

Norm: mean |q - q_ref(x)| over the particles with -0.4 < x < 0.4 (reference linearly
interpolated), as the reference README prescribes.  Defaults: M4, h_fact 1.2, B/ρ,
Børve correction β̂ = ½, Price et al. (2018) resistivity, cleaning, Morris & Monaghan
viscosity switch, conductivity.
"""
import numpy as np
import pytest

from spmhd_jax import driver, setups
from spmhd_jax.plot import particle_fields
from spmhd_jax.setups import shocktube_scene

REFERENCE = "brio_wu_gamma53_t0.1.npz"

# measured L1 in 1D (nx = left-state particles across [-0.5, 0]):
#   nx = 200: rho 1.18e-2, vx 2.13e-2, vy 3.26e-2, By 2.24e-2
#   nx = 400: rho 7.34e-3, vx 1.29e-2, vy 2.15e-2, By 1.42e-2
#   nx = 800: rho 4.94e-3, vx 7.76e-3, vy 1.48e-2, By 1.03e-2
TOLERANCE = {200: dict(rho=1.55e-2, vx=2.8e-2, vy=4.2e-2, By=2.9e-2),
             400: dict(rho=9.5e-3, vx=1.7e-2, vy=2.8e-2, By=1.85e-2)}


def _run(nx, ndim=1, **kw):
    scene = setups.make_scene("shocktube", preset="brio-wu", ndim=ndim, nx=nx, **kw)
    result = driver.run(scene, 0.1, chunk_steps=400)
    return particle_fields(result)


def _l1(f):
    ref = shocktube_scene.load_reference(REFERENCE)
    sel = (f["x"] > -0.4) & (f["x"] < 0.4)
    return {k: float(np.mean(np.abs(f[k][sel] - np.interp(f["x"][sel], ref["x"], ref[k]))))
            for k in ("rho", "vx", "vy", "By")}


def _jump_width(f, x0, lo, hi):
    """Particle spacings between the first and last particle whose B_y lies inside
    the 10–90 % band of the jump lo → hi, within ±0.04 of x0."""
    order = np.argsort(f["x"])
    x, By = f["x"][order], f["By"][order]
    near = np.abs(x - x0) < 0.04
    a, b = sorted((lo + 0.1 * (hi - lo), lo + 0.9 * (hi - lo)))
    inside = near & (By > a) & (By < b)
    return (x[inside].max() - x[inside].min()) / np.median(np.diff(x[near]))


@pytest.fixture(scope="module")
def runs():
    return {nx: _run(nx) for nx in (200, 400)}


def test_l1_errors_against_reference_fall_with_resolution(runs):
    errs = {nx: _l1(f) for nx, f in runs.items()}
    for nx, tol in TOLERANCE.items():
        for k, t in tol.items():
            assert errs[nx][k] < t, (nx, k, errs[nx][k])
    for k in ("rho", "vx", "vy", "By"):
        assert errs[400][k] < 0.75 * errs[200][k], (k, errs)


def test_bx_stays_constant_and_bz_zero(runs):
    """1D: B_x changes only through ρ d(B/ρ)/dt truncation (measured 1.2e-4, 8.6e-5)."""
    for f in runs.values():
        assert np.max(np.abs(f["Bx"] - 0.75)) < 3e-4
        assert np.max(np.abs(f["Bz"])) < 1e-12


def test_by_discontinuities_are_sharp(runs):
    """Compound wave (x ≈ -0.03): 2.7 and 2.6 spacings measured at nx = 200, 400; slow
    shock (x ≈ 0.133): 4.3 at nx = 200 (at nx = 400 post-shock noise enters the band)."""
    for f in runs.values():
        assert _jump_width(f, -0.03, 0.53, -0.45) <= 8
    assert _jump_width(runs[200], 0.133, -0.53, -0.87) <= 8


@pytest.mark.slow
def test_brio_wu_3d():
    """3D cubic lattices (the review's geometry at reduced size: nx = 50 gives
    100×12×12 | 50×6×6 particles).  Measured: L1 rho 1.8e-2, vx 2.8e-2, vy 5.5e-2,
    By 3.5e-2; max |B_x - 0.75| = 3.1e-3, max |B_z| = 1.3e-2."""
    f = _run(50, ndim=3, lattice="cubic")
    errs = _l1(f)
    assert errs["rho"] < 2.5e-2 and errs["By"] < 5e-2, errs
    assert np.max(np.abs(f["Bx"] - 0.75)) < 1e-2 and np.max(np.abs(f["Bz"])) < 3e-2


def test_shipped_reference_matches_its_registry_entry():
    """The file's own γ, time and B_x are those REFERENCES declares for it."""
    for name, r in shocktube_scene.REFERENCES.items():
        d = shocktube_scene.load_reference(name)
        assert float(d["gamma"]) == pytest.approx(r["gamma"], rel=1e-12)
        assert float(d["time"]) == pytest.approx(r["time"], rel=1e-12)
        assert float(d["Bx"]) == r["left"].Bx == r["right"].Bx


def test_reference_is_picked_by_gamma_states_and_time():
    """γ = 5/3 at t = 0.1 finds the Athena++ file, γ = 2 its own; γ = 1.4, another time or
    other states find none and say why in one line."""
    scene = setups.make_scene("shocktube", preset="brio-wu", nx=8)
    assert shocktube_scene.find_reference(scene, 0.1) == (REFERENCE, None)
    gamma2 = setups.make_scene("shocktube", preset="brio-wu", nx=8, gamma=2.0)
    assert shocktube_scene.find_reference(gamma2, 0.1) == ("brio_wu_gamma2_t0.1.npz", None)
    for other, t in ((setups.make_scene("shocktube", preset="brio-wu", nx=8, gamma=1.4), 0.1),
                     (scene, 0.05),
                     (setups.make_scene("shocktube", preset="brio-wu", nx=8, **{"right.P": 0.2}), 0.1)):
        name, reason = shocktube_scene.find_reference(other, t)
        assert name is None and "no reference" in reason and "\n" not in reason
        assert shocktube_scene.exact_solution(other, t) is None


def test_cli_says_when_no_reference_matches(tmp_path, capsys):
    """Brio-Wu with γ = 1.4: a one-line warning, and the JSON table names the reason."""
    import json

    from spmhd_jax import cli

    with pytest.warns(UserWarning, match=r"no reference solution for this MHD tube \(gamma=1.4"):
        rc = cli.main(["run", "shocktube", "--set", "preset=brio-wu", "--set", "gamma=1.4", "--set", "nx=16",
                       "--t-end", "0.1", "--out", str(tmp_path)])
    assert rc == 0
    table = json.loads((tmp_path / "shocktube_brio-wu.json").read_text())   # named by setup and preset
    assert table["reference"].startswith("none: no reference solution") and table["L1"] == {}
