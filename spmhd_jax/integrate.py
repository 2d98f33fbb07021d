"""Time step, kick-drift-kick leapfrog, and the chunked ``lax.scan`` driver.

Step (Price et al. 2018 §2.3.1; rates that depend on velocity use the predicted v):

    v^{n+½} = v^n + ½Δt a^n,       u^{n+½} = u^n + ½Δt (du/dt)^n   (likewise α, α_B, B/ρ or B, ψ/c_h)
    x^{n+1} = x^n + Δt v^{n+½}
    v* = v^{n+½} + ½Δt a^n          (predicted; also u*, α*, B*, ψ*)
    a^{n+1} = a(x^{n+1}, v*, u*, α*)
    v^{n+1} = v^{n+½} + ½Δt a^{n+1}

Time step: Δt = min_a min(C_cour h_a/v_sig,a, C_force sqrt(h_a/|a_a|)) (v_sig,a the largest
v_fast,a + β_AV max(-v_ab·r̂_ab, 0) over the neighbours inside the kernel support, so the
run does not depend on the neighbour list's skin), and with non-ideal
MHD the diffusion and Hall limits of ``physics.nonideal.timestep``.

Super-time-stepping (``Config.sts_substeps`` = N_max > 0): the Ohmic and ambipolar
terms are left out of the force evaluation and integrated, operator-split, by one
Alexiades et al. (1996) cycle of N ≤ N_max forward-Euler sub-steps per step, applied
to the half-kicked field and internal energy after the drift, at the new positions and
density (solved once, shared with the force evaluation):

    K(Δt/2) · drift · D(Δt) · K(Δt/2)

— a Strang splitting of the field and u between the kicks (everything else) and the
diffusion D, whose cycle covers exactly Δt (the fewest N with S(N, ν) Δt_expl ≥ Δt,
then τ_j scaled to sum to Δt; ``physics.nonideal``).  D acts at the drifted positions
(first order in v·∇ of the operator); the STS cycle itself is first order in time.
``Carry.n_sts`` counts the sub-steps (each two neighbour passes, no density solve).

Each step is checked; a step that produces non-finite values, negative u or ρ, an
unconverged h, a neighbour-list overflow or a stale list, or a time step below
``dt_min`` is not taken: the carry keeps the last good state and records a
``Status`` (what, step, time, particle, value; ``carry``).  ``advance`` runs a chunk of
steps in one compiled program; between chunks the Python driver (``driver.run``)
reallocates the neighbour list on overflow (``reallocated``: outside jit, then continues
from the last good state, nothing is lost) and raises ``SimulationError`` for the rest.
"""
from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from . import boundary
from .carry import (DIVB_RUNAWAY, DT_COLLAPSE, H_NOT_CONVERGED, NEGATIVE, NEIGHBOUR_OVERFLOW, NEIGHBOUR_STALE,
                    NONFINITE, OK, Carry, SimulationError, make_status)
from .config import Config, Params
from .density import solve_density, step_tolerance
from .neighbours import NeighbourList, NeighbourSearch
from .ordering import curve_order, permute
from .physics import mhd, nonideal
from .physics.potentials import potential_field
from .rates import Fluid, Rates, compute_rates, fluid_state
from .scene import Scene
from .state import Evolved, State, numbered

def neighbour_search(config: Config) -> NeighbourSearch:
    return NeighbourSearch(box=config.box, kernel_radius=config.kernel_fn.radius,
                           skin=config.neighbour_skin, backend=config.neighbour_backend,
                           near_margin=config.h_margin)


def timestep(fluid: Fluid, rates: Rates, config: Config, eta=None):
    """Δt = min_a min(C_cour h_a/v_sig,a, C_force sqrt(h_a/|a_a|)), and with non-ideal MHD
    (``eta`` = (η_O, η_A, η_H) per particle) the limits of ``physics.nonideal.timestep``:
    C_eta h²/(η_O + η_A) (× S(N_max, ν) with super-time-stepping), C_hall h²/|η_H|."""
    # (a zero signal speed, a held boundary particle's, gives no limit)
    dt_cour = jnp.where(rates.vsig > 0, config.C_cour * fluid.h / jnp.where(rates.vsig > 0, rates.vsig, 1.0), jnp.inf)
    a2 = jnp.sum(rates.dvdt * rates.dvdt, axis=1)
    dt_force = config.C_force * jnp.sqrt(fluid.h / jnp.sqrt(jnp.where(a2 > 0, a2, 1.0)))
    dt_force = jnp.where(a2 > 0, dt_force, jnp.inf)
    dt = jnp.minimum(jnp.min(dt_cour), jnp.min(dt_force))
    if config.nonideal and eta is not None:
        dt = jnp.minimum(dt, nonideal.timestep(fluid.h, eta, config))
    return dt


