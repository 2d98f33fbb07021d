"""Artificial thermal conductivity (Price 2008; Price et al. 2018 eq. 42).

    du_a/dt += Σ_b m_b α_u v_sig,u (u_a - u_b) F̄_ab / ρ̄_ab,
    F̄_ab = ½[F_ab(h_a)/Ω_a + F_ab(h_b)/Ω_b],  ρ̄_ab = ½(ρ_a + ρ_b),
    v_sig,u = sqrt(|P_a - P_b| / ρ̄_ab)

The pair term is antisymmetric in (a, b), so Σ m_a du_a/dt is unchanged: thermal
energy is moved, never created; with F̄ < 0 it flows from hot to cold.
"""
import jax.numpy as jnp

from ..operators import safe_sqrt
from .term import PairTerm


def conductivity_pair_term(u_a, u_b, P_a, P_b, rho_a, rho_b, omega_a, omega_b, F_a, F_b, alpha_u):
    """Pair term whose m_b-weighted sum over b is du_a/dt."""
    rho_bar = 0.5 * (rho_a + rho_b)
    vsig_u = safe_sqrt(jnp.abs(P_a - P_b) / rho_bar)
    F_bar = 0.5 * (F_a / omega_a + F_b / omega_b)
    return alpha_u * vsig_u * (u_a - u_b) * F_bar / rho_bar


class Conductivity(PairTerm):
    """The conductivity pair term (module docstring), added to du/dt."""

    @staticmethod
    def enabled(config) -> bool:
        return config.eos == "adiabatic" and config.conductivity

    def prepare(self, inputs):
        return dict(u=inputs.u)

    def pair(self, acc, ctx):
        acc["du"] = acc["du"] + ctx.m_b * conductivity_pair_term(
            ctx.a["u"], ctx.b["u"], ctx.P_a, ctx.P_b, ctx.rho_a, ctx.rho_b, ctx.om_a, ctx.om_b, ctx.F_a, ctx.F_b,
            ctx.params.alpha_u)
