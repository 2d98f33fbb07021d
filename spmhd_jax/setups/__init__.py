"""Initial conditions, by name: ``make_scene(name, **params)`` and the ``SETUPS`` registry.

Each setup takes flat keys (nested ones dotted, e.g. ``left.rho``) with defaults;
the CLI's ``--set key=value`` passes strings, converted to each default's type.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .. import sizing
from ..scene import Scene
from . import (alfven_wave, current_loop, divergence_advection, isolated_wave, mhd_blast, mhd_rotor, orszag_tang,
               shocktube_scene)


@dataclass(frozen=True)
class SetupSpec:
    name: str
    description: str
    defaults: dict
    build: Callable[[dict], Scene]
    size: Callable[[dict], tuple]   # size(values) -> (particles, ndim, MHD), without building
    t_end: float
    figure: Callable  # figure(result, scene, png_path) -> dict of figures (or None)


def _convert(key, value, default):
    """``value`` of the setup key ``key`` as the type of its ``default``: a string (the
    CLI's) is parsed; any other value must already be of that type (an int key takes an
    int or an integral float, a float key any finite or infinite real number, None a
    float or None, a bool key a bool, a string key a string): a one-line ValueError
    otherwise, nothing is rounded or cast silently."""
    kind = "float" if default is None else type(default).__name__
    bad = ValueError(f"setup parameter {key}={value!r} is not a valid {kind}")
    if isinstance(value, str):
        text = value.strip()
        try:
            if default is None:
                return None if text.lower() == "none" else float(text)
            if isinstance(default, bool):
                if text.lower() in ("1", "true", "yes", "on"):
                    return True
                if text.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if isinstance(default, int):
                return int(text)
            if isinstance(default, float):
                return float(text)
        except ValueError:
            raise bad from None
        return value
    real = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if isinstance(default, bool):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
    elif isinstance(default, int):
        if real and np.isfinite(value) and float(value) == int(value):
            return int(value)
    elif default is None:
        if value is None or real:
            return None if value is None else float(value)
    elif isinstance(default, float):
        if real:
            return float(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    else:
        return value
    raise bad


def _spec(name: str, module) -> SetupSpec:
    """A setup module exposes DESCRIPTION, DEFAULTS, T_END, build and figure."""
    return SetupSpec(name=name, description=module.DESCRIPTION, defaults=module.DEFAULTS, build=module.build,
                     size=module.size, t_end=module.T_END, figure=module.figure)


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
        size=shocktube_scene.size,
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


def _values(name: str, params: dict) -> tuple:
    if not isinstance(name, str) or name not in SETUPS:
        raise ValueError(f"unknown setup {name!r}; available: {sorted(SETUPS)}")
    spec = SETUPS[name]
    unknown = sorted(set(params) - set(spec.defaults))
    if unknown:
        raise ValueError(f"setup {name!r}: unknown parameter(s) {unknown}; allowed: {sorted(spec.defaults)}")
    values = dict(spec.defaults)
    for k, v in params.items():
        values[k] = _convert(k, v, spec.defaults[k])
    return spec, values


def estimate(name: str, **params) -> sizing.Size:
    """The particle count, dimension and physics of ``make_scene(name, **params)`` from
    the keys alone (``SetupSpec.size``: the lattices' cell counts, nothing built); its
    ``memory`` is the run's estimated peak (``sizing.memory_bytes``).  The keys are
    checked as ``make_scene`` checks them."""
    spec, values = _values(name, params)
    n, ndim, mhd = spec.size(values)
    return sizing.Size(int(n), int(ndim), bool(mhd))


def make_scene(name: str, *, check_memory: bool = True, **params) -> Scene:
    """Build setup ``name`` with ``params`` overriding its defaults (unknown keys and
    values not of a key's type raise a one-line ValueError).

    ``check_memory``: before anything is built, a run of the scene is estimated
    (``estimate``) and refused with a one-line ValueError (the particle count, the
    estimate, the memory available) when it would not fit in the machine's available
    memory (``sizing.check_memory``); False builds it regardless."""
    spec, values = _values(name, params)
    if check_memory:
        n, ndim, mhd = spec.size(values)
        sizing.check_memory(sizing.Size(int(n), int(ndim), bool(mhd)), name)
    return spec.build(values)
