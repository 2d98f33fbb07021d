"""Non-ideal MHD: Ohmic resistivity, ambipolar diffusion and the Hall effect by the
two-first-derivatives approach (Wurster, Price & Ayliffe 2014, MNRAS 444, 1104; review
§6), its time step, and the super-time-stepping coefficients (Alexiades, Amiez &
Gremaud 1996, Commun. Numer. Meth. Eng. 12, 31).

Current density by the difference curl (``current_density``, a neighbour pass of
its own, compiled only when a non-ideal term is on):

    J_a = (∇×B)_a/μ0,   (∇×B)_a = (1/(Ω_a ρ_a)) Σ_b m_b (B_a - B_b) × r̂_ab F_ab(h_a)

Electric field per particle, B̂ = B/|B| (0 where B = 0):

    E_a = η_O μ0 J_a + η_H μ0 J_a × B̂_a - η_A μ0 (J_a × B̂_a) × B̂_a
        = η_O μ0 J + η_H μ0 J × B̂ + η_A μ0 J_⊥,     J_⊥ = J - (J·B̂) B̂

Induction by the symmetric curl (``NonIdealMHD``, in the fused rates loop):

    dB_a/dt = -(∇×E)_a = -ρ_a Σ_b m_b r̂_ab × [E_a F_ab(h_a)/(Ω_a ρ_a²) + E_b F_ab(h_b)/(Ω_b ρ_b²)]

Sign check (tested): B = (0, B0 sin kx, 0) at rest gives J = (0, 0, B0 k cos kx)/μ0,
E_O = η_O B0 k cos kx ẑ and dB_y/dt = ∂_x E_z = -η_O k² B_y: the exact decay exp(-η_O k² t).

Energy.  The symmetric curl is the conjugate of the difference curl, so with
E_mag = Σ_a m_a |B_a|²/(2 μ0 ρ_a) at fixed ρ, the pair sums give exactly

    dE_mag/dt = -Σ_a (m_a/ρ_a) E_a·J_a,

and the heating du_a/dt = E_a·J_a/ρ_a of the two diffusive terms,

    du_a/dt = μ0 (η_O |J_a|² + η_A |J_a × B̂_a|²)/ρ_a  ≥ 0 for every particle,

is the magnetic energy they remove, to round-off.  The Hall field is perpendicular to
J (E_H·J = 0): it exchanges no energy and heats nothing.

Coefficients.  η_O, η_A ≥ 0 and η_H (either sign) are Params.eta_ohm, eta_ambi,
eta_hall (diffusivities, length²/time, as in Phantom), or per particle from a user
function ``Config.eta_function(rho, u, B, params) -> (eta_O, eta_A, eta_H)`` of (N,)
arrays or scalars (B is (N, 3)); it is traced with the rest, so it stays
differentiable in the state and in ``params``.  Terms not named in ``Config.nonideal``
are not compiled (their coefficient is zero whatever the function returns).

Time step (review §6; Phantom): Δt_η = C_η h²/(η_O + η_A) with C_η = Config.C_eta
(1/(2π) by default; Phantom uses 0.12), and for the Hall term Δt_H = C_H h²/|η_H| with
C_H = Config.C_hall (Phantom's 1/(4π)).

Super-time-stepping (Alexiades et al. 1996) for the Ohmic and ambipolar terms: one
cycle of N forward-Euler sub-steps τ_1..τ_N,

    τ_j = Δt_expl / [(ν - 1) cos((2j - 1)π/(2N)) + 1 + ν],
    Σ_j τ_j = Δt_expl S(N, ν),
    S(N, ν) = N/(2√ν) [(1+√ν)^{2N} - (1-√ν)^{2N}] / [(1+√ν)^{2N} + (1-√ν)^{2N}]

(S → N² as ν → 0), stable when Δt_expl is the explicit limit; only the whole cycle
approximates the solution (first order in time).  How the cycle sits in the KDK step
is described in ``integrate.step``.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..operators import cross, difference_curl, safe_sqrt, symmetric_curl, symmetric_curl_pair
from .term import PairTerm

TERMS = ("ohmic", "ambipolar", "hall")
DIFFUSIVE = ("ohmic", "ambipolar")


def unit_field(B_t):
    """B̂ = B/|B| (component-major (3, N)); 0 where B = 0 (finite derivatives there)."""
    norm = safe_sqrt(B_t[0] ** 2 + B_t[1] ** 2 + B_t[2] ** 2)
    return jnp.where(norm > 0, B_t / jnp.where(norm > 0, norm, 1.0), 0.0)


def coefficients(rho, u, B, params, config):
    """(η_O, η_A, η_H), each (N,): ``Config.eta_function`` if given, else the Params;
    zeros for the terms ``Config.nonideal`` does not name."""
    n = rho.shape[0]
    if config.eta_function is not None:
        values = config.eta_function(rho, u, B, params)
        if len(values) != 3:
            raise ValueError("Config.eta_function must return three arrays (eta_O, eta_A, eta_H)")
    else:
        values = (params.eta_ohm, params.eta_ambi, params.eta_hall)
    out = []
    for name, value in zip(TERMS, values):
        if name in config.nonideal:
            out.append(jnp.broadcast_to(jnp.asarray(value, rho.dtype), (n,)))
        else:
            out.append(jnp.zeros_like(rho))
    return tuple(out)


def electric_field(J_t, B_t, eta, mu0, terms):
    """E = η_O μ0 J + η_H μ0 J×B̂ - η_A μ0 (J×B̂)×B̂ for the names in ``terms``
    (component-major (3, N); ``eta`` = (η_O, η_A, η_H), each (N,))."""
    eta_O, eta_A, eta_H = eta
    E = jnp.zeros_like(J_t)
    if "ohmic" in terms:
        E = E + (eta_O * mu0) * J_t
    if "hall" in terms or "ambipolar" in terms:
        b = unit_field(B_t)
        JxB = cross(J_t, b)
        if "hall" in terms:
            E = E + (eta_H * mu0) * JxB
        if "ambipolar" in terms:
            E = E - (eta_A * mu0) * cross(JxB, b)
    return E


def heating(J_t, B_t, eta, mu0, rho, terms):
    """du_a/dt = E_a·J_a/ρ_a of the diffusive terms in ``terms``:
    μ0 (η_O |J|² + η_A |J×B̂|²)/ρ ≥ 0 (Hall contributes nothing)."""
    eta_O, eta_A, _ = eta
    q = jnp.zeros_like(rho)
    if "ohmic" in terms:
        q = q + eta_O * (J_t[0] ** 2 + J_t[1] ** 2 + J_t[2] ** 2)
    if "ambipolar" in terms:
        JxB = cross(J_t, unit_field(B_t))
        q = q + eta_A * (JxB[0] ** 2 + JxB[1] ** 2 + JxB[2] ** 2)
    return mu0 * q / rho


def timestep(h, eta, config):
    """min_a of C_η h_a²/(η_O + η_A)_a (or, with super-time-stepping, S(N_max, ν) times
    it: one cycle of at most ``Config.sts_substeps`` sub-steps covers the step) and of
    C_H h_a²/|η_H|_a; inf where the coefficients vanish."""
    eta_O, eta_A, eta_H = eta
    dt = jnp.inf
    diff = eta_O + eta_A
    if any(t in config.nonideal for t in DIFFUSIVE):
        dt_diff = jnp.min(explicit_diffusion_timestep(h, diff, config))
        if config.sts_substeps > 0:
            dt_diff = dt_diff * sts_stretch(config.sts_substeps, config.sts_nu)
        dt = jnp.minimum(dt, dt_diff)
    if "hall" in config.nonideal:
        a = jnp.abs(eta_H)
        dt_hall = jnp.where(a > 0, config.C_hall * h * h / jnp.where(a > 0, a, 1.0), jnp.inf)
        dt = jnp.minimum(dt, jnp.min(dt_hall))
    return dt


def explicit_diffusion_timestep(h, diff, config):
    """Per particle C_η h²/(η_O + η_A) (inf where η_O + η_A = 0)."""
    return jnp.where(diff > 0, config.C_eta * h * h / jnp.where(diff > 0, diff, 1.0), jnp.inf)


def sts_stretch(n, nu):
    """S(N, ν) = Σ τ_j/Δt_expl = N/(2√ν) [(1+√ν)^{2N} - (1-√ν)^{2N}]/[(1+√ν)^{2N} + (1-√ν)^{2N}]
    (plain float: N and ν are static)."""
    s = math.sqrt(nu)
    a, b = (1.0 + s) ** (2 * n), (1.0 - s) ** (2 * n)
    return n / (2.0 * s) * (a - b) / (a + b)


def sts_stretch_table(n_max, nu):
    """S(N, ν) for N = 1..n_max (numpy)."""
    return np.array([sts_stretch(n, nu) for n in range(1, n_max + 1)])


def sts_substep(j, n, dt_expl, nu):
    """τ_j = Δt_expl/[(ν - 1) cos((2j - 1)π/(2N)) + 1 + ν] for j = 1..N (traceable in j, N)."""
    theta = (2.0 * j - 1.0) * jnp.pi / (2.0 * n)
    return dt_expl / ((nu - 1.0) * jnp.cos(theta) + 1.0 + nu)


def sts_cycle_plan(dt, dt_expl, n_max, nu):
    """The cycle that covers ``dt``: the fewest sub-steps N ≤ n_max with S(N, ν) Δt_expl ≥ dt,
    and the Δt_expl' = dt/S(N, ν) ≤ Δt_expl that makes the τ_j sum to dt exactly
    (N = n_max if even that is short: the step was limited for the previous state).
    Returns (N (int32), Δt_expl')."""
    table = jnp.asarray(sts_stretch_table(n_max, nu))
    n = 1 + jnp.sum(table * dt_expl < dt)
    n = jnp.minimum(n, n_max).astype(jnp.int32)
    return n, dt / table[n - 1]


def current_density(m, x, nl_idx, fluid, config, mu0, length=None):
    """J_a = (∇×B)_a/μ0 by the difference curl, component-major (3, N) (module docstring;
    a pass of its own: the symmetric curl of E needs J of the neighbours)."""
    return difference_curl(fluid.B.T, m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, config, length) / mu0


def active_terms(config):
    """The non-ideal terms of the force evaluation: ``Config.nonideal`` less the
    diffusive ones when super-time-stepping integrates them (``integrate.sts_cycle``)."""
    if config.sts_substeps > 0:
        return tuple(t for t in config.nonideal if t not in DIFFUSIVE)
    return config.nonideal


def diffusion_rates(u, m, x, nl_idx, fluid, config, params, length=None):
    """dB/dt (N, 3) and du/dt (N,) of the Ohmic and ambipolar terms alone at ``fluid``
    (positions, ρ, h, Ω fixed; B = ``fluid.B``): two neighbour passes, the current
    density and the symmetric curl (one super-time-stepping sub-step)."""
    terms = tuple(t for t in config.nonideal if t in DIFFUSIVE)
    eta = coefficients(fluid.rho, u, fluid.B, params, config)
    J_t = current_density(m, x, nl_idx, fluid, config, params.mu0, length)
    B_t = fluid.B.T
    E_t = electric_field(J_t, B_t, eta, params.mu0, terms)
    dB = -symmetric_curl(E_t, m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, config, length).T
    du = heating(J_t, B_t, eta, params.mu0, fluid.rho, terms)
    return dB, du


class NonIdealMHD(PairTerm):
    """dB/dt = -∇×E by the symmetric curl and the heating E·J/ρ of the Ohmic and
    ambipolar terms (module docstring), for the terms of ``active_terms``; J comes from
    a pass of its own (``current_density``) in ``prepare``."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and bool(active_terms(config))

    def prepare(self, inputs):
        config, params, f = inputs.config, inputs.params, inputs.fluid
        self.terms = active_terms(config)
        self.eta = coefficients(f.rho, inputs.u, f.B, params, config)
        self.J = current_density(inputs.m, inputs.x, inputs.nl_idx, f, config, params.mu0, inputs.length)
        self.E = electric_field(self.J, f.B.T, self.eta, params.mu0, self.terms)
        return dict(E=self.E)

    def init(self, inputs):
        return dict(curlE=inputs.zeros(3))

    def pair(self, acc, ctx):
        acc["curlE"] = acc["curlE"] + symmetric_curl_pair(ctx.a["E"] * ctx.ca, ctx.b["E"] * ctx.cb, ctx.nb.rhat,
                                                          ctx.m_b)

    def finish(self, acc, inputs, out):
        f = inputs.fluid
        out.dB.append(-acc["curlE"].T * f.rho[:, None])
        if inputs.config.eos == "adiabatic":
            out.dudt = out.dudt + heating(self.J, f.B.T, self.eta, inputs.params.mu0, f.rho, self.terms)