def _next_dt(fluid: Fluid, rates: Rates, u, config: Config, params: Params):
    eta = nonideal.coefficients(fluid.rho, u, fluid.B, params, config) if config.nonideal else None
    return timestep(fluid, rates, config, eta)


def predicted_h(h, divv, dt, ndim):
    """The density solve's starting guess after a step Δt: h ∝ ρ^(-1/d) and
    dρ/dt = -ρ ∇·v give dh/dt = h (∇·v)/d (the usual SPH
    prediction of h from the continuity equation), integrated as h exp(Δt (∇·v)/d), ∇·v of
    the rates at the start of the step.  Only a guess, outside the
    gradient (``solve_density`` stops it): the solve converges to the same h, one Newton
    iteration sooner on the 3D Orszag-Tang slab (2 instead of 3).  The exponent is
    bounded by ±0.2 (the solve's own Newton steps are bounded by ×0.8–1.2) and a
    non-finite ∇·v leaves h as it is."""
    g = jnp.clip(dt * divv / ndim, -0.2, 0.2)
    return h * jnp.exp(jnp.where(jnp.isfinite(g), g, 0.0))


def needs_rebuild(x, h_guess, nl: NeighbourList, config: Config, batch_axis=None):
    """The rebuild decision of ``locate`` at positions ``x`` and the density solve's
    starting guess ``h_guess``: whether the list could not cover h growing by
    ``Config.h_margin`` during the solve (``NeighbourSearch.needs_rebuild``), shared by
    the batch under ``batch_axis`` (any member's need decides)."""
    xs, hs = jax.lax.stop_gradient(x), jax.lax.stop_gradient(h_guess)
    rebuild = neighbour_search(config).needs_rebuild(xs, hs * (1.0 + config.h_margin), nl)
    if batch_axis is not None:
        rebuild = jax.lax.psum(rebuild.astype(jnp.int32), batch_axis) > 0
    return rebuild


def locate(x, h_guess, m, nl: NeighbourList, config: Config, params: Params, batch_axis=None, rebuild=None):
    """Neighbour update and density/h solve at positions ``x``: (nl, length, dens, stale,
    rebuilt).

    The density solve and the force pass visit only a prefix of each row of ``nl.idx``,
    the one that holds every pair inside the kernel supports
    (``NeighbourSearch.support_prefix``: the near entries while (4) of ``neighbours``
    holds, about two thirds of the row in 3D, else the whole row).  The solve starts on
    the prefixes at the guess; if its h (with 2 step_tolerance(h_tol) of room for the last
    pass's h) leaves them, it is solved again on the whole rows (rare: h grew in the solve
    by about h_margin or more).  ``length``: the prefixes at the solved h, for the force
    pass.  If the solved h leaves what the list covers (a violent expansion within one
    step, e.g. at the centre of a tube whose states move apart), the list is rebuilt at
    the solved h and the solve repeated from there; a list still stale after that is
    reported (``stale``).  ``batch_axis``: the name of an enclosing ``vmap``
    axis (``ensemble.py``); the rebuild decision and the second solve are then shared by
    the batch (any member's need decides for every member), which keeps each ``lax.cond``
    a cond instead of a select that computes both branches every step.  ``rebuild``: the
    first rebuild decision, ``needs_rebuild`` if None (``step`` passes its own when it
    has relabelled the particles for the rebuild: then ``nl`` is only rebuilt, not read)."""
    search = neighbour_search(config)
    xs, hs = jax.lax.stop_gradient(x), jax.lax.stop_gradient(h_guess)
    if rebuild is None:   # rebuild now if the list could not cover h growing by h_margin during the solve
        rebuild = needs_rebuild(x, h_guess, nl, config, batch_axis)
    nl = jax.lax.cond(rebuild, lambda: search.build(xs, hs, nl), lambda: nl)

    def solve(nl, h0, length):
        return solve_density(h0, m, params.hfact, x, nl.idx, config.box, config.kernel_fn,
                             config.ndim, config.h_tol, config.h_max_iter, length=length, adjoint=config.adjoint)

    full = nl.listed
    guess = search.support_prefix(xs, hs, nl)
    dens = solve(nl, h_guess, guess)
    # the last pass's h is within step_tolerance(h_tol) of the solved one
    h_room = jax.lax.stop_gradient(dens.h) * (1.0 + 2.0 * step_tolerance(config.h_tol))
    again = jnp.any(guess < full) & ~search.near_covers(xs, h_room, nl)
    if batch_axis is not None:
        again = jax.lax.psum(again.astype(jnp.int32), batch_axis) > 0
    dens = jax.lax.cond(again, lambda: solve(nl, h_guess, full), lambda: dens)
    h_solved = jax.lax.stop_gradient(dens.h)
    stale = search.needs_rebuild(xs, h_solved, nl)
    if batch_axis is not None:
        stale = jax.lax.psum(stale.astype(jnp.int32), batch_axis) > 0

    # h grew past what the list covers (a violent expansion within one step): a list built
    # at the solved h, grown by h_margin, and the solve again from there on its whole rows
    def rebuilt_and_solved():
        new = search.build(xs, h_solved * (1.0 + config.h_margin), nl)
        return new, solve(new, dens.h, new.listed)

    nl, dens = jax.lax.cond(stale, rebuilt_and_solved, lambda: (nl, dens))
    rebuild = rebuild | stale
    h_solved = jax.lax.stop_gradient(dens.h)
    stale = search.needs_rebuild(xs, h_solved, nl)
    return nl, search.support_prefix(xs, h_solved, nl), dens, stale, rebuild


