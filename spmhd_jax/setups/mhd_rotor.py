"""The MHD rotor (Balsara & Spicer 1999, J. Comput. Phys. 149, 270; the first rotor
problem of Tóth 2000, J. Comput. Phys. 161, 605; Price & Monaghan 2005 for SPMHD).

A dense disc spinning in a uniform field: the rotation winds up B_x and launches
torsional Alfvén waves that brake the disc and squeeze it into an oblate shape.
Box [0, 1)² (periodic here: the fast waves, v_f ≈ 1.8 in the ambient gas, do not
reach the box edge from the disc before t ≈ 0.2), μ0 = 1 (Tóth's B_x = 5/√(4π) is the
Gaussian 5 in these units):

    γ = 1.4,  P = 1,  B = (5/√(4π), 0, 0),
    ρ = 10,  v = ω ẑ × (x - c)                 for r < r0 = 0.1,  ω = u0/r0,  u0 = 2
    ρ = 1,   v = f ω r0 φ̂,  f = (r1 - r)/(r1 - r0)   for r0 ≤ r < r1 = 0.115
    ρ = 1,   v = 0                             for r ≥ r1,

with r = |x - c|, c = (0.5, 0.5), t_end = 0.15.

Particles (equal masses): the ambient gas is a square lattice of ``nx`` × ``nx``
particles (spacing dx = 1/nx) with the sites r < r0 removed; the disc is a square
lattice √10 times denser (spacing dx/√10, cut to r < r0), so ρ = 10 there.  The
density taper of the grid setups is not imposed (equal-mass particles carry a sharp
density jump, smoothed by the kernel over ~2h); the velocity taper is (it lies in the
ambient gas, r0 ≤ r < r1).  Dissipation: the project defaults (Morris & Monaghan
switch starting at α = 1, its maximum, as for shocks; Price 2018 resistivity;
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
}
GAMMA, PRESSURE = 1.4, 1.0
B0 = 5.0 / np.sqrt(4 * np.pi)
RHO_DISC, RHO_AMB = 10.0, 1.0
R0, R1, U0 = 0.1, 0.115, 2.0
OMEGA = U0 / R0
CENTRE = (0.5, 0.5)


def _particles(nx: int):
    box = Box((0.0, 0.0), (1.0, 1.0), (True, True))
    dx = 1.0 / nx
    amb = make_lattice("cubic", (0.0, 0.0), (1.0, 1.0), dx).x
    amb = amb[np.hypot(amb[:, 0] - CENTRE[0], amb[:, 1] - CENTRE[1]) >= R0]
    # disc lattice: spacing dx/sqrt(10), symmetric about the centre, cut to r < r0
    nd = int(np.ceil(R0 / (dx / np.sqrt(RHO_DISC / RHO_AMB))))
    dxd = dx / np.sqrt(RHO_DISC / RHO_AMB)
    j = (np.arange(-nd, nd) + 0.5) * dxd
    gx, gy = np.meshgrid(j, j, indexing="ij")
    disc = np.stack([gx.ravel(), gy.ravel()], axis=1)
    disc = disc[np.hypot(disc[:, 0], disc[:, 1]) < R0] + np.asarray(CENTRE)
    return box, np.concatenate([disc, amb]), disc.shape[0]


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
    return nx


def size(values: dict):
    """(particles, ndim, MHD) of ``build``'s lattices, from their areas: nx² ambient sites
    less those of the disc, plus ρ_disc/ρ_amb as many in the disc (an estimate: the
    lattices' cuts at r0 add or remove a few per cent of the disc's sites)."""
    nx = _resolution(values)
    extra = Fraction((RHO_DISC / RHO_AMB - 1.0) * np.pi * R0 ** 2)   # exact: any nx, however large
    return int(nx * nx * (1 + extra)), 2, True


def build(values: dict) -> Scene:
    nx = _resolution(values)
    check_kernel("mhd-rotor", values["kernel"])
    box, x, n_disc = _particles(nx)
    n = x.shape[0]
    m = np.full(n, RHO_AMB / nx ** 2)
    rho0 = np.where(np.arange(n) < n_disc, RHO_DISC, RHO_AMB)
    B = np.tile([B0, 0.0, 0.0], (n, 1))
    config = Config(box=box, kernel=values["kernel"], mhd=True)
    params = default_params(config, gamma=GAMMA)
    h = float(params.hfact) * np.sqrt(m / rho0)
    state = make_state(x, initial_velocity(x), m, PRESSURE / ((GAMMA - 1) * rho0), h,
                       alpha=float(params.alpha), B=B)
    meta = dict(setup="mhd-rotor", values=dict(values), t_end=T_END, n_disc=n_disc)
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