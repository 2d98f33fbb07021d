"""The MHD rotor (Balsara & Spicer 1999, J. Comput. Phys. 149, 270; the first rotor
problem of Tóth 2000, J. Comput. Phys. 161, 605; Price & Monaghan 2005 for SPMHD).

A dense disc spinning in a uniform field: the rotation winds up B_x and launches
torsional Alfvén waves that brake the disc and squeeze it into an oblate shape.
Box [0, 1)² (periodic here: the fast waves, v_f ≈ 1.8 in the ambient gas, do not
reach the box edge from the disc before t ≈ 0.2), μ0 = 1 (Tóth's B_x = 5/√(4π) is the
Gaussian 5 in these units), Tóth's setup with its tapers:

    γ = 1.4,  P = 1,  B = (5/√(4π), 0, 0),
    ρ = 10,       v = ω ẑ × (x - c)        for r < r0 = 0.1,  ω = u0/r0,  u0 = 2
    ρ = 1 + 9f,   v = f ω r0 φ̂            for r0 ≤ r < r1 = 0.115,  f = (r1 - r)/(r1 - r0)
    ρ = 1,        v = 0                    for r ≥ r1,

with r = |x - c|, c = (0.5, 0.5), t_end = 0.15.  The taper holds 16 % of the disc's
excess mass (18π (r1 - r0)(r0/2 + (r1 - r0)/6) against 9π r0²) and 23 % of its angular
momentum.

Particles (equal masses m = 1/nx²): the ambient gas is a square lattice of ``nx`` ×
``nx`` particles (spacing dx = 1/nx) with the sites r < r1 removed (r < r0 with
``taper=False``); the disc is a square lattice √10 times denser (spacing dx/√10, cut
to r < r0), so ρ = 10 there.  The taper r0 ≤ r < r1 is filled with rings of particles
spaced √(m/ρ(r)) apart along and across them (:func:`taper_rings`), so that its mass
profile is 1 + 9f.  ``taper=False`` leaves the density jump at r0 sharp (the velocity
taper stays: it lies in the ambient gas).  Dissipation: the project defaults (Morris &
Monaghan switch starting at α = 1, its maximum, as for shocks; Price 2018 resistivity;
conductivity; cleaning; Børve correction with β̂ = ½).
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..box import Box
from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from .checks import check_kernel
from .lattice import make_lattice

DESCRIPTION = "MHD rotor: a dense disc spinning in a uniform field (Balsara & Spicer 1999; Toth 2000)"
T_END = 0.15
DEFAULTS = {
    "nx": 100,
    "kernel": "m4",
    "taper": True,      # Tóth's density taper between r0 and r1 (False: a sharp edge at r0)
}
GAMMA, PRESSURE = 1.4, 1.0
B0 = 5.0 / np.sqrt(4 * np.pi)
RHO_DISC, RHO_AMB = 10.0, 1.0
R0, R1, U0 = 0.1, 0.115, 2.0
OMEGA = U0 / R0
CENTRE = (0.5, 0.5)


def taper_density(r) -> np.ndarray:
    """Tóth's ρ(r): 10 inside r0, 1 + 9 (r1 - r)/(r1 - r0) up to r1, 1 outside."""
    r = np.asarray(r, dtype=np.float64)
    f = np.clip((R1 - r) / (R1 - R0), 0.0, 1.0)
    return np.where(r < R0, RHO_DISC, RHO_AMB + (RHO_DISC - RHO_AMB) * f)


def taper_mass(r):
    """∫_{r0}^{r} ρ(s) 2π s ds of the taper (r0 ≤ r ≤ r1)."""
    a = np.asarray(r, dtype=np.float64) - R0
    w = R1 - R0
    # ρ = 10 - 9 a/w on s = r0 + a
    return 2 * np.pi * (RHO_DISC * (R0 * a + a * a / 2) - (RHO_DISC - RHO_AMB) / w * (R0 * a * a / 2 + a ** 3 / 3))