def sts_cycle(w, u, dt, dens, m, x, nl_idx, config: Config, params: Params, length=None):
    """One super-time-stepping cycle (Alexiades et al. 1996) of the Ohmic and ambipolar
    terms over ``dt`` at fixed positions and density: N ≤ Config.sts_substeps forward-Euler
    sub-steps τ_j (``physics.nonideal``) of the field variable ``w`` (B/ρ or B) and of u
    (the heating; u is unchanged with the isothermal EOS).  Returns (w, u, N).
    ``length``: the rows' support prefixes (``locate``), or None for the whole rows.
    Traceable and differentiable (a static loop of Config.sts_substeps slots, the unused
    ones skipped by ``lax.cond``)."""
    adiabatic = config.eos == "adiabatic"
    B0 = mhd.to_physical(w, dens.rho, config.induction)
    eta_O, eta_A, _ = nonideal.coefficients(dens.rho, u, B0, params, config)
    dt_expl = jnp.min(nonideal.explicit_diffusion_timestep(dens.h, eta_O + eta_A, config))
    n, dt_e = nonideal.sts_cycle_plan(dt, dt_expl, config.sts_substeps, config.sts_nu)

    def substep(j, wu):
        def go(wu):
            w, u = wu
            fluid = fluid_state(u, w, dens, config, params)
            dB, du = nonideal.diffusion_rates(u, m, x, nl_idx, fluid, config, params, length)
            # in the state's precision (the sub-step formula's integer arithmetic is float64)
            tau = nonideal.sts_substep(j + 1, n, dt_e, config.sts_nu).astype(w.dtype)
            w = w + tau * mhd.to_evolved(dB, dens.rho, config.induction)  # dB/ρ at fixed ρ for B/ρ
            return (w, u + tau * du) if adiabatic else (w, u)
        return jax.lax.cond(j < n, go, lambda wu: wu, wu)

    w, u = jax.lax.fori_loop(0, config.sts_substeps, substep, (w, u))
    return w, u, n


def evolved_variables(state: State, config: Config, rho=None) -> Evolved:
    """The variables the leapfrog integrates at ``state`` (``state.Evolved``): the field
    variable B/ρ (at the density ``rho``) or B, or the potentials; u, α, α_B and ψ/c_h
    where the Config evolves them.  ``rho`` None: ``w`` is the physical B (at the start,
    before ρ is known: ``rates_at``'s ``field_is_physical``)."""
    w = None
    if config.potential_field:
        w = state.potential
    elif config.mhd:
        w = state.B if rho is None else mhd.to_evolved(state.B, rho, config.induction)
    return Evolved(v=state.v, u=state.u if config.eos == "adiabatic" else None,
                   alpha=state.alpha if config.viscosity == "morris_monaghan" else None,
                   alpha_B=state.alpha_B, w=w, psi=state.psi)


