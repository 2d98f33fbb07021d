"""The magnetic field from potentials: Euler potentials and the vector potential
(review §3.3 and §3.4).  Selected by ``Config.induction``; the potentials are
``State.potential`` (N, 3), the field ``State.B`` is derived from them.

Euler potentials (``'euler_potentials'``; Stern 1970; Price & Bate 2007; Rosswog &
Price 2007).  B = ∇α_E × ∇β_E; the potentials are Lagrangian invariants,
dα_E/dt = dβ_E/dt = 0.  A uniform field in a periodic box needs potentials that grow
linearly across it, so each potential is split into a periodic part, carried by the
particles (``State.potential[:, 0]`` = α̃, ``[:, 1]`` = β̃), and a linear background
G·x with constant gradients G_α, G_β (``Config.euler_background``):

    α_E = α̃ + G_α·x,   β_E = β̃ + G_β·x,
    (∇φ)_a = -(1/(Ω_a ρ_a)) Σ_b m_b [φ̃_a - φ̃_b + G[:d]·(x_a - x_b)] r̂_ab F_ab(h_a)  + G[d:]

(the difference estimate of the full potential in the d simulated directions, with
x_a - x_b the minimum image; the components along the ignorable directions of a 1D or
2D run come from the background alone), and

    B_a = (∇α_E)_a × (∇β_E)_a,   dα̃_a/dt = -G_α·v_a,   dβ̃_a/dt = -G_β·v_a.

In 2D the default background G_β = ẑ (β_E = z + β̃) makes α_E the z-component of the
vector potential: B = (∂_y α_E, -∂_x α_E, ∂_x α_E ∂_y β̃ - ∂_y α_E ∂_x β̃).

Limitations (review §3.3; Brandenburg 2010, MNRAS 401, 347), documented, not fixed:
the field is a function of the particles' labels only (the map from the initial
topology to any later one is one-to-one: a flow that returns the particles to their
initial places returns the field to its initial state), no dynamo can be represented,
and the representation B = ∇α × ∇β is nonlinear, so no diffusion of the potentials
equals a resistive diffusion of B (``tests/test_potentials.py`` measures the
mismatch for a linear diffusion).  Hence ``Config`` allows no resistivity, cleaning
or non-ideal term with them; shocks are captured by viscosity alone.

Vector potential (``'vector_potential'``; Price 2010, MNRAS 401, 1475), EXPERIMENTAL.
B = ∇×A by the difference curl and, in the gauge of Price 2010 (the electric
potential ∝ v·A, which makes the evolution Galilean invariant; review §3.4),

    (∇×A)_a = (1/(Ω_a ρ_a)) Σ_b m_b (A_a - A_b) × r̂_ab F_ab(h_a),
    dA^i/dt = -A^j ∂_i v^j:   dA^i_a/dt = (1/(Ω_a ρ_a)) Σ_b m_b (A_a·v_ab) r̂^i_ab F_ab(h_a),

(the difference estimate ∂_i v^j = -(1/(Ωρ)) Σ m_b v^j_ab r̂^i F).  In 2D, r̂ has no z
component, so dA_z/dt = 0 and the scheme is Euler potentials with α_E = A_z.  The
force is the standard SPMHD force with the reconstructed B (the "hybrid" scheme of
Price 2010): its work is not the change of the magnetic energy of ∇×A, so the total
energy is not conserved, and in 3D the unconstrained in-plane components of A grow
and the energy runs away (Price 2010; review §3.4).  ``tests/test_potentials.py``
shows the growth instead of hiding it.  A must be periodic in a periodic box (no
background part).
"""
from __future__ import annotations

import jax.numpy as jnp

from ..operators import cross, difference_curl, pad3, pair_sums
from .term import PairTerm

POTENTIAL_INDUCTIONS = ("euler_potentials", "vector_potential")


def potential_differences(phi_t, phi_b, dx, background, d):
    """Pair differences φ_a - φ_b of the Euler potentials (2, N): the carried parts plus
    the linear backgrounds G[:d]·(x_a - x_b) (``background`` = (G_α, G_β))."""
    return jnp.stack([phi_t[k] - phi_b[k] + sum(float(background[k][i]) * dx[i] for i in range(d))
                      for k in range(2)])


