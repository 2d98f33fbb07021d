"""The stability suite: the solver at the extremes, each case a short run that must
complete, conserve what it should and keep its errors bounded.

    python -m spmhd_jax.stability [--full] [--dtypes float64 float32]

prints one table (case, parameter, precision, outcome, figures) and writes
``stability.json`` in the working directory.  ``tests/test_stability.py`` asserts the
outcomes that must hold (the quick cases in the default test run, the rest behind the
``stability`` marker).  The cases:

``uniform_field(beta)``
    A 2D periodic lattice perturbed by 5 % of the spacing, ρ = 1, P = 1 (γ = 5/3),
    v = 0 and a uniform field B = B0 x̂ with β = 2μ0P/B0² from 1e-4 (magnetically
    dominated: the regime of the tensile instability) to 1e10 (a vanishing field),
    run for a fixed number of steps (the time step follows the fast speed, so each run
    covers the same number of fast-wave crossings of h); ``uniform_field_nocorr`` is
    the same without the Børve correction, to show the clumping it prevents.  Figures: the smallest
    nearest-neighbour distance in lattice spacings (clumping: < ½), the relative
    total-energy change, the largest mean ε_divB = h|∇·B|/|B| along the run and the
    relative change of E_mag.
``weak_field_shock(beta)``
    Sod's shock tube (1D, the review's defaults) threaded by a field
    B = B0 (1, 1, 0)/√2 with β = 2μ0 P_L/B0² from 1e2 to 1e10.  For β ≫ 1 the field is
    passive: E_mag(t)/E_mag(0) must be the same for every β (a field that grew
    spuriously in the weak-field limit, the failure Tricco & Price 2013 describe,
    would break this scale invariance).  Figures: E_mag(t)/E_mag(0), the density L1
    difference to the unmagnetised run.
``strong_field_shock(beta)``
    Sod's tube (1D, the review's defaults) threaded by a uniform field B = B0 x̂ along
    the shock normal, β = 2μ0 P_L/B0² from 1 down to 1e-4.  A parallel field exerts no
    force in ideal MHD, so the exact solution is Sod's for every β; but the SPMHD stress
    carries the tension -B_x²/2 along x (negative for β < 2: the tensile instability),
    and the Børve correction with β̂ = ½ cancels it exactly for a uniform B_x (review
    §4.2; with β̂ = 1 it leaves a background pressure B_x²/2 whose SPH error at the
    density jumps ruins the tube).  ``strong_field_shock_nocorr`` is the β = 1e-4 tube
    without the correction (the particles pair up and h outgrows the list: the run must
    stop loudly).  ``strong_field_shock_2d`` is the β = 1e-2 tube in 2D: the
    transverse stress P + B_x²/2 (β̂ = ½ removes only the tension along the field)
    gives no y-force only where every row of the lattice is a mirror line of the whole
    tube, as on the default ``close_packed_x`` tube lattice (its less dense block on
    the rows of the denser one); on lattices whose rows do not match across the
    interface the y-forces at t = 0 are many times the hydrodynamic ones and the flow
    is destroyed.  Figures: the smallest nearest-neighbour
    distance in units of the local spacing (m/ρ)^(1/ndim) (clumping: < ½), the density
    L1 error against the exact Sod solution (the artificial viscosity's signal speed is
    the fast speed, so it grows as β falls), max |v_x| over Sod's 0.93, max |B_x/B0 - 1|,
    the energy error.
``sedov_blast(mach)``
    A 2D Sedov–Taylor blast in a magnetised medium (β = 2μ0P/B² = 1e4 so the field is
    dynamically negligible): energy E = 1 deposited in the particles within 2 h of
    the centre of a periodic box of ρ = 1, the ambient pressure set so that a front at
    R = (E t²/ρ)^(1/4) moving at dR/dt = R/(2t) has Mach number ``mach`` at the end.
    Figures: the Sedov–Taylor scaling R ∝ t^(1/2) checked between t/4 and t (the
    density-peak radius must double; the similarity constant is not used), min u, the
    energy error.
``ohmic_diffusion(ratio)``
    A 1D sine field decaying by Ohmic resistivity (all other terms at their defaults),
    η from 0 to the value at which the diffusion time step C_η h²/η is ``ratio`` =
    1000 times below the Courant step, explicit and with super-time-stepping
    (``ohmic_diffusion_sts``).  Figures: the amplitude's departure from exp(-η k² t)
    (in units of the initial amplitude), min u, the energy error.
``density_contrast(ratio)``
    A 1D stationary contact in pressure balance: ρ = ``ratio`` inside a slab |x| < w/2
    and 1 outside with equal particle masses (so the spacing and h change by ``ratio``),
    P = 1 everywhere.  The slab is 10 light spacings wide, narrowed to hold at most 1000
    particles (1 spacing at 1000:1, still ~800 dense smoothing lengths): the light
    particles next to it then have every dense particle as a neighbour, so the neighbour
    rows grow from ~5 to ~1000.  Figures: max |v| in units of the sound speed of the light gas, the
    contact's drift, the neighbour-list capacity, the energy error.

Every run uses the project defaults (M4, the viscosity switch, conductivity, the Børve
correction with its β switch, Price et al. 2018 resistivity, cleaning) unless a case
says otherwise.  A case's ``completed`` is False when the run raised
``SimulationError`` (its message is kept as ``outcome``).
"""
from __future__ import annotations