def kick(q: Evolved, rates: Evolved, dt) -> Evolved:
    """q + Δt dq/dt for every evolved variable (one tree map: ``rates`` has ``q``'s structure)."""
    return jax.tree.map(lambda a, r: a + dt * r, q, rates)


def rates_at(x, q: Evolved, fixed: State, dens, nl_idx, length, config: Config, params: Params,
             field_is_physical: bool = False):
    """(fluid, rates) at positions ``x`` and the solved density ``dens`` for the (predicted)
    evolved variables ``q``; u and α that the Config does not evolve, and m, come from
    ``fixed``; the rates of boundary particles are zero (``boundary``).  ``q.w`` is the field variable (B/ρ or B), or the physical B if
    ``field_is_physical`` (at the start, before ρ is known), or the potentials."""
    u = fixed.u if q.u is None else q.u
    alpha = fixed.alpha if q.alpha is None else q.alpha
    m, potential = fixed.m, None
    if config.potential_field:
        potential = q.w
        fluid = fluid_state(u, None, dens, config, params, B=potential_field(q.w, m, x, nl_idx, dens, config, length))
    elif config.mhd:
        w = mhd.to_evolved(q.w, dens.rho, config.induction) if field_is_physical else q.w
        fluid = fluid_state(u, w, dens, config, params)
    else:
        fluid = fluid_state(u, None, dens, config, params)
    rates = compute_rates(q.v, u, alpha, q.alpha_B, q.psi, m, x, nl_idx, fluid, config, params, potential=potential,
                          length=length)
    return fluid, boundary.hold(rates, boundary.held(x, config))


def evaluate(x, q: Evolved, fixed: State, h_guess, nl: NeighbourList, config: Config, params: Params,
             field_is_physical: bool = False, batch_axis=None):
    """Neighbour update, density/h solve and rates at one (predicted) state (``rates_at``).

    Returns (nl, length, dens, fluid, rates, stale, rebuild), ``length`` the prefixes of
    ``locate`` on which the force pass ran.
    """
    nl, length, dens, stale, rebuild = locate(x, h_guess, fixed.m, nl, config, params, batch_axis)
    fluid, rates = rates_at(x, q, fixed, dens, nl.idx, length, config, params, field_is_physical)
    return nl, length, dens, fluid, rates, stale, rebuild


def _finite(a):
    """Per particle: every component of ``a`` finite (True where ``a`` is None)."""
    if a is None:
        return True
    return jnp.isfinite(a) if a.ndim == 1 else jnp.all(jnp.isfinite(a), axis=1)


def _check(state: State, fluid: Fluid, rates: Rates, dens, nl, stale, dt, dt_min, step, t_last, config: Config,
           divb_max=jnp.inf):
    """First failed check of a candidate step, as a Status (code OK if none).  With a
    field evolved as B or B/ρ, a mean ε_divB = h|∇·B|/|B| above ``divb_max`` fails the step
    (the mean weighted by the magnetic energy, ``mhd.field_weighted_divergence_error``;
    Phantom's stability stop at a mean of 0.1)."""
    bad = ~(_finite(state.x) & _finite(state.v) & _finite(state.u) & _finite(state.h) & _finite(rates.dudt)
            & _finite(rates.dvdt) & _finite(state.B) & _finite(state.psi))
    neg = jnp.minimum(state.u, fluid.rho)
    excess = nl.excess   # entries beyond the row or support capacity
    checks = [
        (jnp.any(excess > 0), NEIGHBOUR_OVERFLOW, jnp.argmax(excess), jnp.max(excess)),
        (stale, NEIGHBOUR_STALE, jnp.argmax(state.h / nl.h_build), jnp.max(state.h / nl.h_build)),
        (~dens.converged, H_NOT_CONVERGED, -1, dens.n_iter),
        (jnp.any(bad), NONFINITE, jnp.argmax(bad), 0.0),
        (jnp.any(neg < 0), NEGATIVE, jnp.argmin(neg), jnp.min(neg)),
        (~(dt >= dt_min), DT_COLLAPSE, -1, dt),
    ]
    if config.mhd and not config.potential_field:
        eps = mhd.field_weighted_divergence_error(state.B, fluid.h, rates.divB, state.m / fluid.rho)
        checks.append((eps > divb_max, DIVB_RUNAWAY, -1, eps))
    code, particle, value = jnp.int32(OK), jnp.int32(-1), jnp.float64(0.0)
    for failed, c, p, v in reversed(checks):  # the first entry wins
        code = jnp.where(failed, c, code)
        particle = jnp.where(failed, jnp.asarray(p, jnp.int32), particle)
        value = jnp.where(failed, jnp.asarray(v, jnp.float64), value)
    # the particle named by its id, which does not change when the particles are reordered
    particle = jnp.where(particle >= 0, state.id[jnp.maximum(particle, 0)], particle)
    return make_status(code, step, t_last, particle, value)


