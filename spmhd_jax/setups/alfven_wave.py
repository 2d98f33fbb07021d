"""Circularly polarised Alfvén wave (Tóth 2000, J. Comput. Phys. 161, 605; Gardiner &
Stone 2005, J. Comput. Phys. 205, 509, and 2008; Price et al. 2018, the Phantom paper).

An exact nonlinear solution of ideal MHD: a transverse wave of constant |B_⊥| and
|v_⊥| on a uniform state, so neither the gas nor the magnetic pressure varies and the
wave travels undistorted at the Alfvén speed v_A = B_∥/sqrt(μ0 ρ) for any amplitude.
With x_∥ = x·k̂ the coordinate along the wave vector k̂ and ê_1 = ẑ × k̂ the in-plane
transverse direction (μ0 = 1, magnetic pressure B²/2):

    ρ = 1,  P = 0.1,  γ = 5/3,  B_∥ = 1,  v_∥ = 0 (travelling) or v_A (standing)
    B_⊥1 = A sin 2π x_∥,   B_⊥2 (= B_z) = A cos 2π x_∥,   A = 0.1, wavelength λ = 1
    v_⊥ = -B_⊥/sqrt(ρ)   (travelling: the wave moves along +k̂, v_A = 1, period 1)
    v_⊥ = +B_⊥/sqrt(ρ)   (standing: the gas streams along k̂ at v_∥ = v_A and the wave
                          moves at -v_A relative to it, so the pattern stands still;
                          Tóth's "standing" variant)

Exact solution: B_⊥1(x, t) = A sin 2π(x_∥ - t) (travelling) or A sin 2π x_∥ (standing).

Geometry.  1D: x ∈ [0, 1), k̂ = x̂, ``nx`` particles.  2D: k̂ at α = atan 2 to the
x axis (Gardiner & Stone), box [0, √5) × [0, √5/2) periodic in both, so that
L_x cos α = L_y sin α = 1 = λ and the wave is periodic; a square lattice of
``nx`` × ``nx``/2 particles (spacing √5/nx).  Equal masses, ρ = 1 on the lattice.
The standard error norm is the L1 norm of B_⊥1 over all particles,
L1 = (1/N) Σ_a |B_⊥1,a - B_⊥1,exact(x_a, t)| (:func:`l1_error`).

Density.  On a lattice the SPH summation density differs from (number density ×
m) by a constant factor set by h_fact and the kernel (1.00176 for M4, h_fact 1.2 in
1D; 0.99976 on the 2D square lattice), which would change v_A by half that and add a
phase error that does not converge with resolution.  The masses are therefore scaled
(:func:`lattice_density_factor`, still all equal) so that the summation density is
ρ = 1 to round-off (key ``exact_density``, default True).

Dissipation: the project defaults (Morris & Monaghan switch with α_min = 0.1,
Price 2018 resistivity, conductivity, cleaning, Børve correction with β̂ = ½).  The
switch starts at α = α_min (the flow is smooth: ∇·v = 0).
"""
from __future__ import annotations

import numpy as np

from ..config import Config, default_params
from ..scene import Scene
from ..state import make_state
from .checks import check_kernel
from .lattice import cell_counts, make_lattice

DESCRIPTION = ("circularly polarised Alfven wave, exact nonlinear travelling (or standing) wave, "
               "1D or 2D at atan 2 to x (Toth 2000; Gardiner & Stone 2005)")
T_END = 1.0
DEFAULTS = {
    "ndim": 2,
    "nx": 64,
    "kernel": "m4",
    "travelling": True,
    "amplitude": 0.1,
    "exact_density": True,
}
RHO, PRESSURE, GAMMA, B_PAR = 1.0, 0.1, 5.0 / 3.0, 1.0
ALPHA_2D = float(np.arctan(2.0))


def lattice_density_factor(kernel, hfact: float, ndim: int) -> float:
    """S = ρ_sum dx^d / m on an infinite cubic lattice of spacing dx (equal masses m),
    with h at its self-consistent value h = h_fact (m/ρ_sum)^(1/d) (plain numpy)."""
    R = kernel.radius
    eta = float(hfact)
    for _ in range(50):
        n = int(np.ceil(R * eta)) + 1
        j = np.arange(-n, n + 1, dtype=np.float64)
        r = np.abs(j) if ndim == 1 else np.hypot(*np.meshgrid(j, j, indexing="ij")).ravel()
        S = float(np.sum(np.asarray(kernel.w(r, eta, ndim))))
        eta_new = float(hfact) * S ** (-1.0 / ndim)
        if abs(eta_new - eta) < 1e-14 * eta:
            break
        eta = eta_new
    return S


