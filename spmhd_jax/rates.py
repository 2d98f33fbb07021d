"""Assembles d/dt of every evolved quantity from the pair terms the Config enables.

``TERMS`` lists the physics terms (``spmhd_jax.physics``, each a ``physics.term.PairTerm``)
in the order they are evaluated.  ``compute_rates`` instantiates the enabled ones, lets
each prepare its per-particle values (and run any extra pass it needs), and runs ONE
fused loop over the neighbour slots (``operators.pair_sums``) whose body builds the
shared ``PairContext`` once (kernel gradients at h_a and h_b, the b-side values, v_ab,
B·r̂, ...) and calls every term's ``pair`` and ``peak``; then each term's ``finish``
turns its sums into rates.  Which terms take part is decided while tracing, so a scene
compiles only the terms it enables and XLA sees one loop body.  Adding a term: one
class in its physics module and its place in ``TERMS`` (``docs/architecture.md``).
"""
from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .config import Config, Params
from .density import Density
from .operators import pair_sums
from .physics import cleaning, conductivity, hydro, mhd, nonideal, potentials, resistivity, viscosity
from .physics.eos import pressure_and_sound_speed
from .physics.term import PairContext, RateInputs, RatesInProgress, SHARED_KEYS, pair_context, shared_fields
from .state import Evolved


class Fluid(eqx.Module):
    """Derived per-particle quantities at the current state (None where the Config has none)."""

    h: jnp.ndarray
    rho: jnp.ndarray
    omega: jnp.ndarray
    P: jnp.ndarray
    cs: jnp.ndarray
    vfast: jnp.ndarray   # fast magnetosonic speed sqrt(c_s² + v_A²) (= c_s without MHD)
    B: jnp.ndarray | None     # physical field (N, 3) (None without MHD)
    c_h: jnp.ndarray | None   # (N,) cleaning speed: Params.overclean × the fast speed (local or its maximum)


class Rates(eqx.Module):
    """The rates of one force evaluation; a rate of a variable the Config does not evolve,
    or an estimate no enabled term makes, is None."""

    dvdt: jnp.ndarray                # (N, 3)
    dudt: jnp.ndarray | None         # (N,)  (None with the isothermal EOS)
    dalphadt: jnp.ndarray | None     # (N,)  (the viscosity switch only)
    dalphaBdt: jnp.ndarray | None    # (N,)  (the Price & Monaghan 2005 resistivity switch only)
    dwdt: jnp.ndarray | None         # (N, 3) of the field variable, B/ρ, B or the potentials (MHD only)
    dpsidt: jnp.ndarray | None       # (N,)  of ψ/c_h (cleaning only)
    divv: jnp.ndarray                # (N,)  difference estimate of ∇·v
    divB: jnp.ndarray | None         # (N,)  difference estimate of ∇·B (MHD only)
    divB_sym: jnp.ndarray | None     # (N,)  symmetric estimate of ∇·B, conjugate to the force (MHD only)
    vsig: jnp.ndarray                # (N,)  signal speed for the Courant condition
    alphaB: jnp.ndarray | None       # (N,)  artificial-resistivity α_B in use (resistivity only)

    @property
    def evolved(self) -> Evolved:
        """The rates of the ``state.Evolved`` variables, of the same structure."""
        return Evolved(v=self.dvdt, u=self.dudt, alpha=self.dalphadt, alpha_B=self.dalphaBdt, w=self.dwdt,
                       psi=self.dpsidt)


def fluid_state(u, w, dens: Density, config: Config, params: Params, B=None) -> Fluid:
    """EOS and field at the solved density; ``w`` is the evolved field variable (B/ρ or B),
    or, when the field comes from potentials, ``B`` is the field (``potential_field``)."""
    P, cs = pressure_and_sound_speed(config.eos, dens.rho, u, params)
    vfast, c_h = cs, None
    if config.mhd:
        if B is None:
            B = mhd.to_physical(w, dens.rho, config.induction)
        vfast = jnp.sqrt(cs * cs + mhd.alfven_speed_squared(B, dens.rho, params.mu0))
        if config.cleaning:
            c_h = params.overclean * (vfast if config.cleaning_speed == "local"
                                      else jnp.full_like(vfast, jnp.max(vfast)))
    return Fluid(h=dens.h, rho=dens.rho, omega=dens.omega, P=P, cs=cs, vfast=vfast, B=B, c_h=c_h)


# the pair terms in evaluation order: ``pair`` is called in this order at every slot and
# ``finish`` in this order after the loop (a term reads what earlier finishes wrote:
# the viscosity switch ∇·v, cleaning and the α_B switch ∇·B; the induction terms come
# last and convert the dB/dt the dissipative and cleaning terms collected)
TERMS = (
    hydro.IsotropicStress,
    conductivity.Conductivity,
    hydro.VelocityDivergence,
    hydro.CourantSignalSpeed,
    viscosity.MorrisMonaghanSwitch,
    mhd.MagneticForce,
    mhd.FieldDivergence,
    resistivity.ArtificialResistivity,
    nonideal.NonIdealMHD,
    cleaning.HyperbolicCleaning,
    mhd.InductionBOverRho,
    mhd.InductionB,
    potentials.EulerPotentialInduction,
    potentials.VectorPotentialInduction,
)


def enabled_terms(config: Config) -> tuple:
    """The term classes of ``TERMS`` that ``config`` compiles, in evaluation order."""
    return tuple(T for T in TERMS if T.enabled(config))


def compute_rates(v, u, alpha, alpha_B, psi, m, x, nl_idx, fluid: Fluid, config: Config,
                  params: Params, potential=None, length=None) -> Rates:
    """All rates at one state; ``v``, ``u``, ``alpha``, ``alpha_B``, ``psi`` (= ψ/c_h) are
    the (predicted) values, the field is ``fluid.B``; ``potential`` is the (predicted)
    ``State.potential`` when the field comes from potentials (then ``dwdt`` is its rate).
    ``length``: (N,) or None, the prefix of each row of ``nl_idx`` the passes visit
    (``NeighbourSearch.support_prefix``; every term vanishes outside the kernel
    supports, so the prefixes that hold the supports give the sums over the whole rows
    bit for bit).  Rates no enabled term sets are None."""
    inputs = RateInputs(v=v, u=u, alpha=alpha, alpha_B=alpha_B, psi=psi, potential=potential, m=m, x=x,
                        nl_idx=nl_idx, length=length, fluid=fluid, config=config, params=params)
    terms = [T() for T in enabled_terms(config)]
    fields = shared_fields(inputs)
    sums, maxima = {}, {}
    for term in terms:
        for key, value in term.prepare(inputs).items():
            if key in fields or key in SHARED_KEYS:
                raise ValueError(f"{type(term).__name__} prepares {key!r}, which another term or the context holds")
            fields[key] = value
        sums.update(term.init(inputs))
        maxima.update(term.maxima(inputs))

    def pair(ctx, params):
        ctx = ctx._replace(params=params)
        acc, peaks = {key: 0.0 for key in sums}, {}
        for term in terms:
            term.pair(acc, ctx)
            peaks.update(term.peak(ctx))
        return acc, peaks

    context = (lambda a, b, nb: pair_context(nb, a, b, config), PairContext.swapped)
    acc = pair_sums(pair, fields, params, x, nl_idx, config.box, sums, maxima, length=length, adjoint=config.adjoint,
                    context=context)
    out = RatesInProgress()
    for term in terms:
        term.finish(acc, inputs, out)
    return Rates(**{name: getattr(out, name) for name in RatesInProgress.FIELDS})
