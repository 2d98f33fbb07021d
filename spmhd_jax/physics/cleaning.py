"""Constrained hyperbolic/parabolic divergence cleaning.

(Tricco & Price 2012; Tricco, Price & Bate 2016), with
ψ̃ = ψ/c_h evolved and c_h,a = Params.overclean × v_fast,a (Config.cleaning_speed =
'local', Tricco, Price & Bate 2016) or × max_b v_fast,b ('global', Tricco & Price 2012):

    dB_a/dt   += -(∇ψ)_a,   (∇ψ)_a = ρ_a Σ_b m_b [ψ_a F(h_a)/(Ω_a ρ_a²) + ψ_b F(h_b)/(Ω_b ρ_b²)] r̂,
                ψ_a = c_h,a ψ̃_a
    dψ̃_a/dt   = -c_h,a (∇·B)_a - ψ̃_a/τ_a - ½ ψ̃_a (∇·v)_a,   τ_a = h_a/(σ c_h,a), σ = Params.sigma_clean

The symmetric ∇ψ and the difference ∇·B are conjugate, so (for either speed: the c_h,a
of the two terms cancel in the product) the hyperbolic part moves energy between
Σ m B²/(2μ0ρ) and E_ψ = Σ m ψ̃²/(2μ0ρ) exactly; the damping only removes it.  Evolving
ψ̃ rather than ψ is what keeps this exact when c_h varies in space and time (TPB16).
"""
import jax.numpy as jnp

from ..operators import symmetric_gradient_pair
from .term import PairTerm


def cleaning_rate(psi, divB, divv, h, c_h, params):
    """d(ψ/c_h)/dt = -c_h ∇·B - (ψ/c_h)/τ - ½ (ψ/c_h) ∇·v, τ = h/(σ c_h) (Tricco, Price & Bate 2016)."""
    return -c_h * divB - psi * (params.sigma_clean * c_h / h) - 0.5 * psi * divv


class HyperbolicCleaning(PairTerm):
    """-(∇ψ)_a in dB/dt by the symmetric gradient, dψ̃/dt from the difference ∇·B of
    ``mhd.FieldDivergence`` and the ∇·v of ``hydro.VelocityDivergence``, and c_h as a
    lower bound of the Courant signal speed (module docstring)."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.cleaning

    def prepare(self, inputs):
        return dict(psi=inputs.fluid.c_h * inputs.psi)   # ψ = c_h ψ̃

    def init(self, inputs):
        return dict(gradpsi=inputs.zeros(inputs.ndim))

    def pair(self, acc, ctx):
        acc["gradpsi"] = acc["gradpsi"] + symmetric_gradient_pair(ctx.a["psi"] * ctx.ca, ctx.b["psi"] * ctx.cb,
                                                                  ctx.nb.rhat, ctx.m_b)

    def finish(self, acc, inputs, out):
        f, d = inputs.fluid, inputs.ndim
        out.dB.append(-jnp.pad((acc["gradpsi"] * f.rho).T, ((0, 0), (0, 3 - d))))
        out.dpsidt = cleaning_rate(inputs.psi, out.divB, out.divv, f.h, f.c_h, inputs.params)
        out.vsig = jnp.maximum(out.vsig, f.c_h)
