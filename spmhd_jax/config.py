"""Static options (Config) and differentiable parameters (Params) of a scene.

``Config`` is frozen and hashable: it is passed to jitted functions as a static
argument, so a scene compiles only the terms it enables (a hydro run never
compiles MHD, a run with constant viscosity never compiles the switch).  Every
field is validated on construction, before any compilation; a bad value raises
``ValueError`` naming the field, its value and the allowed range.

``Params`` holds the numbers a user may differentiate or vmap over (h_fact, γ,
α, β_AV, α_u, …) as JAX arrays.  Defaults follow Phantom (Price et al. 2018).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Optional

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .box import Box
from .kernels import KERNEL_NAMES, get_kernel

EOS_NAMES = ("adiabatic", "isothermal")
VISCOSITY_NAMES = ("none", "constant", "morris_monaghan")
INDUCTION_NAMES = ("B/rho", "B", "euler_potentials", "vector_potential")
DIVB_FORMS = ("source", "conservative")
RESISTIVITY_NAMES = ("none", "price2018", "tricco_price2013", "price_monaghan2005")
TENSILE_SWITCHES = ("none", "beta_ramp")
MHD_FORCES = ("conservative", "morris1996")
GRADIENT_FORMS = ("standard", "geometric")
CLEANING_SPEEDS = ("local", "global")
NEIGHBOUR_BACKENDS = ("native", "jaxmd")
NONIDEAL_TERMS = ("ohmic", "ambipolar", "hall")


def _check_choice(field, value, allowed):
    if value not in allowed:
        raise ValueError(f"Config.{field}={value!r} is not allowed; choose one of {allowed}")


def _check_range(field, value, lo=None, hi=None, lo_open=False, hi_open=False):
    ok = isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    if not ok:
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        rng = f"{'(' if lo_open or lo is None else '['}{lo_s}, {hi_s}{')' if hi_open or hi is None else ']'}"
        raise ValueError(f"Config.{field}={value!r} is outside the allowed range {rng}")


@dataclass(frozen=True)
class Config:
    """Static physics and numerics options.

    box:            the domain (periodic or open per axis); fixes ndim.
    kernel:         'm4' (cubic, default), 'm6' (quintic) or 'wendland_c4'.
    eos:            'adiabatic' (P = (γ-1)ρu, u evolved) or 'isothermal' (P = c_s²ρ).
    viscosity:      'morris_monaghan' (α_a evolved by the Morris & Monaghan 1997
                    switch, default), 'constant' (α_a = Params.alpha) or 'none'.
    conductivity:   artificial conductivity with the pressure-difference signal
                    speed (Price 2008); only with the adiabatic EOS.
    C_cour, C_force: Courant and force time-step factors (Phantom: 0.3, 0.25).
    h_tol:          accuracy of the h solve: h within ~h_tol² of the root, the last
                    Newton step below h_tol^(2/3) (``density``; Phantom: 1e-4).
    h_max_iter:     iterations before the h solve is reported as not converged.
    neighbour_backend, neighbour_skin: see ``neighbours.NeighbourSearch``.
    h_margin:       growth of h within a step allowed for when deciding to reuse
                    the neighbour list (the list is checked again after the solve).
    mhd:            evolve a magnetic field (ideal SPMHD, ``physics.mhd``).
    induction:      evolve 'B/rho' (default) or 'B', or derive B from potentials carried
                    in ``State.potential`` (``physics.potentials``): 'euler_potentials'
                    (B = ∇α_E × ∇β_E, the potentials advected) or 'vector_potential'
                    (B = ∇×A, Price 2010: EXPERIMENTAL, its energy is not conserved and
                    runs away in 3D).  The potential forms need cleaning=False,
                    resistivity='none', divb_form='source' and no non-ideal term.
    euler_background: the constant gradients (G_α, G_β) of the linear parts of the Euler
                    potentials, α_E = α̃ + G_α·x, β_E = β̃ + G_β·x (two 3-vectors; only
                    with induction='euler_potentials').  None (default): G_β = ẑ in 2D
                    (β_E = z + β̃), zero otherwise.
    divb_form:      'source' (default: the Powell source-term form, ∇·B advected) or
                    'conservative' (adds v(∇·B): ∇·B spread through the domain).
    tensile_correction: Børve et al. (2001) correction with β̂ = Params.beta_hat.
    tensile_switch: 'beta_ramp' (default: the correction is ramped off linearly with the
                    plasma β, full below Params.switch_beta_full, none above
                    Params.switch_beta_zero; the family of Børve et al. 2006, Price et
                    al. 2018 and Wissing & Shen 2020, with Price et al.'s thresholds 2
                    and 10 by default) or 'none' (β̂ everywhere).
    mhd_force:      'conservative' (default: the Lagrangian stress, momentum conserving)
                    or 'morris1996' (the anisotropic part by a difference estimate:
                    stable without the correction, not momentum conserving).
    gradient_form:  'standard' (1/ρ_a², 1/ρ_b² in the momentum equation) or 'geometric'
                    (1/(ρ_a ρ_b): the geometric density average of Wissing & Shen 2020).
    resistivity:    artificial resistivity: 'price2018' (v_sig = |v_ab × r̂_ab|, default),
                    'tricco_price2013' (α_B = min(h|∇B|/|B|, α_B,max), v_sig the fast
                    speed), 'price_monaghan2005' (α_B evolved per particle, v_sig the fast
                    speed) or 'none'.
    cleaning:       constrained hyperbolic/parabolic divergence cleaning.
    cleaning_speed: 'global' (default: c_h the maximum fast speed, one for all particles,
                    Tricco & Price 2012) or 'local' (each particle's own fast speed,
                    Tricco, Price & Bate 2016, Phantom's choice, made for individual
                    time steps).  With our global time step the global speed costs
                    no extra steps and cleans better: Orszag-Tang 64², median ε_divB
                    at t = 0.5 6.3e-3 (global), 7.9e-3 (local), 1.6e-2 (no cleaning).
    nonideal:       the non-ideal MHD terms compiled, a subset of ('ohmic', 'ambipolar',
                    'hall') (a single name or any sequence is accepted and stored as a
                    tuple in that order; default () : ideal); ``physics.nonideal``
                    (Wurster, Price & Ayliffe 2014).  Needs mhd=True.
    eta_function:   None (default: η_O, η_A, η_H are Params.eta_ohm, eta_ambi, eta_hall)
                    or a hashable callable ``f(rho, u, B, params) -> (eta_O, eta_A,
                    eta_H)`` giving them per particle ((N,) arrays or scalars; B is
                    (N, 3)); traced with the run, so keep it differentiable (no
                    Python branching on values).  A Config holding a function cannot be
                    written to a snapshot's JSON metadata.
    C_eta:          non-ideal diffusion time step Δt = C_eta h²/(η_O + η_A) (1/(2π);
                    Phantom: 0.12).
    C_hall:         Hall time step Δt = C_hall h²/|η_H| (Phantom: 1/(4π)).
    sts_substeps:   0 (default: Ohmic and ambipolar explicit, inside the KDK step) or the
                    largest number N of super-time-stepping sub-steps per step
                    (Alexiades et al. 1996): the Ohmic/ambipolar terms are then taken out
                    of the force evaluation and integrated by one STS cycle per step
                    (``integrate.step``), and they limit the step only to S(N, ν) times
                    the explicit one.
    sts_nu:         the STS damping parameter ν in (0, 1) (0.01): smaller ν, longer
                    cycles (S → N² as ν → 0) but less damping of the stiffest modes.
    """

    box: Box
    kernel: str = "m4"
    eos: str = "adiabatic"
    viscosity: str = "morris_monaghan"
    conductivity: bool = True
    C_cour: float = 0.3
    C_force: float = 0.25
    h_tol: float = 1e-4
    h_max_iter: int = 30
    neighbour_backend: str = "native"
    neighbour_skin: float = 0.15
    h_margin: float = 0.02
    mhd: bool = False
    induction: str = "B/rho"
    euler_background: Optional[tuple] = None
    divb_form: str = "source"
    tensile_correction: bool = True
    tensile_switch: str = "beta_ramp"
    mhd_force: str = "conservative"
    gradient_form: str = "standard"
    resistivity: str = "price2018"
    cleaning: bool = True
    cleaning_speed: str = "global"
    nonideal: tuple = ()
    eta_function: Optional[Callable] = None
    C_eta: float = 1.0 / (2.0 * math.pi)
    C_hall: float = 1.0 / (4.0 * math.pi)
    sts_substeps: int = 0
    sts_nu: float = 0.01

    def __post_init__(self):
        if not isinstance(self.box, Box):
            raise ValueError(f"Config.box must be a Box, got {type(self.box).__name__}")
        _check_choice("kernel", self.kernel, KERNEL_NAMES)
        _check_choice("eos", self.eos, EOS_NAMES)
        _check_choice("viscosity", self.viscosity, VISCOSITY_NAMES)
        _check_choice("neighbour_backend", self.neighbour_backend, NEIGHBOUR_BACKENDS)
        if not isinstance(self.conductivity, bool):
            raise ValueError(f"Config.conductivity={self.conductivity!r} must be True or False")
        if self.conductivity and self.eos == "isothermal":
            raise ValueError("Config.conductivity=True makes no sense with eos='isothermal' (u is not evolved)")
        _check_range("C_cour", self.C_cour, 0.0, 1.0, lo_open=True)
        _check_range("C_force", self.C_force, 0.0, 1.0, lo_open=True)
        _check_range("h_tol", self.h_tol, 1e-15, 1e-1)
        if not isinstance(self.h_max_iter, int) or not 1 <= self.h_max_iter <= 1000:
            raise ValueError(f"Config.h_max_iter={self.h_max_iter!r} must be an int in [1, 1000]")
        _check_range("neighbour_skin", self.neighbour_skin, 0.0, 2.0, lo_open=True)
        _check_range("h_margin", self.h_margin, 0.0, self.neighbour_skin, hi_open=True)
        for name in ("mhd", "tensile_correction", "cleaning"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"Config.{name}={getattr(self, name)!r} must be True or False")
        _check_choice("induction", self.induction, INDUCTION_NAMES)
        _check_choice("divb_form", self.divb_form, DIVB_FORMS)
        _check_choice("resistivity", self.resistivity, RESISTIVITY_NAMES)
        _check_choice("tensile_switch", self.tensile_switch, TENSILE_SWITCHES)
        _check_choice("mhd_force", self.mhd_force, MHD_FORCES)
        _check_choice("gradient_form", self.gradient_form, GRADIENT_FORMS)
        _check_choice("cleaning_speed", self.cleaning_speed, CLEANING_SPEEDS)
        if self.mhd_force == "morris1996" and self.tensile_correction:
            raise ValueError("Config.mhd_force='morris1996' already removes the tensile instability; "
                             "set tensile_correction=False (the Børve correction is for the conservative force)")
        self._check_nonideal()
        self._check_potentials()

    def _check_potentials(self):
        if self.induction not in ("euler_potentials", "vector_potential"):
            if self.euler_background is not None:
                raise ValueError("Config.euler_background is set but Config.induction is "
                                 f"{self.induction!r} (it is for induction='euler_potentials')")
            return
        if not self.mhd:
            raise ValueError(f"Config.induction={self.induction!r} needs mhd=True")
        why = ("the field is derived from potentials" if self.induction == "vector_potential" else
               "the Euler potentials admit no diffusion that equals a resistive one (Brandenburg 2010)")
        for name, off in (("cleaning", False), ("resistivity", "none"), ("divb_form", "source"), ("nonideal", ())):
            if getattr(self, name) != off:
                raise ValueError(f"Config.{name}={getattr(self, name)!r} is not available with "
                                 f"induction={self.induction!r} ({why}); set {name}={off!r}")
        if self.induction == "vector_potential":
            if self.euler_background is not None:
                raise ValueError("Config.euler_background is for induction='euler_potentials'; "
                                 "the vector potential has no background part (A must be periodic)")
            return
        G = self.euler_background
        if G is None:
            G = ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0) if self.ndim == 2 else (0.0, 0.0, 0.0))
        try:
            G = tuple(tuple(float(c) for c in g) for g in G)
        except (TypeError, ValueError):
            raise ValueError(f"Config.euler_background={self.euler_background!r} must be two 3-vectors") from None
        if len(G) != 2 or any(len(g) != 3 for g in G) or not all(np.isfinite(c) for g in G for c in g):
            raise ValueError(f"Config.euler_background={self.euler_background!r} must be two finite 3-vectors "
                             "(the gradients G_alpha, G_beta)")
        object.__setattr__(self, "euler_background", G)

    @property
    def potential_field(self) -> bool:
        """True when B is derived from ``State.potential`` (``physics.potentials``)."""
        return self.induction in ("euler_potentials", "vector_potential")

    def _check_nonideal(self):
        terms = self.nonideal
        if isinstance(terms, str):
            terms = (terms,)
        try:
            terms = tuple(terms)
        except TypeError:
            raise ValueError(f"Config.nonideal={self.nonideal!r} must be a name or a sequence of names "
                             f"from {NONIDEAL_TERMS}") from None
        for t in terms:
            _check_choice("nonideal", t, NONIDEAL_TERMS)
        if len(set(terms)) != len(terms):
            raise ValueError(f"Config.nonideal={self.nonideal!r} names a term twice")
        object.__setattr__(self, "nonideal", tuple(t for t in NONIDEAL_TERMS if t in terms))
        if self.nonideal and not self.mhd:
            raise ValueError(f"Config.nonideal={self.nonideal!r} needs mhd=True")
        if self.eta_function is not None:
            if not callable(self.eta_function):
                raise ValueError(f"Config.eta_function={self.eta_function!r} must be a callable or None")
            if not self.nonideal:
                raise ValueError("Config.eta_function is set but Config.nonideal names no term")
        _check_range("C_eta", self.C_eta, 0.0, 1.0, lo_open=True)
        _check_range("C_hall", self.C_hall, 0.0, 1.0, lo_open=True)
        if isinstance(self.sts_substeps, bool) or not isinstance(self.sts_substeps, int) \
                or not 0 <= self.sts_substeps <= 1000:
            raise ValueError(f"Config.sts_substeps={self.sts_substeps!r} must be an int in [0, 1000]")
        if self.sts_substeps > 0 and not any(t in self.nonideal for t in ("ohmic", "ambipolar")):
            raise ValueError("Config.sts_substeps > 0 needs 'ohmic' or 'ambipolar' in Config.nonideal "
                             "(super-time-stepping is for the diffusive terms only)")
        _check_range("sts_nu", self.sts_nu, 0.0, 1.0, lo_open=True, hi_open=True)

    @property
    def ndim(self) -> int:
        return self.box.ndim

    @property
    def kernel_fn(self):
        return get_kernel(self.kernel)

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)


class Params(eqx.Module):
    """Differentiable parameters (scalars as JAX arrays; grad/vmap over any of them).

    hfact:     h = hfact (m/ρ)^(1/d) (Phantom: 1.2 for M4, 1.0 for M6, 1.5 for C4)
    gamma:     adiabatic index γ
    cs_iso:    sound speed of the isothermal EOS
    alpha:     artificial viscosity α (the constant value, or α_max of the switch)
    alpha_min: floor of the Morris & Monaghan switch
    beta_av:   quadratic viscosity β_AV (2)
    alpha_u:   artificial conductivity α_u (1)
    av_decay:  decay constant C of the switch, τ = h/(C c_s) (0.1)
    mu0:       vacuum permeability (1: magnetic pressure B²/2)
    beta_hat:  Børve correction strength β̂ (1 full, ½ half: default)
    switch_beta_full, switch_beta_zero: the β ramp of the correction: full strength
               below the first, none above the second (Price et al. 2018: 2, 10)
    alpha_B:   artificial resistivity α_B (1); the maximum of the α_B switches
    alpha_B_min: floor of the Price & Monaghan (2005) α_B switch (0)
    sigma_clean: cleaning damping σ, τ = h/(σ c_h) (Phantom's psidecayfac, 1)
    overclean: c_h = overclean × max fast speed (Phantom's overcleanfac, 1)
    eta_ohm, eta_ambi, eta_hall: non-ideal coefficients η_O ≥ 0, η_A ≥ 0, η_H (any sign),
               diffusivities (length²/time) used by the terms Config.nonideal names
               (0; ``physics.nonideal``)
    """

    hfact: jnp.ndarray
    gamma: jnp.ndarray
    cs_iso: jnp.ndarray
    alpha: jnp.ndarray
    alpha_min: jnp.ndarray
    beta_av: jnp.ndarray
    alpha_u: jnp.ndarray
    av_decay: jnp.ndarray
    mu0: jnp.ndarray
    beta_hat: jnp.ndarray
    switch_beta_full: jnp.ndarray
    switch_beta_zero: jnp.ndarray
    alpha_B: jnp.ndarray
    alpha_B_min: jnp.ndarray
    sigma_clean: jnp.ndarray
    overclean: jnp.ndarray
    eta_ohm: jnp.ndarray
    eta_ambi: jnp.ndarray
    eta_hall: jnp.ndarray


def default_params(config: Config, **overrides) -> Params:
    """Phantom's defaults for ``config``'s kernel, with ``overrides`` applied and checked."""
    values = dict(
        hfact=config.kernel_fn.hfact, gamma=5.0 / 3.0, cs_iso=1.0, alpha=1.0,
        alpha_min=0.1 if config.viscosity == "morris_monaghan" else 0.0,
        beta_av=2.0, alpha_u=1.0, av_decay=0.1,
        mu0=1.0, beta_hat=0.5, switch_beta_full=2.0, switch_beta_zero=10.0, alpha_B=1.0, alpha_B_min=0.0, sigma_clean=1.0, overclean=1.0,
        eta_ohm=0.0, eta_ambi=0.0, eta_hall=0.0,
    )
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(f"Params: unknown parameter(s) {sorted(unknown)}; allowed {sorted(values)}")
    values.update(overrides)
    checks = dict(
        hfact=(0.5, 3.0), gamma=(1.0, 10.0), cs_iso=(0.0, None), alpha=(0.0, 10.0),
        alpha_min=(0.0, 10.0), beta_av=(0.0, 20.0), alpha_u=(0.0, 10.0), av_decay=(0.0, 10.0),
        mu0=(0.0, None), beta_hat=(0.0, 2.0),
        switch_beta_full=(0.0, None), switch_beta_zero=(0.0, None), alpha_B=(0.0, 10.0), alpha_B_min=(0.0, 10.0), sigma_clean=(0.0, 10.0),
        overclean=(1.0, 100.0), eta_ohm=(0.0, None), eta_ambi=(0.0, None),
    )
    for name, (lo, hi) in checks.items():
        v = float(values[name])
        strict = name in ("hfact", "gamma", "cs_iso", "mu0")
        if not np.isfinite(v) or (v <= lo if strict else v < lo) or (hi is not None and v > hi):
            rng = f"{'(' if strict else '['}{lo}, {hi if hi is not None else 'inf'}]"
            raise ValueError(f"Params.{name}={v!r} is outside the allowed range {rng}")
    if values["alpha_min"] > values["alpha"]:
        raise ValueError(f"Params.alpha_min={values['alpha_min']} exceeds Params.alpha={values['alpha']}")
    if not values["switch_beta_zero"] > values["switch_beta_full"]:
        raise ValueError(f"Params.switch_beta_zero={values['switch_beta_zero']} must exceed "
                         f"Params.switch_beta_full={values['switch_beta_full']}")
    if not np.isfinite(float(values["eta_hall"])):
        raise ValueError(f"Params.eta_hall={float(values['eta_hall'])!r} must be finite")
    if values["alpha_B_min"] > values["alpha_B"]:
        raise ValueError(f"Params.alpha_B_min={values['alpha_B_min']} exceeds Params.alpha_B={values['alpha_B']}")
    return Params(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in values.items()})
