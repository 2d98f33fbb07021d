"""Artificial resistivity: the pair term and its three switches (Config.resistivity).

Price & Monaghan (2005), with a symmetric pair speed v_B,ab:

    dB_a/dt  += ρ_a Σ_b m_b (v_B,ab/2) B_ab F̄_ab/ρ̄_ab²
    du_a/dt  += -Σ_b m_b (v_B,ab/(4μ0)) |B_ab|² F̄_ab/ρ̄_ab²   (≥ 0; the exact loss of
                Σ m B²/(2μ0ρ), by the pair symmetry)

    'price2018':          v_B,ab = α_B |v_ab × r̂_ab|             (Price et al. 2018)
    'tricco_price2013':   v_B,ab = ½(α_B,a v_f,a + α_B,b v_f,b),
                          α_B,a = min(h_a |∇B|_a/|B_a|, α_B,max)   (Tricco & Price 2013;
                          |∇B| the Frobenius norm of the difference-estimate gradient)
    'price_monaghan2005': the same v_B,ab with α_B,a evolved (Price & Monaghan 2005):
        dα_B,a/dt = (α_B,max - α_B,a) S_a - (α_B,a - α_B,min)/τ_a,
        S_a = max(|∇×B|_a, |∇·B|_a)/√(μ0 ρ_a),  τ_a = h_a/(C v_f,a)
      (the review's eq. 27 was lost; the (α_B,max - α_B) limiter is the one of our
      viscosity switch, Rosswog et al. 2000, which keeps α_B in [α_B,min, α_B,max]).
    α_B,max = Params.alpha_B, α_B,min = Params.alpha_B_min, C = Params.av_decay.
"""
import jax.numpy as jnp

from ..operators import cross, difference_curl_pair, difference_vector_gradient, pad3, safe_sqrt
from .term import PairTerm


def shear_signal_speed(v_ab, rhat):
    """|v_ab × r̂_ab| (Price et al. 2018)."""
    vxr = cross(v_ab, pad3(rhat))
    return safe_sqrt(vxr[0] ** 2 + vxr[1] ** 2 + vxr[2] ** 2)


def resistive_coefficient(v_B, F_a, F_b, om_a, om_b, rho_a, rho_b):
    """(v_B,ab/2) F̄_ab/ρ̄_ab² for the pair speed v_B,ab (α_B included)."""
    F_bar = 0.5 * (F_a / om_a + F_b / om_b)
    rho_bar = 0.5 * (rho_a + rho_b)
    return 0.5 * v_B * F_bar / (rho_bar * rho_bar)


def resistive_heating(m_b, coefficient, B_ab, mu0):
    """du_a/dt pair term -m_b (α_B v_sig,B/(4μ0)) |B_ab|² F̄/ρ̄² ≥ 0."""
    return -m_b * coefficient * (B_ab[0] ** 2 + B_ab[1] ** 2 + B_ab[2] ** 2) / (2.0 * mu0)


def tricco_price_alpha_B(h, grad_B_norm, B, alpha_B_max):
    """α_B = min(h|∇B|/|B|, α_B,max) (Tricco & Price 2013); α_B,max where B = 0."""
    B_norm = safe_sqrt(jnp.sum(B * B, axis=1))
    ratio = h * grad_B_norm / jnp.where(B_norm > 0, B_norm, 1.0)
    return jnp.where(B_norm > 0, jnp.minimum(ratio, alpha_B_max), alpha_B_max)


def price_monaghan_alpha_B_rate(alpha_B, curlB_norm, divB, rho, h, vfast, params):
    """dα_B/dt of the Price & Monaghan (2005) switch (module docstring)."""
    source = jnp.maximum(curlB_norm, jnp.abs(divB)) / jnp.sqrt(params.mu0 * rho)
    tau = h / (params.av_decay * vfast)
    return (params.alpha_B - alpha_B) * source - (alpha_B - params.alpha_B_min) / tau


def field_gradient_norm(m, x, nl_idx, fluid, config, length=None):
    """|∇B|_a, the Frobenius norm of the difference estimate of ∂_j B^i
    (``operators.difference_vector_gradient``; the Tricco & Price 2013 α_B must be known
    before the resistivity pair terms, so it is a pass of its own)."""
    G = difference_vector_gradient(fluid.B.T, m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, config, length)
    return safe_sqrt(jnp.sum(G * G, axis=0))


class ArtificialResistivity(PairTerm):
    """The resistive dB/dt and its heating (module docstring) with the pair speed of
    Config.resistivity; for 'price_monaghan2005' also dα_B/dt, from the difference
    |∇×B| summed in the same loop and the ∇·B of ``mhd.FieldDivergence``."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.resistivity != "none"

    def prepare(self, inputs):
        config, params, f = inputs.config, inputs.params, inputs.fluid
        self.kind = config.resistivity
        self.adiabatic = config.eos == "adiabatic"
        self.per_particle = self.kind in ("tricco_price2013", "price_monaghan2005")
        if self.kind == "tricco_price2013":
            grad_B = field_gradient_norm(inputs.m, inputs.x, inputs.nl_idx, f, config, inputs.length)
            self.alpha_B = tricco_price_alpha_B(f.h, grad_B, f.B, params.alpha_B)
        else:
            self.alpha_B = inputs.alpha_B
        if not self.per_particle:
            return {}
        return dict(aBvf=self.alpha_B * f.vfast)   # α_B,a v_f,a of the pair speed ½(α_B,a v_f,a + α_B,b v_f,b)

    def init(self, inputs):
        acc = dict(dB_res=inputs.zeros(3))
        if self.kind == "price_monaghan2005":
            acc["curlB"] = inputs.zeros(3)
        return acc

    def pair(self, acc, ctx):
        if self.kind == "price_monaghan2005":
            acc["curlB"] = acc["curlB"] + difference_curl_pair(ctx.B_ab, ctx.nb.rhat, ctx.m_b * ctx.F_a)
        if self.per_particle:
            v_B = 0.5 * (ctx.a["aBvf"] + ctx.b["aBvf"])
        else:
            v_B = ctx.params.alpha_B * shear_signal_speed(ctx.v_ab, ctx.nb.rhat)
        res = resistive_coefficient(v_B, ctx.F_a, ctx.F_b, ctx.om_a, ctx.om_b, ctx.rho_a, ctx.rho_b)
        acc["dB_res"] = acc["dB_res"] + (ctx.m_b * res) * ctx.B_ab
        if self.adiabatic:   # the isothermal EOS evolves no u
            acc["du"] = acc["du"] + resistive_heating(ctx.m_b, res, ctx.B_ab, ctx.params.mu0)

    def finish(self, acc, inputs, out):
        f = inputs.fluid
        out.alphaB = self.alpha_B if self.per_particle else jnp.full_like(f.rho, inputs.params.alpha_B)
        out.dB.append(acc["dB_res"].T * f.rho[:, None])
        if self.kind == "price_monaghan2005":
            curl_norm = safe_sqrt(jnp.sum(acc["curlB"] ** 2, axis=0)) / (f.omega * f.rho)
            out.dalphaBdt = price_monaghan_alpha_B_rate(self.alpha_B, curl_norm, out.divB, f.rho, f.h, f.vfast,
                                                        inputs.params)