def euler_field(grad_t, background, d):
    """B = ∇α_E × ∇β_E (3, N) from the difference-estimate gradients ``grad_t``
    (2, d, N) of the two potentials, completed by the background components G[d:]."""
    full = []
    for k in range(2):
        comps = [grad_t[k][i] for i in range(d)]
        comps += [jnp.full_like(grad_t[k][0], float(background[k][i])) for i in range(d, 3)]
        full.append(jnp.stack(comps))
    return cross(full[0], full[1])


def euler_rate(v, background):
    """dα̃/dt = -G_α·v, dβ̃/dt = -G_β·v, as (N, 3) (third column zero)."""
    G = jnp.asarray(background, v.dtype)                       # (2, 3)
    rate = -v @ G.T                                            # (N, 2)
    return jnp.pad(rate, ((0, 0), (0, 1)))


def vector_potential_pair_term(A_t, v_ab, rhat, F_a):
    """The pair term of dA^i_a/dt, (A_a·v_ab) r̂^i F_ab(h_a), as (3, N) (m_b and
    1/(Ω_a ρ_a) applied by the caller)."""
    Adotv = A_t[0] * v_ab[0] + A_t[1] * v_ab[1] + A_t[2] * v_ab[2]
    return pad3(rhat) * (Adotv * F_a)


def potential_field(potential, m, x, nl_idx, dens, config, length=None):
    """B (N, 3) from ``State.potential`` at the solved density ``dens``: ∇α_E × ∇β_E by
    difference gradients (with the linear backgrounds), or ∇×A by the difference curl
    (``operators.difference_curl``).  One neighbour pass."""
    P_t = potential.T
    if config.induction == "vector_potential":
        return difference_curl(P_t, m, x, nl_idx, dens.h, dens.omega, dens.rho, config, length).T
    d, kernel = config.ndim, config.kernel_fn
    G = config.euler_background

    def pair(a, b, nb, params):
        w = b["m"] * kernel.dw_dr(nb.r, a["h"], d)
        diff = potential_differences(a["P"], b["P"], nb.dx, G, d)   # (2, N)
        return dict(grad=(w * diff[:, None, :] * nb.rhat[None]).reshape(2 * d, -1)), {}

    grad = pair_sums(pair, dict(h=dens.h, P=P_t, m=m), None, x, nl_idx, config.box,
                     dict(grad=jnp.zeros((2 * d,) + m.shape, m.dtype)), length=length,
                     adjoint=config.adjoint)["grad"].reshape((2, d) + m.shape)
    grad = -grad / (dens.omega * dens.rho)
    return euler_field(grad, G, d).T


class EulerPotentialInduction(PairTerm):
    """dα̃/dt = -G_α·v, dβ̃/dt = -G_β·v: the potentials are advected (module docstring);
    no pair sums.  Config admits no other dB/dt term with the potentials."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.induction == "euler_potentials"

    def finish(self, acc, inputs, out):
        out.dwdt = euler_rate(inputs.v, inputs.config.euler_background)


class VectorPotentialInduction(PairTerm):
    """dA_a/dt = (1/(Ω_a ρ_a)) Σ_b m_b (A_a·v_ab) r̂_ab F(h_a) (module docstring)."""

    @staticmethod
    def enabled(config) -> bool:
        return config.mhd and config.induction == "vector_potential"

    def prepare(self, inputs):
        return dict(A=inputs.potential.T)

    def init(self, inputs):
        return dict(dw=inputs.zeros(3))

    def pair(self, acc, ctx):
        acc["dw"] = acc["dw"] + ctx.m_b * vector_potential_pair_term(ctx.a["A"], ctx.v_ab, ctx.nb.rhat, ctx.F_a)

    def finish(self, acc, inputs, out):
        out.dwdt = acc["dw"].T / (inputs.fluid.omega * inputs.fluid.rho)[:, None]