def start(state: State, params: Params, config: Config, nl: NeighbourList, batch_axis=None) -> Carry:
    """Derived quantities, rates and the first Δt at ``state`` (traceable; a State
    without ids is numbered 0..N-1, ``state.numbered``)."""
    state = numbered(state)
    nl, _, dens, fluid, rates, stale, _ = evaluate(state.x, evolved_variables(state, config), state, state.h, nl,
                                                   config, params,
                                                   field_is_physical=True, batch_axis=batch_axis)
    state = dataclasses.replace(state, h=dens.h)
    if config.potential_field:   # B reconstructed from the potentials
        state = dataclasses.replace(state, B=fluid.B)
    dt = _next_dt(fluid, rates, state.u, config, params)
    status = _check(state, fluid, rates, dens, nl, stale, dt, 0.0, 0, state.time, config)
    return Carry(state=state, fluid=fluid, rates=rates, dt=dt, nl=nl, status=status,
                 n_steps=jnp.asarray(0, jnp.int32), n_builds=jnp.asarray(0, jnp.int32))


def reorder(x, arrays, config: Config):
    """``arrays`` (a pytree of per-particle arrays and scalars) relabelled into the
    Morton order of the positions ``x`` (``ordering.curve_order``, ``ordering.permute``)."""
    return permute(arrays, curve_order(x, config.box))


def step(carry: Carry, params: Params, config: Config, t_end, dt_min, batch_axis=None, divb_max=jnp.inf) -> Carry:
    """One KDK step (module docstring) as tree maps over the ``state.Evolved`` variables;
    a failed step (``_check``; ``divb_max``: its divergence limit) returns the old carry
    with its Status set (``batch_axis``: see ``locate``).

    With ``Config.particle_order='morton'``, a step whose list must be rebuilt (at the
    drifted positions) first puts its particles in Morton order (``reorder``): the state
    (ids included), the half-kicked variables, the last rates, the drifted positions and
    the h guesses, every per-particle array the rest of the step reads; the list is then
    built in the new order.  Which particles are boundary particles is decided from the
    positions at each evaluation, so it follows them.  The result is the unordered
    step's, relabelled, up to the order of the sums."""
    s, r = carry.state, carry.rates.evolved
    d = config.ndim
    dt = jnp.minimum(carry.dt, jnp.asarray(t_end, s.time.dtype) - s.time)  # keep float32 runs float32
    half = kick(evolved_variables(s, config, carry.fluid.rho), r, 0.5 * dt)
    x_new = config.box.wrap(s.x + dt * half.v[:, :d])
    h_guess = predicted_h(s.h, carry.rates.divv, dt, d)
    rebuild = None
    if config.particle_order == "morton":
        rebuild = needs_rebuild(x_new, h_guess, carry.nl, config, batch_axis)
        arrays = (s, r, half, x_new, h_guess)
        s, r, half, x_new, h_guess = jax.lax.cond(rebuild, lambda: reorder(x_new, arrays, config), lambda: arrays)
    nl, length, dens, stale, rebuilt = locate(x_new, h_guess, s.m, carry.nl, config, params, batch_axis, rebuild)
    n_sub = 0
    if config.sts_substeps > 0:   # K(Δt/2) · drift · D(Δt) · K(Δt/2): module docstring
        w, u, n_sub = sts_cycle(half.w, s.u if half.u is None else half.u, dt, dens, s.m, x_new, nl.idx, config,
                                params, length)
        half = dataclasses.replace(half, w=w, u=None if half.u is None else u)
    fluid, rates = rates_at(x_new, kick(half, r, 0.5 * dt), s, dens, nl.idx, length, config, params)
    new = kick(half, rates.evolved, 0.5 * dt)
    B_new, potential = None, s.potential
    if config.potential_field:   # the field of the corrected potentials: one more pass
        B_new, potential = potential_field(new.w, s.m, x_new, nl.idx, dens, config, length), new.w
    elif config.mhd:
        B_new = mhd.to_physical(new.w, dens.rho, config.induction)
    new_state = dataclasses.replace(
        s, x=x_new, v=new.v, u=s.u if new.u is None else new.u, alpha=s.alpha if new.alpha is None else new.alpha,
        alpha_B=new.alpha_B, B=B_new, psi=new.psi, h=dens.h, time=s.time + dt, potential=potential)
    dt_next = _next_dt(fluid, rates, new_state.u, config, params)
    status = _check(new_state, fluid, rates, dens, nl, stale, dt_next, dt_min,
                    carry.n_steps + 1, s.time, config, divb_max)
    new = Carry(state=new_state, fluid=fluid, rates=rates, dt=dt_next, nl=nl, status=status,
                n_steps=carry.n_steps + 1, n_builds=carry.n_builds + rebuilt.astype(jnp.int32),
                n_sts=carry.n_sts + n_sub)
    ok = status.code == OK
    kept = eqx.tree_at(lambda c: c.status, carry, status)
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, kept)


