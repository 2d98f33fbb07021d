"""Assembles d/dt of every evolved quantity from the terms the Config enables.

One pass over the neighbour slots (``operators.blocked_neighbour_loop``) computes
everything: the kernel gradients at h_a and h_b are evaluated once per pair and
shared by the pressure and magnetic forces, viscosity, conductivity, the induction
equation, resistivity, cleaning, ∇·v, ∇·B and the signal speed.  Physics formulas
live in ``spmhd_jax.physics``; this module only gathers, combines and reduces.
"""
from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .config import Config, Params
from .density import Density
from .operators import blocked_neighbour_loop, dot, gather, safe_sqrt
from .physics import conductivity, hydro, mhd, nonideal, potentials, viscosity
from .physics.eos import pressure_and_sound_speed


class Fluid(eqx.Module):
    """Derived per-particle quantities at the current state."""

    h: jnp.ndarray
    rho: jnp.ndarray
    omega: jnp.ndarray
    P: jnp.ndarray
    cs: jnp.ndarray
    vfast: jnp.ndarray   # fast magnetosonic speed sqrt(c_s² + v_A²) (= c_s without MHD)
    B: jnp.ndarray       # physical field (N, 3) (zeros without MHD)
    c_h: jnp.ndarray     # (N,) cleaning speed: Params.overclean × the fast speed (local or its maximum)


class Rates(eqx.Module):
    dvdt: jnp.ndarray      # (N, 3)
    dudt: jnp.ndarray      # (N,)  (zeros for the isothermal EOS)
    dalphadt: jnp.ndarray  # (N,)  (zeros without the viscosity switch)
    dalphaBdt: jnp.ndarray # (N,)  (zeros without the Price & Monaghan 2005 resistivity switch)
    dwdt: jnp.ndarray      # (N, 3) of the evolved field variable, B/ρ, B or the potentials (zeros without MHD)
    dpsidt: jnp.ndarray    # (N,)  of ψ/c_h (zeros without cleaning)
    divv: jnp.ndarray      # (N,)  difference estimate of ∇·v
    divB: jnp.ndarray      # (N,)  difference estimate of ∇·B (zeros without MHD)
    divB_sym: jnp.ndarray  # (N,)  symmetric estimate of ∇·B, conjugate to the force (zeros without MHD)
    vsig: jnp.ndarray      # (N,)  signal speed for the Courant condition
    alphaB: jnp.ndarray    # (N,)  artificial-resistivity α_B in use (zeros without resistivity)


def fluid_state(u, w, dens: Density, config: Config, params: Params, B=None) -> Fluid:
    """EOS and field at the solved density; ``w`` is the evolved field variable (B/ρ or B),
    or, when the field comes from potentials, ``B`` is the field (``potential_field``)."""
    P, cs = pressure_and_sound_speed(config.eos, dens.rho, u, params)
    if config.mhd:
        if B is None:
            B = mhd.to_physical(w, dens.rho, config.induction)
        vfast = jnp.sqrt(cs * cs + mhd.alfven_speed_squared(B, dens.rho, params.mu0))
    else:
        B, vfast = jnp.zeros_like(w), cs
    c_h = jnp.zeros_like(cs)
    if config.mhd and config.cleaning:
        c_h = params.overclean * (vfast if config.cleaning_speed == "local"
                                  else jnp.full_like(vfast, jnp.max(vfast)))
    return Fluid(h=dens.h, rho=dens.rho, omega=dens.omega, P=P, cs=cs, vfast=vfast, B=B, c_h=c_h)


# The passes below, like ``compute_rates``, run block by block (``blocked_neighbour_loop``:
# the a-side values come cut to the block as ``a``) over the rows' prefixes ``length``
# when given (``NeighbourSearch.support_prefix``; every term vanishes outside the kernel
# supports, so the sums equal those over the whole rows), else over the whole rows.

