"""Static options (Config) and differentiable parameters (Params) of a scene.

``Config`` is frozen and hashable: it is passed to jitted functions as a static
argument, so a scene compiles only the terms it enables (a hydro run never
compiles MHD, a run with constant viscosity never compiles the switch).

``Params`` holds the numbers a user may differentiate or vmap over (h_fact, γ,
α, β_AV, α_u, …) as JAX arrays.  Defaults follow Phantom (Price et al. 2018).

Every field of both is declared once, at the field (``options.option``,
``options.parameter``): kind, default, allowed choices or range, units, a one-line doc
and its reference.  ``CONFIG_OPTIONS`` and ``PARAM_OPTIONS`` collect the declarations;
validation, the command line's ``--set``, ``spmhd list options`` and the tables of
``docs/options.md`` (``python -m spmhd_jax.config > docs/options.md``) come from them.
A bad value raises a one-line ``ValueError`` naming the field, its value and what is
allowed, before any compilation.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import options
from .box import Box
from .kernels import KERNEL_NAMES, get_kernel
from .neighbours import BACKENDS
from .options import option, parameter
from .physics.eos import EOS_NAMES
from .physics.nonideal import DIFFUSIVE, TERMS
from .physics.potentials import POTENTIAL_INDUCTIONS

PHANTOM = "Price et al. 2018 (Phantom), PASA 35, e031"


@dataclass(frozen=True)
class Config:
    """Static physics and numerics options (declared at each field; the table is in
    docs/options.md).

    Rules between fields, checked after each field's own declaration:

    - conductivity needs the adiabatic EOS (with eos='isothermal' u is not evolved);
    - mhd_force='morris1996' needs tensile_correction=False (the Børve correction is for
      the conservative force);
    - nonideal: a single name or any sequence of names from ``physics.nonideal.TERMS``,
      each at most once, stored as a tuple in that order; it needs mhd=True;
      eta_function needs a term named; sts_substeps > 0 needs 'ohmic' or 'ambipolar';
    - the potential forms of induction ('euler_potentials', 'vector_potential',
      ``physics.potentials``) need mhd=True, cleaning=False, resistivity='none',
      divb_form='source' and no non-ideal term;
    - euler_background: the constant gradients (G_α, G_β) of the linear parts of the Euler
      potentials, α_E = α̃ + G_α·x, β_E = β̃ + G_β·x, two finite 3-vectors stored as
      tuples, only with induction='euler_potentials'; None: G_β = ẑ in 2D (β_E = z + β̃),
      zero otherwise.

    eta_function: a hashable callable ``f(rho, u, B, params) -> (eta_O, eta_A, eta_H)``
    giving the non-ideal coefficients per particle ((N,) arrays or scalars; B is (N, 3)),
    traced with the run (keep it differentiable: no Python branching on values).  A
    Config holding a function cannot be written to a snapshot's JSON metadata.

    sts_substeps > 0: the Ohmic/ambipolar terms are taken out of the force evaluation and
    integrated by one super-time-stepping cycle per step (``integrate.step``); they then
    limit the step only to S(N, ν) times the explicit one.
    """

    box: Box = option("instance", allowed=(Box,), doc="the domain (periodic or open per axis); fixes ndim")
    kernel: str = option("choice", "m4", allowed=KERNEL_NAMES,
                         doc="smoothing kernel: M4 cubic, M6 quintic or Wendland C4 (kernels)",
                         reference="Price 2012, JCP 231, 759; Dehnen & Aly 2012, MNRAS 425, 1068")
    eos: str = option("choice", "adiabatic", allowed=EOS_NAMES,
                      doc="P = (γ-1)ρu with u evolved, or P = c_s²ρ with c_s = Params.cs_iso")
    viscosity: str = option("choice", "morris_monaghan", allowed=("none", "constant", "morris_monaghan"),
                            doc="artificial viscosity: none, α_a = Params.alpha, or α_a evolved by the switch",
                            reference="Morris & Monaghan 1997; " + PHANTOM)
    conductivity: bool = option("bool", True, doc="artificial conductivity with the pressure-difference "
                                "signal speed (adiabatic EOS only)", reference="Price 2008")
    C_cour: float = option("float", 0.3, allowed=(0.0, 1.0), closed=(False, True),
                           doc="Courant time-step factor", reference=PHANTOM)
    C_force: float = option("float", 0.25, allowed=(0.0, 1.0), closed=(False, True),
                            doc="force time-step factor", reference=PHANTOM)
    h_tol: float = option("float", 1e-4, allowed=(1e-15, 1e-1),
                          doc="h solve accuracy: h within ~h_tol² of the root, last Newton step "
                              "below h_tol^(2/3) (density)", reference=PHANTOM)
    h_max_iter: int = option("int", 30, allowed=(1, 1000),
                             doc="iterations before the h solve is reported as not converged")
    neighbour_backend: str = option("choice", "native", allowed=BACKENDS,
                                    doc="neighbour search (neighbours.NeighbourSearch)")
    neighbour_skin: float = option("float", 0.15, allowed=(0.0, 2.0), closed=(False, True),
                                   units="of the kernel radius", doc="fractional skin of the neighbour list")
    h_margin: float = option("float", 0.02, allowed=(0.0, "neighbour_skin"), closed=(True, False),
                             units="of h", doc="growth of h within a step allowed for when reusing the "
                             "neighbour list (checked again after the solve)")
    particle_order: str = option("choice", "none", allowed=("none", "morton"),
                                 doc="keep the particles in the order given, or put them in Morton "
                                     "(Z-curve) order of their cells at every neighbour-list rebuild in a "
                                     "step (ordering), so that neighbours are near in memory "
                                     "(docs/performance.md: when it pays)",
                                 reference="Morton 1966; Warren & Salmon 1993")
    adjoint: str = option("choice", "autodiff", allowed=("autodiff", "gather"),
                          doc="reverse-mode derivative of the neighbour passes: JAX's own (forward and "
                              "reverse mode), or a gather pass over the symmetric rows (reverse mode only, "
                              "several times faster; operators.pair_sums, docs/gradients.md)")
    mhd: bool = option("bool", False, doc="evolve a magnetic field (ideal SPMHD, physics.mhd)")
    induction: str = option("choice", "B/rho", allowed=("B/rho", "B") + POTENTIAL_INDUCTIONS,
                            doc="evolve B/ρ or B, or derive B from potentials in State.potential "
                                "(vector_potential is experimental: its energy is not conserved in 3D)",
                            reference="Price 2010 (vector potential); Brandenburg 2010 (Euler potentials)")
    euler_background: Optional[tuple] = option("tuple", None, optional=True,
                                               doc="gradients (G_α, G_β) of the Euler potentials' linear "
                                                   "parts (two 3-vectors; see Config)")
    divb_form: str = option("choice", "source", allowed=("source", "conservative"),
                            doc="induction's ∇·B term: source form (∇·B advected) or conservative "
                                "(adds v(∇·B))")
    tensile_correction: bool = option("bool", True, doc="tensile-instability correction of strength "
                                      "Params.beta_hat", reference="Børve et al. 2001")
    tensile_switch: str = option("choice", "beta_ramp", allowed=("none", "beta_ramp"),
                                 doc="correction ramped off linearly in plasma β between Params."
                                     "switch_beta_full and switch_beta_zero, or β̂ everywhere",
                                 reference="Børve et al. 2006; Price et al. 2018; Wissing & Shen 2020")
    mhd_force: str = option("choice", "conservative", allowed=("conservative", "morris1996"),
                            doc="Lagrangian stress (momentum conserving) or the anisotropic part by a "
                                "difference estimate (stable without the correction, not conserving)",
                            reference="Morris 1996")
    gradient_form: str = option("choice", "standard", allowed=("standard", "geometric"),
                                doc="momentum equation with 1/ρ_a², 1/ρ_b² or with 1/(ρ_a ρ_b) (geometric "
                                    "density average)", reference="Wissing & Shen 2020")
    resistivity: str = option("choice", "price2018",
                              allowed=("none", "price2018", "tricco_price2013", "price_monaghan2005"),
                              doc="artificial resistivity: v_sig = |v_ab × r̂_ab|; α_B = min(h|∇B|/|B|, "
                                  "α_B) with the fast speed; or α_B evolved per particle",
                              reference="Price et al. 2018; Tricco & Price 2013; Price & Monaghan 2005")
    cleaning: bool = option("bool", True, doc="constrained hyperbolic/parabolic divergence cleaning",
                            reference="Tricco & Price 2012")
    cleaning_speed: str = option("choice", "global", allowed=("local", "global"),
                                 doc="c_h: the maximum fast speed for all particles, or each particle's own",
                                 reference="Tricco & Price 2012 (global); Tricco, Price & Bate 2016 (local)")
    nonideal: tuple = option("tuple", (), allowed=TERMS,
                             doc="non-ideal MHD terms compiled (physics.nonideal); needs mhd=True",
                             reference="Wurster, Price & Ayliffe 2014")
    eta_function: Optional[Callable] = option("callable", None, optional=True,
                                              doc="f(rho, u, B, params) -> (η_O, η_A, η_H) per particle; "
                                                  "None: Params.eta_ohm, eta_ambi, eta_hall")
    C_eta: float = option("float", 1.0 / (2.0 * math.pi), allowed=(0.0, 1.0), closed=(False, True),
                          shown="1/(2π)", doc="non-ideal diffusion time step Δt = C_eta h²/(η_O + η_A) "
                          "(Phantom: 0.12)", reference="Wurster, Price & Ayliffe 2014")
    C_hall: float = option("float", 1.0 / (4.0 * math.pi), allowed=(0.0, 1.0), closed=(False, True),
                           shown="1/(4π)", doc="Hall time step Δt = C_hall h²/|η_H|", reference=PHANTOM)
    sts_substeps: int = option("int", 0, allowed=(0, 1000),
                               doc="0: Ohmic/ambipolar explicit; N: at most N super-time-stepping "
                                   "sub-steps per step", reference="Alexiades, Amiez & Gremaud 1996")
    sts_nu: float = option("float", 0.01, allowed=(0.0, 1.0), closed=(False, False),
                           doc="STS damping ν: smaller ν, longer cycles (S → N² as ν → 0), less damping",
                           reference="Alexiades, Amiez & Gremaud 1996")

    boundary_x: Optional[tuple] = option("tuple", None, optional=True,
                                         doc="(x_lo, x_hi): particles with x < x_lo or x > x_hi are fixed-state "
                                             "boundary particles (values held, moved with their velocity; they "
                                             "act on the others but are not integrated); needs an open x axis",
                                         reference="fixed boundary particles, as Phantom and ndspmhd")

    def __post_init__(self):
        self._nonideal_as_tuple()
        for opt in CONFIG_OPTIONS.values():
            options.check(opt, getattr(self, opt.name), self)
        if self.conductivity and self.eos == "isothermal":
            raise ValueError("Config.conductivity=True makes no sense with eos='isothermal' (u is not evolved)")
        if self.mhd_force == "morris1996" and self.tensile_correction:
            raise ValueError("Config.mhd_force='morris1996' already removes the tensile instability; "
                             "set tensile_correction=False (the Børve correction is for the conservative force)")
        self._check_nonideal()
        self._check_potentials()
        self._check_boundary()

    def _check_boundary(self):
        if self.boundary_x is None:
            return
        try:
            lo, hi = (float(v) for v in self.boundary_x)
        except (TypeError, ValueError):
            raise ValueError(f"Config.boundary_x={self.boundary_x!r} must be two numbers (x_lo, x_hi)") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"Config.boundary_x={self.boundary_x!r} must be finite with x_lo < x_hi")
        if self.box.periodic[0]:
            raise ValueError("Config.boundary_x needs an open x axis (Box periodic[0] = False): boundary particles "
                             "hold the states at the tube's ends")
        object.__setattr__(self, "boundary_x", (lo, hi))

    def _nonideal_as_tuple(self):
        terms = self.nonideal
        if isinstance(terms, str):
            terms = (terms,)
        try:
            terms = tuple(terms)
        except TypeError:
            raise ValueError(f"Config.nonideal={self.nonideal!r} must be a name or a sequence of names "
                             f"from {TERMS}") from None
        object.__setattr__(self, "nonideal", terms)

    def _check_nonideal(self):
        terms = self.nonideal
        if len(set(terms)) != len(terms):
            raise ValueError(f"Config.nonideal={self.nonideal!r} names a term twice")
        object.__setattr__(self, "nonideal", tuple(t for t in TERMS if t in terms))
        if self.nonideal and not self.mhd:
            raise ValueError(f"Config.nonideal={self.nonideal!r} needs mhd=True")
        if self.eta_function is not None and not self.nonideal:
            raise ValueError("Config.eta_function is set but Config.nonideal names no term")
        if self.sts_substeps > 0 and not any(t in self.nonideal for t in DIFFUSIVE):
            raise ValueError("Config.sts_substeps > 0 needs 'ohmic' or 'ambipolar' in Config.nonideal "
                             "(super-time-stepping is for the diffusive terms only)")

    def _check_potentials(self):
        if not self.potential_field:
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
        return self.induction in POTENTIAL_INDUCTIONS

    @property
    def ndim(self) -> int:
        return self.box.ndim

    @property
    def kernel_fn(self):
        return get_kernel(self.kernel)

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)


CONFIG_OPTIONS = options.declarations(Config)


class Params(eqx.Module):
    """Differentiable parameters (scalars as JAX arrays; grad/vmap over any of them),
    declared at each field (the table is in docs/options.md).

    Rules between fields: alpha_min ≤ alpha, alpha_B_min ≤ alpha_B,
    switch_beta_zero > switch_beta_full.
    """

    hfact: jnp.ndarray = parameter(
        options.Derived(lambda config: config.kernel_fn.hfact,
                        "the kernel's (" + ", ".join(f"{k}: {get_kernel(k).hfact}" for k in KERNEL_NAMES) + ")"),
        0.5, 3.0, closed=(False, True), doc="h = hfact (m/ρ)^(1/d)", reference=PHANTOM)
    gamma: jnp.ndarray = parameter(5.0 / 3.0, 1.0, 10.0, closed=(False, True), shown="5/3",
                                   doc="adiabatic index γ")
    cs_iso: jnp.ndarray = parameter(1.0, 0.0, None, closed=(False, False), units="length/time",
                                    doc="sound speed of the isothermal EOS")
    alpha: jnp.ndarray = parameter(1.0, 0.0, 10.0, doc="artificial viscosity α: the constant value, or "
                                   "α_max of the switch", reference=PHANTOM)
    alpha_min: jnp.ndarray = parameter(
        options.Derived(lambda config: 0.1 if config.viscosity == "morris_monaghan" else 0.0,
                        "0.1 with viscosity='morris_monaghan', else 0.0"),
        0.0, 10.0, doc="floor of the viscosity switch (≤ alpha)", reference="Morris & Monaghan 1997")
    beta_av: jnp.ndarray = parameter(2.0, 0.0, 20.0, doc="quadratic artificial viscosity β_AV",
                                     reference=PHANTOM)
    alpha_u: jnp.ndarray = parameter(1.0, 0.0, 10.0, doc="artificial conductivity α_u", reference="Price 2008")
    av_decay: jnp.ndarray = parameter(0.1, 0.0, 10.0, doc="decay constant C of the viscosity switch, "
                                      "τ = h/(C c_s)", reference="Morris & Monaghan 1997")
    mu0: jnp.ndarray = parameter(1.0, 0.0, None, closed=(False, False),
                                 doc="vacuum permeability μ0 (1: magnetic pressure B²/2)")
    beta_hat: jnp.ndarray = parameter(0.5, 0.0, 2.0, doc="tensile correction strength β̂ (1 full, ½ half)",
                                      reference="Børve et al. 2001")
    switch_beta_full: jnp.ndarray = parameter(2.0, 0.0, None, doc="plasma β below which the tensile "
                                              "correction is at full strength", reference=PHANTOM)
    switch_beta_zero: jnp.ndarray = parameter(10.0, 0.0, None, doc="plasma β above which the tensile "
                                              "correction is off (> switch_beta_full)", reference=PHANTOM)
    alpha_B: jnp.ndarray = parameter(1.0, 0.0, 10.0, doc="artificial resistivity α_B; the maximum of the α_B "
                                     "switches", reference=PHANTOM)
    alpha_B_min: jnp.ndarray = parameter(0.0, 0.0, 10.0, doc="floor of the α_B switch (≤ alpha_B)",
                                         reference="Price & Monaghan 2005")
    sigma_clean: jnp.ndarray = parameter(1.0, 0.0, 10.0, doc="cleaning damping σ, τ = h/(σ c_h) (Phantom's "
                                         "psidecayfac)", reference="Tricco & Price 2012")
    overclean: jnp.ndarray = parameter(1.0, 1.0, 100.0, doc="c_h = overclean × the maximum fast speed "
                                       "(Phantom's overcleanfac)", reference=PHANTOM)
    eta_ohm: jnp.ndarray = parameter(0.0, 0.0, None, units="length²/time", doc="Ohmic diffusivity η_O",
                                     reference="Wurster, Price & Ayliffe 2014")
    eta_ambi: jnp.ndarray = parameter(0.0, 0.0, None, units="length²/time", doc="ambipolar diffusivity η_A",
                                      reference="Wurster, Price & Ayliffe 2014")
    eta_hall: jnp.ndarray = parameter(0.0, None, None, units="length²/time",
                                      doc="Hall coefficient η_H (either sign)",
                                      reference="Wurster, Price & Ayliffe 2014")


PARAM_OPTIONS = options.declarations(Params)


def check_params(params: Params) -> Params:
    """Raise a one-line ValueError naming the first parameter outside its declared range
    (every element of a batched parameter is checked) or breaking a rule between
    parameters; returns ``params``.  Values traced by JAX (inside jit, grad, vmap) are
    unknown until the program runs and are not checked."""
    values = {}
    for name, opt in PARAM_OPTIONS.items():
        v = getattr(params, name)
        if isinstance(v, jax.core.Tracer):
            continue
        values[name] = np.asarray(v, dtype=np.float64)
        options.check_values(opt, values[name])
    for lo, hi in (("alpha_min", "alpha"), ("alpha_B_min", "alpha_B")):
        if lo in values and hi in values and np.any(values[lo] > values[hi]):
            a, b = _first_pair(values[lo], values[hi], values[lo] > values[hi])
            raise ValueError(f"Params.{lo}={a} exceeds Params.{hi}={b}")
    full, zero = values.get("switch_beta_full"), values.get("switch_beta_zero")
    if full is not None and zero is not None and not np.all(zero > full):
        a, b = _first_pair(zero, full, ~(zero > full))
        raise ValueError(f"Params.switch_beta_zero={a} must exceed Params.switch_beta_full={b}")
    return params


def _first_pair(a, b, where):
    a, b, where = np.broadcast_arrays(a, b, where)
    return float(a[where].flat[0]), float(b[where].flat[0])


def default_params(config: Config, **overrides) -> Params:
    """Phantom's defaults for ``config`` (the kernel's hfact, the switch's alpha_min), with
    ``overrides`` applied and checked (``check_params``)."""
    unknown = set(overrides) - set(PARAM_OPTIONS)
    if unknown:
        raise ValueError(f"Params: unknown parameter(s) {sorted(unknown)}; allowed {sorted(PARAM_OPTIONS)}")
    values = {name: opt.default_for(config) for name, opt in PARAM_OPTIONS.items()} | overrides
    arrays = {}
    for name, v in values.items():
        try:
            arrays[name] = jnp.asarray(v, dtype=jnp.float64)
        except (TypeError, ValueError):
            raise ValueError(f"Params.{name}={v!r} must be a number") from None
    return check_params(Params(**arrays))


def markdown_tables() -> str:
    """docs/options.md: the tables of the Config options and the Params parameters."""
    return ("# Options\n\n"
            "Generated from the declarations in `spmhd_jax/config.py` by `spmhd_jax.config.markdown_tables()`;\n"
            "regenerate with `python -m spmhd_jax.config > docs/options.md`.  Set any of them on the command\n"
            "line with `spmhd run SETUP --set name=value` (`spmhd list options`).\n\n"
            "## Config (static: a change recompiles)\n\n" + options.markdown_table(CONFIG_OPTIONS.values())
            + "\nRules between fields are in the docstring of `Config`.\n\n"
            "## Params (differentiable)\n\n" + options.markdown_table(PARAM_OPTIONS.values())
            + "\nRules between parameters: alpha_min ≤ alpha, alpha_B_min ≤ alpha_B, "
              "switch_beta_zero > switch_beta_full.\n")


if __name__ == "__main__":
    print(markdown_tables(), end="")
