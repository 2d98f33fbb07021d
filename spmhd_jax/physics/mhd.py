"""Ideal SPMHD pair terms (Price & Monaghan 2004b, 2005; Price 2012; Tricco & Price 2012;
Price et al. 2018).  Units: magnetic pressure B²/(2μ0).  Vectors are component-major
(3, N) inside the pair loop; ``r̂`` has ``d`` components, so B·r̂ uses B's first d.

Momentum (the Lagrangian, conservative form), with S^ij = -(P + B²/2μ0) δ^ij + B^i B^j/μ0:

    dv^i_a/dt = Σ_b m_b [ S^ij_a F_ab(h_a)/(Ω_a ρ_a²) + S^ij_b F_ab(h_b)/(Ω_b ρ_b²) ] r̂^j_ab

The isotropic part is the hydro pressure term with P → P + B²/2μ0 (``physics.hydro``);
this module adds the tension B^i (B·r̂) F/(μ0 Ω ρ²).  Børve et al. (2001) correction,
β̂ = Params.beta_hat (1 full, ½ half):

    dv^i_a/dt += -β̂ (B^i_a/μ0) Σ_b m_b [ (B_a·r̂) F_ab(h_a)/(Ω_a ρ_a²) + (B_b·r̂) F_ab(h_b)/(Ω_b ρ_b²) ]

Induction (source-term form; ∇·B is advected, review §3.1):

    d(B/ρ)_a/dt = -(1/(Ω_a ρ_a²)) Σ_b m_b v_ab (B_a·r̂_ab) F_ab(h_a)
    dB_a/dt     = -(1/(Ω_a ρ_a))  Σ_b m_b [v_ab (B_a·r̂_ab) - B_a (v_ab·r̂_ab)] F_ab(h_a)

The volume-conservative form adds v_a (∇·B)_a (÷ ρ_a for B/ρ), ∇·B by the difference
estimate (∇·B)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (B_ab·r̂_ab) F_ab(h_a).

Plasma-β switch of the correction, β_a = 2μ0 P_a/|B_a|²: β̂_a = β̂ f(β_a) with the linear
ramp f = clip((β_0 - β)/(β_0 - β_1), 0, 1): full below β_1, none above β_0 (the family
of Børve et al. 2006, Price et al. 2018 and Wissing & Shen 2020, review §4.2; Price et
al.'s β_1 = 2, β_0 = 10, f = (10 - β)/8, are the defaults: Params.switch_beta_full/zero).

Morris (1996) force: the isotropic part as above, the anisotropic part by a
difference estimate (zero for a uniform field; stable; not momentum conserving):

    dv^i_a/dt ⊃ (1/μ0) Σ_b m_b [B^i_b (B_b·r̂) - B^i_a (B_a·r̂)] F̄_ab/(ρ_a ρ_b),
    F̄_ab = ½[F(h_a)/Ω_a + F(h_b)/Ω_b]

Geometric density average (Wissing & Shen 2020): in the momentum equation (and its
matching du/dt term) 1/ρ_a² and 1/ρ_b² become 1/(ρ_a ρ_b).

Artificial resistivity: ``physics.resistivity``; divergence cleaning: ``physics.cleaning``.
"""
import jax.numpy as jnp

from ..operators import dot
from .term import PairTerm


def to_evolved(B, rho, induction):
    """The evolved field variable: B/ρ or B (vectors (N, 3))."""
    return B / rho[:, None] if induction == "B/rho" else B


def to_physical(w, rho, induction):
    return w * rho[:, None] if induction == "B/rho" else w


def alfven_speed_squared(B, rho, mu0):
    """v_A² = |B|²/(μ0 ρ); B is (N, 3)."""
    return jnp.sum(B * B, axis=1) / (mu0 * rho)


def tensile_switch(P, B, mu0, beta_full, beta_zero):
    """f(β) = clip((β_0 - β)/(β_0 - β_1), 0, 1), β = 2μ0 P/|B|² (a zero field gives 0)."""
    B2 = jnp.sum(B * B, axis=1)
    beta = 2.0 * mu0 * P / jnp.where(B2 > 0, B2, 1.0)
    return jnp.where(B2 > 0, jnp.clip((beta_zero - beta) / (beta_zero - beta_full), 0.0, 1.0), 0.0)