def field_gradient_norm(m, x, nl_idx, fluid: Fluid, config: Config, length=None):
    """|∇B|_a, the Frobenius norm of the difference estimate
    (∂_j B^i)_a = -(1/(Ω_a ρ_a)) Σ_b m_b B^i_ab r̂^j_ab F_ab(h_a) (a separate pass: the
    Tricco & Price 2013 α_B must be known before the resistivity pair terms)."""
    d, kernel = config.ndim, config.kernel_fn
    B_t = fluid.B.T

    def body(G, nb, a):
        w = gather(m, nb.j) * kernel.dw_dr(nb.r, a["h"], d)
        B_ab = a["B"] - gather(B_t, nb.j)
        return G + jnp.stack([B_ab[i] * nb.rhat[j] * w for i in range(3) for j in range(d)])

    G = blocked_neighbour_loop(x, nl_idx, config.box, body, jnp.zeros((3 * d,) + m.shape, m.dtype),
                               dict(h=fluid.h, B=B_t), length=length)
    return safe_sqrt(jnp.sum(G * G, axis=0)) / (fluid.omega * fluid.rho)


def difference_curl(m, x, nl_idx, h, omega, rho, V_t, config: Config, length=None):
    """(∇×V)_a = (1/(Ω_a ρ_a)) Σ_b m_b (V_a - V_b) × r̂_ab F_ab(h_a) of a component-major
    (3, N) vector field, as (3, N): one neighbour pass."""
    d, kernel = config.ndim, config.kernel_fn

    def body(C, nb, a):
        w = gather(m, nb.j) * kernel.dw_dr(nb.r, a["h"], d)
        return C + w * mhd.cross(a["V"] - gather(V_t, nb.j), mhd.pad3(nb.rhat))

    C = blocked_neighbour_loop(x, nl_idx, config.box, body, jnp.zeros((3,) + m.shape, m.dtype),
                               dict(h=h, V=V_t), length=length)
    return C / (omega * rho)


def current_density(m, x, nl_idx, fluid: Fluid, config: Config, mu0, length=None):
    """J_a = (∇×B)_a/μ0 by the difference curl, component-major (3, N) (a separate pass,
    compiled only for non-ideal MHD: the outer symmetric curl needs J of the neighbours;
    ``physics.nonideal``)."""
    return difference_curl(m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, fluid.B.T, config, length) / mu0


def potential_field(potential, m, x, nl_idx, dens: Density, config: Config, length=None):
    """B (N, 3) from ``State.potential`` at the solved density (``physics.potentials``):
    ∇α_E × ∇β_E by difference gradients (with the linear backgrounds), or ∇×A by the
    difference curl.  One neighbour pass."""
    P_t = potential.T
    if config.induction == "vector_potential":
        return difference_curl(m, x, nl_idx, dens.h, dens.omega, dens.rho, P_t, config, length).T
    d, kernel = config.ndim, config.kernel_fn
    G = config.euler_background

    def body(grad, nb, a):
        w = gather(m, nb.j) * kernel.dw_dr(nb.r, a["h"], d)
        diff = potentials.potential_differences(a["P"], gather(P_t, nb.j), nb.dx, G, d)   # (2, N)
        return grad + w * diff[:, None, :] * nb.rhat[None]

    grad = blocked_neighbour_loop(x, nl_idx, config.box, body, jnp.zeros((2, d) + m.shape, m.dtype),
                                  dict(h=dens.h, P=P_t), length=length)
    grad = -grad / (dens.omega * dens.rho)
    return potentials.euler_field(grad, G, d).T


