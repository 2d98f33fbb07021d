"""Four standard 2D (and 1D) MHD problems: Alfvén wave, current loop, rotor, blast.

Measured (this project's 2-core machine, float64, M4, project defaults):

Circularly polarised Alfvén wave (``alfven_wave``), travelling, t = 1 (one period),
L1 of B_⊥1 over all particles (amplitude A = 0.1):
  1D nx = 32, 64, 128, 256: 3.02e-3, 7.57e-4, 1.89e-4, 4.73e-5 (order 2.00, 2.00, 2.00);
     phase shift -7.5e-3, -1.9e-3, -4.7e-4 wavelengths, amplitude ratio 0.9961, 0.9990,
     0.9997 (the error is the wave's phase: it travels 0.2 % slow at nx = 64).
     Without the mass normalisation (``exact_density=False``: summation density
     1.00176) the L1 at nx = 128 is 5.4e-4 and the order falls to 1.0 (v_A 0.09 % low).
  2D (k at atan 2 to x) nx = 16, 32, 64 (128, 512, 2048 particles): 4.80e-2, 8.50e-3,
     2.45e-3 (order 2.50, 1.79); amplitude ratio 0.923, 0.973, 0.991; phase shift
     -0.135, -0.028, -0.0015.
Current loop (``current_loop``), nx = 64 (2048 particles), t = 1 (one crossing):
  E_mag/E_mag(0) = 0.9904, 0.9880, 0.9868, 0.9858 at t = 0.087, 0.26, 0.52, 1.0; a fit
  1 - E_mag/E_mag(0) = k t^p gives k = 0.0144, p = 0.15 (exp fit: τ ≈ 53): the loss is
  the cleaning removing the ∇·B of the sampled field at r = R and r = 0 in the first
  ~0.1; without cleaning E_mag is kept to 5e-7 (a Lagrangian scheme advects the
  lattice rigidly).  Centroid on v t to 1e-16, |B|²-weighted rms radius 0.2102 →
  0.2087.  nx = 128 (slow test) to t_end = 2: 0.9955, 0.9950, 0.9947 at t = 0.44, 0.87,
  2.0 (fit k = 0.0050, p = 0.10): the loss at t ≈ 1 falls from 1.42 % to 0.50 %.
MHD rotor (``mhd_rotor``, Tóth's taper), nx = 32 (1352 particles, 316 in the disc,
  56 in the taper), t = 0.05: E_tot changes by -2.2e-3 (the Børve correction is not
  energy conserving), L_z about the centre -0.09 % (the anisotropic magnetic stress
  does not conserve angular momentum exactly), the disc's own L_z falls to 0.67 L0
  (magnetic braking; L0 includes the taper's), E_mag grows by 4.4 %, max |B_y| within
  2 r0 reaches 2.08 (B_x = 1.41), ε_divB median 7e-5, max 0.17.
MHD blast (``mhd_blast``), nx = 32 (1536 particles), t = 0.15: E_tot changes by
  -7.4e-4; the strongly over-pressured gas (P > 5 p_out) has sqrt(<x_∥²>/<x_⊥²>) about
  (1, 1) of 1.00, 1.03, 1.14, 1.93, 2.62 at t = 0.012, 0.046, 0.1, 0.13, 0.15 (4.4 at
  nx = 64, t = 0.2); min u 0.149986 against the ambient 0.15.

Default run: 63 s wall (user CPU 63 s) with another developer's pytest sharing the 2
cores (load ~3), most of it XLA compiles: one per particle number and one more per
neighbour-list reallocation (the rotor's start and the blast's first ~0.02 each add
some).  The slow tests (``-m slow``, ~60 s): 2D Alfvén convergence, the current loop
at nx = 128 to t_end = 2.
"""
import numpy as np
import pytest

from spmhd_jax import diagnostics, driver, integrate
from spmhd_jax.setups import alfven_wave, current_loop, mhd_blast, mhd_rotor


def _build(module, **values):
    return module.build(dict(module.DEFAULTS, **values))


