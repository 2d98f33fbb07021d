"""The ``shocktube`` setup: any left/right primitive states, or a named preset
(``setups.shocktube.PRESETS``: Sod, Brio-Wu with γ = 5/3 and 2, Ryu & Jones 1995 1A-5A,
Toro 2009 tests 1-5), each with the end time of its published solution.

A non-zero B on either side switches the MHD solver on (μ0 = 1: magnetic pressure B²/2).

Geometry (``setups.shocktube``): equal-mass particles in a box periodic on every axis,
with the tube's mirror seam far from the region of interest [x_min, x_max], so no
boundary particles are needed and momentum and energy are conserved exactly.  The seam
is a second Riemann problem (right | left); :func:`check_signals` refuses a tube whose
seam waves reach [x_min, x_max] before ``t_end``.  ``build`` runs it for the ``t_end``
parameter (default: the preset's), which is the time the CLI runs to; a caller of
``make_scene`` who integrates to another time calls ``check_signals(scene, t)`` first.
"""
from __future__ import annotations

import warnings
from importlib import resources

import numpy as np

from ..config import Config, default_params
from ..kernels import get_kernel
from ..scene import Scene
from ..state import make_state
from .checks import check_kernel
from .shocktube import BRIO_WU, PRESETS, PrimitiveState, front_speeds, shock_tube, tube_layout

_STATE_KEYS = ("rho", "P", "vx", "vy", "vz", "Bx", "By", "Bz")

DEFAULTS = {
    "preset": "sod",
    "ndim": 1,
    "nx": 200,
    "gamma": None,
    "t_end": None,
    **{f"left.{k}": None for k in _STATE_KEYS},
    **{f"right.{k}": None for k in _STATE_KEYS},
    "x_min": -0.5,
    "x_max": 0.5,
    "x_interface": 0.0,
    "lattice": "close_packed_x",   # or 'cubic', 'close_packed' (setups.shocktube.LATTICES)
    "boundary": "auto",   # 'periodic' (the double tube), 'fixed' (boundary particles), 'auto'
    "transverse_layers": 0,
    "mass": "summation",   # or 'volume': m = rho_L x the left lattice's volume per particle
    "kernel": "m4",
    "hfact": None,
    "viscosity": "morris_monaghan",
    "alpha": 1.0,
    "conductivity": True,
    "neighbour_backend": "native",
    "induction": "B/rho",
    "tensile_correction": True,
    "beta_hat": 0.5,
    "resistivity": "price2018",
    "cleaning": True,
}


def _float_or_none(key, v):
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ValueError(f"shocktube: {key}={v!r} is not a number") from None