class MagneticForce(PairTerm):
    """The anisotropic magnetic force (the isotropic B²/2μ0 is in ``hydro.IsotropicStress``):
    the tension of the conservative stress, B^i_a (B_a·r̂) F(h_a)/(μ0 Ω_a ρ_a²) + (a ↔ b)
    (default), or the Morris (1996) difference form (Config.mhd_force = 'morris1996'),
    and the Børve et al. (2001) correction -β̂ B_a (∇·B)_sym/μ0 with its β ramp
    (module docstring).  It also gives the symmetric ∇·B conjugate to the force,
    (∇·B)_a = ρ_a Σ_b m_b [(B_a·r̂) F(h_a)/(Ω_a ρ_a²) + (B_b·r̂) F(h_b)/(Ω_b ρ_b²)]."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd

    def prepare(self, inputs):
        self.morris = inputs.config.mhd_force == "morris1996"
        return {}

    def init(self, inputs):
        return dict(divB_sym=inputs.zeros())

    def pair(self, acc, ctx):
        mu0 = ctx.params.mu0
        if self.morris:
            F_bar = 0.5 * (ctx.F_a / ctx.om_a + ctx.F_b / ctx.om_b)
            tension = (ctx.B_b * ctx.Bdr_b - ctx.B_a * ctx.Bdr_a) * (F_bar / (mu0 * ctx.rho_a * ctx.rho_b))
        else:
            tension = (ctx.B_a * (ctx.Bdr_a * ctx.ca_f) + ctx.B_b * (ctx.Bdr_b * ctx.cb_f)) / mu0
        acc["dv"] = acc["dv"] + ctx.m_b * tension
        acc["divB_sym"] = acc["divB_sym"] + ctx.m_b * (ctx.Bdr_a * ctx.ca_f + ctx.Bdr_b * ctx.cb_f)

    def finish(self, acc, inputs, out):
        f, config, params = inputs.fluid, inputs.config, inputs.params
        out.divB_sym = f.rho * acc["divB_sym"]
        if config.tensile_correction:
            beta_hat = params.beta_hat
            if config.tensile_switch == "beta_ramp":
                beta_hat = beta_hat * tensile_switch(f.P, f.B, params.mu0, params.switch_beta_full,
                                                     params.switch_beta_zero)
            out.dvdt = out.dvdt - (beta_hat * acc["divB_sym"] / params.mu0)[:, None] * f.B


class FieldDivergence(PairTerm):
    """(∇·B)_a by the difference estimate, -(1/(Ω_a ρ_a)) Σ_b m_b (B_ab·r̂_ab) F(h_a)
    (``operators``): the one cleaning and the conservative induction form use."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd

    def init(self, inputs):
        return dict(divB=inputs.zeros())

    def pair(self, acc, ctx):
        acc["divB"] = acc["divB"] + ctx.m_b * dot(ctx.B_ab[:ctx.nb.rhat.shape[0]], ctx.nb.rhat) * ctx.F_a

    def finish(self, acc, inputs, out):
        out.divB = -acc["divB"] / (inputs.fluid.omega * inputs.fluid.rho)


class _FieldInduction(PairTerm):
    """Shared finish of the B/ρ and B forms: the rate of the evolved variable from its
    pair sum, the volume-conservative v(∇·B) when Config.divb_form = 'conservative', and
    the dB/dt of the dissipative and cleaning terms (``RatesInProgress.dB``) converted
    to the evolved variable."""

    def init(self, inputs):
        return dict(dw=inputs.zeros(3))

    def finish(self, acc, inputs, out):
        dw, to_w = self.evolved_rate(acc["dw"], inputs)
        if inputs.config.divb_form == "conservative":
            dw = dw + inputs.v * (out.divB * to_w)[:, None]
        for dB in out.dB:
            dw = dw + dB * to_w[:, None]
        out.dwdt = dw


class InductionBOverRho(_FieldInduction):
    """d(B/ρ)_a/dt = -(1/(Ω_a ρ_a²)) Σ_b m_b v_ab (B_a·r̂_ab) F(h_a) (module docstring)."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.induction == "B/rho"

    def pair(self, acc, ctx):
        acc["dw"] = acc["dw"] + (ctx.m_b * ctx.Bdr_a * ctx.F_a) * ctx.v_ab

    @staticmethod
    def evolved_rate(sums, inputs):
        rho, om = inputs.fluid.rho, inputs.fluid.omega
        return -sums.T / (om * rho * rho)[:, None], 1.0 / rho


class InductionB(_FieldInduction):
    """dB_a/dt = -(1/(Ω_a ρ_a)) Σ_b m_b [v_ab (B_a·r̂_ab) - B_a (v_ab·r̂_ab)] F(h_a)."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.induction == "B"

    def pair(self, acc, ctx):
        acc["dw"] = acc["dw"] + (ctx.m_b * ctx.F_a) * (ctx.v_ab * ctx.Bdr_a - ctx.B_a * ctx.vdotr)

    @staticmethod
    def evolved_rate(sums, inputs):
        rho, om = inputs.fluid.rho, inputs.fluid.omega
        return -sums.T / (om * rho)[:, None], jnp.ones_like(rho)


def divergence_error(B, h, divB):
    """ε_divB = h |∇·B| / |B| per particle (0 where B = 0); ``B`` (N, 3)."""
    Bmag = jnp.sqrt(jnp.sum(B * B, axis=1))
    return jnp.where(Bmag > 0, h * jnp.abs(divB) / jnp.where(Bmag > 0, Bmag, 1.0), 0.0)


def field_weighted_divergence_error(B, h, divB, vol):
    """The mean of ε_divB weighted by the magnetic energy of each particle,

        ⟨ε⟩_B = Σ_a V_a |B_a|² ε_a / Σ_a V_a |B_a|² = Σ_a V_a h_a |∇·B|_a |B_a| / Σ_a V_a |B_a|²,

    (V_a = m_a/ρ_a): Phantom's mean ε where |B| is uniform, but a region of round-off
    field, whose ε is O(100) (h|∇·B| set by the field next to it), carries its own tiny
    weight; 0 without a field."""
    B2 = jnp.sum(B * B, axis=1)
    weight = jnp.sum(vol * B2)
    return jnp.where(weight > 0, jnp.sum(vol * h * jnp.abs(divB) * jnp.sqrt(B2)) / jnp.where(weight > 0, weight, 1.0),
                     0.0)