# --------------------------------------------------------------------------- Alfvén wave
@pytest.fixture(scope="module")
def alfven_1d():
    out = {}
    for nx in (32, 64, 128):
        scene = _build(alfven_wave, ndim=1, nx=nx)
        res = driver.run(scene, alfven_wave.T_END, chunk_steps=1000)
        out[nx] = (scene, res, alfven_wave.l1_error(res, scene), alfven_wave.wave_fit(res, scene))
    return out


def test_alfven_initial_state_is_the_exact_wave():
    for ndim in (1, 2):
        scene = _build(alfven_wave, ndim=ndim, nx=32)
        s = scene.state
        B, v = np.asarray(s.B), np.asarray(s.v)
        k, e1, _, _ = alfven_wave.geometry(ndim)
        assert np.allclose(B @ k, 1.0) and np.allclose(v @ k, 0.0)
        assert np.allclose(np.sum(B * B, axis=1), 1.0 + 0.1 ** 2)       # |B| uniform
        assert np.allclose(v, -(B - k[None, :]))                        # travelling: v_⊥ = -B_⊥/sqrt(ρ)
        # periodic: the phase of x and x + L (each axis) agrees
        L = np.asarray(scene.config.box.size)
        for axis in range(ndim):
            shift = np.zeros(ndim)
            shift[axis] = L[axis]
            x = np.asarray(s.x)
            a = alfven_wave.exact_solution(x, 0.0, ndim)["B_perp1"]
            b = alfven_wave.exact_solution(x + shift, 0.0, ndim)["B_perp1"]
            assert np.allclose(a, b, atol=1e-12)
    assert _build(alfven_wave, ndim=2, nx=32).state.n == 32 * 16


