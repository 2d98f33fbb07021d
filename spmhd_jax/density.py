"""Density summation with the smoothing length solved together with ρ.

For each particle (Springel & Hernquist 2002; Monaghan 2002; Price 2012 §2.6):

    ρ_a = Σ_b m_b W_ab(h_a)            (self term included)
    h_a = h_fact (m_a/ρ_a)^(1/d)   ⇔   ρ_h(h_a) = m_a (h_fact/h_a)^d

are solved together as the root of ``g(h) = Σ_b m_b W_ab(h) - ρ_h(h)`` by
Newton–Raphson with ``g'(h) = Σ_b m_b ∂W_ab/∂h + d ρ_h/h``, each step limited to
[0.8h, 1.2h] as in Phantom, inside a bracket that falls back to bisection when a
Newton step leaves it.

Stopping rule.  Iteration stops when the last Newton step |Δh|/h < h_tol^(2/3) for
every particle (``step_tolerance``; 2.2e-3 at Phantom's h_tol = 1e-4).  The returned h
is not that step's end point but the root of the sums extrapolated to second order
from the last pass (below), within O((Δh/h)³) ≤ h_tol² of the true root: the accuracy
that Phantom's rule, |Δh|/h < h_tol with the plain Newton update, gives (its error is
the square of the step).  From the continuity-equation guess (``integrate.predicted_h``)
the first step is below 1e-3 everywhere on the 3D Orszag-Tang slab (median 7e-5), so a
step costs one density pass where the rule |Δh|/h < h_tol needed two (a third of the
particles start more than 1e-4 off), and h differs from the two-pass solve by < 1e-9.

The grad-h term is ``Ω_a = 1 - (∂h_a/∂ρ_a) Σ_b m_b ∂W_ab(h_a)/∂h_a`` with
``∂h/∂ρ = -h/(dρ)``, and ρ_a = ρ_h(h_a) (Price 2012 eq. 29).

Gradients: the iteration runs on stop-gradient values and is followed by one
differentiable Newton step from the converged root.  Since g_a depends only on
h_a (not on other particles' h), that step reproduces exactly the implicit-function
derivative ``dh_a = -(∂g_a/∂θ)/g'_a``, so reverse mode needs no unrolled loop.
Ω needs Σ_b m_b ∂W_ab/∂h_a at that differentiable h, with its dependence on θ through
h; the same pass sums ∂²W_ab/∂h_a² at the root h*, and

    Σ_b m_b ∂W_ab(h)/∂h ≈ Σ_b m_b ∂W_ab(h*)/∂h + (h - h*) Σ_b m_b ∂²W_ab(h*)/∂h²

is exact to O((h - h*)²), i.e. to the square of the last Newton step (h_tol^(4/3) or
below, relative), and carries the ∂²ρ_sum/∂h² dh/dθ term.

The sums at h* are not summed again.  Each pass of the iteration sums ∂²W/∂h² too, and
the last one, at h* - δ (δ the last Newton step, |δ| < h_tol^(2/3) h*), gives them at h* by
Taylor's formula,

    ρ_sum(h*) ≈ ρ_sum + δ ∂ρ_sum/∂h + ½ δ² ∂²ρ_sum/∂h²,   ∂ρ_sum/∂h(h*) ≈ ∂ρ_sum/∂h + δ ∂²ρ_sum/∂h²,

to O(δ³) and O(δ²) (relative h_tol² and h_tol^(4/3) or below).  Their derivatives come from
a pass at h* that is traced only when the solve is differentiated (``_sums_at_root``, a
``custom_jvp`` whose primal is the extrapolation and whose jvp is the pass's, values and
tangents: ∂²ρ_sum/∂h², which the extrapolation leaves at h* - δ, an O(δ) error, enters the
derivative of Ω), so a forward solve costs the iteration's passes alone and a
differentiated one one more.  With ``Config.adjoint = 'gather'`` the same pass at h*
gives the values of a differentiated solve and its reverse-mode derivative is a gather
pass (``_sums_at_root_gathered``).
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from .box import Box
from .kernels import Kernel
from .operators import pair_sums, pair_sums_vjp


class Density(eqx.Module):
    h: jnp.ndarray          # converged smoothing length
    rho: jnp.ndarray        # ρ_h(h) = m (h_fact/h)^d
    omega: jnp.ndarray      # grad-h term Ω
    n_iter: jnp.ndarray     # Newton iterations used (scalar)
    converged: jnp.ndarray  # scalar bool: every particle's last step within step_tolerance(h_tol)


def step_tolerance(tol: float) -> float:
    """The largest last Newton step |Δh|/h at which the solve stops, h_tol^(2/3): the
    second-order extrapolation from that pass leaves an error O((Δh/h)³) ≤ h_tol²
    (module docstring)."""
    return tol ** (2.0 / 3.0)


def _sums_pass(kernel: Kernel, ndim: int):
    """The pair function and the self terms of ``_sums`` (``operators.pair_sums``)."""

    def derivatives(r, h_a):
        """(W, ∂W/∂h, ∂²W/∂h²): the second derivative as the h-tangent of the first."""
        (w, _, dwdh), (_, _, d2wdh2) = jax.jvp(lambda s: kernel.w_dw(r, s, ndim), (h_a,), (jnp.ones_like(h_a),))
        return w, dwdh, d2wdh2

    def pair(a, b, nb, params):
        mb = jnp.where(nb.valid, b["m"], 0.0)
        return dict(zip(_SUMS, (mb * di for di in derivatives(nb.r, a["h"])))), {}

    def self_terms(h, m):
        return dict(zip(_SUMS, (m * di for di in derivatives(jnp.zeros_like(h), h))))

    return pair, self_terms


# the three sums of ``_sums``
_SUMS = ("rho", "drho_dh", "d2rho_dh2")


def _sums(h, m, x, idx, length, box: Box, kernel: Kernel, ndim: int):
    """Σ_b m_b W_ab, Σ_b m_b ∂W_ab/∂h_a and Σ_b m_b ∂²W_ab/∂h_a² at h_a, self term
    included, one pass (``idx``: the rows, (N, K); ``length``: the prefixes of the rows
    to visit, or None for the whole rows)."""
    pair, self_terms = _sums_pass(kernel, ndim)
    out = pair_sums(pair, dict(h=h, m=m), None, x, idx, box, self_terms(h, m), length=length)
    return tuple(out[k] for k in _SUMS)


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6, 7))
def _sums_at_root(h, m, x, idx, length, box: Box, kernel: Kernel, ndim: int, extrapolated):
    """``_sums`` at h = h* with the values ``extrapolated`` from the iteration's last pass
    (module docstring) and the derivatives of a pass at h* (traced only when the solve is
    differentiated)."""
    return extrapolated


@_sums_at_root.defjvp
def _sums_at_root_jvp(box, kernel, ndim, primals, tangents):
    h, m, x, idx, length, extrapolated = primals
    dh, dm, dx = tangents[:3]
    return jax.jvp(lambda h, m, x: _sums(h, m, x, idx, length, box, kernel, ndim), (h, m, x), (dh, dm, dx))


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7))
def _sums_at_root_gathered(h, m, x, idx, length, box: Box, kernel: Kernel, ndim: int, extrapolated):
    """``_sums_at_root`` with the reverse-mode derivative of the pass at h* as a gather pass
    (``operators.pair_sums_vjp``; Config.adjoint = 'gather').  Differentiated, its values
    are the pass's at h*, as ``_sums_at_root``'s are under its jvp (∂²ρ_sum/∂h² at h*, not
    at the last pass's h, enters the derivative of Ω)."""
    return extrapolated


def _sums_at_root_fwd(h, m, x, idx, length, box, kernel, ndim, extrapolated):
    return _sums(h, m, x, idx, length, box, kernel, ndim), (h, m, x, idx, length)


def _sums_at_root_bwd(box, kernel, ndim, res, ct):
    h, m, x, idx, length = res
    pair, self_terms = _sums_pass(kernel, ndim)
    ct = dict(zip(_SUMS, ct))
    d_f, _, d_x = pair_sums_vjp(pair, dict(h=h, m=m), None, x, idx, box, ct, length=length)
    _, self_vjp = jax.vjp(self_terms, h, m)
    d_h, d_m = self_vjp(ct)
    return d_f["h"] + d_h, d_f["m"] + d_m, d_x, None, None, None


_sums_at_root_gathered.defvjp(_sums_at_root_fwd, _sums_at_root_bwd)


def _residual(h, m, hfact, rho_sum, drho_dh, ndim):
    """g(h) and g'(h) of the module docstring from the sums at h."""
    rho_h = m * (hfact / h) ** ndim
    return rho_sum - rho_h, drho_dh + ndim * rho_h / h


def solve_density(h0, m, hfact, x, idx, box: Box, kernel: Kernel, ndim: int, tol: float,
                  max_iter: int, length=None, adjoint="autodiff") -> Density:
    """Solve for (h, ρ, Ω) starting from the guess ``h0`` (see module docstring).

    ``x`` (N, d) positions, ``idx`` (N, K) neighbour rows covering R max(h_a, h_b);
    ``length``: (N,) prefixes of the rows that hold those pairs at every h the solve
    visits (``NeighbourSearch.support_prefix``; the caller checks that they did, see
    ``integrate.locate``), or None for the whole rows.  ``adjoint`` (``Config.adjoint``):
    how reverse mode differentiates the pass at the root, JAX's own transpose of its
    tangent ('autodiff', forward and reverse mode) or a gather pass ('gather', reverse
    mode only; ``operators.pair_sums``).
    """
    h0 = jax.lax.stop_gradient(h0)
    step = step_tolerance(tol)
    m_s, hfact_s, x_s = (jax.lax.stop_gradient(a) for a in (m, hfact, x))

    def cond(carry):
        it, done = carry[3:5]
        return (it < max_iter) & ~jnp.all(done)

    def body(carry):
        h, lo, hi, it, done = carry[:5]
        sums = _sums(h, m_s, x_s, idx, length, box, kernel, ndim)
        g, dg = _residual(h, m_s, hfact_s, sums[0], sums[1], ndim)
        # g < 0 ⇔ h below the root (ρ_h falls faster than ρ_sum as h grows)
        lo = jnp.where(g < 0, h, lo)
        hi = jnp.where(g > 0, h, hi)
        h_new = h - g / jnp.where(dg > 0, dg, 1.0)
        h_new = jnp.clip(h_new, 0.8 * h, 1.2 * h)
        bisect = jnp.where(jnp.isfinite(hi), 0.5 * (lo + hi), 1.2 * h)
        bad = (dg <= 0) | (h_new < lo) | (h_new > hi) | ~jnp.isfinite(h_new)
        h_new = jnp.where(bad, bisect, h_new)
        conv = jnp.abs(h_new - h) < step * h
        h_new = jnp.where(done, h, h_new)
        # the sums of this pass and the h they were taken at
        return h_new, lo, hi, it + 1, done | conv, h, sums

    zero = jnp.zeros_like(h0)
    init = (h0, zero, jnp.full_like(h0, jnp.inf), jnp.asarray(0), jnp.zeros(h0.shape, bool), h0,
            (zero, zero, zero))
    h_it, _, _, n_iter, done, h_last, (rs, dr, d2r) = jax.lax.while_loop(cond, body, init)
    h_star = jax.lax.stop_gradient(h_it)
    # the sums at h* from the last pass, at h* - delta (module docstring)
    delta = h_star - h_last
    extrapolated = (rs + delta * (dr + 0.5 * delta * d2r), dr + delta * d2r, d2r)

    # one differentiable Newton step from the root: value unchanged to O(tol²),
    # derivative = implicit-function derivative
    at_root = _sums_at_root_gathered if adjoint == "gather" else _sums_at_root
    rho_sum, drho_dh_star, d2rho_dh2 = at_root(h_star, m, x, idx, length, box, kernel, ndim, extrapolated)
    g, dg = _residual(h_star, m, hfact, rho_sum, drho_dh_star, ndim)
    h = h_star - g / dg
    # Σ m ∂W/∂h at the differentiable h, to first order about h* (module docstring)
    drho_dh = drho_dh_star + d2rho_dh2 * (h - h_star)
    rho = m * (hfact / h) ** ndim
    omega = 1.0 + h * drho_dh / (ndim * rho)
    return Density(h=h, rho=rho, omega=omega, n_iter=n_iter, converged=jnp.all(done))