def symmetric_curl(m, x, nl_idx, fluid: Fluid, E_t, config: Config, length=None):
    """(∇×E)_a = ρ_a Σ_b m_b r̂_ab × [E_a F_ab(h_a)/(Ω_a ρ_a²) + E_b F_ab(h_b)/(Ω_b ρ_b²)], (3, N)
    (the pass of the super-time-stepping sub-steps; ``compute_rates`` adds the same pair
    term inside its main loop)."""
    d, kernel = config.ndim, config.kernel_fn
    h, om, rho = fluid.h, fluid.omega, fluid.rho

    def body(C, nb, a):
        g = lambda arr: gather(arr, nb.j)
        ca = kernel.dw_dr(nb.r, a["h"], d) / (a["om"] * a["rho"] * a["rho"])
        cb = kernel.dw_dr(nb.r, g(h), d) / (g(om) * g(rho) * g(rho))
        return C + g(m) * mhd.cross(mhd.pad3(nb.rhat), a["E"] * ca + g(E_t) * cb)

    return rho * blocked_neighbour_loop(x, nl_idx, config.box, body, jnp.zeros((3,) + m.shape, m.dtype),
                                        dict(h=h, om=om, rho=rho, E=E_t), length=length)


def nonideal_diffusion_rates(u, m, x, nl_idx, fluid: Fluid, config: Config, params: Params, length=None):
    """dB/dt (N, 3) and du/dt (N,) of the Ohmic and ambipolar terms alone at ``fluid``
    (positions, ρ, h, Ω fixed; B = ``fluid.B``): two neighbour passes, the current
    density and the symmetric curl (one super-time-stepping sub-step)."""
    terms = tuple(t for t in config.nonideal if t in nonideal.DIFFUSIVE)
    eta = nonideal.coefficients(fluid.rho, u, fluid.B, params, config)
    J_t = current_density(m, x, nl_idx, fluid, config, params.mu0, length)
    B_t = fluid.B.T
    E_t = nonideal.electric_field(J_t, B_t, eta, params.mu0, terms)
    dB = -symmetric_curl(m, x, nl_idx, fluid, E_t, config, length).T
    du = nonideal.heating(J_t, B_t, eta, params.mu0, fluid.rho, terms)
    return dB, du


