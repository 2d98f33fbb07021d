"""Advection of a weak magnetic field loop (the "current loop" / field-loop test;
Gardiner & Stone 2005, J. Comput. Phys. 205, 509, and 2008; Rosswog & Price 2007;
Price et al. 2018, the Phantom paper).

A 2D periodic box x ∈ [-1, 1), y ∈ [-0.5, 0.5) (a square lattice of ``nx`` × ``nx``/2
equal-mass particles, spacing 2/nx), uniform

    ρ = 1,  P = 1,  γ = 5/3,  v = (2, 1, v_z),

and the field of the vector potential A_z = A0 (R - r) for r < R, 0 outside
(A0 = 10⁻³, R = 0.3, centred on the origin), i.e.

    B = ∇ × (A_z ẑ) = (-A0 y/r, A0 x/r, 0)   for r < R,   0 outside,

set on each particle from the analytic field (μ0 = 1).  ``vz`` (default 0) is the
out-of-plane velocity of Gardiner & Stone's 3D variant; uniform, it is passive in 2D.  β = 2P/B² = 2 × 10⁶, so the
field is passive: the exact solution is the loop carried unchanged with v, back at the
origin after t = 1 (one crossing along x and along y) and t_end = 2 (two crossings).
The field is discontinuous at r = R (a current sheet) and its direction at r = 0
(a line current), so every scheme dissipates some magnetic energy there; the test
measures how much (E_mag(t)/E_mag(0)) and whether the loop keeps its place and shape.
For a Lagrangian scheme the uniform advection itself is trivial (the lattice moves
rigidly); what remains is the response of the particles to the loop's own, tiny
forces, the artificial resistivity those motions switch on and the cleaning.

Dissipation: the project defaults (Morris & Monaghan switch from α = α_min,
Price 2018 resistivity, conductivity, Børve correction with β̂ = ½); cleaning is on
by default (key ``cleaning``).  E_mag(0) in the continuum: π R² A0²/2 = 1.4137 × 10⁻⁷.

``induction``: 'B/rho' (default) or 'B' evolve the field; 'euler_potentials' or
'vector_potential' carry A_z instead (``setups.field_potentials``: B is then the SPH
gradient of A_z, and the run has no cleaning and no artificial resistivity).
"""
from __future__ import annotations

import numpy as np

from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from . import field_potentials
from .checks import check_kernel
from .lattice import cell_counts, make_lattice

DESCRIPTION = "advection of a weak field loop with v = (2, 1) across a periodic box (Gardiner & Stone 2005)"
T_END = 2.0
DEFAULTS = {
    "nx": 128,
    "kernel": "m4",
    "cleaning": True,
    "vz": 0.0,
    "induction": "B/rho",
}
RHO, PRESSURE, GAMMA = 1.0, 1.0, 5.0 / 3.0
A0, R_LOOP = 1e-3, 0.3
VELOCITY = (2.0, 1.0)
LO, HI = (-1.0, -0.5), (1.0, 0.5)
E_MAG_CONTINUUM = np.pi * R_LOOP ** 2 * A0 ** 2 / 2


def loop_field(x) -> np.ndarray:
    """B (N, 3) of the loop centred on the origin at positions x (N, 2)."""
    x = np.asarray(x, dtype=np.float64)
    r = np.hypot(x[:, 0], x[:, 1])
    inside = (r < R_LOOP) & (r > 0)
    rs = np.where(inside, r, 1.0)
    B = np.zeros((x.shape[0], 3))
    B[:, 0] = np.where(inside, -A0 * x[:, 1] / rs, 0.0)
    B[:, 1] = np.where(inside, A0 * x[:, 0] / rs, 0.0)
    return B


def _resolution(values: dict) -> int:
    nx = int(values["nx"])
    if nx < 16 or nx % 2:
        raise ValueError(f"current-loop: nx={nx}; need an even nx >= 16 (lattice nx x nx/2, R = 0.3 "
                         "must span a few particles)")
    return nx


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    nx = _resolution(values)
    return int(np.prod(cell_counts("cubic", LO, HI, (HI[0] - LO[0]) / nx))), 2, True


