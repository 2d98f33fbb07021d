"""Global diagnostics: energies, momenta, and error norms against reference solutions."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .physics.mhd import divergence_error, field_weighted_divergence_error


def kinetic_energy(state):
    """E_kin = Σ_a ½ m_a |v_a|²."""
    return 0.5 * jnp.sum(state.m * jnp.sum(state.v * state.v, axis=1))


def thermal_energy(state):
    """E_th = Σ_a m_a u_a."""
    return jnp.sum(state.m * state.u)


def magnetic_energy(state, fluid, params):
    """E_mag = Σ_a m_a |B_a|²/(2 μ0 ρ_a) (0 for a state without a field)."""
    if state.B is None:
        return jnp.zeros((), state.m.dtype)
    return jnp.sum(state.m * jnp.sum(state.B * state.B, axis=1) / fluid.rho) / (2 * params.mu0)


def psi_energy(state, fluid, params):
    """E_ψ = Σ_a m_a ψ_a²/(2 μ0 ρ_a c_h²) = Σ_a m_a (ψ/c_h)_a²/(2 μ0 ρ_a) (Tricco & Price 2012;
    0 without cleaning)."""
    if state.psi is None:
        return jnp.zeros((), state.m.dtype)
    return jnp.sum(state.m * state.psi * state.psi / fluid.rho) / (2 * params.mu0)


def total_energy(state, config, fluid=None, params=None):
    """Kinetic + thermal (adiabatic EOS) + magnetic + ψ energy (with MHD; then the
    derived ``fluid`` and the ``params`` are needed for ρ and μ0)."""
    e = kinetic_energy(state)
    if config.eos == "adiabatic":
        e = e + thermal_energy(state)
    if config.mhd:
        if fluid is None or params is None:
            raise ValueError("total_energy: with MHD pass fluid= and params= (for ρ and μ0)")
        e = e + magnetic_energy(state, fluid, params) + psi_energy(state, fluid, params)
    return e


def linear_momentum(state):
    """P = Σ_a m_a v_a (3 components)."""
    return jnp.sum(state.m[:, None] * state.v, axis=0)


def angular_momentum(state, origin=None):
    """L = Σ_a m_a (x_a - origin) × v_a (3 components; positions padded to 3D).

    Meaningful in open boxes; in a periodic box it depends on the wrapping."""
    x = jnp.pad(state.x, ((0, 0), (0, 3 - state.x.shape[1])))
    if origin is not None:
        x = x - jnp.pad(jnp.asarray(origin, x.dtype), (0, 3 - len(origin)))
    return jnp.sum(state.m[:, None] * jnp.cross(x, state.v), axis=0)


def energy_rate(state, rates, config):
    """dE/dt = Σ_a m_a (v_a·a_a + du_a/dt): zero to round-off for the conservative scheme."""
    r = jnp.sum(state.m * jnp.sum(state.v * rates.dvdt, axis=1))
    if rates.dudt is not None:
        r = r + jnp.sum(state.m * rates.dudt)
    return r


def l1_error(x, q, x_ref, q_ref, window=None):
    """Mean |q - q_ref(x)| over particles with x in ``window`` (q_ref linearly interpolated)."""
    x, q = np.asarray(x), np.asarray(q)
    sel = np.ones_like(x, dtype=bool) if window is None else (x > window[0]) & (x < window[1])
    if not np.any(sel):
        raise ValueError(f"l1_error: no particles inside window {window}")
    return float(np.mean(np.abs(q[sel] - np.interp(x[sel], x_ref, q_ref))))


def divb_error(state, fluid, rates):
    """ε_divB = h |∇·B| / |B| per particle (difference estimate; 0 where B = 0;
    ``physics.mhd.divergence_error``)."""
    return divergence_error(state.B, fluid.h, rates.divB)


def field_weighted_divb_error(state, fluid, rates):
    """The mean ε_divB weighted by each particle's magnetic energy
    (``physics.mhd.field_weighted_divergence_error``): what the divergence guard of
    ``driver.run`` compares with its limit."""
    return field_weighted_divergence_error(state.B, fluid.h, rates.divB, state.m / fluid.rho)


def _summary_values(carry, params, config) -> dict:
    """The scalars of ``summary`` as arrays, in one program (``summary_values``)."""
    s, f = carry.state, carry.fluid
    p = linear_momentum(s)
    out = dict(time=s.time, step=carry.n_steps, dt=carry.dt, E_kin=kinetic_energy(s), E_th=thermal_energy(s),
               E_tot=total_energy(s, config, f, params), px=p[0], py=p[1], pz=p[2], mean_alpha=jnp.mean(s.alpha),
               mean_neighbours=jnp.mean(jnp.minimum(carry.nl.count, carry.nl.capacity)))
    if config.mhd:
        eps = divb_error(s, f, carry.rates)
        q25, q50, q75 = jnp.percentile(eps, jnp.asarray([25.0, 50.0, 75.0]))
        out.update(E_mag=magnetic_energy(s, f, params), E_psi=psi_energy(s, f, params), divB_mean=jnp.mean(eps),
                   divB_q25=q25, divB_median=q50, divB_q75=q75, divB_max=jnp.max(eps))
    return out


summary_values = jax.jit(_summary_values, static_argnames=("config",))

# the order of a history row's columns
_COLUMNS = ("time", "step", "dt", "E_kin", "E_th", "E_tot", "E_mag", "E_psi", "divB_mean", "divB_q25",
            "divB_median", "divB_q75", "divB_max", "px", "py", "pz", "mean_alpha", "mean_neighbours")


def summary(carry, scene) -> dict:
    """One row of the run history (python floats; ``step`` an int), computed in one
    compiled program: the time, step and Δt, the energies (and with MHD the magnetic and
    ψ energies and the mean, quartiles and maximum of ε_divB), the linear momentum, the
    mean α and the mean neighbour count.  On several processes a collective: every
    process calls it."""
    values = jax.device_get(summary_values(carry, scene.params, scene.config))
    return {k: (int(values[k]) if k == "step" else float(values[k])) for k in _COLUMNS if k in values}