import argparse
import functools
import json
import time
from dataclasses import replace as _replace

import jax.numpy as jnp
import numpy as np

from . import diagnostics, driver, integrate, setups
from .carry import SimulationError
from .config import Config, default_params
from .scene import Scene
from .setups.lattice import make_lattice
from .state import make_state, restricted_to

QUICK = [("uniform_field", 1e-4), ("uniform_field", 1e10), ("weak_field_shock", 1e4),
         ("weak_field_shock", 1e10), ("strong_field_shock", 1e-2), ("density_contrast", 10.0)]
FULL = ([("uniform_field", b) for b in (1e-4, 1e-2, 1.0, 1e2, 1e4, 1e10)]
        + [("uniform_field_nocorr", 1e-4)]
        + [("weak_field_shock", b) for b in (1e2, 1e4, 1e6, 1e10)]
        + [("strong_field_shock", b) for b in (1.0, 1e-2, 1e-4)]
        + [("strong_field_shock_nocorr", 1e-4), ("strong_field_shock_2d", 1e-2)]
        + [("sedov_blast", m) for m in (10.0, 100.0)]
        + [("density_contrast", r) for r in (10.0, 100.0, 1000.0)]
        + [("ohmic_diffusion", r) for r in (0.0, 1.0, 10.0, 100.0, 1000.0)]
        + [("ohmic_diffusion_sts", 1000.0)])


def _cast(scene: Scene, dtype: str) -> Scene:
    return scene.astype(jnp.float32 if dtype == "float32" else jnp.float64)


def _run(scene: Scene, t_end: float, max_steps: int | None = None):
    """(result or None, outcome message, wall seconds)."""
    t0 = time.perf_counter()
    try:
        kwargs = {} if max_steps is None else dict(max_steps=max_steps)
        result = driver.run(scene, t_end, chunk_steps=100, **kwargs)
    except SimulationError as err:
        return None, f"stopped: {err}", time.perf_counter() - t0
    return result, "completed", time.perf_counter() - t0


def _energy_change(result, scene) -> float:
    """|E(t) - E(0)|/|E(0)|, E the total energy including E_ψ."""
    e0 = diagnostics.summary(integrate.prepare(scene), scene)["E_tot"]
    return abs(result.history[-1]["E_tot"] - e0) / abs(e0)


