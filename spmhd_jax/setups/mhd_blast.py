"""The MHD blast wave (Balsara & Spicer 1999; Gardiner & Stone 2005, J. Comput. Phys.
205, 509; Athena's ``blast`` problem with its MHD parameters; Stone et al. 2008).

A strongly over-pressured disc in a uniform, diagonal field.  The blast is confined
across the field (the magnetic pressure, β = 2P/B² = 0.2 outside, resists expansion
perpendicular to B) and expands along it, so the shocked gas is elongated along
(1, 1).  2D box x ∈ [-0.5, 0.5), y ∈ [-0.75, 0.75), periodic:

    ρ = 1,  γ = 5/3,  v = 0,  P = p_in = 10 for r < 0.1,  P = p_out = 0.1 outside,
    B = b0 (1/√2, 1/√2, 0),  b0 = 1,

t_end = 0.2 (Athena's).  Units: μ0 = 1, magnetic pressure B²/2, i.e. Athena's
(Heaviside-Lorentz-like) units in which B = 1 gives β = 2P/B² = 0.2 with P = 0.1.

Particles: a square lattice of ``nx`` × 1.5 ``nx`` equal-mass particles (spacing
1/nx; ``nx`` even), ρ = 1; the pressure jump is set per particle through u =
P/((γ-1)ρ) with no smoothing.  Dissipation: the project defaults (Morris & Monaghan
switch starting at α = 1, its maximum; Price 2018 resistivity; conductivity;
cleaning; Børve correction with β̂ = ½).
"""
from __future__ import annotations

import numpy as np

from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from .checks import check_kernel
from .lattice import cell_counts, make_lattice

DESCRIPTION = ("MHD blast wave: an over-pressured disc in a diagonal field, elongated along B "
               "(Gardiner & Stone 2005; Athena)")
T_END = 0.2
DEFAULTS = {
    "nx": 128,
    "kernel": "m4",
    "p_in": 10.0,
    "p_out": 0.1,
    "b0": 1.0,
}
GAMMA, RHO, R_BLAST = 5.0 / 3.0, 1.0, 0.1
LO, HI = (-0.5, -0.75), (0.5, 0.75)


def _resolution(values: dict) -> int:
    nx = int(values["nx"])
    if nx < 16 or nx % 2:
        raise ValueError(f"mhd-blast: nx={nx}; need an even nx >= 16 (lattice nx x 1.5 nx; the blast "
                         "radius 0.1 must span a few particles)")
    return nx


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    return int(np.prod(cell_counts("cubic", LO, HI, 1.0 / _resolution(values)))), 2, True


def build(values: dict) -> Scene:
    nx = _resolution(values)
    check_kernel("mhd-blast", values["kernel"])
    p_in, p_out, b0 = float(values["p_in"]), float(values["p_out"]), float(values["b0"])
    for key, val in (("p_in", p_in), ("p_out", p_out)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"mhd-blast: {key}={val}; must be > 0")
    if not (np.isfinite(b0) and b0 >= 0):
        raise ValueError(f"mhd-blast: b0={b0}; must be >= 0")
    lat = make_lattice("cubic", LO, HI, 1.0 / nx)
    n = lat.n
    m = np.full(n, RHO * lat.box.volume / n)
    r = np.hypot(lat.x[:, 0], lat.x[:, 1])
    P = np.where(r < R_BLAST, p_in, p_out)
    B = np.tile([b0 / np.sqrt(2), b0 / np.sqrt(2), 0.0], (n, 1))
    config = Config(box=lat.box, kernel=values["kernel"], mhd=True)
    params = default_params(config, gamma=GAMMA)
    h = float(params.hfact) * (m[0] / RHO) ** 0.5
    state = make_state(lat.x, np.zeros((n, 3)), m, P / ((GAMMA - 1) * RHO), h, alpha=float(params.alpha), B=B)
    meta = dict(setup="mhd-blast", values=dict(values), t_end=T_END, p_in=p_in, p_out=p_out, b0=b0)
    return Scene(state, config, params, meta=meta)


def shape_summary(state, fluid, scene: Scene, threshold: float = 5.0) -> dict:
    """Second moments of the strongly over-pressured gas, the particles with
    P > threshold × p_out (positions by minimum image about the origin), along
    e_∥ = (1, 1)/√2 and e_⊥ = (1, -1)/√2: <x_∥²>, <x_⊥²> (mass-weighted), the
    elongation sqrt(<x_∥²>/<x_⊥²>); also min u and max |v|."""
    L = np.asarray(scene.config.box.size)
    x = np.asarray(state.x)
    x = x - L * np.round(x / L)
    P = np.asarray(fluid.P)
    m = np.asarray(state.m)
    sel = P > threshold * scene.meta["p_out"]
    w = m[sel]
    s_par = float(np.sum(w * (x[sel] @ np.array([1.0, 1.0]) / np.sqrt(2)) ** 2) / np.sum(w))
    s_perp = float(np.sum(w * (x[sel] @ np.array([1.0, -1.0]) / np.sqrt(2)) ** 2) / np.sum(w))
    return dict(time=float(state.time), n_disturbed=int(np.count_nonzero(sel)), moment_par=s_par,
                moment_perp=s_perp, elongation=float(np.sqrt(s_par / s_perp)),
                u_min=float(np.min(np.asarray(state.u))),
                v_max=float(np.sqrt(np.max(np.sum(np.asarray(state.v) ** 2, axis=1)))))


def figure(result, scene: Scene, path) -> dict:
    """Kernel-interpolated density and magnetic pressure B²/2 at the end time."""
    from .. import io, plot

    a = io.snapshot_arrays(result, scene)
    t = float(result.state.time)
    fig, axes = plot.plt.subplots(1, 2, figsize=(9, 5.6))
    plot.map_panels(axes, a, ["rho", 0.5 * np.sum(a["B"] ** 2, axis=1)],
                    labels=[None, rf"$B^2/2$ [{plot.UNITS}]"], titles=["density", "magnetic pressure"])
    plot.save(fig, path, f"MHD blast wave, N = {scene.state.n}, t = {t:.3g}")
    return dict(shape_summary(result.state, result.carry.fluid, scene), n_particles=scene.state.n)