def taper_rings(nx: int) -> np.ndarray:
    """Particle offsets from the centre (M, 2) filling r0 ≤ r < r1 with the mass profile
    of the taper at particle mass m = 1/nx²: K rings, K the nearest whole number to
    ∫ √(ρ/m) dr (the rings' spacing √(m/ρ) across), bounded at equal steps of that
    integral; ring k holds the whole number of particles nearest to its mass over m
    (the remainders carried to the next ring, so the taper holds its mass to within
    half a particle), at the radius that halves its mass, equally spaced in angle and
    turned by half a spacing against the ring before."""
    m = 1.0 / nx ** 2
    s = np.linspace(R0, R1, 2001)
    xi = np.concatenate([[0.0], np.cumsum(np.diff(s) * np.sqrt(taper_density(0.5 * (s[1:] + s[:-1])) / m))])
    k = max(1, int(round(xi[-1])))
    edges = np.interp(np.linspace(0.0, xi[-1], k + 1), xi, s)
    fine = np.linspace(R0, R1, 20001)
    mass = taper_mass(fine)
    out, carried, phase = [], 0.0, 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        ring = float(taper_mass(b) - taper_mass(a)) + carried
        n = int(round(ring / m))
        carried = ring - n * m
        if n == 0:
            continue
        radius = float(np.interp(0.5 * (taper_mass(a) + taper_mass(b)), mass, fine))
        angle = phase + 2 * np.pi * np.arange(n) / n
        out.append(radius * np.stack([np.cos(angle), np.sin(angle)], axis=1))
        phase += np.pi / n
    return np.concatenate(out) if out else np.zeros((0, 2))


def _particles(nx: int, taper: bool):
    """The box, the positions (disc first, then the taper's rings, then the ambient
    lattice), the number of disc particles and of taper particles."""
    box = Box((0.0, 0.0), (1.0, 1.0), (True, True))
    dx = 1.0 / nx
    amb = make_lattice("cubic", (0.0, 0.0), (1.0, 1.0), dx).x
    amb = amb[np.hypot(amb[:, 0] - CENTRE[0], amb[:, 1] - CENTRE[1]) >= (R1 if taper else R0)]
    # disc lattice: spacing dx/sqrt(10), symmetric about the centre, cut to r < r0
    nd = int(np.ceil(R0 / (dx / np.sqrt(RHO_DISC / RHO_AMB))))
    dxd = dx / np.sqrt(RHO_DISC / RHO_AMB)
    j = (np.arange(-nd, nd) + 0.5) * dxd
    gx, gy = np.meshgrid(j, j, indexing="ij")
    disc = np.stack([gx.ravel(), gy.ravel()], axis=1)
    disc = disc[np.hypot(disc[:, 0], disc[:, 1]) < R0] + np.asarray(CENTRE)
    rings = taper_rings(nx) + np.asarray(CENTRE) if taper else np.zeros((0, 2))
    return box, np.concatenate([disc, rings, amb]), disc.shape[0], rings.shape[0]


def initial_velocity(x) -> np.ndarray:
    """v (N, 3) of the rotor at positions x (N, 2)."""
    d = np.asarray(x) - np.asarray(CENTRE)
    r = np.hypot(d[:, 0], d[:, 1])
    rs = np.where(r > 0, r, 1.0)
    speed = np.where(r < R0, OMEGA * r, np.where(r < R1, (R1 - r) / (R1 - R0) * OMEGA * R0, 0.0))
    v = np.zeros((x.shape[0], 3))
    v[:, 0] = -speed * d[:, 1] / rs
    v[:, 1] = speed * d[:, 0] / rs
    return v


def _resolution(values: dict) -> int:
    nx = int(values["nx"])
    if nx < 20:
        raise ValueError(f"mhd-rotor: nx={nx}; need at least 20 (the disc r0 = 0.1 must span several "
                         "ambient particles)")
    if not isinstance(values["taper"], (bool, np.bool_)):
        raise ValueError(f"mhd-rotor: taper={values['taper']!r}; must be True or False")
    return nx


