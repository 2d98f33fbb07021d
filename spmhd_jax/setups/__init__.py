"""Initial conditions, by name: ``make_scene(name, **params)`` and the ``SETUPS`` registry.

Each setup takes flat keys (nested ones dotted, e.g. ``left.rho``) with defaults;
the CLI's ``--set key=value`` passes strings, converted to each default's type.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ..scene import Scene
from . import (alfven_wave, current_loop, divergence_advection, isolated_wave, mhd_blast, mhd_rotor, orszag_tang,
               shocktube_scene)


@dataclass(frozen=True)
class SetupSpec:
    name: str
    description: str
    defaults: dict
    build: Callable[[dict], Scene]
    t_end: float
    figure: Callable  # figure(result, scene, png_path) -> dict of figures (or None)


def _convert(key, value, default):
    if not isinstance(value, str):
        return value
    try:
        if default is None:
            return float(value)
        if isinstance(default, bool):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(default, int):
            return int(value)
        if isinstance(default, float):
            return float(value)
    except ValueError:
        raise ValueError(f"setup parameter {key}={value!r} is not a valid {type(default).__name__}") from None
    return value


def _spec(name: str, module) -> SetupSpec:
    """A setup module exposes DESCRIPTION, DEFAULTS, T_END, build and figure."""
    return SetupSpec(name=name, description=module.DESCRIPTION, defaults=module.DEFAULTS, build=module.build,
                     t_end=module.T_END, figure=module.figure)


SETUPS = {
    "shocktube": SetupSpec(
        name="shocktube",
        description="Riemann problem in a periodic tube (1D/2D/3D); presets (each with its t_end): 'sod', "
                    "'brio-wu' (gamma 5/3), 'brio-wu-gamma2', 'rj-1a' ... 'rj-5a' (Ryu & Jones 1995; "
                    "each MHD one compared with its Athena++ reference in spmhd_jax/data), 'toro-1' ... 'toro-5' "
                    "(Toro 2009, exact Riemann solution); refuses a t_end at which the far interface's "
                    "waves reach [x_min, x_max]",
        defaults=shocktube_scene.DEFAULTS,
        build=shocktube_scene.build,
        t_end=0.2,
        figure=shocktube_scene.figure,
    ),
    **{name: _spec(name, module) for name, module in (
        ("divergence-advection", divergence_advection),
        ("isolated-wave", isolated_wave),
        ("orszag-tang", orszag_tang),
        ("alfven-wave", alfven_wave),
        ("current-loop", current_loop),
        ("mhd-rotor", mhd_rotor),
        ("mhd-blast", mhd_blast),
    )},
}


def make_scene(name: str, **params) -> Scene:
    """Build setup ``name`` with ``params`` overriding its defaults (unknown keys raise)."""
    if name not in SETUPS:
        raise ValueError(f"unknown setup {name!r}; available: {sorted(SETUPS)}")
    spec = SETUPS[name]
    unknown = sorted(set(params) - set(spec.defaults))
    if unknown:
        raise ValueError(f"setup {name!r}: unknown parameter(s) {unknown}; allowed: {sorted(spec.defaults)}")
    values = dict(spec.defaults)
    for k, v in params.items():
        values[k] = _convert(k, v, spec.defaults[k])
    return spec.build(values)
