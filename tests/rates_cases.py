"""Option combinations whose rates are pinned by ``tests/data/rates_reference.npz``.

Each case is a small scene (a perturbed periodic box or a setup at a small size, with
per-particle α, α_B, ψ and u made non-uniform so that every term contributes) and the
derived quantities, rates and first time step at its start, plus one step with
super-time-stepping where the case uses it.  ``python tests/rates_cases.py`` writes the
reference file; ``test_rates_reference`` compares the current code against it.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from helpers import periodic_box_scene  # noqa: E402

from spmhd_jax import integrate, setups  # noqa: E402
from spmhd_jax.config import default_params  # noqa: E402
from spmhd_jax.scene import Scene  # noqa: E402

REFERENCE = Path(__file__).parent / "data" / "rates_reference.npz"

_MHD = dict(mhd=True)
_NONIDEAL = dict(eta_ohm=0.02, eta_ambi=0.01, eta_hall=0.015)

# name: (builder, config changes, params overrides)
CASES = {
    "hydro_1d_sod": ("sod1d", {}, {}),
    "hydro_2d_box": ("box2d", {}, {}),
    "hydro_3d_box": ("box3d", {}, {}),
    "hydro_2d_constant_visc": ("box2d", dict(viscosity="constant"), {}),
    "hydro_2d_no_visc_no_cond": ("box2d", dict(viscosity="none", conductivity=False), {}),
    "hydro_2d_isothermal": ("box2d", dict(eos="isothermal", conductivity=False), {}),
    "hydro_2d_geometric": ("box2d", dict(gradient_form="geometric"), {}),
    "hydro_2d_m6": ("box2d", dict(kernel="m6"), {}),
    "hydro_2d_wendland": ("box2d", dict(kernel="wendland_c4"), {}),
    "mhd_1d_brio_wu": ("briowu1d", {}, {}),
    "mhd_2d_ot_default": ("ot2d", {}, {}),
    "mhd_3d_ot_default": ("ot3d", {}, {}),
    "mhd_2d_ot_B": ("ot2d", dict(induction="B"), {}),
    "mhd_2d_ot_conservative_divb": ("ot2d", dict(divb_form="conservative"), {}),
    "mhd_2d_ot_no_switch": ("ot2d", dict(tensile_switch="none"), {}),
    "mhd_2d_ot_no_tensile": ("ot2d", dict(tensile_correction=False), {}),
    "mhd_2d_ot_morris": ("ot2d", dict(mhd_force="morris1996", tensile_correction=False), {}),
    "mhd_2d_ot_geometric": ("ot2d", dict(gradient_form="geometric"), {}),
    "mhd_2d_ot_tricco_price": ("ot2d", dict(resistivity="tricco_price2013"), {}),
    "mhd_2d_ot_price_monaghan": ("ot2d", dict(resistivity="price_monaghan2005"), {}),
    "mhd_2d_ot_no_resistivity": ("ot2d", dict(resistivity="none"), {}),
    "mhd_2d_ot_no_cleaning": ("ot2d", dict(cleaning=False), {}),
    "mhd_2d_ot_local_cleaning": ("ot2d", dict(cleaning_speed="local"), dict(overclean=1.5)),
    "mhd_2d_ot_isothermal": ("ot2d", dict(eos="isothermal", conductivity=False), {}),
    "mhd_2d_ot_constant_visc": ("ot2d", dict(viscosity="constant"), {}),
    "mhd_2d_ot_ohmic": ("ot2d", dict(nonideal="ohmic"), _NONIDEAL),
    "mhd_2d_ot_ambipolar": ("ot2d", dict(nonideal="ambipolar"), _NONIDEAL),
    "mhd_2d_ot_hall": ("ot2d", dict(nonideal="hall"), _NONIDEAL),
    "mhd_2d_ot_all_nonideal": ("ot2d", dict(nonideal=("ohmic", "ambipolar", "hall")), _NONIDEAL),
    "mhd_2d_ot_sts": ("ot2d", dict(nonideal=("ohmic", "ambipolar", "hall"), sts_substeps=8), _NONIDEAL),
    "mhd_3d_ot_all_nonideal": ("ot3d", dict(nonideal=("ohmic", "ambipolar", "hall")), _NONIDEAL),
    "mhd_2d_ot_euler_potentials": ("ot2d_euler", {}, {}),
    "mhd_2d_ot_vector_potential": ("ot2d_vector", {}, {}),
    "mhd_2d_box_m6_geometric": ("mhdbox2d", dict(kernel="m6", gradient_form="geometric"), {}),
}


def _base(kind):
    # the tubes as recorded: masses m = rho_L dx (the reference guards the pair loop, not
    # the setups' mass rule)
    if kind == "sod1d":
        return setups.make_scene("shocktube", preset="sod", ndim=1, nx=64, mass="volume")
    if kind == "briowu1d":
        return setups.make_scene("shocktube", preset="brio-wu", ndim=1, nx=64, mass="volume")
    if kind == "box2d":
        return periodic_box_scene(ndim=2, n_per_axis=12)
    if kind == "box3d":
        return periodic_box_scene(ndim=3, n_per_axis=8)
    if kind == "mhdbox2d":
        return periodic_box_scene(ndim=2, n_per_axis=12, mhd=True)
    if kind == "ot2d":
        return setups.make_scene("orszag-tang", ndim=2, nx=16)
    if kind == "ot3d":
        return setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6)
    if kind == "ot2d_euler":
        return setups.make_scene("orszag-tang", ndim=2, nx=16, induction="euler_potentials")
    if kind == "ot2d_vector":
        return setups.make_scene("orszag-tang", ndim=2, nx=16, induction="vector_potential")
    raise KeyError(kind)


def scene_of(name) -> Scene:
    """The case's scene: its setup with the Config changes and Params overrides, and
    non-uniform α, α_B, ψ and u (fixed seed)."""
    kind, changes, overrides = CASES[name]
    base = _base(kind)
    config = base.config.replace(**changes)
    values = {k: float(getattr(base.params, k)) for k in type(base.params).__dataclass_fields__}
    values.update(overrides)
    if config.viscosity != "morris_monaghan":
        values["alpha_min"] = 0.0
    params = default_params(config, **values)
    s = base.state
    rng = np.random.default_rng(7)
    n = s.n
    # velocity and field noise: on a lattice ∇·v and ∇·B of the smooth fields are sums
    # that cancel to round-off, which would compare noise with noise
    dv = 0.05 * rng.standard_normal((n, 3)) * (np.arange(3) < s.ndim)
    dB = 0.02 * rng.standard_normal((n, 3)) * (np.arange(3) < s.ndim) if config.mhd else np.zeros((n, 3))
    alpha, alpha_B = 0.1 + 0.8 * rng.random(n), 0.2 + 0.6 * rng.random(n)
    psi = 0.05 * rng.standard_normal(n) if config.mhd and config.cleaning else None
    u = 1.0 + 0.1 * rng.random(n)
    state = dataclasses.replace(
        s, alpha=jnp.asarray(alpha), u=s.u * jnp.asarray(u), v=s.v + jnp.asarray(dv),
        alpha_B=jnp.asarray(alpha_B) if config.mhd and config.resistivity == "price_monaghan2005" else None,
        psi=None if psi is None else jnp.asarray(psi))
    if config.potential_field:
        state = dataclasses.replace(state, potential=state.potential + jnp.asarray(1e-3 * rng.standard_normal((n, 3))))
    elif config.mhd:
        state = dataclasses.replace(state, B=state.B + jnp.asarray(dB))
    return Scene(state, config, params, base.meta)


def _rates_fields(rates):
    """The rates the carry holds (a rate the Config does not evolve is None and left out)."""
    return {f.name: np.asarray(getattr(rates, f.name)) for f in dataclasses.fields(rates)
            if getattr(rates, f.name) is not None}


def compute(name) -> dict:
    """{field: array} of the case: the fluid and rates at the start, the first Δt, and
    with super-time-stepping the state after one step."""
    scene = scene_of(name)
    carry = integrate.prepare(scene)
    out = {f"rates.{k}": v for k, v in _rates_fields(carry.rates).items()}
    for f in ("h", "rho", "omega", "P", "cs", "vfast", "B", "c_h"):
        if getattr(carry.fluid, f) is not None:
            out[f"fluid.{f}"] = np.asarray(getattr(carry.fluid, f))
    out["dt"] = np.asarray(carry.dt)
    if scene.config.sts_substeps:
        stepped = integrate.advance(carry, scene.params, jnp.inf, 0.0, scene.config, 1)
        assert int(stepped.status.code) == 0
        for f in ("x", "v", "u", "B", "psi"):
            if getattr(stepped.state, f) is not None:
                out[f"step.{f}"] = np.asarray(getattr(stepped.state, f))
    return out


def relative_error(new, ref, floor=0.0) -> float:
    """max |new - ref| / max(max |ref|, ``floor``) (0 when both vanish).  ``floor``: the
    size of the pair terms a sum is made of, for sums that cancel to round-off (∇·B of
    a field derived from potentials), whose last bits depend on how XLA fuses them."""
    scale = max(np.max(np.abs(ref)) if ref.size else 0.0, floor)
    diff = np.max(np.abs(new - ref)) if ref.size else 0.0
    return float(diff / scale) if scale > 0 else float(diff)


def floors(ref: dict) -> dict:
    """``relative_error``'s floor per field of a case: |B|/h for the ∇·B estimates."""
    if "fluid.B" not in ref:
        return {}
    B_over_h = float(np.max(np.abs(ref["fluid.B"])) / np.min(ref["fluid.h"]))
    return {"rates.divB": B_over_h, "rates.divB_sym": B_over_h}


if __name__ == "__main__":
    jax.config.update("jax_compilation_cache_dir", None)
    data = {}
    for case in CASES:
        for key, value in compute(case).items():
            data[f"{case}/{key}"] = value
        print(case, flush=True)
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **data)
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes)")
