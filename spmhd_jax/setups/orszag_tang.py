"""The Orszag-Tang vortex (Orszag & Tang 1979), 2D and the thin 3D slab of review §5.1.1.

x, y ∈ [0, 1] periodic (and z ∈ [0, n_z Δz] in 3D: 512 × 512 × 12 at full size, so
z ∈ [0, 3/128]), a cubic lattice (or ``lattice = close_packed``: hexagonal layers with
rows √3/2 Δx apart, n_z hcp layers √(2/3) Δx apart, as Phantom's ``orstang`` setup
with 24 layers: 113,664 particles at nx = 64), γ = 5/3 and

    ρ = 25/(36π),  P = 5/(12π),  v = (-sin 2πy, sin 2πx, 0),  B = B0 (-sin 2πy, sin 4πx, 0),

with B0 = 1/√(4π) for μ0 = 1 (the review writes B without B0 in units where the
magnetic pressure is B²/8π; the two are the same problem: β = 10/3, Mach 1).  The
vortices steepen into interacting shocks; at t = 0.5 the density shows the standard
pattern (review Fig. 6).  The divergence error ε_divB = h|∇·B|/|B| is the measure of
the cleaning's efficacy (review Fig. 7): run with ``cleaning = False`` to compare;
``overclean`` > 1 raises the cleaning speed above the fast speed (Tricco, Price & Bate
2016), with the Courant step cut to match.

``induction``: 'B/rho' (default) or 'B' evolve the field; 'euler_potentials' or
'vector_potential' derive it from A_z = B0 [cos(4πx)/(4π) + cos(2πy)/(2π)]
(``setups.field_potentials``: then without cleaning and artificial resistivity).
"""
from __future__ import annotations

import numpy as np

from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from . import field_potentials
from .lattice import cell_counts, make_lattice

DEFAULTS = {
    "ndim": 3,          # 2 for the original 2D problem
    "nx": 512,          # particles along x and y
    "nz": 12,           # layers of the 3D slab
    "lattice": "cubic", # or "close_packed" (Phantom's orstang: nz = 24 hcp layers)
    "kernel": "m4",
    "cleaning": True,
    "resistivity": "price2018",
    "induction": "B/rho",
    "overclean": 1.0,   # c_h = overclean × the fast speed (Params.overclean; Phantom's overcleanfac)
}
T_END = 0.5
DESCRIPTION = ("Orszag-Tang vortex (review 5.1.1): thin 3D slab 512x512x12 by default, ndim=2 for 2D; "
               "eps_divB with and without cleaning")
RHO0 = 25.0 / (36.0 * np.pi)
P0 = 5.0 / (12.0 * np.pi)
B0 = 1.0 / np.sqrt(4.0 * np.pi)
GAMMA = 5.0 / 3.0


def _geometry(values: dict):
    """(kind, lo, hi, dx) of the lattice, the keys checked."""
    ndim, nx, nz = int(values["ndim"]), int(values["nx"]), int(values["nz"])
    if ndim not in (2, 3):
        raise ValueError(f"orszag-tang: ndim={ndim}; must be 2 or 3")
    if nx < 16:
        raise ValueError(f"orszag-tang: nx={nx}; need at least 16")
    if ndim == 3 and nz < 6:
        raise ValueError(f"orszag-tang: nz={nz}; the periodic slab needs at least 6 layers "
                         "(the kernel support must fit in half its thickness)")
    field_potentials.check_induction("orszag-tang", values["induction"])
    kind = values["lattice"]
    if kind not in ("cubic", "close_packed"):
        raise ValueError(f"orszag-tang: lattice={kind!r}; must be 'cubic' or 'close_packed'")
    dx = 1.0 / nx
    dz = dx if kind == "cubic" else np.sqrt(2.0 / 3.0) * dx
    return kind, (0.0,) * ndim, (1.0, 1.0, nz * dz)[:ndim], dx


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    kind, lo, hi, dx = _geometry(values)
    return int(np.prod(cell_counts(kind, lo, hi, dx))), len(lo), True


def build(values: dict) -> Scene:
    kind, lo, hi, dx = _geometry(values)
    ndim = len(lo)
    lat = make_lattice(kind, lo, hi, dx)
    n = lat.n
    x = lat.x
    m = np.full(n, RHO0 * lat.box.volume / n)
    sx, sy = np.sin(2 * np.pi * x[:, 0]), np.sin(2 * np.pi * x[:, 1])
    v = np.stack([-sy, sx, np.zeros(n)], 1)
    B = B0 * np.stack([-sy, np.sin(4 * np.pi * x[:, 0]), np.zeros(n)], 1)
    A_z = B0 * (np.cos(4 * np.pi * x[:, 0]) / (4 * np.pi) + np.cos(2 * np.pi * x[:, 1]) / (2 * np.pi))
    config = Config(box=lat.box, kernel=values["kernel"], mhd=True,
                    **field_potentials.config_options(values["induction"], ndim, bool(values["cleaning"]),
                                                      values["resistivity"]))
    params = default_params(config, gamma=GAMMA, overclean=float(values["overclean"]))
    h0 = float(params.hfact) * (lat.box.volume / n) ** (1.0 / ndim)
    state = make_state(x, v, m, P0 / ((GAMMA - 1) * RHO0), h0, alpha=float(params.alpha_min),
                       **field_potentials.state_field(values["induction"], B, A_z))
    return Scene(state, config, params, meta=dict(setup="orszag-tang", values=dict(values), t_end=T_END, dx=dx))


def figure(result, scene: Scene, path) -> dict:
    """The kernel-interpolated density at the end time (3D: the slice through the middle
    of the slab) and the ε_divB median and quartiles over the run."""
    from .. import plot

    t = float(result.state.time)
    vals = scene.meta["values"]
    if result.history:
        fig, (ax, ax2) = plot.plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw=dict(width_ratios=[1.1, 1]))
    else:
        fig, ax = plot.plt.subplots(figsize=(6, 4.8))
    box = scene.config.box
    where = "" if scene.config.ndim == 2 else f", slice z = {0.5 * (box.lo[2] + box.hi[2]):.3g}"
    plot.map_panels([ax], result, ["rho"], scene=scene, cmaps=["inferno"], titles=[f"density{where}"])
    if result.history:
        plot.history_panel(ax2, result.history, ["divB_median"], labels=["median"], log=True,
                           band=("divB_q25", "divB_q75", "25–75 %"), ylabel=r"$h|\nabla\cdot B|/|B|$",
                           title=f"divergence error ({'with' if vals['cleaning'] else 'without'} cleaning)")
    plot.save(fig, path, f"Orszag-Tang vortex, {scene.config.ndim}D, nx = {vals['nx']}, N = {scene.state.n}, t = {t:.3g}")
    return divb_summary(result)


def divb_summary(result) -> dict:
    """ε_divB statistics at the end and averaged over the run's history."""
    import jax

    from .. import diagnostics

    eps = np.asarray(jax.jit(diagnostics.divb_error)(result.state, result.fluid, result.carry.rates))   # one compile
    out = dict(time=float(result.state.time), eps_divB_median=float(np.median(eps)),
               eps_divB_q25=float(np.quantile(eps, 0.25)), eps_divB_q75=float(np.quantile(eps, 0.75)),
               eps_divB_mean=float(np.mean(eps)), rho_max=float(np.max(result.fluid.rho)),
               rho_min=float(np.min(result.fluid.rho)))
    if result.history:
        out["eps_divB_median_time_mean"] = float(np.mean([h["divB_median"] for h in result.history]))
    return out