# ------------------------------------------------------------------------------ cases
def uniform_field(beta: float, dtype: str = "float64", nx: int = 24, n_steps: int = 150,
                  tensile_correction: bool = True) -> dict:
    dx = 1.0 / nx
    lat = make_lattice("cubic", (0.0, 0.0), (1.0, 1.0), dx, perturbation=0.05 * dx, seed=3)
    config = Config(box=lat.box, mhd=True, tensile_correction=tensile_correction)
    params = default_params(config, gamma=5.0 / 3.0)
    P, rho = 1.0, 1.0
    B0 = np.sqrt(2.0 * float(params.mu0) * P / beta)
    B = np.tile([B0, 0.0, 0.0], (lat.n, 1))
    state = make_state(lat.x, np.zeros((lat.n, 3)), np.full(lat.n, rho / lat.n),
                       P / ((5.0 / 3.0 - 1.0) * rho), float(params.hfact) * dx, alpha=0.0, B=B)
    scene = _cast(Scene(state, config, params, meta=dict(dx=dx)), dtype)
    v_fast = np.sqrt(5.0 / 3.0 * P / rho + B0 ** 2 / (float(params.mu0) * rho))
    # n_steps Courant steps of the fast speed: t = n C h / v_fast
    t_end = n_steps * config.C_cour * float(params.hfact) * dx / v_fast
    result, outcome, wall = _run(scene, t_end)
    row = dict(case="uniform_field" if tensile_correction else "uniform_field_nocorr", parameter=beta, parameter_name="beta", dtype=dtype, particles=lat.n,
               completed=result is not None, outcome=outcome, wall_s=wall)
    if result is not None:
        from .setups.isolated_wave import pairing

        h = result.history
        row.update(steps=h[-1]["step"], min_nn=pairing(result.state, scene)["min_nn"],
                   energy_change=_energy_change(result, scene),
                   max_mean_eps_divB=max(r["divB_mean"] for r in h),
                   E_mag_change=abs(h[-1]["E_mag"] / (0.5 * B0 ** 2 / float(params.mu0)) - 1.0))
    return row


def _sod_scene(beta: float | None, nx: int, dtype: str) -> Scene:
    values = dict(preset="sod", ndim=1, nx=nx)
    if beta is not None:
        B0 = np.sqrt(2.0 * 1.0 / beta)  # P_L = 1, μ0 = 1
        for side in ("left", "right"):
            values[f"{side}.Bx"] = values[f"{side}.By"] = B0 / np.sqrt(2.0)
    return _cast(setups.make_scene("shocktube", **values), dtype)


@functools.lru_cache(maxsize=8)
def _sod_density(nx: int, dtype: str, t_end: float) -> np.ndarray:
    """ρ of the unmagnetised tube at t_end, particles in x order (shared by the β sweep)."""
    hydro = driver.run(_sod_scene(None, nx, dtype), t_end, chunk_steps=100)
    return np.asarray(hydro.fluid.rho)[np.argsort(np.asarray(hydro.state.x[:, 0]))]


def weak_field_shock(beta: float, dtype: str = "float64", nx: int = 200, t_end: float = 0.2) -> dict:
    scene = _sod_scene(beta, nx, dtype)
    result, outcome, wall = _run(scene, t_end)
    row = dict(case="weak_field_shock", parameter=beta, parameter_name="beta", dtype=dtype,
               particles=scene.state.n, completed=result is not None, outcome=outcome, wall_s=wall)
    if result is not None:
        order = np.argsort(np.asarray(result.state.x[:, 0]))
        rho, rho_h = np.asarray(result.fluid.rho)[order], _sod_density(nx, dtype, t_end)
        h = result.history
        E_mag0 = diagnostics.summary(integrate.prepare(scene), scene)["E_mag"]
        row.update(steps=h[-1]["step"], E_mag_ratio=h[-1]["E_mag"] / E_mag0,
                   rho_l1_vs_hydro=float(np.mean(np.abs(rho - rho_h))),
                   energy_change=_energy_change(result, scene))
    return row