def build(values: dict) -> Scene:
    nx = _resolution(values)
    check_kernel("current-loop", values["kernel"])
    field_potentials.check_induction("current-loop", values["induction"])
    vz = float(values["vz"])
    if not np.isfinite(vz):
        raise ValueError(f"current-loop: vz={vz}; must be finite")
    lat = make_lattice("cubic", LO, HI, (HI[0] - LO[0]) / nx)
    n = lat.n
    m = np.full(n, RHO * lat.box.volume / n)
    v = np.tile([VELOCITY[0], VELOCITY[1], vz], (n, 1))
    A_z = A0 * np.maximum(R_LOOP - np.hypot(lat.x[:, 0], lat.x[:, 1]), 0.0)
    config = Config(box=lat.box, kernel=values["kernel"], mhd=True,
                    **field_potentials.config_options(values["induction"], 2, bool(values["cleaning"]), "price2018"))
    params = default_params(config, gamma=GAMMA)
    h = float(params.hfact) * (m[0] / RHO) ** 0.5
    state = make_state(lat.x, v, m, PRESSURE / ((GAMMA - 1) * RHO), h, alpha=float(params.alpha_min),
                       **field_potentials.state_field(values["induction"], loop_field(lat.x), A_z))
    return Scene(state, config, params, meta=dict(setup="current-loop", values=dict(values), t_end=T_END))


def loop_summary(state, fluid, scene: Scene) -> dict:
    """E_mag; the offset of the |B|²-weighted centroid from the advected centre v t
    (minimum image); the |B|²-weighted rms radius about it; mean h."""
    x = np.asarray(state.x)
    B = np.asarray(state.B)
    rho = np.asarray(fluid.rho)
    m = np.asarray(state.m)
    t = float(state.time)
    L = np.asarray(scene.config.box.size)
    centre = np.asarray(VELOCITY) * t
    d = x - centre
    d -= L * np.round(d / L)
    w = m * np.sum(B * B, axis=1) / rho
    offset = np.sum(w[:, None] * d, axis=0) / np.sum(w)
    dd = d - offset
    return dict(time=t, E_mag=float(0.5 * np.sum(w)), centroid_offset=float(np.hypot(*offset)),
                rms_radius=float(np.sqrt(np.sum(w * np.sum(dd * dd, axis=1)) / np.sum(w))),
                mean_h=float(np.mean(np.asarray(state.h))), max_B=float(np.sqrt(np.max(np.sum(B * B, axis=1)))))


def decay_fit(times, ratios) -> dict:
    """Fits of E_mag(t)/E_mag(0) = 1 - k t^p (a power law in the lost fraction, for
    ratios < 1) and = exp(-t/τ) (least squares in log): returns k, p, tau."""
    t = np.asarray(times, dtype=np.float64)
    r = np.asarray(ratios, dtype=np.float64)
    sel = (t > 0) & (r < 1)
    out = dict(tau=float("nan"), k=float("nan"), p=float("nan"))
    if np.count_nonzero(sel) >= 2:
        out["tau"] = float(-np.sum(t[sel] ** 2) / np.sum(t[sel] * np.log(r[sel])))
        p, logk = np.polyfit(np.log(t[sel]), np.log(1 - r[sel]), 1)
        out.update(k=float(np.exp(logk)), p=float(p))
    return out


def figure(result, scene: Scene, path) -> dict:
    """Kernel-interpolated |B| at the end time, and E_mag(t)/E_mag(0) over the run from
    its first history row (the CLI's history starts with the initial state; a history
    that does not gets the initial state's row first)."""
    from .. import diagnostics, integrate, plot

    t = float(result.state.time)
    # E_mag(0) of the initial state as the run sees it (summation density; with potentials
    # the field reconstructed from them, which at low resolution is smoother than the
    # analytic loop and holds less energy: see E_mag_over_continuum)
    history, t0 = list(result.history), float(scene.state.time)
    if history and history[0]["time"] == t0:
        e0 = float(history[0]["E_mag"])
    else:
        c0 = integrate.prepare(scene)
        e0 = float(diagnostics.magnetic_energy(c0.state, c0.fluid, scene.params))
        history.insert(0, dict(time=t0, E_mag=e0))
    summary = loop_summary(result.state, result.carry.fluid, scene)
    fig, axes = plot.plt.subplots(1, 2, figsize=(12, 4), gridspec_kw=dict(width_ratios=[2.1, 1]))
    plot.map_panels(axes[:1], result, ["|B|"], scene=scene, cmaps=["magma"], titles=["field strength"])
    plot.history_panel(axes[1], history, ["E_mag"], labels=[r"$E_{\rm mag}$"], scale=e0,
                       ylabel=r"$E_{\rm mag}(t) / E_{\rm mag}(0)$", title="magnetic energy")
    plot.save(fig, path, f"current loop, N = {scene.state.n}, t = {t:.3g}")
    return dict(summary, E_mag_ratio=summary["E_mag"] / e0, E_mag_over_continuum=summary["E_mag"] / E_MAG_CONTINUUM,
                n_particles=scene.state.n)
