"""Gradient studies: values, gradients, sweeps and optax fits of a diagnostic of a run.

A study fixes a scene, a diagnostic D (a differentiable scalar of the final ``Carry``,
or its time average) and a few scalar ``Params`` leaves θ = (θ_1 … θ_k), and evaluates

    f(θ) = D(run_steps(state0, params(θ), n_steps))          or
    f(θ) = Σ_n Δt_n D(carry_n) / Σ_n Δt_n                     (``time_average=True``)

with ``integrate.run_steps`` (fixed step count: traceable), θ put into the Params
by ``eqx.tree_at``.  ``sensitivity`` returns f and ∇f (reverse mode, one backward pass
for all k parameters, or forward mode, k jvps: cheaper for k ≲ 3, no stored
residuals); ``sweep`` tabulates f and df/dθ over values of one parameter; ``fit``
minimises f with an optax optimiser.

Which mode: reverse costs ≈ 5–7 forward runs for any k with the gather adjoint of the
neighbour passes (``Config.adjoint``, chosen here for reverse mode), plus the memory of
the stored run (use ``checkpoint='nested'`` for long runs, ``integrate.run_steps``);
forward costs ≈ 2.5–3.5 forward runs per parameter and no extra memory (the 48²
Orszag-Tang vortex, docs/gradients.md).

Gradients are of the discrete map: neighbour rebuilds and the time-step min are
piecewise constant choices, so over long runs f(θ) is only piecewise smooth and the
autodiff gradient and a finite difference can disagree (README, "Gradients and
ensembles"; ``tests/test_study.py``).
"""
from __future__ import annotations

from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import diagnostics, integrate
from .carry import OK, STATUS_MESSAGES
from .config import Params
from .scene import Scene

PARAM_NAMES = tuple(Params.__dataclass_fields__)
MODES = ("reverse", "forward")


# ----------------------------------------------------------------------------------
# diagnostics: differentiable scalars f(carry, params)
# ----------------------------------------------------------------------------------

def mean_divb(carry, params):
    """Mean over particles of ε_divB = h|∇·B|/|B| (Tricco & Price 2012)."""
    return jnp.mean(diagnostics.divb_error(carry.state, carry.fluid, carry.rates))


def magnetic_energy(carry, params):
    """E_mag = Σ m |B|²/(2 μ0 ρ)."""
    return diagnostics.magnetic_energy(carry.state, carry.fluid, params)


def kinetic_energy(carry, params):
    """E_kin = Σ ½ m |v|²."""
    return diagnostics.kinetic_energy(carry.state)


def thermal_energy(carry, params):
    """E_th = Σ m u."""
    return diagnostics.thermal_energy(carry.state)


def momentum_error(state0):
    """|Σ m v(t) − Σ m v(0)|: zero to round-off for the conservative scheme (its
    gradient is round-off too: a check, not an objective)."""
    p0 = diagnostics.linear_momentum(state0)

    def f(carry, params):
        d = diagnostics.linear_momentum(carry.state) - p0
        return jnp.sqrt(jnp.sum(d * d) + 1e-300)
    return f


_QUANTITIES = {
    "rho": lambda c: c.fluid.rho, "P": lambda c: c.fluid.P, "u": lambda c: c.state.u,
    **{f"v{a}": (lambda c, k=k: c.state.v[:, k]) for k, a in enumerate("xyz")},
    **{f"B{a}": (lambda c, k=k: c.state.B[:, k]) for k, a in enumerate("xyz")},
}