def _tube(values: dict) -> dict:
    """The keys of ``values`` resolved against the preset and checked: the states, γ,
    t_end, the boundary, and the arguments of ``shock_tube``/``tube_layout`` (``tube``)."""
    preset = values["preset"]
    if preset not in PRESETS:
        raise ValueError(f"shocktube: preset={preset!r}; choose one of {sorted(PRESETS)}")
    p = PRESETS[preset]
    left0, right0, gamma0 = p.left, p.right, p.gamma
    t_end = _float_or_none("t_end", values["t_end"])
    t_end = p.t_end if t_end is None else t_end
    if not (np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"shocktube: t_end={t_end}; allowed: finite and > 0")
    states = []
    for side, base in (("left", left0), ("right", right0)):
        kw = {}
        for k in _STATE_KEYS:
            v = _float_or_none(f"{side}.{k}", values[f"{side}.{k}"])
            kw[k] = getattr(base, k) if v is None else v
        states.append(PrimitiveState(**kw))
    left, right = states
    gamma = _float_or_none("gamma", values["gamma"])
    gamma = gamma0 if gamma is None else gamma
    ndim = int(values["ndim"])
    if ndim not in (1, 2, 3):
        raise ValueError(f"shocktube: ndim={ndim}; allowed 1, 2 or 3")
    layers = int(values["transverse_layers"]) or None
    check_kernel("shocktube", values["kernel"])
    hfact = _float_or_none("hfact", values["hfact"])
    hfact = get_kernel(values["kernel"]).hfact if hfact is None else hfact
    x_min, x_max, x_interface = float(values["x_min"]), float(values["x_max"]), float(values["x_interface"])
    boundary = values["boundary"]
    if boundary not in ("auto", "periodic", "fixed"):
        raise ValueError(f"shocktube: boundary={boundary!r}; allowed 'auto', 'periodic', 'fixed'")
    if boundary == "auto":   # the double tube is exact only for interfaces at rest
        boundary = "fixed" if (left.vx != 0 or right.vx != 0) else "periodic"
    if values["mass"] not in ("summation", "volume"):
        raise ValueError(f"shocktube: mass={values['mass']!r}; allowed 'summation', 'volume'")
    nx = int(values["nx"])
    if nx < 4:
        raise ValueError(f"shocktube: nx={nx}; allowed: integer >= 4")
    reservoir = (0.0, 0.0)
    if boundary == "fixed":
        reservoir = reservoir_depths(left, right, t_end, (x_interface - x_min) / nx, hfact, ndim,
                                     get_kernel(values["kernel"]).radius)
    tube = dict(left=left, right=right, gamma=gamma, ndim=ndim, nx=nx, x_min=x_min, x_max=x_max,
                x_interface=x_interface, lattice=values["lattice"], hfact=hfact, transverse_layers=layers,
                boundary=boundary, reservoir=reservoir)
    return dict(left=left, right=right, gamma=gamma, t_end=t_end, boundary=boundary, hfact=hfact, ndim=ndim,
                x_min=x_min, x_max=x_max, mhd=bool(np.any(left.B) or np.any(right.B)), tube=tube,
                mass=values["mass"])


def size(values: dict):
    """(particles, ndim, MHD) of the tube ``build`` makes, from ``tube_layout``."""
    t = _tube(values)
    return tube_layout(**t["tube"]).n, t["ndim"], t["mhd"]


def build(values: dict) -> Scene:
    t = _tube(values)
    left, right, gamma, t_end, boundary, hfact = (t[k] for k in ("left", "right", "gamma", "t_end", "boundary",
                                                               "hfact"))
    x_min, x_max, is_mhd = t["x_min"], t["x_max"], t["mhd"]
    ic = shock_tube(**t["tube"], kernel=get_kernel(values["kernel"]) if t["mass"] == "summation" else None)
    config = Config(box=ic.box, kernel=values["kernel"], viscosity=values["viscosity"],
                    boundary_x=(x_min, x_max) if boundary == "fixed" else None,
                    conductivity=bool(values["conductivity"]),
                    neighbour_backend=values["neighbour_backend"], mhd=is_mhd,
                    induction=values["induction"], tensile_correction=bool(values["tensile_correction"]),
                    resistivity=values["resistivity"], cleaning=bool(values["cleaning"]))
    params = default_params(config, gamma=gamma, hfact=hfact, alpha=float(values["alpha"]),
                            beta_hat=float(values["beta_hat"]))
    alpha0 = float(values["alpha"]) if config.viscosity != "none" else 0.0
    state = make_state(ic.x, ic.v, ic.m, ic.u, ic.h, alpha=alpha0, B=ic.B)
    meta = dict(setup="shocktube", values=dict(values), left=left, right=right, gamma=gamma,
                x_interface=ic.x_interface, x_min=ic.x_min, x_max=ic.x_max,
                t_end=t_end, boundary=boundary, t_reservoir=t_end if boundary == "fixed" else np.inf)
    scene = Scene(state=state, config=config, params=params, meta=meta)
    check_signals(scene, t_end)
    return scene


