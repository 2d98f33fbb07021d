"""The stability suite (spmhd_jax.stability): the outcomes that must hold at the extremes.

The quick cases run by default; the sweep (every β in a uniform field and in shock tubes,
the Mach 10/100 Sedov blast, the 1000:1 contrast, η to 1000× the Courant limit, float32
on each) is behind the ``stability`` marker:
``python -m pytest -m stability`` (about 35 min on 2 cores, 20 of them the 1000:1 contact
in its two precisions), and
``python -m spmhd_jax.stability --full`` prints the whole table.

Measured (float64, project defaults):

  uniform_field  β = 1e-4: min NN 0.68 dx (0.46 without the correction), ΔE/E 3.5e-3,
                           max mean ε_divB 6.8e-4;  β = 1e10: min NN 0.98, ΔE/E 1.1e-5
  weak_field_shock β = 1e4: E_mag(t)/E_mag(0) = 1.10, ρ L1 against the unmagnetised
                           run 2.9e-5, ΔE/E 6.4e-7
  density_contrast 100:1:  max |v|/c_s 0.058, contact drift 2e-17, ΔE/E 1.3e-6
"""
import pytest

from spmhd_jax import stability


@pytest.fixture(scope="module")
def quick():
    """The quick cases at CI size (smaller than the CLI's defaults)."""
    return {("uniform_field", 1e-4): stability.uniform_field(1e-4, nx=16, n_steps=120),
            ("uniform_field", 1e10): stability.uniform_field(1e10, nx=16, n_steps=120),
            ("weak_field_shock", 1e4): stability.weak_field_shock(1e4, nx=100),
            ("weak_field_shock", 1e10): stability.weak_field_shock(1e10, nx=100),
            ("strong_field_shock", 1e-2): stability.strong_field_shock(1e-2, nx=100),
            ("density_contrast", 10.0): stability.density_contrast(10.0, n_light=60)}


def _check_uniform_field(row, min_nn=0.5, energy=1e-2, divb=1e-2):
    assert row["completed"], row["outcome"]
    assert row["min_nn"] > min_nn, row              # no tensile clumping with the correction
    assert row["energy_change"] < energy, row
    assert row["max_mean_eps_divB"] < divb, row


def _check_weak_field(rows, tol=1e-3):
    """For β ≫ 1 the field is passive: the same E_mag(t)/E_mag(0) for every β and the
    hydrodynamics of the unmagnetised tube."""
    for r in rows:
        assert r["completed"], r["outcome"]
        assert r["rho_l1_vs_hydro"] < 1e-3, r
    ratios = [r["E_mag_ratio"] for r in rows]
    assert 1.0 < ratios[0] < 3.0, ratios        # compression amplifies B_y; nothing runs away
    assert max(ratios) - min(ratios) < tol * ratios[0], ratios


def _check_strong_field(row, l1=0.05, bx=1e-3, energy=2e-2):
    """A parallel field exerts no force: Sod's tube for every β, B_x uniform, no pairing
    (the energy error is the Børve correction's work, which the conservative scheme
    does not balance: 0.3-0.8 % of a total dominated by E_mag)."""
    assert row["completed"], row["outcome"]
    assert row["min_nn"] > 0.5, row
    assert row["rho_l1_exact"] < l1, row
    assert row["Bx_error"] < bx, row
    assert row["energy_change"] < energy, row


def _check_contrast(row, v_tol=0.1):
    assert row["completed"], row["outcome"]
    assert row["max_v_over_cs"] < v_tol, row        # the contact stays in pressure balance
    assert row["contact_drift"] < 1e-3, row
    assert row["energy_change"] < 1e-4, row


def test_strong_and_vanishing_uniform_fields(quick):
    for beta in (1e-4, 1e10):
        _check_uniform_field(quick[("uniform_field", beta)])


def test_weak_field_through_a_shock_stays_passive(quick):
    _check_weak_field([quick[("weak_field_shock", 1e4)], quick[("weak_field_shock", 1e10)]])


def test_strong_parallel_field_leaves_the_shock_tube_hydrodynamic(quick):
    _check_strong_field(quick[("strong_field_shock", 1e-2)])


def test_density_contrast(quick):
    _check_contrast(quick[("density_contrast", 10.0)])


def test_table_lists_every_case(quick):
    table = stability.format_table(list(quick.values()))
    assert len(table.splitlines()) == len(quick) + 1 and "STOPPED" not in table


# ------------------------------------------------------------------ the full sweep
@pytest.mark.stability
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_uniform_field_sweep(dtype):
    for beta in (1e-4, 1e-2, 1.0, 1e2, 1e4, 1e10):
        row = stability.uniform_field(beta, dtype)
        _check_uniform_field(row, energy=1e-2 if dtype == "float64" else 2e-2)
    with_corr = stability.uniform_field(1e-4, dtype)
    without = stability.uniform_field(1e-4, dtype, tensile_correction=False)
    assert without["min_nn"] < with_corr["min_nn"] - 0.1, (with_corr, without)


