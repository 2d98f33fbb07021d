"""Propagation of an isolated wave in a strongly magnetised medium (Iwasaki 2015; review §4.2.1, Fig. 3).

A periodic box x ∈ [-2, 2], y ∈ [-1, 1] (2D; x ∈ [-2, 2] in 1D) with a square lattice
(320 × 160 at full size), ρ = 1, isothermal with c_s = 1 (P = 1), a uniform field along
x with plasma β = 2μ0P/B0² = 0.1 (B0 = √20 for μ0 = 1), and a longitudinal velocity
pulse

    v_x(x, 0) = v0 exp(-(x/(3h))²),   v0 = 0.01,   h = h_fact Δx.

Along B the motion does not bend the field, so the pulse is a pure sound wave: it
splits into two half-amplitude copies moving at ±c_s (d'Alembert, ``exact_vx``).  The
Børve correction with β̂ = 1 removes all of the B² stress, leaving an effective
pressure P + B²/2 in the discrete equations: the pulse disperses and signals run
ahead of the sound speed.  With β̂ = ½ the remaining stress is exactly the gas
pressure along B and the pulse travels at c_s (review Fig. 3; Iwasaki 2015 Fig. 8).

With ``amplitude = 0`` and ``perturbation > 0`` (a randomly perturbed lattice) the same
setup is the tensile-instability test: without the correction the particles clump
into pairs along the field; with it the lattice stays regular (``pairing``).
"""
from __future__ import annotations

import numpy as np

from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from .lattice import cell_counts, make_lattice

DEFAULTS = {
    "ndim": 2,
    "nx": 320,               # particles along x; ny = nx/2 in 2D
    "beta": 0.1,             # plasma β = 2 μ0 P/B0²
    "beta_hat": 0.5,         # Børve correction strength: 1 full, ½ half
    "tensile_correction": True,
    "kernel": "m4",
    "amplitude": 0.01,       # v0 of the pulse
    "perturbation": 0.0,     # random lattice perturbation, in units of the spacing
    "seed": 1,
}
T_END = 0.5
DESCRIPTION = ("isolated slow wave along a beta = 0.1 field (Iwasaki 2015; review 4.2.1): full vs half "
               "tensile correction; with amplitude=0, perturbation>0 the tensile-instability test")
RHO0, CS = 1.0, 1.0
X_LO, X_HI = -2.0, 2.0


def pulse_width(scene: Scene) -> float:
    """3h of the initial lattice."""
    return 3.0 * float(scene.meta["h0"])


def exact_vx(x, t, scene: Scene):
    """d'Alembert solution ½[f(x - c_s t) + f(x + c_s t)] (periodic images included)."""
    w, v0 = pulse_width(scene), float(scene.meta["values"]["amplitude"])
    L = X_HI - X_LO
    out = np.zeros_like(np.asarray(x, dtype=float))
    for shift in (-L, 0.0, L):
        for sgn in (-1.0, 1.0):
            out += 0.5 * v0 * np.exp(-(((x + shift) - sgn * CS * t) / w) ** 2)
    return out


def _resolution(values: dict):
    ndim, nx = int(values["ndim"]), int(values["nx"])
    if ndim not in (1, 2):
        raise ValueError(f"isolated-wave: ndim={ndim}; must be 1 or 2")
    if nx < 16 or (ndim == 2 and nx % 2):
        raise ValueError(f"isolated-wave: nx={nx}; need an even nx >= 16")
    return ndim, nx


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    ndim, nx = _resolution(values)
    lo, hi = (X_LO, -1.0)[:ndim], (X_HI, 1.0)[:ndim]
    return int(np.prod(cell_counts("cubic", lo, hi, (X_HI - X_LO) / nx))), ndim, True


def build(values: dict) -> Scene:
    ndim, nx = _resolution(values)
    beta = float(values["beta"])
    if not beta > 0:
        raise ValueError(f"isolated-wave: beta={beta}; must be > 0")
    if not 0 <= float(values["perturbation"]) < 0.5:
        raise ValueError(f"isolated-wave: perturbation={values['perturbation']}; must be in [0, 0.5)")
    dx = (X_HI - X_LO) / nx
    lo, hi = (X_LO, -1.0)[:ndim], (X_HI, 1.0)[:ndim]
    lat = make_lattice("cubic", lo, hi, dx, perturbation=float(values["perturbation"]) * dx,
                       seed=int(values["seed"]))
    n = lat.n
    m = np.full(n, RHO0 * lat.box.volume / n)
    config = Config(box=lat.box, kernel=values["kernel"], eos="isothermal", conductivity=False, mhd=True,
                    tensile_correction=bool(values["tensile_correction"]))
    params = default_params(config, cs_iso=CS, beta_hat=float(values["beta_hat"]))
    P0 = CS * CS * RHO0
    B0 = np.sqrt(2.0 * float(params.mu0) * P0 / beta)
    h0 = float(params.hfact) * dx
    x = lat.x
    v = np.zeros((n, 3))
    v[:, 0] = float(values["amplitude"]) * np.exp(-(x[:, 0] / (3.0 * h0)) ** 2)
    B = np.zeros((n, 3))
    B[:, 0] = B0
    state = make_state(x, v, m, 0.0, h0, alpha=float(params.alpha_min), B=B)
    return Scene(state, config, params,
                 meta=dict(setup="isolated-wave", values=dict(values), t_end=T_END, h0=h0, dx=dx, B0=B0))