def reservoir_depths(left, right, t_end, dx_left, hfact, ndim, radius):
    """Depths of the boundary regions beyond x_min and x_max: the distance the inflowing
    state moves into the tube by ``t_end`` (max(v_x,L, 0), max(-v_x,R, 0)) plus four kernel
    supports of that side's nominal h (so that no live particle's kernel reaches the
    reservoir's free outer end, whose density falls off)."""
    h_left = hfact * dx_left
    h_right = h_left * (left.rho / right.rho) ** (1.0 / ndim)
    return (max(left.vx, 0.0) * t_end + 4.0 * radius * h_left,
            max(-right.vx, 0.0) * t_end + 4.0 * radius * h_right)


def _arrival(minus: float, plus: float, d_hi: float, d_lo: float):
    """(time, end, distance, speed) of the first front from the seam to reach the window:
    a left-going front (``minus < 0``) crosses ``d_hi`` to ``x_max``, a right-going one
    (``plus > 0``) ``d_lo`` to ``x_min``."""
    t_hi = d_hi / -minus if minus < 0 else np.inf
    t_lo = d_lo / plus if plus > 0 else np.inf
    return (t_hi, "x_max", d_hi, -minus) if t_hi <= t_lo else (t_lo, "x_min", d_lo, plus)


def check_signals(scene: Scene, t_end: float) -> dict:
    """Refuse a tube whose far (periodic) interface contaminates [x_min, x_max] by ``t_end``.

    The seam at ``x_interface ± L`` (``L = x_max - x_min``) is the Riemann problem
    ``right | left``.  Its left-going front runs through the right block and reaches
    ``x_max`` after ``x_interface - x_min``; its right-going front runs through the left
    block and reaches ``x_min`` after ``x_max - x_interface``.  Front speeds from
    :func:`~spmhd_jax.setups.shocktube.front_speeds`: exact for a gas, ``v_x ∓ c_f`` of
    the undisturbed states for MHD (a bound from below: a fast shock is faster).

    * ValueError (one line: the speed, the distance, the arrival time, t_end and the
      remedy) when that front arrives before ``t_end``: the window is certainly
      contaminated (for MHD, unless the tube launches no fast wave at all).
    * UserWarning (one line) for MHD when the shock estimate of the front speed arrives
      before ``t_end``, and when the main problem's own fronts leave the window before
      ``t_end`` (they then meet the far waves outside it, and what that interaction
      sends back is not bounded here).

    Returns ``dict(t_far=..., t_main=...)``: the first arrival of the far front and the
    first exit of the main front (``inf`` if never).
    """
    m = scene.meta
    t_end = float(t_end)
    if not (np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"shocktube: t_end={t_end}; allowed: finite and > 0")
    left, right, gamma = m["left"], m["right"], m["gamma"]
    xi, lo, hi = m["x_interface"], m["x_min"], m["x_max"]
    d_hi, d_lo = xi - lo, hi - xi
    if m.get("boundary") == "fixed":
        main = front_speeds(left, right, gamma)
        tm, end, _, s_m = _arrival(main["minus"], main["plus"], d_hi, d_lo)
        if t_end > tm:
            warnings.warn(f"shocktube: the main interface's front (speed {s_m:.4g}) reaches the boundary "
                          f"particles at {'x_min' if end == 'x_max' else 'x_max'} by t = {tm:.4g} < t_end = "
                          f"{t_end:.4g}; they hold the far-field state and reflect it (a wider [x_min, x_max] "
                          f"or a smaller t_end avoids that)", stacklevel=2)
        if t_end > m.get("t_reservoir", np.inf):
            raise ValueError(f"shocktube: the reservoirs were sized for t_end = {m['t_reservoir']:.4g} < "
                             f"{t_end:.4g}; build the tube with t_end={t_end:.4g}")
        return {"t_far": float("inf"), "t_main": float(tm)}
    far = front_speeds(right, left, gamma)
    t, end, d, s = _arrival(far["minus"], far["plus"], d_hi, d_lo)
    side = "x_interface - x_min" if end == "x_max" else "x_max - x_interface"
    kind = "exact gas-dynamic" if far["exact"] else "fast magnetosonic |v_x| + c_f (a lower bound)"
    if t_end > t:
        raise ValueError(
            f"shocktube: the far (periodic) interface's front, {kind} speed {s:.4g}, crosses the {d:.4g} "
            f"to {end} by t = {t:.4g} < t_end = {t_end:.4g}; use a longer tube ({side} >= {s * t_end:.4g}, "
            f"i.e. a wider [x_min, x_max]) or t_end <= {t:.4g}")
    if not far["exact"]:
        te, end_e, d_e, s_e = _arrival(far["minus_estimate"], far["plus_estimate"], d_hi, d_lo)
        if t_end > te:
            warnings.warn(f"shocktube: if the far interface launches a fast shock (estimated speed {s_e:.4g}) it "
                          f"reaches {end_e} by t = {te:.4g} < t_end = {t_end:.4g}; a longer tube or a smaller "
                          f"t_end is safer", stacklevel=2)
    main = front_speeds(left, right, gamma)
    tm, _, _, s_m = _arrival(main["minus"], main["plus"], d_hi, d_lo)  # minus: xi -> x_min, plus: xi -> x_max
    if t_end > tm:
        warnings.warn(f"shocktube: the main interface's front (speed {s_m:.4g}) leaves [x_min, x_max] at "
                      f"t = {tm:.4g} < t_end = {t_end:.4g}; it meets the far waves outside the window and what "
                      f"that sends back is not checked", stacklevel=2)
    return {"t_far": float(t), "t_main": float(tm)}