CHECKPOINTS = (False, True, "step", "nested")


def _scan_steps(carry, params, config, n_steps, t_end, dt_min, checkpoint, batch_axis=None, observe=None,
                divb_max=jnp.inf):
    """``n_steps`` steps by ``lax.scan``; returns (carry, observe(carry) after each step, or None)
    (``divb_max``: ``step``'s).

    ``checkpoint`` (reverse-mode memory): False stores every step's residuals (memory
    ∝ n_steps × a step's intermediates); True or "step" stores only each step's input
    carry and recomputes the step (memory ∝ n_steps × one carry, one more forward);
    "nested" scans ⌈√n⌉-step segments, each checkpointed, of checkpointed steps
    (Griewank's two-level scheme: memory ∝ 2√n carries, two more forwards).
    """
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint={checkpoint!r} is not allowed; choose one of {CHECKPOINTS}")

    def body(c, _):
        active = (c.status.code == OK) & (c.state.time < t_end)
        c = jax.lax.cond(active, lambda c: step(c, params, config, t_end, dt_min, batch_axis, divb_max),
                         lambda c: c, c)
        return c, None if observe is None else observe(c)

    if checkpoint:
        body = jax.checkpoint(body)
    if checkpoint != "nested" or n_steps < 4:
        return jax.lax.scan(body, carry, None, length=n_steps)
    inner = math.isqrt(n_steps - 1) + 1                      # ⌈√n⌉
    outer, rest = divmod(n_steps, inner)

    @jax.checkpoint
    def segment(c, _):
        return jax.lax.scan(body, c, None, length=inner)

    carry, obs = jax.lax.scan(segment, carry, None, length=outer)
    obs = jax.tree.map(lambda a: a.reshape((outer * inner,) + a.shape[2:]), obs)
    if rest:
        carry, obs_rest = jax.lax.scan(body, carry, None, length=rest)
        obs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), obs, obs_rest)
    return carry, obs


def _advance(carry: Carry, params: Params, t_end, dt_min, config: Config, n_steps: int, divb_max=jnp.inf) -> Carry:
    """Up to ``n_steps`` steps, stopping at ``t_end`` (reached exactly) or at a failed
    check (``divb_max``: the divergence limit of ``step``; inf: none)."""
    return _scan_steps(carry, params, config, n_steps, t_end, dt_min, checkpoint=False, divb_max=divb_max)[0]


def distinct_buffers(carry: Carry) -> Carry:
    """``carry`` with a copy of every leaf whose buffer an earlier leaf already holds, to
    pass to ``advance_in_place``: a donated argument may not hold one buffer twice, and XLA may return one buffer for
    two equal outputs (the state's x and a list rebuilt at it, ``nl.x_build``)."""
    seen = set()

    def own(a):
        ptr = tuple(shard.data.unsafe_buffer_pointer() for shard in a.addressable_shards)
        if ptr in seen:
            return jnp.copy(a)
        seen.add(ptr)
        return a

    return jax.tree.map(own, carry)


def _release_free_heap():
    """Give the C heap's free pages back to the operating system (glibc's
    ``malloc_trim(0)``; nothing where the C library has no such call).  Compiling a
    step frees its memory but glibc keeps most of it mapped, and the run's large
    buffers (mmapped) cannot reuse it, so without this the peak memory of a large run
    grows by the compiler's freed heap."""
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):   # not glibc
        return
    trim(0)