def test_alfven_1d_converges_at_second_order(alfven_1d):
    errs = [alfven_1d[nx][2] for nx in (32, 64, 128)]
    orders = [np.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert errs[0] < 5e-3, errs                 # 3.02e-3
    assert min(orders) > 1.8, (errs, orders)    # 2.00, 2.00
    for nx in (64, 128):
        assert float(alfven_1d[nx][1].state.time) == alfven_wave.T_END


def test_alfven_1d_keeps_amplitude_and_phase(alfven_1d):
    fit = alfven_1d[64][3]
    assert abs(fit["phase_shift"]) < 5e-3, fit          # -1.9e-3 wavelengths
    assert 0.995 < fit["amplitude_ratio"] <= 1.0, fit   # 0.9990
    assert alfven_1d[64][2] < 0.01 * 0.1                 # L1 7.6e-4 ≪ A


def test_alfven_figure(alfven_1d, tmp_path):
    scene, res, err, _ = alfven_1d[64]
    figs = alfven_wave.figure(res, scene, tmp_path / "alfven.png")
    assert (tmp_path / "alfven.png").stat().st_size > 1000
    assert figs["L1_B_perp1"] == pytest.approx(err)


@pytest.mark.slow
def test_alfven_2d_converges():
    errs, fits = [], []
    for nx in (16, 32, 64):
        scene = _build(alfven_wave, ndim=2, nx=nx)
        res = driver.run(scene, alfven_wave.T_END, chunk_steps=500)
        errs.append(alfven_wave.l1_error(res, scene))
        fits.append(alfven_wave.wave_fit(res, scene))
    orders = [np.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert min(orders) > 1.5, (errs, orders)             # 2.50, 1.79
    assert errs[1] < 0.012 and errs[2] < 4e-3, errs      # 8.5e-3, 2.45e-3
    assert fits[-1]["amplitude_ratio"] > 0.98, fits      # 0.991
    assert all(abs(f["phase_shift"]) < 0.05 for f in fits[1:]), fits   # -0.028, -0.0015


def test_alfven_2d_initial_rates_match_the_exact_wave():
    """nx = 32 (512 particles): the SPH dv/dt and dB/dt at t = 0 against the exact
    ∂v/∂t = -∂B/∂t = 2πA (cos 2πx_∥ ê_1 - sin 2πx_∥ ẑ): mean relative error 4.2e-2
    (1.6e-1 at nx = 16: second order), |dv_∥/dt| ≤ 4e-3 (of 2πA = 0.63).  Checks the
    tilted geometry wraps consistently and the state is in equilibrium."""
    scene = _build(alfven_wave, ndim=2, nx=32)
    c = integrate.prepare(scene)
    k, e1, _, _ = alfven_wave.geometry(2)
    xp = alfven_wave.x_parallel(np.asarray(c.state.x), 2)
    w, A = 2 * np.pi, 0.1
    a_ex = np.outer(w * A * np.cos(w * xp), e1) - np.outer(w * A * np.sin(w * xp), [0.0, 0.0, 1.0])
    a = np.asarray(c.rates.dvdt)
    dBdt = np.asarray(c.rates.dwdt) * np.asarray(c.fluid.rho)[:, None]   # B/ρ evolved, ρ = 1 uniform
    scale = np.mean(np.abs(a_ex))
    assert np.mean(np.abs(a - a_ex)) < 0.06 * scale
    assert np.mean(np.abs(dBdt + a_ex)) < 0.06 * scale
    assert np.max(np.abs(a @ k)) < 0.02 * w * A
    assert np.allclose(np.asarray(c.fluid.rho), 1.0, atol=1e-12)


def test_alfven_rejects_bad_parameters():
    with pytest.raises(ValueError, match="nx"):
        _build(alfven_wave, nx=4)
    with pytest.raises(ValueError, match="nx"):
        _build(alfven_wave, ndim=2, nx=33)
    with pytest.raises(ValueError, match="ndim"):
        _build(alfven_wave, ndim=3)
    with pytest.raises(ValueError, match="amplitude"):
        _build(alfven_wave, amplitude=-0.1)


# --------------------------------------------------------------------------- current loop
LOOP_NX, LOOP_T = 64, 1.0


@pytest.fixture(scope="module")
def loop_run():
    scene = _build(current_loop, nx=LOOP_NX)
    start = current_loop.loop_summary(*_state_fluid(integrate.prepare(scene)), scene)
    rows = []
    res = driver.run(scene, LOOP_T, chunk_steps=10,
                        on_chunk=lambda c: rows.append(current_loop.loop_summary(c.state, c.fluid, scene)))
    return scene, res, start, rows


def _lattice_e_mag(scene):
    s = scene.state
    return float(0.5 * np.sum(np.asarray(s.m) * np.sum(np.asarray(s.B) ** 2, axis=1)))


def _state_fluid(carry):
    return carry.state, carry.fluid


def test_current_loop_initial_field():
    scene = _build(current_loop, nx=LOOP_NX)
    x, B = np.asarray(scene.state.x), np.asarray(scene.state.B)
    r = np.hypot(x[:, 0], x[:, 1])
    inside = r < current_loop.R_LOOP
    assert np.allclose(np.hypot(B[inside, 0], B[inside, 1]), current_loop.A0)
    assert np.all(B[~inside] == 0) and np.all(B[:, 2] == 0)
    assert np.allclose(np.sum(B[:, :2] * x, axis=1), 0.0, atol=1e-18)   # azimuthal
    assert scene.state.n == LOOP_NX * LOOP_NX // 2
    with pytest.raises(ValueError, match="nx"):
        _build(current_loop, nx=15)


def test_current_loop_magnetic_energy_decays_slowly(loop_run):
    _, res, start, rows = loop_run
    t = np.array([r["time"] for r in rows])
    ratio = np.array([r["E_mag"] for r in rows]) / start["E_mag"]
    assert t[-1] == LOOP_T
    assert np.all(np.diff(ratio) < 0), ratio          # monotonic decay
    assert 0.975 < ratio[-1] < 0.995, ratio[-1]       # 0.9858 at t = 1
    fit = current_loop.decay_fit(t, ratio)
    # most of the loss is early (cleaning the sampled field's ∇·B): 1 - ratio ∝ t^0.15
    assert 0.05 < fit["p"] < 0.4, fit
    assert 0.005 < fit["k"] < 0.03, fit               # 0.0144


def test_current_loop_moves_with_the_flow_and_keeps_its_shape(loop_run):
    scene, res, start, rows = loop_run
    end = rows[-1]
    assert end["centroid_offset"] < end["mean_h"], end             # measured ~1e-16
    mid = rows[len(rows) // 2]                                      # off the start point
    assert mid["centroid_offset"] < mid["mean_h"] and mid["time"] > 0.3, mid
    assert abs(end["rms_radius"] / start["rms_radius"] - 1) < 0.02, (start, end)   # -0.7 %


@pytest.mark.slow
def test_current_loop_standard_resolution():
    """nx = 128 (8192 particles) to t_end = 2: E_mag/E_mag(0) = 0.9955, 0.9950, 0.9947
    at t = 0.44, 0.87, 2.0 (the loss at t ≈ 1, 0.50 %, is 0.35 of nx = 64's)."""
    scene = _build(current_loop, nx=128)
    start = current_loop.loop_summary(*_state_fluid(integrate.prepare(scene)), scene)
    res = driver.run(scene, current_loop.T_END, chunk_steps=100)
    end = current_loop.loop_summary(res.state, res.carry.fluid, scene)
    assert 0.99 < end["E_mag"] / start["E_mag"] < 0.999, (start, end)
    assert end["centroid_offset"] < end["mean_h"], end
    assert abs(end["rms_radius"] / start["rms_radius"] - 1) < 0.01, (start, end)


def test_current_loop_figure(loop_run, tmp_path):
    scene, res, _, _ = loop_run
    figs = current_loop.figure(res, scene, tmp_path / "loop.png")
    assert (tmp_path / "loop.png").stat().st_size > 1000
    assert 0.9 < figs["E_mag_over_continuum"] < 1.0, figs     # 0.967 (the lattice sampling: 0.981 at t = 0)
    c0 = integrate.prepare(scene)
    e0 = float(diagnostics.magnetic_energy(c0.state, c0.fluid, scene.params))
    assert abs(e0 / _lattice_e_mag(scene) - 1) < 1e-3      # summation density within 3e-4 of rho = 1
    assert figs["E_mag_ratio"] == pytest.approx(res.history[-1]["E_mag"] / e0)


# --------------------------------------------------------------------------- rotor
ROTOR_NX, ROTOR_T = 32, 0.05


@pytest.fixture(scope="module")
def rotor_run():
    scene = _build(mhd_rotor, nx=ROTOR_NX)
    c0 = integrate.prepare(scene)
    start = mhd_rotor.rotor_summary(c0.state, c0.fluid, scene.params, scene)
    res = driver.run(scene, ROTOR_T, chunk_steps=200)
    end = mhd_rotor.rotor_summary(res.state, res.carry.fluid, scene.params, scene)
    return scene, res, start, end


def test_rotor_initial_state():
    scene = _build(mhd_rotor, nx=ROTOR_NX)
    x, v = np.asarray(scene.state.x), np.asarray(scene.state.v)
    d = x - 0.5
    r = np.hypot(d[:, 0], d[:, 1])
    disc = np.arange(scene.state.n) < scene.meta["n_disc"]
    taper = ~disc & (np.arange(scene.state.n) < scene.meta["n_disc"] + scene.meta["n_taper"])
    assert np.all(r[disc] < mhd_rotor.R0) and np.all(r[~disc] >= mhd_rotor.R0)
    assert np.all(r[taper] < mhd_rotor.R1) and np.all(r[~disc & ~taper] >= mhd_rotor.R1)
    m = float(scene.state.m[0])
    assert abs(taper.sum() * m - mhd_rotor.taper_mass(mhd_rotor.R1)) <= 0.5 * m   # Tóth's 1 + 9f, to half a particle
    s = np.linspace(mhd_rotor.R0, mhd_rotor.R1, 2001)   # the profile's mass-weighted mean radius, 0.10559
    w = s * s * mhd_rotor.taper_density(s)
    mean_r = np.sum(w * s) / np.sum(w)
    assert abs(r[taper].mean() - mean_r) < 0.05 * (mhd_rotor.R1 - mhd_rotor.R0)   # -0.04 (one ring at nx = 32)
    # number density ratio ≈ 10: the disc holds 10 π r0² nx² particles to a few %
    assert abs(disc.sum() / (10 * np.pi * 0.01 * ROTOR_NX ** 2) - 1) < 0.05
    assert np.allclose(np.hypot(v[disc, 0], v[disc, 1]), mhd_rotor.OMEGA * r[disc])
    assert np.all(v[r >= mhd_rotor.R1] == 0)
    with pytest.raises(ValueError, match="nx"):
        _build(mhd_rotor, nx=10)


def test_rotor_conservation(rotor_run):
    scene, res, start, end = rotor_run
    assert end["time"] == ROTOR_T
    assert abs(end["E_tot"] / start["E_tot"] - 1) < 3e-3, (start, end)   # -2.2e-3 (Børve)
    assert abs(end["L_z"] / start["L_z"] - 1) < 0.03, (start, end)       # -0.09 %
    assert float(np.min(np.asarray(res.state.u))) > 0


def test_rotor_winds_the_field_and_brakes_the_disc(rotor_run):
    scene, res, start, end = rotor_run
    assert start["max_By_near"] == 0.0
    assert end["max_By_near"] > 0.5 * mhd_rotor.B0, end                  # 2.08 (B0 = 1.41)
    assert end["E_mag"] / start["E_mag"] > 1.02, (start, end)            # 1.044
    assert 0.5 < end["L_z_disc"] / start["L_z"] < 0.9, (start, end)      # 0.67
    eps = np.asarray(diagnostics.divb_error(res.state, res.carry.fluid, res.carry.rates))
    assert np.median(eps) < 1e-3 and eps.max() < 0.6, (np.median(eps), eps.max())   # 7e-5, 0.17


def test_rotor_figure(rotor_run, tmp_path):
    scene, res, _, _ = rotor_run
    figs = mhd_rotor.figure(res, scene, tmp_path / "rotor.png")
    assert (tmp_path / "rotor.png").stat().st_size > 1000
    assert figs["rho_max"] > 5


# --------------------------------------------------------------------------- blast
BLAST_NX, BLAST_T = 32, 0.15


@pytest.fixture(scope="module")
def blast_run():
    scene = _build(mhd_blast, nx=BLAST_NX)
    c0 = integrate.prepare(scene)
    e0 = float(diagnostics.total_energy(c0.state, scene.config, c0.fluid, scene.params))
    res = driver.run(scene, BLAST_T, chunk_steps=200)
    e1 = float(diagnostics.total_energy(res.state, scene.config, res.carry.fluid, scene.params))
    return scene, res, e0, e1


def test_blast_initial_state():
    scene = _build(mhd_blast, nx=BLAST_NX)
    x, u = np.asarray(scene.state.x), np.asarray(scene.state.u)
    r = np.hypot(x[:, 0], x[:, 1])
    assert scene.state.n == BLAST_NX * BLAST_NX * 3 // 2
    assert np.allclose(u[r < 0.1], 10 / (2 / 3)) and np.allclose(u[r >= 0.1], 0.1 / (2 / 3))
    assert np.allclose(np.asarray(scene.state.B), [2 ** -0.5, 2 ** -0.5, 0.0])
    for bad in (dict(nx=15), dict(p_in=0.0), dict(b0=-1.0)):
        with pytest.raises(ValueError, match=list(bad)[0]):
            _build(mhd_blast, **bad)


def test_blast_conserves_energy_and_stays_positive(blast_run):
    scene, res, e0, e1 = blast_run
    assert float(res.state.time) == BLAST_T
    assert abs(e1 / e0 - 1) < 1.5e-3, (e0, e1)                # -7.4e-4
    u_out = scene.meta["p_out"] / ((mhd_blast.GAMMA - 1) * mhd_blast.RHO)
    assert float(np.min(np.asarray(res.state.u))) > 0.99 * u_out


def test_blast_is_elongated_along_the_field(blast_run):
    scene, res, _, _ = blast_run
    s = mhd_blast.shape_summary(res.state, res.carry.fluid, scene)
    assert s["n_disturbed"] > 100, s
    assert s["elongation"] > 1.8, s                             # 2.62


def test_blast_figure(blast_run, tmp_path):
    scene, res, _, _ = blast_run
    figs = mhd_blast.figure(res, scene, tmp_path / "blast.png")
    assert (tmp_path / "blast.png").stat().st_size > 1000
    assert figs["n_particles"] == scene.state.n


@pytest.mark.parametrize("module", [alfven_wave, current_loop, mhd_rotor, mhd_blast])
def test_registration_constants(module):
    assert isinstance(module.DESCRIPTION, str) and "\n" not in module.DESCRIPTION
    assert isinstance(module.T_END, float) and module.T_END > 0
    assert callable(module.build) and callable(module.figure) and isinstance(module.DEFAULTS, dict)