def _preset_reference(preset: str) -> dict:
    p = PRESETS[preset]
    return dict(left=p.left, right=p.right, gamma=p.gamma, x_interface=0.0, time=p.t_end)


#: Reference solutions shipped in ``spmhd_jax/data`` (see its README.md; Athena++, HLLD,
#: 10000 cells on [-0.5, 0.5]): file name -> the initial states, adiabatic index,
#: interface position and time it solves.  ``brio_wu_gamma2_t0.1.npz`` is also the
#: reference of ``rj-5a`` (the same problem).
REFERENCES = {
    "brio_wu_gamma53_t0.1.npz": dict(left=BRIO_WU[0], right=BRIO_WU[1], gamma=5.0 / 3.0, x_interface=0.0, time=0.1),
    "brio_wu_gamma2_t0.1.npz": _preset_reference("brio-wu-gamma2"),
    **{f"{name.replace('-', '_')}_t{PRESETS[name].t_end:g}.npz": _preset_reference(name)
       for name in ("rj-1a", "rj-1b", "rj-2a", "rj-2b", "rj-3a", "rj-4a", "rj-4b", "rj-4c", "rj-4d")},
}
_REFERENCE_FIELDS = ("rho", "P", "vx", "vy", "vz", "By", "Bz")


def load_reference(name: str) -> dict:
    """Arrays of the shipped reference solution ``name`` (a key of :data:`REFERENCES`),
    read with ``importlib.resources`` from the package data."""
    if name not in REFERENCES:
        raise ValueError(f"reference {name!r} is not shipped; available: {sorted(REFERENCES)}")
    with resources.files("spmhd_jax").joinpath("data", name).open("rb") as fh:
        with np.load(fh) as d:
            return {k: d[k] for k in d.files}


def _same_state(a: PrimitiveState, b: PrimitiveState) -> bool:
    return all(np.isclose(getattr(a, k), getattr(b, k), rtol=1e-12, atol=1e-12) for k in _STATE_KEYS)


def find_reference(scene: Scene, t: float):
    """``(name, None)`` of the shipped MHD reference that matches the scene's states, γ,
    interface and the time ``t``, else ``(None, reason)`` with a one-line reason."""
    m = scene.meta
    for name, r in REFERENCES.items():
        if (_same_state(m["left"], r["left"]) and _same_state(m["right"], r["right"])
                and np.isclose(m["gamma"], r["gamma"], rtol=1e-12) and np.isclose(m["x_interface"], r["x_interface"])
                and abs(t - r["time"]) <= 1e-9):
            return name, None
    shipped = "; ".join(f"{n} (gamma={r['gamma']:.6g}, t={r['time']:g})" for n, r in REFERENCES.items())
    return None, (f"no reference solution for this MHD tube (gamma={m['gamma']:.6g}, t={t:.6g}, "
                  f"preset={m['values']['preset']!r}); shipped: {shipped}")