def profile(state, nbins):
    """Mean v_x in ``nbins`` bins along x (averaged over y): (centres, mean)."""
    x = np.asarray(state.x)[:, 0]
    vx = np.asarray(state.v)[:, 0]
    edges = np.linspace(X_LO, X_HI, nbins + 1)
    k = np.clip(np.digitize(x, edges) - 1, 0, nbins - 1)
    total = np.bincount(k, weights=vx, minlength=nbins)
    count = np.bincount(k, minlength=nbins)
    return 0.5 * (edges[1:] + edges[:-1]), total / np.maximum(count, 1)


def wave_summary(result, scene: Scene) -> dict:
    """Where the right-going pulse is and how fast its leading edge moved.

    peak_x:      position of the v_x maximum for x > 0;
    front_speed: (x_f - 1.52 w)/t, x_f the farthest x > 0 where v_x exceeds 10 % of the
                 exact half-amplitude (exact: x_f = c_s t + w √ln 10 = c_s t + 1.52 w,
                 w = 3h), i.e. the speed of the leading edge: c_s for a sound wave;
    l1_vx:       mean |v_x - exact| over particles, relative to v0.
    """
    t = float(result.state.time)
    nx = int(scene.meta["values"]["nx"])
    centres, mean = profile(result.state, nx)
    v0 = float(scene.meta["values"]["amplitude"])
    w = pulse_width(scene)
    right = centres > 0
    xr, vr = centres[right], mean[right]
    ahead = xr[np.abs(vr) > 0.1 * 0.5 * v0]
    x_f = float(ahead.max()) if ahead.size else 0.0
    x = np.asarray(result.state.x)[:, 0]
    l1 = float(np.mean(np.abs(np.asarray(result.state.v)[:, 0] - exact_vx(x, t, scene)))) / v0
    return dict(time=t, peak_x=float(xr[np.argmax(vr)]), peak_vx=float(vr.max()),
                front_speed=(x_f - w * np.sqrt(np.log(10.0))) / t, l1_vx=l1, pulse_width=w)


def nearest_neighbour_distances(x, box) -> np.ndarray:
    """Each particle's distance to its nearest neighbour (minimum image in a periodic box)."""
    from scipy.spatial import cKDTree

    x = np.asarray(x) - np.asarray(box.lo)
    d, _ = cKDTree(x, boxsize=np.asarray(box.size)).query(x, k=2)
    return d[:, 1]


def pairing(state, scene: Scene) -> dict:
    """Nearest-neighbour distances in units of the lattice spacing: their minimum and
    the fraction below ½ (a regular lattice has 1; tensile clumping pairs particles)."""
    q = nearest_neighbour_distances(state.x, scene.config.box) / float(scene.meta["dx"])
    return dict(min_nn=float(q.min()), frac_below_half=float(np.mean(q < 0.5)), median_nn=float(np.median(q)))


def figure(result, scene: Scene, path) -> dict:
    """v_x against x with the d'Alembert solution (review Fig. 3)."""
    import matplotlib.pyplot as plt

    t = float(result.state.time)
    x = np.asarray(result.state.x)[:, 0]
    vx = np.asarray(result.state.v)[:, 0]
    xs = np.linspace(X_LO, X_HI, 2000)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, vx, ".", ms=3, label="SPH particles")
    ax.plot(xs, exact_vx(xs, t, scene), "k-", lw=1, label="exact (sound wave)")
    vals = scene.meta["values"]
    ax.set_xlabel("x")
    ax.set_ylabel(r"$v_x$ [code units]")
    ax.grid(True, alpha=0.3)
    ax.set_title(rf"isolated wave, $\beta$ = {vals['beta']}, $\hat\beta$ = {vals['beta_hat']}"
                 f"{'' if vals['tensile_correction'] else ' (no correction)'}, t = {t:.3g}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    out = wave_summary(result, scene)
    out.update(pairing(result.state, scene))
    return out