def l1_profile(x_ref, q_ref, quantity: str = "rho", axis: int = 0, window=None):
    """L1 = mean over particles with x_axis in ``window`` of |q − q_ref(x_axis)|, q_ref
    linearly interpolated (``diagnostics.l1_error``, differentiable in q and x; the
    window's membership is piecewise constant).  ``quantity``: one of rho, P, u, vx,
    vy, vz, Bx, By, Bz."""
    if quantity not in _QUANTITIES:
        raise ValueError(f"l1_profile: quantity={quantity!r}; choose one of {sorted(_QUANTITIES)}")
    x_ref, q_ref = jnp.asarray(x_ref, jnp.float64), jnp.asarray(q_ref, jnp.float64)
    if x_ref.ndim != 1 or x_ref.shape != q_ref.shape or x_ref.shape[0] < 2:
        raise ValueError(f"l1_profile: x_ref and q_ref must be 1D of the same length >= 2, "
                         f"got {x_ref.shape} and {q_ref.shape}")

    def f(carry, params):
        x = carry.state.x[:, axis]
        w = jnp.ones_like(x) if window is None else ((x > window[0]) & (x < window[1])).astype(x.dtype)
        err = jnp.abs(_QUANTITIES[quantity](carry) - jnp.interp(x, x_ref, q_ref))
        return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1.0)
    return f


DIAGNOSTICS = {"mean_divb": mean_divb, "magnetic_energy": magnetic_energy,
               "kinetic_energy": kinetic_energy, "thermal_energy": thermal_energy,
               "momentum_error": momentum_error}


# ----------------------------------------------------------------------------------
# the objective f(θ)
# ----------------------------------------------------------------------------------

def with_values(params: Params, names: Sequence[str], values) -> Params:
    """``params`` with the scalar leaves ``names`` replaced by ``values`` (eqx.tree_at)."""
    return eqx.tree_at(lambda p: tuple(getattr(p, n) for n in names), params,
                       tuple(jnp.asarray(values[i], jnp.float64) for i in range(len(names))))


def _check_names(names) -> tuple:
    names = (names,) if isinstance(names, str) else tuple(names)
    bad = [n for n in names if n not in PARAM_NAMES]
    if not names or bad:
        raise ValueError(f"study: parameter names {bad or names!r} not allowed; choose from {PARAM_NAMES}")
    return names


def _resolve(diagnostic, state0):
    if isinstance(diagnostic, str):
        if diagnostic not in DIAGNOSTICS:
            raise ValueError(f"study: diagnostic={diagnostic!r}; choose one of {sorted(DIAGNOSTICS)} or pass a callable")
        diag = DIAGNOSTICS[diagnostic]
        return diag(state0) if diagnostic == "momentum_error" else diag
    if callable(diagnostic):
        return diagnostic
    raise ValueError(f"study: diagnostic={diagnostic!r} must be a name or a callable")


def _labels(diagnostic):
    """None for one diagnostic, else a label per diagnostic of the sequence."""
    if isinstance(diagnostic, str) or callable(diagnostic):
        return None
    diagnostic = list(diagnostic)
    if not diagnostic:
        raise ValueError("study: an empty sequence of diagnostics")
    return [d if isinstance(d, str) else getattr(d, "__name__", f"diagnostic_{i}") for i, d in enumerate(diagnostic)]