def strong_field_shock(beta: float, dtype: str = "float64", nx: int = 200, t_end: float = 0.1,
                       tensile_correction: bool = True, ndim: int = 1) -> dict:
    B0 = np.sqrt(2.0 * 1.0 / beta)  # P_L = 1, μ0 = 1
    values = dict(preset="sod", ndim=ndim, nx=nx, tensile_correction=tensile_correction,
                  **{f"{side}.Bx": B0 for side in ("left", "right")})
    if ndim > 1:
        values["transverse_layers"] = 20      # the box wide enough for the rarefied h
    scene = _cast(setups.make_scene("shocktube", **values), dtype)
    result, outcome, wall = _run(scene, t_end, max_steps=500_000)
    case = ("strong_field_shock" if tensile_correction else "strong_field_shock_nocorr") + ("_2d" if ndim > 1 else "")
    row = dict(case=case, parameter=beta, parameter_name="beta", dtype=dtype, particles=scene.state.n,
               completed=result is not None, outcome=outcome, wall_s=wall)
    if result is not None:
        from .setups.isolated_wave import nearest_neighbour_distances
        from .setups.shocktube_scene import exact_solution

        m = scene.meta
        x, rho = np.asarray(result.state.x[:, 0]), np.asarray(result.fluid.rho)
        hydro = _replace(scene.config, mhd=False)
        ex = exact_solution(_replace(scene, state=restricted_to(scene.state, hydro), config=hydro), t_end)
        # in units of the local spacing (m/ρ)^(1/ndim)
        nn = (nearest_neighbour_distances(result.state.x, scene.config.box)
              / (np.asarray(result.state.m) / rho) ** (1.0 / ndim))
        row.update(steps=result.history[-1]["step"], min_nn=float(nn.min()),
                   rho_l1_exact=diagnostics.l1_error(x, rho, ex["x"], ex["rho"], (m["x_min"], m["x_max"])),
                   vx_max_over_sod=float(np.max(np.abs(np.asarray(result.state.v[:, 0])))) / float(np.max(ex["vx"])),
                   Bx_error=float(np.max(np.abs(np.asarray(result.state.B[:, 0]) / B0 - 1.0))),
                   energy_change=_energy_change(result, scene))
    return row


def _shock_radius(result, dx) -> float:
    """Radius of the azimuthally averaged density peak (bins of half a spacing)."""
    x = np.asarray(result.state.x)
    rho = np.asarray(result.fluid.rho)
    rr = np.hypot(x[:, 0], x[:, 1])
    edges = np.arange(0.0, 0.5, 0.5 * dx)
    k = np.digitize(rr, edges) - 1
    prof = np.array([rho[k == i].mean() if np.any(k == i) else 0.0 for i in range(edges.size - 1)])
    i = int(np.argmax(prof))
    return float(0.5 * (edges[i] + edges[i + 1]))


def sedov_blast(mach: float, dtype: str = "float64", nx: int = 64, t_end: float = 0.05) -> dict:
    gamma, rho0, E = 5.0 / 3.0, 1.0, 1.0
    dx = 1.0 / nx
    lat = make_lattice("cubic", (-0.5, -0.5), (0.5, 0.5), dx)
    config = Config(box=lat.box, mhd=True)
    params = default_params(config, gamma=gamma)
    h0 = float(params.hfact) * dx
    m = np.full(lat.n, rho0 / lat.n)
    # front radius R ~ (E t²/ρ)^(1/4) (the similarity constant is of order 1), speed
    # dR/dt = R/(2t) at t_end; the ambient sound speed is that / mach
    R = (E * t_end ** 2 / rho0) ** 0.25
    c0 = R / (2.0 * t_end) / mach
    P0 = rho0 * c0 ** 2 / gamma
    r = np.hypot(lat.x[:, 0], lat.x[:, 1])
    hot = r < 2.0 * h0
    u = np.full(lat.n, P0 / ((gamma - 1.0) * rho0))
    u[hot] += E / (m[hot].sum())
    B0 = np.sqrt(2.0 * P0 / 1e4)
    B = np.tile([B0, 0.0, 0.0], (lat.n, 1))
    state = make_state(lat.x, np.zeros((lat.n, 3)), m, u, h0, alpha=float(params.alpha_min), B=B)
    scene = _cast(Scene(state, config, params), dtype)
    early, _, _ = _run(scene, 0.25 * t_end)
    result, outcome, wall = _run(scene, t_end)
    row = dict(case="sedov_blast", parameter=mach, parameter_name="Mach", dtype=dtype, particles=lat.n,
               completed=result is not None and early is not None, outcome=outcome, wall_s=wall)
    if row["completed"]:
        r1, r4 = _shock_radius(early, dx), _shock_radius(result, dx)
        row.update(steps=result.history[-1]["step"], r_shock=r4, r_shock_quarter_time=r1,
                   # Sedov-Taylor in 2D: R ∝ t^(1/2), so R(t)/R(t/4) = 2
                   radius_ratio_error=abs(r4 / r1 - 2.0) / 2.0,
                   min_u=float(np.min(np.asarray(result.state.u))),
                   energy_change=_energy_change(result, scene))
    return row