def size(values: dict):
    """(particles, ndim, MHD) of ``build``'s lattices, from their areas: nx² ambient sites
    less those of the disc, plus ρ_disc/ρ_amb as many in the disc, plus the taper's
    excess mass over m (an estimate: the lattices' cuts at r0 and r1 add or remove a
    few per cent of the disc's sites)."""
    nx = _resolution(values)
    excess = (RHO_DISC / RHO_AMB - 1.0) * np.pi * R0 ** 2
    if values["taper"]:
        excess += float(taper_mass(R1)) - np.pi * (R1 ** 2 - R0 ** 2) * RHO_AMB
    extra = Fraction(excess)   # exact: any nx, however large
    return int(nx * nx * (1 + extra)), 2, True


def build(values: dict) -> Scene:
    nx = _resolution(values)
    check_kernel("mhd-rotor", values["kernel"])
    taper = bool(values["taper"])
    box, x, n_disc, n_taper = _particles(nx, taper)
    n = x.shape[0]
    m = np.full(n, RHO_AMB / nx ** 2)
    r = np.hypot(x[:, 0] - CENTRE[0], x[:, 1] - CENTRE[1])
    rho0 = np.where(np.arange(n) < n_disc, RHO_DISC, taper_density(r) if taper else RHO_AMB)
    B = np.tile([B0, 0.0, 0.0], (n, 1))
    config = Config(box=box, kernel=values["kernel"], mhd=True)
    params = default_params(config, gamma=GAMMA)
    h = float(params.hfact) * np.sqrt(m / rho0)
    state = make_state(x, initial_velocity(x), m, PRESSURE / ((GAMMA - 1) * rho0), h,
                       alpha=float(params.alpha), B=B)
    meta = dict(setup="mhd-rotor", values=dict(values), t_end=T_END, n_disc=n_disc, n_taper=n_taper)
    return Scene(state, config, params, meta=meta)


def _centred(x):
    d = np.asarray(x) - np.asarray(CENTRE)
    return d - np.round(d)  # minimum image in the unit box


def rotor_summary(state, fluid, params, scene: Scene) -> dict:
    """Angular momentum L_z about the centre (minimum image), that of the disc
    particles, E_mag, E_tot, max |B_y| within 2 r0, the r²-weighted mean angular velocity
    Σ l_z/m / Σ r² of the disc particles (the first ``meta['n_disc']``), max ρ."""
    from .. import diagnostics

    d = _centred(state.x)
    v = np.asarray(state.v)
    m = np.asarray(state.m)
    B = np.asarray(state.B)
    lz = m * (d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0])
    disc = np.arange(state.n) < scene.meta["n_disc"]
    r2 = np.sum(d * d, axis=1)
    near = r2 < (2 * R0) ** 2
    omega = np.sum((lz / m)[disc]) / np.sum(r2[disc])
    return dict(time=float(state.time), L_z=float(lz.sum()), L_z_disc=float(lz[disc].sum()),
                E_mag=float(diagnostics.magnetic_energy(state, fluid, params)),
                E_tot=float(diagnostics.total_energy(state, scene.config, fluid, params)),
                max_By_near=float(np.max(np.abs(B[near, 1]))), omega_disc=float(omega),
                rho_max=float(np.max(np.asarray(fluid.rho))))


def figure(result, scene: Scene, path) -> dict:
    """Kernel-interpolated density and B_y at the end time."""
    from .. import plot

    t = float(result.state.time)
    fig, axes = plot.plt.subplots(1, 2, figsize=(11, 4.6))
    plot.map_panels(axes, result, ["rho", "By"], scene=scene, titles=["density", "field component $B_y$"])
    plot.save(fig, path, f"MHD rotor, N = {scene.state.n}, t = {t:.3g}")
    return dict(rotor_summary(result.state, result.carry.fluid, scene.params, scene), n_particles=scene.state.n)