def compute_rates(v, u, alpha, alpha_B, psi, m, x, nl_idx, fluid: Fluid, config: Config,
                  params: Params, potential=None, length=None) -> Rates:
    """All rates at one state; ``v``, ``u``, ``alpha``, ``alpha_B``, ``psi`` (= ψ/c_h) are
    the (predicted) values, the field is ``fluid.B``; ``potential`` is the (predicted)
    ``State.potential`` when the field comes from potentials (then ``dwdt`` is its rate).
    ``length``: (N,) or None, the prefix of each row of ``nl_idx`` the force pass visits
    (``NeighbourSearch.support_prefix``; every term of the pass vanishes outside the
    kernel supports, so the prefixes that hold the supports give the sums over the
    whole rows bit for bit), as do the passes of the Tricco-Price α_B and of the current
    density."""
    d = config.ndim
    kernel = config.kernel_fn
    visc = config.viscosity != "none"
    adiabatic = config.eos == "adiabatic"
    cond = adiabatic and config.conductivity
    is_mhd = config.mhd
    clean = is_mhd and config.cleaning
    resist = is_mhd and config.resistivity != "none"
    per_particle_alpha_B = resist and config.resistivity in ("tricco_price2013", "price_monaghan2005")
    geometric = config.gradient_form == "geometric"
    morris = config.mhd_force == "morris1996"
    n = m.shape[0]
    rho_a, om_a, P_a, h_a, vf_a = fluid.rho, fluid.omega, fluid.P, fluid.h, fluid.vfast
    mu0 = params.mu0
    support = kernel.radius        # pairs interact for r < R max(h_a, h_b)
    v_t = v.T                      # component-major (3, N) inside the loop
    B_t = fluid.B.T
    Pm_a = jnp.sum(fluid.B * fluid.B, axis=1) / (2 * mu0)
    psi_phys = fluid.c_h * psi     # ψ = c_h ψ̃
    if config.induction == "vector_potential":
        A_t = potential.T
    if config.resistivity == "tricco_price2013" and is_mhd:
        alpha_B = mhd.tricco_price_alpha_B(h_a, field_gradient_norm(m, x, nl_idx, fluid, config, length),
                                           fluid.B, params.alpha_B)
    if per_particle_alpha_B:
        aBvf_a = alpha_B * vf_a    # α_B,a v_f,a, shared by the pair speed ½(α_B,a v_f,a + α_B,b v_f,b)
    # non-ideal MHD (physics.nonideal): J by the difference curl (an extra pass), E per
    # particle, -∇×E by the symmetric curl in the main loop; with super-time-stepping the
    # Ohmic/ambipolar terms are integrated by integrate.step's STS cycle instead
    ni_terms = config.nonideal if is_mhd else ()
    if config.sts_substeps > 0:
        ni_terms = tuple(t for t in ni_terms if t not in nonideal.DIFFUSIVE)
    if ni_terms:
        eta = nonideal.coefficients(rho_a, u, fluid.B, params, config)
        J_t = current_density(m, x, nl_idx, fluid, config, mu0, length)
        E_t = nonideal.electric_field(J_t, B_t, eta, mu0, ni_terms)

    # a-side values come cut to the block (blocked_neighbour_loop), b-side ones are
    # gathered from the full arrays: inside the body the names *_a are the block's
    def body(c, nb, a):
        c = dict(c)
        g = lambda arr: gather(arr, nb.j)
        h_a, rho_a, om_a, P_a, vf_a, v_a = a["h"], a["rho"], a["om"], a["P"], a["vf"], a["v"]
        m_b, rho_b, om_b, P_b, vf_b = g(m), g(fluid.rho), g(fluid.omega), g(fluid.P), g(fluid.vfast)
        F_a = kernel.dw_dr(nb.r, h_a, d)
        F_b = kernel.dw_dr(nb.r, g(fluid.h), d)
        ca = F_a / (om_a * rho_a * rho_a)   # F(h_a)/(Ω_a ρ_a²)
        cb = F_b / (om_b * rho_b * rho_b)
        if geometric:                       # momentum/energy: 1/(ρ_a ρ_b) (Wissing & Shen 2020)
            ca_f, cb_f = F_a / (om_a * rho_a * rho_b), F_b / (om_b * rho_a * rho_b)
        else:
            ca_f, cb_f = ca, cb
        v_ab = v_a - g(v_t)
        vdotr = dot(v_ab[:d], nb.rhat)

        gas_a, gas_b = P_a, P_b
        if visc:
            gas_a = P_a + viscosity.viscous_pressure(rho_a, a["alpha"], vf_a, vdotr, params.beta_av)
            gas_b = P_b + viscosity.viscous_pressure(rho_b, g(alpha), vf_b, vdotr, params.beta_av)
        iso_a, iso_b = gas_a, gas_b
        if is_mhd:
            B_a, B_b = a["B"], g(B_t)
            iso_a, iso_b = gas_a + a["Pm"], gas_b + g(Pm_a)
        # isotropic stress (physics.hydro, physics.mhd): -[P̃_a F_a/(Ω_a ρ_a²) + P̃_b F_b/(Ω_b ρ_b²)] r̂
        dv = mhd.pad3(-(iso_a * ca_f + iso_b * cb_f) * nb.rhat)
        if is_mhd:
            Bdr_a, Bdr_b = dot(B_a[:d], nb.rhat), dot(B_b[:d], nb.rhat)
            if morris:   # anisotropic force by the difference estimate (Morris 1996)
                F_bar = 0.5 * (F_a / om_a + F_b / om_b)
                dv = dv + (B_b * Bdr_b - B_a * Bdr_a) * (F_bar / (mu0 * rho_a * rho_b))
            else:        # tension of the conservative stress
                dv = dv + (B_a * (Bdr_a * ca_f) + B_b * (Bdr_b * cb_f)) / mu0
            c["divB_sym"] = c["divB_sym"] + m_b * (Bdr_a * ca_f + Bdr_b * cb_f)
            B_ab = B_a - B_b
            c["divB"] = c["divB"] + m_b * dot(B_ab[:d], nb.rhat) * F_a
            if config.induction == "B/rho":
                c["dw"] = c["dw"] + (m_b * Bdr_a * F_a) * v_ab
            elif config.induction == "B":
                c["dw"] = c["dw"] + (m_b * F_a) * (v_ab * Bdr_a - B_a * vdotr)
            elif config.induction == "vector_potential":
                c["dw"] = c["dw"] + m_b * potentials.vector_potential_pair_term(a["A"], v_ab, nb.rhat, F_a)
            if config.resistivity == "price_monaghan2005":
                c["curlB"] = c["curlB"] + (m_b * F_a) * mhd.cross(B_ab, mhd.pad3(nb.rhat))
            if resist:
                if per_particle_alpha_B:
                    v_B = 0.5 * (a["aBvf"] + g(aBvf_a))
                else:
                    v_B = params.alpha_B * mhd.shear_signal_speed(v_ab, nb.rhat)
                res = mhd.resistive_coefficient(v_B, F_a, F_b, om_a, om_b, rho_a, rho_b)
                c["dB_res"] = c["dB_res"] + (m_b * res) * B_ab
                c["du"] = c["du"] + mhd.resistive_heating(m_b, res, B_ab, mu0)
            if clean:
                c["gradpsi"] = c["gradpsi"] + (m_b * (a["psi"] * ca + g(psi_phys) * cb)) * nb.rhat
            if ni_terms:   # symmetric curl of E (standard 1/ρ², conjugate to the difference curl)
                c["curlE"] = c["curlE"] + m_b * mhd.cross(mhd.pad3(nb.rhat), a["E"] * ca + g(E_t) * cb)
        c["dv"] = c["dv"] + m_b * dv
        if adiabatic:
            du = gas_a * ca_f * vdotr
            if cond:
                du = du + conductivity.conductivity_pair_term(
                    a["u"], g(u), P_a, P_b, rho_a, rho_b, om_a, om_b, F_a, F_b, params.alpha_u)
            c["du"] = c["du"] + m_b * du
        c["divv"] = c["divv"] + m_b * vdotr * F_a
        # Courant signal speed (Price et al. 2018 eq. 73 with α^AV = 1):
        # v_fast,a + β_AV |v_ab·r̂_ab| over approaching pairs inside the kernel support,
        # r < R max(h_a, h_b) (not the list's skin pairs, which would make Δt depend on the
        # skin; padding: r̂ = 0 gives v_fast,a)
        approach = jnp.where(nb.r < support * jnp.maximum(h_a, g(fluid.h)), jnp.maximum(-vdotr, 0.0), 0.0)
        c["vsig"] = jnp.maximum(c["vsig"], vf_a + params.beta_av * approach)
        return c

    zero = jnp.zeros_like(m)
    init = dict(dv=jnp.zeros((3, n), m.dtype), du=zero, divv=zero, vsig=vf_a)
    if is_mhd:
        init.update(dw=jnp.zeros((3, n), m.dtype), divB=zero, divB_sym=zero)
        if resist:
            init["dB_res"] = jnp.zeros((3, n), m.dtype)
        if config.resistivity == "price_monaghan2005":
            init["curlB"] = jnp.zeros((3, n), m.dtype)
        if clean:
            init["gradpsi"] = jnp.zeros((d, n), m.dtype)
        if ni_terms:
            init["curlE"] = jnp.zeros((3, n), m.dtype)
    a_side = dict(h=h_a, rho=rho_a, om=om_a, P=P_a, vf=vf_a, v=v_t, alpha=alpha, u=u)
    if is_mhd:
        a_side.update(B=B_t, Pm=Pm_a, psi=psi_phys)
        if per_particle_alpha_B:
            a_side["aBvf"] = aBvf_a
        if ni_terms:
            a_side["E"] = E_t
        if config.induction == "vector_potential":
            a_side["A"] = A_t
    c = blocked_neighbour_loop(x, nl_idx, config.box, body, init, a_side, length=length)

    dvdt = c["dv"].T
    divv = hydro.velocity_divergence(c["divv"], rho_a, om_a)
    dudt = c["du"] if adiabatic else jnp.zeros_like(u)
    dwdt, dpsidt = jnp.zeros_like(fluid.B), jnp.zeros_like(psi)
    divB, divB_sym = jnp.zeros_like(psi), jnp.zeros_like(psi)
    dalphaBdt = jnp.zeros_like(psi)
    alphaB_used = jnp.zeros_like(psi)
    vsig = c["vsig"]
    if is_mhd:
        divB = -c["divB"] / (om_a * rho_a)
        divB_sym = rho_a * c["divB_sym"]
        if config.tensile_correction:
            beta_hat = params.beta_hat
            if config.tensile_switch == "beta_ramp":
                beta_hat = beta_hat * mhd.tensile_switch(fluid.P, fluid.B, mu0, params.switch_beta_full,
                                                         params.switch_beta_zero)
            dvdt = dvdt - (beta_hat * c["divB_sym"] / mu0)[:, None] * fluid.B
        if resist:
            alphaB_used = alpha_B if per_particle_alpha_B else jnp.full_like(psi, params.alpha_B)
        if config.resistivity == "price_monaghan2005":
            curl_norm = safe_sqrt(jnp.sum(c["curlB"] ** 2, axis=0)) / (om_a * rho_a)
            dalphaBdt = mhd.price_monaghan_alpha_B_rate(alpha_B, curl_norm, divB, rho_a, h_a, vf_a, params)
        # induction: evolved variable w = B/ρ or B, or the potentials (physics.potentials;
        # Config forbids the dissipative, cleaning and non-ideal terms below for them)
        if config.induction == "B/rho":
            dw = -c["dw"].T / (om_a * rho_a * rho_a)[:, None]
            to_w = 1.0 / rho_a            # a dB/dt contribution becomes dB/dt / ρ_a
        elif config.induction == "euler_potentials":
            dw = potentials.euler_rate(v, config.euler_background)
        elif config.induction == "vector_potential":
            dw = c["dw"].T / (om_a * rho_a)[:, None]
        else:
            dw = -c["dw"].T / (om_a * rho_a)[:, None]
            to_w = jnp.ones_like(rho_a)
        if config.divb_form == "conservative":
            dw = dw + v * (divB * to_w)[:, None]
        if resist:
            dw = dw + c["dB_res"].T * (rho_a * to_w)[:, None]
        if ni_terms:   # dB/dt = -∇×E; heating E·J/ρ ≥ 0 of Ohmic and ambipolar (Hall: none)
            dw = dw - c["curlE"].T * (rho_a * to_w)[:, None]
            if adiabatic:
                dudt = dudt + nonideal.heating(J_t, B_t, eta, mu0, rho_a, ni_terms)
        if clean:
            grad_psi = jnp.pad((c["gradpsi"] * rho_a).T, ((0, 0), (0, 3 - d)))
            dw = dw - grad_psi * to_w[:, None]
            dpsidt = cleaning_rate(psi, divB, divv, h_a, fluid.c_h, params)
            vsig = jnp.maximum(vsig, fluid.c_h)
        dwdt = dw
    if config.viscosity == "morris_monaghan":
        dalphadt = viscosity.switch_rate(alpha, divv, h_a, fluid.cs, params)
    else:
        dalphadt = jnp.zeros_like(alpha)
    return Rates(dvdt=dvdt, dudt=dudt, dalphadt=dalphadt, dalphaBdt=dalphaBdt, dwdt=dwdt, dpsidt=dpsidt,
                 divv=divv, divB=divB, divB_sym=divB_sym, vsig=vsig, alphaB=alphaB_used)


def cleaning_rate(psi, divB, divv, h, c_h, params):
    """d(ψ/c_h)/dt = -c_h ∇·B - (ψ/c_h)/τ - ½ (ψ/c_h) ∇·v, τ = h/(σ c_h) (Tricco, Price & Bate 2016)."""
    return -c_h * divB - psi * (params.sigma_clean * c_h / h) - 0.5 * psi * divv
