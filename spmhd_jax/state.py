"""The particle State pytree.

A State holds only what is evolved or fixed per particle; everything derived
(ρ, Ω, P, c_s, rates) is recomputed from it.  Vectors ``v`` and ``B`` always have
three components, also in 1D and 2D ("1.5D/2.5D" MHD); positions have ``ndim``.
A field a scene does not evolve is absent (None): a hydrodynamics State has no B, ψ
or α_B (``Scene`` removes them, ``carried_fields``).

``Evolved`` is the pytree of the variables the leapfrog integrates, with rates of the
same structure (``rates.Rates.evolved``), so a kick is one ``jax.tree.map``.
"""
from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .ordering import id_order, permute


class State(eqx.Module):
    """Particle data (all arrays, leading axis N).

    x:      positions, (N, ndim)
    v:      velocities, (N, 3)
    m:      masses, (N,)
    u:      specific internal energy, (N,)
    h:      smoothing lengths, (N,) (the last converged values; a guess at t=0)
    alpha:  artificial-viscosity parameter per particle, (N,)
    alpha_B: artificial-resistivity parameter per particle, (N,), evolved by the Price &
            Monaghan 2005 switch (None with any other Config.resistivity)
    B:      magnetic field, (N, 3) (None in hydrodynamics)
    psi:    cleaning field ψ/c_h, (N,) (None without cleaning)
    time:   simulated time, scalar
    potential: the magnetic potentials, (N, 3), when Config.induction derives B from
            them (``physics.potentials``: the carried parts α̃, β̃ of the Euler potentials
            in columns 0 and 1, or the vector potential A); then ``B`` is the field
            reconstructed from them at the state's positions.  None otherwise.
    id:     the particles' identities, (N,) int32, a permutation of 0..N-1 (``make_state``
            numbers them in the order given).  A run may hold its particles in another
            order (``Config.particle_order``); ``id`` names each one, and the results a
            run returns are in the order of the ids (``in_id_order``).  None only in a
            State built by hand; ``Scene`` and ``integrate.start`` number those 0..N-1.
    """

    x: jnp.ndarray
    v: jnp.ndarray
    m: jnp.ndarray
    u: jnp.ndarray
    h: jnp.ndarray
    alpha: jnp.ndarray
    alpha_B: jnp.ndarray | None
    B: jnp.ndarray | None
    psi: jnp.ndarray | None
    time: jnp.ndarray
    potential: jnp.ndarray | None = None
    id: jnp.ndarray | None = None

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def ndim(self) -> int:
        return self.x.shape[1]

    def in_id_order(self) -> State:
        """The same particles ordered by ``id`` (particle i is the one with id i).
        Traceable."""
        return permute(self, id_order(self.id))


def numbered(state: State) -> State:
    """``state`` with ``id`` = 0..N-1 where it has none; else ``state``, its ids checked
    (where they are concrete) to be a permutation of 0..N-1 (``ValueError`` otherwise)."""
    n = state.x.shape[0]
    if state.id is None:
        return dataclasses.replace(state, id=jnp.arange(n, dtype=jnp.int32))
    ids = state.id
    if ids.shape != (n,) or not jnp.issubdtype(ids.dtype, jnp.integer):
        raise ValueError(f"State: id must be an (N,) integer array with N={n}, got shape {ids.shape} {ids.dtype}")
    if not isinstance(ids, jax.core.Tracer) and not np.array_equal(np.sort(np.asarray(ids)), np.arange(n)):
        raise ValueError(f"State: id must be a permutation of 0..{n - 1} (each particle named once)")
    return state