def geometry(ndim: int):
    """(k̂, ê_1, lo, hi): the wave vector, the in-plane transverse direction (3-vectors)
    and the box corners."""
    if ndim == 1:
        return np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), (0.0,), (1.0,)
    c, s = np.cos(ALPHA_2D), np.sin(ALPHA_2D)
    return np.array([c, s, 0.0]), np.array([-s, c, 0.0]), (0.0, 0.0), (np.sqrt(5.0), np.sqrt(5.0) / 2)


def x_parallel(x, ndim: int):
    """Coordinate along k̂ of positions x (N, ndim)."""
    k, _, _, _ = geometry(ndim)
    return np.asarray(x, dtype=np.float64) @ k[:ndim]


def wave_speed(travelling: bool) -> float:
    """Speed of the pattern: v_A = B_∥/sqrt(ρ) = 1 (travelling) or 0 (standing)."""
    return B_PAR / np.sqrt(RHO) if travelling else 0.0


def exact_solution(x, t, ndim: int = 2, travelling: bool = True, amplitude: float = 0.1) -> dict:
    """Exact fields at positions x (N, ndim) and time t: x_par, B_perp1, B_perp2 (= B_z),
    and B, v (N, 3) in the box frame."""
    k, e1, _, _ = geometry(ndim)
    phase = 2 * np.pi * (x_parallel(x, ndim) - wave_speed(travelling) * t)
    b1, b2 = amplitude * np.sin(phase), amplitude * np.cos(phase)
    ez = np.array([0.0, 0.0, 1.0])
    B = B_PAR * k[None, :] + b1[:, None] * e1[None, :] + b2[:, None] * ez[None, :]
    sign = -1.0 if travelling else 1.0
    v_par = 0.0 if travelling else B_PAR / np.sqrt(RHO)
    v = v_par * k[None, :] + sign * (B - B_PAR * k[None, :]) / np.sqrt(RHO)
    return dict(x_par=x_parallel(x, ndim), B_perp1=b1, B_perp2=b2, B=B, v=v)


def _check(values):
    ndim = int(values["ndim"])
    if ndim not in (1, 2):
        raise ValueError(f"alfven-wave: ndim={ndim}; allowed 1 or 2")
    nx = int(values["nx"])
    if nx < 8 or (ndim == 2 and nx % 2):
        raise ValueError(f"alfven-wave: nx={nx}; need at least 8 (and even in 2D: the lattice is nx x nx/2)")
    check_kernel("alfven-wave", values["kernel"])
    amp = float(values["amplitude"])
    if not (np.isfinite(amp) and 0 < amp < 1):
        raise ValueError(f"alfven-wave: amplitude={amp}; allowed 0 < amplitude < 1")
    return ndim, nx, amp


def size(values: dict):
    """(particles, ndim, MHD) of the lattice ``build`` makes."""
    ndim, nx, _ = _check(values)
    _, _, lo, hi = geometry(ndim)
    return int(np.prod(cell_counts("cubic", lo, hi, (hi[0] - lo[0]) / nx))), ndim, True