@pytest.mark.stability
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_weak_field_sweep(dtype):
    rows = [stability.weak_field_shock(b, dtype) for b in (1e4, 1e6, 1e10)]
    _check_weak_field(rows, tol=1e-3 if dtype == "float64" else 1e-2)
    assert stability.weak_field_shock(1e2, dtype)["completed"]


@pytest.mark.stability
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_strong_field_shock_sweep(dtype):
    """β = 1, 1e-2, 1e-4 (44,000 steps at 1e-4: the fast speed is 400× the sound speed
    on the right); without the correction the β = 1e-4 tube pairs up and must stop.  In
    float32 the β = 1e-4 tube is less accurate: the x-force cancels a tension B²/2 = 1e4
    times the gas pressure, so seven digits leave three."""
    f32 = dtype == "float32"      # float32 at β = 1e-4: ρ L1 5.6e-2, |B_x/B0 - 1| 1.1e-3
    for beta in (1.0, 1e-2, 1e-4):
        _check_strong_field(stability.strong_field_shock(beta, dtype), l1=0.08 if f32 else 0.05, bx=3e-3 if f32 else 1e-3)
    nocorr = stability.strong_field_shock(1e-4, dtype, tensile_correction=False)
    assert not nocorr["completed"] and "stopped" in nocorr["outcome"], nocorr


@pytest.mark.stability
@pytest.mark.parametrize("mach", [10.0, 100.0])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_sedov_blast(mach, dtype):
    row = stability.sedov_blast(mach, dtype)
    assert row["completed"], row["outcome"]
    assert row["min_u"] > 0, row
    assert row["radius_ratio_error"] < 0.15, row     # R ∝ t^(1/2) (Sedov-Taylor, 2D)
    assert row["energy_change"] < 1e-2, row


@pytest.mark.stability
@pytest.mark.parametrize("ratio", [100.0, 1000.0])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_density_contrast_sweep(ratio, dtype):
    _check_contrast(stability.density_contrast(ratio, dtype))


@pytest.mark.stability
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_ohmic_diffusion_up_to_a_thousand_times_the_courant_limit(dtype):
    """The sine decays as exp(-η k² t) to 1 % of its amplitude (the artificial
    resistivity adds 0.5 % over the run at η = 0) and the heat balances the field's loss,
    explicitly (5,000 diffusion steps at ratio 1000) and with super-time-stepping."""
    for ratio in (0.0, 1.0, 10.0, 100.0, 1000.0):
        row = stability.ohmic_diffusion(ratio, dtype)
        assert row["completed"], row["outcome"]
        assert row["decay_error"] < 1e-2 and row["energy_change"] < (1e-8 if dtype == "float64" else 1e-5), row
    sts = stability.ohmic_diffusion(1000.0, dtype, sts_substeps=40)
    assert sts["completed"] and sts["steps"] < 100, sts
    assert sts["decay_error"] < 1e-2 and sts["energy_change"] < 1e-5, sts


def test_strong_field_2d_tube_has_no_transverse_force():
    """2D, β = 1e-2 along the normal, the default lattice: every row is a mirror line of
    the tube, so the magnetic pressure B_x²/2 = 100 P_L (which the Børve correction does not
    remove across the field) gives no y-force at t = 0 (on lattices whose rows do not
    match it gave y-accelerations 3-30× the largest x one)."""
    import numpy as np

    from spmhd_jax import integrate, setups

    B0 = np.sqrt(2.0 / 1e-2)
    scene = setups.make_scene("shocktube", preset="sod", ndim=2, nx=32, transverse_layers=20,
                              **{f"{side}.Bx": B0 for side in ("left", "right")})
    rates = integrate.prepare(scene).rates
    a = np.asarray(rates.dvdt)
    assert np.max(np.abs(a[:, 1])) < 1e-9 * np.max(np.abs(a[:, 0])), np.max(np.abs(a[:, 1]))


@pytest.mark.slow
def test_strong_field_2d_tube_keeps_the_1d_accuracy():
    """β = 1e-2 along the normal at nx = 32 (30 s): measured ρ L1 1.90e-2 in 2D (1,440
    particles) against 2.10e-2 in 1D; B_x stays uniform to 2e-6."""
    two = stability.strong_field_shock(1e-2, nx=32, ndim=2)
    one = stability.strong_field_shock(1e-2, nx=32)
    _check_strong_field(two)
    assert two["rho_l1_exact"] < 2.0 * one["rho_l1_exact"], (two, one)
