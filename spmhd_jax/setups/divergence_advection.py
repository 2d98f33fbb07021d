"""The divergence-advection test (Dedner et al. 2002; Price & Monaghan 2005; review §3.1.1).

A 2D periodic box x, y ∈ [-0.5, 1.5] with a square lattice (50 × 50 by default),
ρ = 1, P = 6, γ = 5/3, v = (1, 1) and

    B = (B_x, 0, 1/√(4π)),   B_x = (1/√(4π)) [(r/r0)⁸ - 2 (r/r0)⁴ + 1] for r < r0 = 1/√8,

centred on (0.5, 0.5), zero outside: a blob of non-zero ∇·B.  With the source-term
induction equation the blob is carried with the flow; with the volume-conservative
form (the v ∇·B term) it spreads through the domain (review Fig. 1).  Cleaning is off
(the test is about the induction equation).  μ0 = 1.
"""
from __future__ import annotations

import numpy as np

from ..box import Box
from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from .lattice import cell_counts, make_lattice

DEFAULTS = {
    "nx": 50,
    "divb_form": "source",
    "induction": "B/rho",
    "kernel": "m4",
    "cleaning": False,
    "tensile_correction": True,
}
T_END = 0.5
DESCRIPTION = "a blob of non-zero div B advected with v = (1, 1) (Dedner et al. 2002; review 3.1.1)"
R0 = 1.0 / np.sqrt(8.0)
CENTRE = (0.5, 0.5)
VELOCITY = (1.0, 1.0)


def blob_bx(x):
    """B_x of the initial condition at positions x (N, 2)."""
    r = np.hypot(x[:, 0] - CENTRE[0], x[:, 1] - CENTRE[1])
    q = r / R0
    return np.where(r < R0, (q ** 8 - 2 * q ** 4 + 1) / np.sqrt(4 * np.pi), 0.0)


LO, HI = (-0.5, -0.5), (1.5, 1.5)


def _resolution(values: dict) -> int:
    nx = int(values["nx"])
    if nx < 8:
        raise ValueError(f"divergence-advection: nx={nx}; need at least 8")
    return nx


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    return int(np.prod(cell_counts("cubic", LO, HI, 2.0 / _resolution(values)))), 2, True


def build(values: dict) -> Scene:
    nx = _resolution(values)
    lo, hi = LO, HI
    lat = make_lattice("cubic", lo, hi, 2.0 / nx)
    n = lat.n
    rho, P, gamma = 1.0, 6.0, 5.0 / 3.0
    m = np.full(n, rho * Box(lo, hi, (True, True)).volume / n)
    B = np.zeros((n, 3))
    B[:, 0] = blob_bx(lat.x)
    B[:, 2] = 1.0 / np.sqrt(4 * np.pi)
    v = np.tile([VELOCITY[0], VELOCITY[1], 0.0], (n, 1))
    config = Config(box=lat.box, kernel=values["kernel"], mhd=True, divb_form=values["divb_form"],
                    induction=values["induction"], cleaning=bool(values["cleaning"]),
                    tensile_correction=bool(values["tensile_correction"]))
    params = default_params(config, gamma=gamma)
    h = float(params.hfact) * (m[0] / rho) ** 0.5
    state = make_state(lat.x, v, m, P / ((gamma - 1) * rho), h, alpha=1.0, B=B)
    return Scene(state, config, params, meta=dict(setup="divergence-advection", values=dict(values), t_end=T_END))


def figure(result, scene: Scene, path) -> dict:
    """Kernel-interpolated ∇·B (the particles' difference estimate) at the end time, on a
    diverging map centred on 0, and where its peak went."""
    from .. import plot

    t = float(result.state.time)
    fig, ax = plot.plt.subplots(figsize=(6, 5))
    plot.map_panels([ax], result, ["divB"], scene=scene)
    plot.save(fig, path, f"divergence advection ({scene.config.divb_form} form), N = {scene.state.n}, t = {t:.3g}")
    return peak_summary(result, scene)


def peak_summary(result, scene: Scene) -> dict:
    """Peak |∇·B|; the offset of the (∇·B)²-weighted centroid from the advected blob
    centre (0.5, 0.5) + v t; the fraction of Σ (∇·B)² farther than 1.5 r0 from that
    centre; Σ_a (m/ρ)_a ∇·B_a."""
    x = np.asarray(result.state.x)
    divb = np.asarray(result.carry.rates.divB)
    vol = np.asarray(result.state.m / result.carry.fluid.rho)
    t = float(result.state.time)
    box = scene.config.box
    centre = np.asarray(CENTRE) + t * np.asarray(VELOCITY)
    L = np.asarray(box.size)
    d = x - centre
    d -= L * np.round(d / L)
    w = divb ** 2
    offset = np.sum(w[:, None] * d, axis=0) / np.sum(w)
    outside = np.hypot(d[:, 0], d[:, 1]) > 1.5 * R0
    return dict(time=t, peak_abs_divB=float(np.abs(divb).max()), centroid_offset=float(np.hypot(*offset)),
                outside_fraction=float(np.sum(w[outside]) / np.sum(w)),
                integral_divB=float(np.sum(vol * divb)), mean_h=float(np.mean(result.state.h)))