def objective(scene: Scene, diagnostic, names, n_steps: int, *, checkpoint=False,
              time_average: bool = False, margin: float = 1.6, mode: str = "reverse"):
    """f(θ) -> (value, status code) for θ an array of the ``names`` (jitted), and θ0.

    ``diagnostic``: a name in DIAGNOSTICS, a callable f(carry, params), or a sequence of
    them (then the value is an array, one entry each: one run for all).  The initial
    state has the converged h of ``integrate.prepare`` and the neighbour list is
    allocated here with ``margin`` (outside jit).  ``mode``: the derivative f is made
    for, 'reverse' (its neighbour passes have the gather adjoint, Config.adjoint =
    'gather': f admits no jvp) or 'forward' (JAX's own derivatives: jvp and vjp)."""
    names = _check_names(names)
    if mode not in MODES:
        raise ValueError(f"study: mode={mode!r}; choose one of {MODES}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"study: n_steps={n_steps!r} must be an int >= 1")
    if checkpoint not in integrate.CHECKPOINTS:
        raise ValueError(f"study: checkpoint={checkpoint!r}; choose one of {integrate.CHECKPOINTS}")
    labels = _labels(diagnostic)
    state0 = integrate.prepare(scene).state
    if labels is None:
        diag = _resolve(diagnostic, state0)
    else:
        diags = [_resolve(d, state0) for d in diagnostic]
        diag = lambda c, p: jnp.stack([d(c, p) for d in diags])
    nl = integrate.allocate_neighbours(state0, scene.config, margin=margin)
    config = scene.config.replace(adjoint="gather" if mode == "reverse" else "autodiff")

    @jax.jit
    def f(theta):
        params = with_values(scene.params, names, theta)
        if not time_average:
            c = integrate.run_steps(state0, params, config, nl, n_steps, checkpoint=checkpoint)
            return diag(c, params), c.status.code
        c, (d, t) = integrate.run_steps(state0, params, config, nl, n_steps, checkpoint=checkpoint,
                                        observe=lambda c: (diag(c, params), c.state.time))
        dt = jnp.diff(jnp.concatenate([state0.time[None], t]))
        return jnp.tensordot(dt, d, axes=1) / jnp.sum(dt), c.status.code

    theta0 = jnp.asarray([float(getattr(scene.params, n)) for n in names])
    return f, theta0


def _raise_on_failure(code, where):
    code = int(code)
    if code != OK:
        raise RuntimeError(f"{where}: the run failed its checks ({STATUS_MESSAGES[code]}); "
                           "its gradient is meaningless")


def value_and_jacobian(f, mode="reverse"):
    """Jitted θ -> ((y, code), J) for f: θ -> (y, code) of ``objective``: J = ∂y/∂θ, shape
    (len θ,) for a scalar y, (len y, len θ) otherwise.  'reverse': one vjp per entry of y
    (vmapped); 'forward': one jvp per entry of θ (vmapped)."""
    if mode not in MODES:
        raise ValueError(f"study: mode={mode!r}; choose one of {MODES}")

    @jax.jit
    def vj(theta):
        if mode == "reverse":
            y, pullback, code = jax.vjp(f, theta, has_aux=True)
            if y.ndim == 0:
                return (y, code), pullback(jnp.ones_like(y))[0]
            return (y, code), jax.vmap(pullback)(jnp.eye(y.shape[0], dtype=y.dtype))[0]
        y, jac, code = jax.vmap(lambda e: jax.jvp(f, (theta,), (e,), has_aux=True),
                                out_axes=(None, -1, None))(jnp.eye(theta.shape[0], dtype=theta.dtype))
        return (y, code), jac
    return vj


def sensitivity(scene: Scene, diagnostic, params=("sigma_clean",), n_steps: int = 20, *, mode="reverse",
                checkpoint=False, time_average=False, margin=1.6) -> dict:
    """Value and gradient of the diagnostic at the scene's Params:
    {'value': f, 'grad': {name: df/dname}, 'n_steps', 'mode'}; for a sequence of
    diagnostics 'value' is {label: f} and 'grad' {label: {name: df/dname}}.

    ``mode='reverse'`` (a backward pass per diagnostic, cost ≈ 5–7 forwards for any
    number of parameters) or ``'forward'`` (a jvp per parameter).  Raises RuntimeError
    if the run failed a check."""
    names = _check_names(params)
    labels = _labels(diagnostic)
    f, theta0 = objective(scene, diagnostic, names, n_steps, checkpoint=checkpoint,
                          time_average=time_average, margin=margin, mode=mode)
    (value, code), jac = value_and_jacobian(f, mode)(theta0)
    _raise_on_failure(code, "sensitivity")
    if labels is None:
        value, grad = float(value), {n: float(g) for n, g in zip(names, jac)}
    else:
        value = {lab: float(v) for lab, v in zip(labels, value)}
        grad = {lab: {n: float(g) for n, g in zip(names, row)} for lab, row in zip(labels, jac)}
    return dict(value=value, grad=grad, n_steps=n_steps, mode=mode)


def sweep(scene: Scene, diagnostic, name: str, values, n_steps: int = 20, *, mode="reverse",
          checkpoint=False, time_average=False, margin=1.6) -> list[dict]:
    """Tidy table over ``values`` of parameter ``name``: rows {name: θ, 'value': f(θ),
    'grad': df/dθ, 'status': code} (one compile, then one run per value; a failed run
    gives a row with status ≠ 0 and NaN value and gradient)."""
    names = _check_names(name)
    if len(names) != 1:
        raise ValueError(f"sweep: one parameter name, got {names}")
    f, _ = objective(scene, diagnostic, names, n_steps, checkpoint=checkpoint,
                     time_average=time_average, margin=margin, mode=mode)
    if _labels(diagnostic) is not None:
        raise ValueError("sweep: one diagnostic, not a sequence")
    vg = value_and_jacobian(f, mode)
    rows = []
    for v in np.asarray(values, dtype=float).ravel():
        (value, code), grad = vg(jnp.asarray([v]))
        ok = int(code) == OK
        rows.append({names[0]: float(v), "value": float(value) if ok else float("nan"),
                     "grad": float(grad[0]) if ok else float("nan"), "status": int(code)})
    return rows


def fit(scene: Scene, diagnostic, params, init=None, *, optimiser=None, steps: int = 10, n_steps: int = 20,
        bounds=None, checkpoint=False, time_average=False, margin=1.6) -> list[dict]:
    """Minimise the diagnostic over ``params`` (names) with an optax optimiser from
    ``init`` (values; default: the scene's).  ``bounds``: {name: (lo, hi)} clips the
    iterate after each update (a projected method).  Returns the trajectory: rows
    {'iteration', each name, 'value', 'grad_<name>'}, the last row the final iterate's
    value.  Raises RuntimeError if a run fails its checks."""
    import optax

    names = _check_names(params)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"fit: steps={steps!r} must be an int >= 1")
    bounds = bounds or {}
    unknown = set(bounds) - set(names)
    if unknown:
        raise ValueError(f"fit: bounds for {sorted(unknown)}, which are not fitted ({names})")
    lo = jnp.asarray([bounds.get(n, (-jnp.inf, jnp.inf))[0] for n in names], jnp.float64)
    hi = jnp.asarray([bounds.get(n, (-jnp.inf, jnp.inf))[1] for n in names], jnp.float64)
    optimiser = optimiser if optimiser is not None else optax.adam(0.1)
    f, theta = objective(scene, diagnostic, names, n_steps, checkpoint=checkpoint,
                         time_average=time_average, margin=margin)
    if init is not None:
        theta = jnp.asarray(np.atleast_1d(np.asarray(init, dtype=float)))
        if theta.shape != (len(names),):
            raise ValueError(f"fit: init={init!r} needs {len(names)} values for {names}")
    if _labels(diagnostic) is not None:
        raise ValueError("fit: one diagnostic (the objective), not a sequence")
    vg = value_and_jacobian(f, "reverse")
    opt_state = optimiser.init(theta)
    rows = []
    for it in range(steps + 1):
        (value, code), grad = vg(theta)
        _raise_on_failure(code, f"fit (iteration {it}, {dict(zip(names, map(float, theta)))})")
        rows.append(dict(iteration=it, **{n: float(t) for n, t in zip(names, theta)}, value=float(value),
                         **{f"grad_{n}": float(g) for n, g in zip(names, grad)}))
        if it == steps:
            break
        updates, opt_state = optimiser.update(grad, opt_state, theta)
        theta = jnp.clip(optax.apply_updates(theta, updates), lo, hi)
    return rows