def density_contrast(ratio: float, dtype: str = "float64", n_light: int = 100, t_end: float = 0.2) -> dict:
    """1D, periodic [-0.5, 0.5): a dense slab at the centre in pressure balance."""
    from .box import Box

    dx = 1.0 / n_light
    k = int(max(1, min(10, 1000 // ratio)))       # the slab is k light spacings wide
    width = k * dx
    # light sites half a spacing outside the slab's edges
    light = (np.arange(n_light) + (0.5 if k % 2 == 0 else 0.0)) * dx - 0.5
    light = light[np.abs(light) > 0.5 * width]
    n_dense = int(round(k * ratio))
    dense = -0.5 * width + (np.arange(n_dense) + 0.5) * (width / n_dense)
    x = np.concatenate([light, dense])[:, None]
    rho = np.concatenate([np.ones(light.size), np.full(n_dense, ratio)])
    gamma, P = 5.0 / 3.0, 1.0
    box = Box((-0.5,), (0.5,), (True,))
    config = Config(box=box)
    params = default_params(config, gamma=gamma)
    h = float(params.hfact) * dx / rho
    state = make_state(x, np.zeros((x.shape[0], 3)), np.full(x.shape[0], dx), P / ((gamma - 1) * rho), h,
                       alpha=float(params.alpha_min))
    scene = _cast(Scene(state, config, params), dtype)
    result, outcome, wall = _run(scene, t_end)
    row = dict(case="density_contrast", parameter=ratio, parameter_name="rho ratio", dtype=dtype,
               particles=x.shape[0], completed=result is not None, outcome=outcome, wall_s=wall)
    if result is not None:
        c_light = np.sqrt(gamma * P)
        xs = np.asarray(result.state.x[:, 0])
        dense_now = xs[light.size:]
        row.update(steps=result.history[-1]["step"],
                   max_v_over_cs=float(np.max(np.abs(np.asarray(result.state.v[:, 0])))) / c_light,
                   contact_drift=float(abs(np.mean(dense_now))), capacity=int(result.carry.nl.capacity),
                   energy_change=_energy_change(result, scene))
    return row


def ohmic_diffusion(ratio: float, dtype: str = "float64", nx: int = 64, courant_steps: int = 5,
                    sts_substeps: int = 0) -> dict:
    """1D periodic line at rest, ρ = 1, P = 1, B = (1, B0 sin kx, 0) with β = 2μ0P/B0² = 1e4
    for the sine, η_O chosen so that the diffusion limit C_η h²/η is ``ratio`` times
    below the Courant step; run for ``courant_steps`` Courant steps.  The sine's
    amplitude must decay as exp(-η k² t) (the Ohmic decay, slowed by nothing else at this
    β), the heat must equal the magnetic energy lost, u > 0."""
    from .setups.alfven_wave import lattice_density_factor

    k, gamma, P = 2.0 * np.pi, 5.0 / 3.0, 1.0
    lat = make_lattice("cubic", (0.0,), (1.0,), 1.0 / nx)
    config = Config(box=lat.box, mhd=True, nonideal=("ohmic",), sts_substeps=sts_substeps)
    params = default_params(config, gamma=gamma)
    h = float(params.hfact) / nx
    v_fast = np.sqrt(gamma * P + 1.0)
    dt_cour = config.C_cour * h / v_fast
    eta = 0.0 if ratio == 0 else config.C_eta * h * h / (dt_cour / ratio)
    params = default_params(config, gamma=gamma, eta_ohm=eta)
    B0 = np.sqrt(2.0 * P / 1e4)
    x = np.asarray(lat.x)[:, 0]
    B = np.stack([np.ones_like(x), B0 * np.sin(k * x), np.zeros_like(x)], 1)
    m = np.full(lat.n, 1.0 / lat.n / lattice_density_factor(config.kernel_fn, float(params.hfact), 1))
    state = make_state(lat.x, np.zeros((lat.n, 3)), m, P / (gamma - 1.0), h, alpha=0.0, B=B)
    scene = _cast(Scene(state, config, params), dtype)
    t_end = courant_steps * dt_cour
    result, outcome, wall = _run(scene, t_end)
    row = dict(case="ohmic_diffusion" if sts_substeps == 0 else "ohmic_diffusion_sts", parameter=ratio,
               parameter_name="dt ratio", dtype=dtype, particles=lat.n, completed=result is not None,
               outcome=outcome, wall_s=wall)
    if result is not None:
        xs, By = np.asarray(result.state.x)[:, 0], np.asarray(result.state.B)[:, 1]
        amp = float(np.sum(By * np.sin(k * xs)) / np.sum(np.sin(k * xs) ** 2))
        expected = B0 * np.exp(-eta * k * k * t_end)
        row.update(steps=result.history[-1]["step"], eta=eta, decay_error=abs(amp - expected) / B0,
                   min_u=float(np.min(np.asarray(result.state.u))),
                   energy_change=_energy_change(result, scene))
    return row


CASES = dict(uniform_field=uniform_field,
             uniform_field_nocorr=lambda beta, dtype="float64": uniform_field(beta, dtype, tensile_correction=False),
             weak_field_shock=weak_field_shock, strong_field_shock=strong_field_shock,
             strong_field_shock_nocorr=lambda beta, dtype="float64": strong_field_shock(
                 beta, dtype, tensile_correction=False),
             strong_field_shock_2d=lambda beta, dtype="float64": strong_field_shock(beta, dtype, nx=32, ndim=2),
             sedov_blast=sedov_blast,
             density_contrast=density_contrast, ohmic_diffusion=ohmic_diffusion,
             ohmic_diffusion_sts=lambda r, dtype="float64": ohmic_diffusion(r, dtype, sts_substeps=40))


def run_case(name: str, parameter: float, dtype: str = "float64") -> dict:
    return CASES[name](parameter, dtype)


FIGURES = ("min_nn", "rho_l1_exact", "vx_max_over_sod", "Bx_error", "energy_change", "max_mean_eps_divB", "E_mag_change", "E_mag_ratio", "rho_l1_vs_hydro",
           "radius_ratio_error", "min_u", "max_v_over_cs", "contact_drift", "capacity", "decay_error", "eta")


def format_table(rows) -> str:
    lines = [f"{'case':<25} {'parameter':>12} {'dtype':>8} {'N':>6} {'steps':>6} {'outcome':<10} figures"]
    for r in rows:
        figs = ", ".join(f"{k}={r[k]:.3g}" for k in FIGURES if k in r)
        lines.append(f"{r['case']:<25} {r['parameter_name'] + '=' + format(r['parameter'], 'g'):>12} "
                     f"{r['dtype']:>8} {r['particles']:>6} {r.get('steps', '-'):>6} "
                     f"{'ok' if r['completed'] else 'STOPPED':<10} {figs if r['completed'] else r['outcome']}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="every case (default: the quick ones)")
    ap.add_argument("--dtypes", nargs="+", choices=("float64", "float32"), default=["float64", "float32"])
    args = ap.parse_args(argv)
    rows = []
    for name, p in (FULL if args.full else QUICK):
        for dtype in args.dtypes:
            rows.append(run_case(name, p, dtype))
            print(format_table(rows[-1:]).splitlines()[-1], flush=True)
    print(format_table(rows))
    with open("stability.json", "w") as fh:
        json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