def make_state(x, v, m, u, h, alpha=None, B=None, psi=None, time=0.0, dtype=jnp.float64,
               alpha_B=None, potential=None) -> State:
    """Build a State from array-likes, checking shapes and signs before any compilation.

    ``v``, ``B`` and ``potential`` may be given with fewer than 3 components; they are
    padded to 3.  With ``potential`` (Euler potentials or the vector potential) ``B``
    is left at zero: the run reconstructs it (``integrate.start``).  The particles are
    numbered in the order given (``id`` = 0..N-1).
    Scalars for ``m``, ``u``, ``h``, ``alpha`` and ``alpha_B`` are broadcast to all particles.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise ValueError(f"State: x must have shape (N, ndim) with ndim in 1..3, got {x.shape}")
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"State: need at least 2 particles, got {n}")

    def vector(name, a):
        a = np.zeros((n, 3)) if a is None else np.asarray(a, dtype=np.float64)
        if a.ndim == 1 and a.shape[0] == n and x.shape[1] == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[0] != n or not 1 <= a.shape[1] <= 3:
            raise ValueError(f"State: {name} must have shape (N, k<=3) with N={n}, got {a.shape}")
        return np.pad(a, ((0, 0), (0, 3 - a.shape[1])))

    def scalar(name, a, positive):
        a = np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)).copy()
        if not np.all(np.isfinite(a)):
            raise ValueError(f"State: {name} has non-finite values")
        if positive and not np.all(a > 0):
            i = int(np.argmin(a))
            raise ValueError(f"State: {name} must be > 0; particle {i} has {name}={a[i]}")
        return a

    v = vector("v", v)
    B = vector("B", B)
    if potential is not None:
        if np.any(B != 0):
            raise ValueError("State: give either B or potential, not both (B is derived from the potential)")
        potential = vector("potential", potential)
        if not np.all(np.isfinite(potential)):
            raise ValueError("State: potential has non-finite values")
    for name, arr in (("x", x), ("v", v), ("B", B)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"State: {name} has non-finite values")
    m = scalar("m", m, True)
    u = scalar("u", u, False)
    if np.any(u < 0):
        i = int(np.argmin(u))
        raise ValueError(f"State: u must be >= 0; particle {i} has u={u[i]}")
    h = scalar("h", h, True)
    alpha = scalar("alpha", 0.0 if alpha is None else alpha, False)
    alpha_B = scalar("alpha_B", 0.0 if alpha_B is None else alpha_B, False)
    for name, a in (("alpha", alpha), ("alpha_B", alpha_B)):
        if np.any(a < 0):
            i = int(np.argmin(a))
            raise ValueError(f"State: {name} must be >= 0; particle {i} has {name}={a[i]}")
    psi = scalar("psi", 0.0 if psi is None else psi, False)
    as_j = lambda a: jnp.asarray(a, dtype=dtype)
    return State(
        x=as_j(x), v=as_j(v), m=as_j(m), u=as_j(u), h=as_j(h), alpha=as_j(alpha), alpha_B=as_j(alpha_B),
        B=as_j(B), psi=as_j(psi), time=jnp.asarray(time, dtype=dtype),
        potential=None if potential is None else as_j(potential), id=jnp.arange(n, dtype=jnp.int32),
    )


def carried_fields(config) -> dict:
    """{name: carried} of the optional State fields under ``config``: B with MHD, ψ with
    cleaning, α_B with the Price & Monaghan (2005) switch, the potentials when B is
    derived from them."""
    return dict(B=config.mhd, psi=config.mhd and config.cleaning,
                alpha_B=config.mhd and config.resistivity == "price_monaghan2005",
                potential=config.potential_field)


def for_config(state: State, config) -> State:
    """``state`` with the optional fields ``config`` does not carry removed; raises
    ``ValueError`` if a removed field holds anything but zeros (it would be ignored) or
    a carried one is missing."""
    for name, carried in carried_fields(config).items():
        value = getattr(state, name)
        if carried and value is None:
            raise ValueError(f"State: Config needs {name} (mhd={config.mhd}, cleaning={config.cleaning}, "
                             f"resistivity={config.resistivity!r}, induction={config.induction!r}) but the state has none")
        if not carried and value is not None:
            if name == "potential" or (not isinstance(value, jax.core.Tracer) and np.any(np.asarray(value) != 0)):
                why = {"B": "Config.mhd is False", "psi": "Config.cleaning is off or mhd is False",
                       "alpha_B": "Config.resistivity is not 'price_monaghan2005'",
                       "potential": f"Config.induction={config.induction!r} evolves B"}[name]
                raise ValueError(f"State: {name} is set but {why}: it would be ignored")
            state = eqx.tree_at(lambda s: getattr(s, name), state, None, is_leaf=lambda x: x is None)
    return state


def restricted_to(state: State, config) -> State:
    """``state`` without the optional fields ``config`` does not carry, whatever their
    values: the same particles under another Config (e.g. with cleaning off, for a
    comparison), where dropping ψ is what is meant.  ``Scene`` itself refuses a non-zero
    field its Config would ignore (``for_config``)."""
    for name, carried in carried_fields(config).items():
        if not carried and name != "potential":
            state = dataclasses.replace(state, **{name: None})
    return state


class Evolved(eqx.Module):
    """The variables the leapfrog integrates (None where the Config evolves none):

    v:       velocity, (N, 3)
    u:       specific internal energy, (N,) (None with the isothermal EOS)
    alpha:   artificial viscosity α, (N,) (None without the Morris & Monaghan switch)
    alpha_B: artificial resistivity α_B, (N,) (Price & Monaghan 2005 switch only)
    w:       the field variable: B/ρ or B (Config.induction), or the potentials
             (None without MHD)
    psi:     ψ/c_h, (N,) (None without cleaning)
    """

    v: jnp.ndarray
    u: jnp.ndarray | None
    alpha: jnp.ndarray | None
    alpha_B: jnp.ndarray | None
    w: jnp.ndarray | None
    psi: jnp.ndarray | None