def compiled_chunk(chunk, carry: Carry, params: Params, t_end, dt_min, config: Config, n_steps: int,
                   divb_max=jnp.inf):
    """``chunk`` (``advance`` or ``advance_in_place``) compiled for these arguments'
    shapes and types, the compiler's freed heap then released (``_release_free_heap``).
    JAX keeps the lowering and the executable in memory: a second call with the same
    types compiles nothing."""
    program = chunk.lower(carry, params, t_end, dt_min, config, n_steps, divb_max).compile()
    _release_free_heap()
    return program


advance = jax.jit(_advance, static_argnames=("config", "n_steps"))
# the same, writing the new carry into the buffers of the one given, which is then
# unusable (``driver.run``'s chunks: saves one carry, 0.8 kB per particle for 3D MHD)
advance_in_place = jax.jit(_advance, static_argnames=("config", "n_steps"), donate_argnames=("carry",))


def allocate_neighbours(state: State, config: Config, margin: float = 1.3) -> NeighbourList:
    """Neighbour list for ``state`` sized with ``margin`` (outside jit).

    The jax-md backend fixes one global cutoff, (1+s) R max(h), at allocation; it is
    allocated for h grown by ``Config.h_margin`` so that the first steps' small
    growth of max(h) does not force a reallocation at once.
    """
    h = state.h * (1.0 + config.h_margin) if config.neighbour_backend == "jaxmd" else state.h
    return neighbour_search(config).allocate(state.x, h, margin=margin)


def reallocated(carry: Carry, config: Config) -> Carry:
    """``carry`` with a neighbour list allocated afresh at its state (h grown by
    ``Config.h_margin``, both capacities chosen anew) and its status reset to OK: how
    ``driver.run`` continues after an overflow or a stale list (outside jit; raises
    ``ValueError`` where ``NeighbourSearch.allocate`` does)."""
    nl = neighbour_search(config).allocate(carry.state.x, carry.state.h * (1.0 + config.h_margin))
    return eqx.tree_at(lambda c: (c.nl, c.status), carry, (nl, make_status(OK, carry.n_steps, carry.state.time)))


def run_steps(state: State, params: Params, config: Config, nl: NeighbourList, n_steps: int,
              checkpoint: bool | str = False, batch_axis=None, observe=None):
    """Exactly ``n_steps`` steps from ``state`` (traceable: jit, grad, jvp, vmap).

    This is the path for gradients: start from ``prepare(scene).state`` (its h is
    converged, a good guess for the solve) and allocate ``nl`` beforehand with
    ``allocate_neighbours``.  The returned ``Carry.status`` tells whether every step
    passed its checks (a failed step freezes the run at the last good state).
    ``checkpoint=True`` (or "step") rematerialises each step in reverse mode, "nested"
    also segments of ⌈√n_steps⌉ steps (memory ∝ √n_steps; ``_scan_steps``).
    ``batch_axis``: see ``locate`` (``ensemble.py``).  ``observe(carry)``: a pytree
    recorded after every step (of the carry in the run's order, ``Config.particle_order``);
    then (carry, stacked observations) is returned.  The carry returned holds the
    particles in the order of their ids (``Carry.in_id_order``): particle i is the
    particle with ``State.id`` i.
    """
    carry = start(state, params, config, nl, batch_axis)
    carry, obs = _scan_steps(carry, params, config, n_steps, jnp.inf, 0.0, checkpoint, batch_axis, observe)
    carry = carry.in_id_order()
    return carry if observe is None else (carry, obs)


# ``start`` compiled: the one program that ``prepare`` and ``projection.project_carry`` share
start_compiled = jax.jit(start, static_argnames=("config",))


def prepare(scene: Scene) -> Carry:
    """Allocate the neighbour list and evaluate the initial state (outside jit)."""
    nl = allocate_neighbours(scene.state, scene.config)
    carry = start_compiled(scene.state, scene.params, scene.config, nl)
    if int(carry.status.code) in (NEIGHBOUR_OVERFLOW, NEIGHBOUR_STALE):
        state = eqx.tree_at(lambda s: s.h, scene.state, carry.state.h)
        carry = start_compiled(state, scene.params, scene.config, allocate_neighbours(state, scene.config))
    if int(carry.status.code) != OK:
        raise SimulationError(carry.status, scene.state)
    return carry