def exact_solution(scene: Scene, t: float, x=None):
    """The comparison solution at time ``t`` on ``x`` (default: a fine grid): the exact
    hydrodynamic Riemann solution, or for an MHD tube the shipped reference whose states,
    γ, interface and time match (:func:`find_reference`), with u = P/((γ - 1)ρ); None if
    there is none."""
    m = scene.meta
    if scene.config.mhd:
        name, _ = find_reference(scene, t)
        if name is None:
            return None
        ref = load_reference(name)
        xs = ref["x"] if x is None else np.asarray(x)
        out = {k: np.interp(xs, ref["x"], ref[k]) for k in _REFERENCE_FIELDS}
        return out | {"x": xs, "u": out["P"] / ((m["gamma"] - 1.0) * out["rho"])}
    from ..riemann import exact_riemann

    if x is None:
        x = np.linspace(m["x_min"], m["x_max"], 2001)
    sol = exact_riemann(m["left"], m["right"], m["gamma"], x, t, x0=m["x_interface"])
    sol["x"] = x
    return sol


def l1_errors(result, scene: Scene, window=None) -> dict:
    """Mean |q - q_exact| over particles in ``window`` (default: the region of interest;
    MHD: -0.4 < x < 0.4 as the reference README prescribes); empty for an MHD tube
    with no matching reference (:func:`find_reference` says why).  Keys: ρ, v_x, P, u
    (hydrodynamics); ρ, v_x, v_y, B_y, and v_z, B_z where the reference's are not zero
    (MHD)."""
    from ..diagnostics import l1_error
    from ..plot import particle_fields

    f = particle_fields(result)
    m = scene.meta
    if window is None:
        window = (-0.4, 0.4) if scene.config.mhd else (m["x_min"], m["x_max"])
    ex = exact_solution(scene, f["time"])
    if ex is None:
        return {}
    if scene.config.mhd:
        keys = ("rho", "vx", "vy", "By") + tuple(k for k in ("vz", "Bz") if np.any(ex[k] != 0))
    else:
        keys = ("rho", "vx", "P", "u")
    return {k: l1_error(f["x"], f[k], ex["x"], ex[k], window) for k in keys}


def figure(result, scene: Scene, path) -> dict:
    """The picture (ρ, v_x, P, u; MHD: ρ, v_x, v_y, B_y, P, u, and v_z, B_z where the
    reference's are not zero), and a table with the L1 errors and ``reference``: the comparison
    solution used (``exact Riemann solution``, a shipped file) or, when an MHD tube has
    none, a one-line reason (also issued as a warning) and an empty ``L1``."""
    from ..plot import shock_tube_figure

    t = float(result.state.time)
    m = scene.meta
    if scene.config.mhd:
        name, reason = find_reference(scene, t)
        if name is None:
            warnings.warn(f"shocktube: {reason}", stacklevel=2)
        reference = name or f"none: {reason}"
    else:
        reference = "exact Riemann solution (spmhd_jax.riemann)"
    exact = exact_solution(scene, t)
    fields = ("rho", "vx", "vy", "By", "P", "u") if scene.config.mhd else ("rho", "vx", "P", "u")
    if scene.config.mhd and exact is not None and (np.any(exact["vz"] != 0) or np.any(exact["Bz"] != 0)):
        fields = fields + ("vz", "Bz")   # the tubes whose field rotates out of the x-y plane
    shock_tube_figure(result, exact, fields=fields, window=(m["x_min"], m["x_max"]),
                      path=path, title=f"shock tube ({m['values']['preset']}), {scene.config.ndim}D, "
                                       f"N = {scene.state.n}, t = {t:.3g}")
    return {"time": t, "n_particles": scene.state.n, "reference": reference, "L1": l1_errors(result, scene)}
