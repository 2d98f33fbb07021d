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

Artificial resistivity (Price & Monaghan 2005), with a symmetric pair speed v_B,ab:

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

Hyperbolic/parabolic cleaning (Tricco & Price 2012; Tricco, Price & Bate 2016), with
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

from ..operators import safe_sqrt


def to_evolved(B, rho, induction):
    """The evolved field variable: B/ρ or B (vectors (N, 3))."""
    return B / rho[:, None] if induction == "B/rho" else B


def to_physical(w, rho, induction):
    return w * rho[:, None] if induction == "B/rho" else w


def alfven_speed_squared(B, rho, mu0):
    """v_A² = |B|²/(μ0 ρ); B is (N, 3)."""
    return jnp.sum(B * B, axis=1) / (mu0 * rho)


def cross(a, b):
    """Cross product of component-major 3-vectors (3, N)."""
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def pad3(v):
    """Component-major (d, N) → (3, N) with zeros."""
    if v.shape[0] == 3:
        return v
    return jnp.concatenate([v, jnp.zeros((3 - v.shape[0],) + v.shape[1:], v.dtype)])


def shear_signal_speed(v_ab, rhat):
    """|v_ab × r̂_ab| (Price et al. 2018)."""
    vxr = cross(v_ab, pad3(rhat))
    return safe_sqrt(vxr[0] ** 2 + vxr[1] ** 2 + vxr[2] ** 2)


def resistive_coefficient(v_B, F_a, F_b, om_a, om_b, rho_a, rho_b):
    """(v_B,ab/2) F̄_ab/ρ̄_ab² for the pair speed v_B,ab (α_B included)."""
    F_bar = 0.5 * (F_a / om_a + F_b / om_b)
    rho_bar = 0.5 * (rho_a + rho_b)
    return 0.5 * v_B * F_bar / (rho_bar * rho_bar)


def tensile_switch(P, B, mu0, beta_full, beta_zero):
    """f(β) = clip((β_0 - β)/(β_0 - β_1), 0, 1), β = 2μ0 P/|B|² (a zero field gives 0)."""
    B2 = jnp.sum(B * B, axis=1)
    beta = 2.0 * mu0 * P / jnp.where(B2 > 0, B2, 1.0)
    return jnp.where(B2 > 0, jnp.clip((beta_zero - beta) / (beta_zero - beta_full), 0.0, 1.0), 0.0)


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


def resistive_heating(m_b, coefficient, B_ab, mu0):
    """du_a/dt pair term -m_b (α_B v_sig,B/(4μ0)) |B_ab|² F̄/ρ̄² ≥ 0."""
    return -m_b * coefficient * (B_ab[0] ** 2 + B_ab[1] ** 2 + B_ab[2] ** 2) / (2.0 * mu0)