def build(values: dict) -> Scene:
    ndim, nx, amp = _check(values)
    travelling = bool(values["travelling"])
    _, _, lo, hi = geometry(ndim)
    lat = make_lattice("cubic", lo, hi, (hi[0] - lo[0]) / nx)
    expected = nx if ndim == 1 else nx * (nx // 2)
    assert lat.n == expected, (lat.n, expected)
    n = lat.n
    config = Config(box=lat.box, kernel=values["kernel"], mhd=True)
    params = default_params(config, gamma=GAMMA)
    factor = lattice_density_factor(config.kernel_fn, float(params.hfact), ndim) if values["exact_density"] else 1.0
    m = np.full(n, RHO * lat.box.volume / n / factor)
    ex = exact_solution(lat.x, 0.0, ndim, travelling, amp)
    h = float(params.hfact) * (m[0] / RHO) ** (1.0 / ndim)
    u = PRESSURE / ((GAMMA - 1) * RHO)
    state = make_state(lat.x, ex["v"], m, u, h, alpha=float(params.alpha_min), B=ex["B"])
    meta = dict(setup="alfven-wave", values=dict(values), t_end=T_END, ndim=ndim, travelling=travelling,
                amplitude=amp)
    return Scene(state, config, params, meta=meta)


def _profile(result, scene: Scene):
    ndim = scene.config.ndim
    _, e1, _, _ = geometry(ndim)
    x = np.asarray(result.state.x)
    B = np.asarray(result.state.B)
    t = float(result.state.time)
    ex = exact_solution(x, t, ndim, scene.meta["travelling"], scene.meta["amplitude"])
    return x, t, B @ e1, B[:, 2], ex


def l1_error(result, scene: Scene) -> float:
    """L1 = (1/N) Σ_a |B_⊥1,a - A sin 2π(x_∥,a - v_A t)|: the in-plane transverse field
    against the exact wave at the particles' current positions."""
    _, _, b1, _, ex = _profile(result, scene)
    return float(np.mean(np.abs(b1 - ex["B_perp1"])))


def wave_fit(result, scene: Scene) -> dict:
    """Least-squares fit of the particles' B_⊥2 + i B_⊥1 to c exp(2πi x_∥) (the exact
    wave is A exp(2πi (x_∥ - v t))): ``amplitude_ratio`` |c|/A and ``phase_shift``,
    how far the numerical wave has travelled beyond the exact one, in wavelengths
    (negative: it is slower)."""
    _, t, b1, b2, ex = _profile(result, scene)
    c = np.mean((b2 + 1j * b1) * np.exp(-2j * np.pi * ex["x_par"]))
    lag = np.angle(c * np.exp(2j * np.pi * wave_speed(scene.meta["travelling"]) * t)) / (2 * np.pi)
    return dict(amplitude_ratio=float(np.abs(c) / scene.meta["amplitude"]), phase_shift=float(-lag))


def figure(result, scene: Scene, path) -> dict:
    """B_⊥1 and B_⊥2 of the particles against x_∥ (mod 1) with the exact wave; in 2D
    beside the kernel-interpolated map of B_z = B_⊥2 (diverging, centred on 0)."""
    from .. import plot

    x, t, b1, b2, ex = _profile(result, scene)
    xp = np.mod(ex["x_par"], 1.0)
    xs = np.linspace(0.0, 1.0, 401)
    vA = wave_speed(scene.meta["travelling"])
    A = scene.meta["amplitude"]
    if scene.config.ndim == 2:
        fig, (axm, ax) = plot.plt.subplots(1, 2, figsize=(12, 4.3), gridspec_kw=dict(width_ratios=[1.2, 1]))
        plot.map_panels([axm], result, ["Bz"], scene=scene, labels=[rf"$B_{{\perp 2}} = B_z$ [{plot.UNITS}]"],
                        titles=["out-of-plane field"])
    else:
        fig, ax = plot.plt.subplots(figsize=(7, 4.3))
    ax.plot(xs, A * np.sin(2 * np.pi * (xs - vA * t)), "k-", lw=1, label=r"exact $B_{\perp 1}$")
    ax.plot(xs, A * np.cos(2 * np.pi * (xs - vA * t)), "k--", lw=1, label=r"exact $B_{\perp 2}$")
    ax.plot(xp, b1, "o", ms=3, mfc="none", mew=0.8, color="C0", label=r"SPH $B_{\perp 1}$")
    ax.plot(xp, b2, "s", ms=3, mfc="none", mew=0.8, color="C1", label=r"SPH $B_{\perp 2} = B_z$")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(-1.25 * A, 1.65 * A)   # room for the legend above the wave
    ax.set_xlabel(r"$x_\parallel$ (mod 1)")
    ax.set_ylabel(rf"$B_\perp$ [{plot.UNITS}]")
    ax.legend(loc="upper center", ncol=4, fontsize=8, handlelength=1.5, columnspacing=1.0)
    ax.grid(True, alpha=0.3)
    ax.set_title("transverse field against the exact wave", fontsize=10)
    kind = "travelling" if scene.meta["travelling"] else "standing"
    plot.save(fig, path, f"circularly polarised Alfvén wave ({kind}, {scene.config.ndim}D, N = {scene.state.n}), "
                         f"t = {t:.3g}")
    return dict(time=t, n_particles=scene.state.n, L1_B_perp1=l1_error(result, scene), **wave_fit(result, scene))
