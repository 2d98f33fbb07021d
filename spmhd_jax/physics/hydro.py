"""Grad-h SPH momentum and energy equations (Springel & Hernquist 2002; Price 2012 eqs 35, 37).

    dv_a/dt = -Σ_b m_b [ P̃_a/(Ω_a ρ_a²) F_ab(h_a) + P̃_b/(Ω_b ρ_b²) F_ab(h_b) ] r̂_ab
    du_a/dt =  Σ_b m_b  P̃_a/(Ω_a ρ_a²) (v_ab·r̂_ab) F_ab(h_a)

with F = ∂W/∂r.  ``P̃`` is the pressure plus the pairwise artificial-viscosity
pressure ``q`` (``physics.viscosity``) (and, in the momentum equation only, the
magnetic pressure B²/2μ0, ``physics.mhd``): viscosity enters exactly like a pressure,
which makes the pair force antisymmetric (momentum conserved to round-off) and
the heating the exact counterpart of the work done (energy conserved).
"""
import jax.numpy as jnp

from ..operators import pad3
from .term import PairTerm
from .viscosity import viscous_pressure


def velocity_divergence(sum_mb_vdotr_F, rho, omega):
    """Difference estimate (∇·v)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (v_ab·r̂_ab) F_ab(h_a),
    from the pair sum accumulated in the rates pass."""
    return -sum_mb_vdotr_F / (omega * rho)


class IsotropicStress(PairTerm):
    """The isotropic stress P̃ = P + q (+ B²/2μ0 with MHD) in the momentum equation and
    the pressure work P + q in the energy equation (module docstring): the pressure,
    the artificial viscosity (``physics.viscosity``) and the magnetic pressure
    (``physics.mhd``) act as one pressure per side, so they are one term."""

    @staticmethod
    def enabled(config) -> bool:
        return True

    def prepare(self, inputs):
        self.viscous = inputs.config.viscosity != "none"
        self.adiabatic = inputs.config.eos == "adiabatic"
        a = dict(alpha=inputs.alpha)
        if inputs.config.mhd:
            a["Pm"] = jnp.sum(inputs.fluid.B * inputs.fluid.B, axis=1) / (2 * inputs.params.mu0)
        self.mhd = inputs.config.mhd
        return a

    def init(self, inputs):
        acc = dict(dv=inputs.zeros(3))
        if self.adiabatic:
            acc["du"] = inputs.zeros()
        return acc

    def pair(self, acc, ctx):
        gas_a, gas_b = ctx.P_a, ctx.P_b
        if self.viscous:
            beta_av = ctx.params.beta_av
            gas_a = gas_a + viscous_pressure(ctx.rho_a, ctx.a["alpha"], ctx.vf_a, ctx.vdotr, beta_av)
            gas_b = gas_b + viscous_pressure(ctx.rho_b, ctx.b["alpha"], ctx.vf_b, ctx.vdotr, beta_av)
        iso_a, iso_b = gas_a, gas_b
        if self.mhd:
            iso_a, iso_b = gas_a + ctx.a["Pm"], gas_b + ctx.b["Pm"]
        acc["dv"] = acc["dv"] + ctx.m_b * pad3(-(iso_a * ctx.ca_f + iso_b * ctx.cb_f) * ctx.nb.rhat)
        if self.adiabatic:
            acc["du"] = acc["du"] + ctx.m_b * (gas_a * ctx.ca_f * ctx.vdotr)

    def finish(self, acc, inputs, out):
        out.dvdt = acc["dv"].T
        if self.adiabatic:
            out.dudt = acc["du"]


class VelocityDivergence(PairTerm):
    """(∇·v)_a by the difference estimate (``operators``), for the viscosity switch, the
    cleaning's ψ decay and the h prediction."""

    @staticmethod
    def enabled(config) -> bool:
        return True

    def init(self, inputs):
        return dict(divv=inputs.zeros())

    def pair(self, acc, ctx):
        acc["divv"] = acc["divv"] + ctx.m_b * ctx.vdotr * ctx.F_a

    def finish(self, acc, inputs, out):
        out.divv = velocity_divergence(acc["divv"], inputs.fluid.rho, inputs.fluid.omega)


class CourantSignalSpeed(PairTerm):
    """The signal speed of the Courant condition (Price et al. 2018 eq. 73 with α^AV = 1):

        v_sig,a = max_b [v_fast,a + β_AV max(-v_ab·r̂_ab, 0)] = v_fast,a + β_AV max_b max(-v_ab·r̂_ab, 0)

    over the neighbours inside the kernel supports, r < R max(h_a, h_b) (not the list's
    skin pairs, which would make Δt depend on the skin); v_fast,a without an approaching
    neighbour.  The two forms are equal to the bit (rounding is monotonic, β_AV ≥ 0); the
    loop keeps the running maximum of the approach speed."""

    @staticmethod
    def enabled(config) -> bool:
        return True

    def prepare(self, inputs):
        self.support = inputs.config.kernel_fn.radius
        return {}

    def maxima(self, inputs):
        return dict(approach=inputs.zeros())

    def peak(self, ctx):
        inside = ctx.nb.r < self.support * jnp.maximum(ctx.h_a, ctx.h_b)
        return dict(approach=jnp.where(inside, jnp.maximum(-ctx.vdotr, 0.0), 0.0))

    def finish(self, acc, inputs, out):
        out.vsig = inputs.fluid.vfast + inputs.params.beta_av * acc["approach"]
