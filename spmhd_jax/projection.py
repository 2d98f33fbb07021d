"""Projection divergence cleaning (Brackbill & Barnes 1980; in SPMHD Price & Monaghan
2005, compared with hyperbolic/parabolic cleaning by Tricco & Price 2012).

Given a field B*, solve a Poisson equation and subtract the gradient,

    ∇²φ = ∇·B*,      B = B* - ∇φ,

with the discrete pair whose composition is the Laplacian solved: ∇·B by the
difference estimate the code measures (``Rates.divB``, the ε_divB diagnostic),

    D(B)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (B_a - B_b)·r̂_ab F_ab(h_a),

and ∇φ by the symmetric estimate of the cleaning term ∇ψ,

    G(φ)_a = ρ_a Σ_b m_b [φ_a F_ab(h_a)/(Ω_a ρ_a²) + φ_b F_ab(h_b)/(Ω_b ρ_b²)] r̂_ab,

so that L = D∘G and D(B) = D(B*) - L φ.  In the volume-weighted inner products

    <f, g> = Σ_a V_a f_a g_a,   <A, C> = Σ_a V_a A_a·C_a,   V_a = m_a/ρ_a,

the pair sums give <f, D(A)> = -<G(f), A> (swap a and b: r̂_ba = -r̂_ab, and the list
holds every pair both ways), so <f, L g> = -<G f, G g>: -L is symmetric positive
semi-definite.  With S = diag(√V_a) and ψ = S φ the system is symmetric in the plain
dot product, A ψ = b with A = -S L S⁻¹, b = -S D(B*).

The solve.  D and G are applied from their pair weights (``PairWeights``), computed once
per projection at the fixed positions, ρ, h and Ω: each CG iteration is then gathers and
multiply-adds over the rows' slots, with no kernel evaluation or distance (several
times cheaper than the two pair loops: ``docs/performance.md``).  The iterations apply
A from a copy of the weights scaled by S (``_scaled``), in float32 for a float64 state
(``mixed``: half the bytes per iteration, 1.7-2x faster on the CPU), the residual
replaced by the float64 one b - A ψ at every tenfold fall and at the stop ("reliable
updates", ``_pcg``), so that CG stops on the float64 residual at any ``tol``.  Where the
weights would take more than ``WEIGHTS_BUDGET`` bytes, D and G run as pair loops.  CG
(``solve``, a loop of its own under ``lax.custom_linear_solve``) is preconditioned by
the diagonal of A (Jacobi; the exact diagonal of L, ``PairWeights``), with ``exact=True``
deflated by the constant (below), starts from ψ = 0 or from a guess (``phi0``) and
stops at the first of: the relative residual ``tol``; the practical floor
‖D(B)‖_V ≤ ``eps_tol`` ‖|B|/h‖_V, a volume-weighted ε = h|∇·B|/|B| below ``eps_tol``
(0: off); the round-off floor (``ROUNDOFF``), which the zero field and a field
divergence-free to round-off meet at once.  The CG residual is S D(B): ``tol`` is the
reduction of ‖D(B)‖_V = (Σ_a V_a (∇·B)_a²)^½ (of its non-uniform part by default,
below).

What limits CG is not the smooth modes.  D∘G composes two first-derivative estimates,
and like the wide-stencil Laplacian of central differences it nearly annihilates the
grid-scale modes: on a lattice the symbol of G, Σ_b sin(k·r_b) ∇W(r_b), vanishes at every
corner k ∈ πZ^d of the Brillouin zone, not only at k = 0, and stays small along the
lines k_x = π/Δx and k_y = π/Δy (the kernel's transform at the grid's Nyquist frequency
is small), so the near-null modes are a grid-scale sign pattern times an envelope that
is smooth across the lines only.  On the evolved 24² Orszag-Tang particles 30 % of the
eigenvalues of A lie below the lowest smooth mode (0.05 to 37 against 4π² = 39.5, the
largest 467); on the 128² field at t = 0.1, 300 of them (0.06 to 18.6, the largest
about 14000).  The right-hand side has little weight on them (|b_k| ≤ √λ_k ‖B*‖_V, as
D = -Gᵀ), except the constant's mode (below), so a loose ``tol`` or ``eps_tol`` is
reached much sooner than a tight one.  A coarse space of smooth functions (bilinear
hats; constants or linear functions on cells) does not lower the iteration count, and
one that captures the near-null modes has to be about as large as N/2 (the lowest 400
eigenvectors restricted to 4x4-particle cells: 8 of 16 functions per cell); block-Jacobi
on k-d cells of 64 particles, two staggered partitions, halves the iterations but its
blocks cost more to build and invert than it saves (``docs/performance.md``).

The constant.  range(L) = range(D) = (ker G)^⊥, so b is always in range(A); but the
constant is not in ker G: G(1) is the E_0 error of the symmetric estimate, zero on a
lattice and small on any well-ordered particle set, while <1, D(B*)> = Σ_a V_a (∇·B*)_a
is not (the difference estimate has no discrete Gauss theorem; on the Orszag-Tang
particles it is 13–30 % of ‖D(B*)‖).  Removing that volume integral needs φ ∝ 1 with
amplitude <1, D B*>/|G(1)|², i.e. the large-scale field G(1) subtracted from B: the
exact solution of D(B) = 0 (``exact=True``) took 25 % of E_mag out of the 2D
Orszag-Tang field (32², one step after the lattice start, |G(1)|_V = 0.012) and 1.5 %
ten steps later, where the projection below takes 2e-6.  By default (``exact=False``)
the constant is deflated: φ and b are restricted to zero volume-weighted mean (in ψ,
orthogonal to S·1, with the projector applied on both sides of A so that A stays
symmetric), which is the orthogonal projection of B* onto the fields whose D(B) is
uniform.  All its non-uniform part is removed (to ``tol``); its volume mean, which no
field near B* can remove, is left.  On a lattice G(1) = 0, <1, D(B*)> = 0, and the two
coincide (the divergence-advection blob: ‖D(B)‖ falls from 0.23 to 2e-11 either way).
With ``exact=True`` the constant's mode is A's smallest eigenvalue (|G(1)|²_V/V for
S·1 itself, 0.4 on the 128² field against 0.06 for the mode) and holds 9 % of b there,
the uniform part of ∇·B; CG is deflated by S·1 (Saad et al. 2000: the start solves
for it, and the search directions are kept A-orthogonal to it), which takes the
iterations to 10⁻³ from 536 to 370 (in a float64 prototype without Jacobi, 642 → 421;
the exact eigenvector gives 215, the lowest ten 89).

Energy.  B = B* - G(φ) is the <,>-orthogonal projection of B* onto the constraint set
(D(B) = 0, or D(B) uniform: the adjoint of the constraint operator is then -G on
mean-free φ), hence

    E_mag(B*) = E_mag(B) + E_mag(G φ),   E_mag(B) = Σ_a m_a |B_a|²/(2 μ0 ρ_a),

to the solver's tolerance: the magnetic energy, the squared norm <B, B>/(2μ0) of this
inner product, never grows (in the unweighted Σ|B|² it need not hold).

Only the first ``ndim`` components of B enter D and are corrected (2.5D fields keep
their B_z).  ``State.B`` is the physical field whichever variable the induction
equation evolves (B/ρ or B); ``fluid_state`` receives its evolved form.  The cleaning
field ψ/c_h is reset to zero by default (it carries only the past ∇·B, and -∇ψ would
put a divergence back).  Derivatives: the solve differentiates by the implicit-function
theorem (``lax.custom_linear_solve``: a second CG solve, with the same floors), so
``jax.grad`` of any function of the projected field is exact when both solves converge.
"""
from __future__ import annotations

import dataclasses
import math
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp

from . import integrate, operators
from .carry import Carry
from .config import Config, Params
from .neighbours import NeighbourList
from .physics import mhd
from .rates import Fluid, fluid_state
from .state import State

# CG also stops at ‖D(B)‖_V ≤ ROUNDOFF ε_mach ‖|B*|/h‖_V, the round-off level of the pair
# sums: a field divergence-free to round-off (the lattice Orszag-Tang field, ‖D(B*)‖_V
# ~ ε_mach |B|/h) is left unchanged instead of CG chasing round-off (without the floor
# CG drives such a field away from zero divergence and raises E_mag)
ROUNDOFF = 100.0

# mixed-precision CG: the recursive residual is replaced by the true one each time it has
# fallen by this factor below the last true one (``_pcg``)
RELIABLE = 0.1


class ProjectionInfo(eqx.Module):
    """What one projection did.  ∇·B is the difference estimate; ‖f‖ = (Σ V f²/Σ V)^½ the
    volume-weighted rms; ε = h|∇·B|/|B| per particle; E_mag = Σ m |B|²/(2μ0ρ)."""

    residual: jnp.ndarray        # the CG relative residual, recomputed: ‖D(B) - <D(B)>‖/‖D(B*) - <D(B*)>‖
                                 # (<·> the volume mean), or ‖D(B)‖/‖D(B*)‖ with exact=True
    divB_before: jnp.ndarray     # ‖D(B*)‖
    divB_after: jnp.ndarray      # ‖D(B)‖ (its uniform part included)
    eps_mean_before: jnp.ndarray
    eps_mean_after: jnp.ndarray
    eps_max_before: jnp.ndarray
    eps_max_after: jnp.ndarray
    E_mag_before: jnp.ndarray
    E_mag_after: jnp.ndarray
    iterations: jnp.ndarray      # CG iterations
    phi: jnp.ndarray             # (N,) the potential φ, B = B* - G(φ) (the ``phi0`` of the next projection)


def difference_divergence(B_t, m, x, nl_idx, fluid: Fluid, config: Config):
    """D(B)_a = -(1/(Ω_a ρ_a)) Σ_b m_b (B_a - B_b)·r̂_ab F_ab(h_a), ``B_t`` component-major
    (d, N) (``operators.difference_divergence``; the estimate ``compute_rates`` stores as
    ``Rates.divB``)."""
    return operators.difference_divergence(B_t, m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, config)


def symmetric_gradient(phi, m, x, nl_idx, fluid: Fluid, config: Config):
    """G(φ)_a = ρ_a Σ_b m_b [φ_a F_ab(h_a)/(Ω_a ρ_a²) + φ_b F_ab(h_b)/(Ω_b ρ_b²)] r̂_ab,
    component-major (d, N) (``operators.symmetric_gradient``; the estimate of ∇ψ in the
    cleaning term)."""
    return operators.symmetric_gradient(phi, m, x, nl_idx, fluid.h, fluid.omega, fluid.rho, config)


def laplacian(phi, m, x, nl_idx, fluid: Fluid, config: Config):
    """L φ = D(G(φ)), the Laplacian of the Poisson problem the projection solves."""
    return difference_divergence(symmetric_gradient(phi, m, x, nl_idx, fluid, config), m, x, nl_idx, fluid, config)


def laplacian_diagonal(m, x, nl_idx, fluid: Fluid, config: Config):
    """The diagonal of L = D∘G, (N,), in one neighbour pass (``PairWeights``' formula:
    L_aa = -|Σ_b w_ab|² - V_a Σ_b |w_ab|²/V_b, w_ab = m_b F_ab(h_a) r̂_ab/(Ω_a ρ_a))."""
    d, kernel = config.ndim, config.kernel_fn
    vol = m / fluid.rho

    def body(c, nb, a):
        w = (operators.gather(m, nb.j) * kernel.dw_dr(nb.r, a["h"], d)) * nb.rhat
        return dict(w=c["w"] + w, q=c["q"] + operators.dot(w, w) / operators.gather(vol, nb.j))

    c0 = dict(w=jnp.zeros((d,) + m.shape, m.dtype), q=jnp.zeros_like(m))
    c = operators.blocked_neighbour_loop(x, nl_idx, config.box, body, c0, dict(h=fluid.h))
    scale = 1.0 / (fluid.omega * fluid.rho)
    return -(scale * scale) * (operators.dot(c["w"], c["w"]) + vol * c["q"])


class PairWeights(eqx.Module):
    """The pair weights of D and G at fixed positions, ρ, h and Ω, slot-major (slot k of
    every row at once), with which D and G are gathers and multiply-adds:

        w_ak  = m_b F_ab(h_a) r̂_ab/(Ω_a ρ_a),              b = j_ak,
        wb_ak = ρ_a m_b F_ab(h_b) r̂_ab/(Ω_b ρ_b²),

        D(A)_a = Σ_k w_ak·(A_b - A_a) = Σ_k w_ak·A_b - (Σ_k w_ak)·A_a,
        G(φ)_a = (Σ_k w_ak) φ_a + Σ_k wb_ak φ_b

    (the a-side weight of G is D's weight: ρ_a m_b F_ab(h_a)/(Ω_a ρ_a²) = m_b F_ab(h_a)/(Ω_a ρ_a)).
    Padding slots hold the particle itself and zero weights.  The sums run over the slots
    up to the last with a non-zero weight in some row (``count``; the rows' entries inside
    the supports come first, ``neighbours``: in 2D Orszag-Tang 22 of 37).

    The diagonal of L = D∘G.  φ = e_a (1 at a, 0 elsewhere): G(e_a)_a = Σ_k w_ak, and at a
    neighbour b of a, G(e_a)_b = wb at b's slot of a = ρ_b m_a F_ab(h_a) r̂_ba/(Ω_a ρ_a²)
    = -(V_a/V_b) w_ab (V = m/ρ; the list holds every pair inside a support both ways).  So

        L_aa = -(Σ_k w_ak)·G(e_a)_a + Σ_k w_ak·G(e_a)_b = -|Σ_k w_ak|² - V_a Σ_k |w_ak|²/V_b,

    negative (``laplacian_diagonal`` computes it in a pair loop where no weights are kept).

    Memory: 2 K d N floats of the state's precision and K N int32, e.g. 21 MB at 128² in
    2D (K = 37), and the scaled copy the iterations apply (``_scaled``; float32: 32 MB in
    all, ``weights_bytes``); ``solve`` keeps them only below ``WEIGHTS_BUDGET``."""

    j: jnp.ndarray       # (K, N) int32: b = j_ak (a itself for padding)
    w: jnp.ndarray       # (K, d, N)
    w_b: jnp.ndarray     # (K, d, N)
    w_sum: jnp.ndarray   # (d, N): Σ_k w_ak
    count: jnp.ndarray   # 1 + the last slot with a non-zero weight in some row (the later ones are skipped)


# the pair weights are kept when they take at most this many bytes (``weights_bytes``);
# above it D and G are evaluated by their pair loops (two per CG iteration)
WEIGHTS_BUDGET = 512 * 2**20


def weights_bytes(n: int, capacity: int, ndim: int, dtype, mixed: bool = True) -> int:
    """Bytes that ``solve`` holds for the pair weights of n particles, rows of ``capacity``
    slots: ``PairWeights`` in ``dtype`` and the scaled copy the iterations apply (``_scaled``;
    float32 with ``mixed`` and float64 weights)."""
    size = jnp.dtype(dtype).itemsize
    copy = 4 if mixed and size == 8 else size
    return capacity * n * (2 * ndim * (size + copy) + 4)


def pair_weights(m, x, nl_idx, fluid: Fluid, config: Config) -> PairWeights:
    """``PairWeights`` of D and G (differentiable in m, x, ρ, h, Ω): one ``lax.scan`` over
    the slots, whose stacked outputs are the weights (1D gathers: ``operators.gather``)."""
    d, kernel = config.ndim, config.kernel_fn
    c_a = 1.0 / (fluid.omega * fluid.rho)
    c_b = 1.0 / (fluid.omega * fluid.rho * fluid.rho)

    def slot(w_sum, col):
        nb = operators.slot_pairs(x, col[:, None], config.box)
        j, r, rhat = nb.j[0], nb.r[0], nb.rhat[:, 0]
        g = lambda f: operators.gather(f, j)
        m_b = g(m)
        w = (m_b * kernel.dw_dr(r, fluid.h, d) * c_a) * rhat
        w_b = (fluid.rho * m_b * kernel.dw_dr(r, g(fluid.h), d) * g(c_b)) * rhat
        return w_sum + w, (j, w, w_b, jnp.any((w != 0) | (w_b != 0)))

    # Σ_k w_ak and the slots in use accumulated in the scan (a reduction of the stacked
    # weights afterwards costs several times the scan on the CPU)
    w_sum, (j, w, w_b, used) = jax.lax.scan(slot, jnp.zeros((d,) + m.shape, m.dtype), nl_idx.T)
    capacity = nl_idx.shape[1]
    used = jax.lax.stop_gradient(used)
    count = jnp.max(jnp.where(used, jnp.arange(1, capacity + 1, dtype=jnp.int32), 0))
    return PairWeights(j=j, w=w, w_b=w_b, w_sum=w_sum, count=count)


def _slot_sum(wts: PairWeights, term, init, fast=False):
    """init + Σ_k term(k) over the first ``wts.count`` slots: a static loop whose later slots
    are skipped by ``lax.cond`` (differentiable and transposable), or with ``fast`` a loop of
    ``count`` trips (a while loop: for the CG iterations, which are not differentiated)."""
    if fast:
        return jax.lax.fori_loop(0, wts.count, lambda k, c: c + term(k), init)

    def slot(k, c):
        return jax.lax.cond(k < wts.count, lambda c: c + term(k), lambda c: c, c)

    return jax.lax.fori_loop(0, wts.j.shape[0], slot, init)


def weighted_divergence(wts: PairWeights, A_t, fast=False):
    """D(A) from the pair weights, ``A_t`` component-major (d, N)."""
    d = wts.w.shape[1]

    def term(k):
        j, w = wts.j[k], wts.w[k]
        return sum(w[i] * operators.gather(A_t[i], j) for i in range(d))

    return _slot_sum(wts, term, -operators.dot(wts.w_sum, A_t), fast)


def weighted_gradient(wts: PairWeights, phi, fast=False):
    """G(φ) from the pair weights, component-major (d, N)."""
    return _slot_sum(wts, lambda k: wts.w_b[k] * operators.gather(phi, wts.j[k]), wts.w_sum * phi, fast)


def weighted_diagonal(wts: PairWeights, vol):
    """The diagonal of L = D∘G from the pair weights (``PairWeights``), V = m/ρ."""
    q = _slot_sum(wts, lambda k: operators.dot(wts.w[k], wts.w[k]) / operators.gather(vol, wts.j[k]),
                  jnp.zeros_like(vol))
    return -(operators.dot(wts.w_sum, wts.w_sum) + vol * q)


def _scaled(wts: PairWeights, s, dtype) -> tuple[PairWeights, PairWeights]:
    """The pair weights of -S D and G S⁻¹ (so that A ψ = (-S D)(G S⁻¹ ψ), no scaling left
    in the iterations), in ``dtype``: D's weights w and Σ w times -s_a; G's diagonal
    weight Σ w over s_a and its neighbour weights w_b over s_b."""
    cast = lambda a: a.astype(dtype)
    s_j = operators.gather(s, wts.j)                         # (K, N)
    div = PairWeights(j=wts.j, w=cast(-s * wts.w), w_b=None, w_sum=cast(-s * wts.w_sum), count=wts.count)
    grad = PairWeights(j=wts.j, w=None, w_b=cast(wts.w_b / s_j[:, None]), w_sum=cast(wts.w_sum / s),
                       count=wts.count)
    return div, grad


def _pcg(A, b, x0, r0, M, tol, atol, maxiter, A_true=None, w=None, Aw=None):
    """Preconditioned CG from x0 (residual r0 = b - A x0), stopping at ‖r‖ ≤ max(tol ‖b‖, atol)
    or after ``maxiter`` iterations; returns (x, iterations).

    ``w``, ``Aw`` (= A w): CG deflated by w (Saad et al. 2000): the search directions are
    kept A-orthogonal to w, z ← z - w (Aw·z)/(w·Aw), so that w·r stays 0 (x0 must make
    w·r0 = 0).  ``A_true``: the operator whose system is solved when ``A`` is a cheaper,
    less precise copy of it (the float32 pair weights); then the recursive residual is
    replaced by the true one, b - A_true x ("reliable updates", Sleijpen & van der Vorst
    1996), each time it has fallen by ``RELIABLE`` below the last true one and when it
    meets the stopping bound, so that CG stops on the true residual.  (On the 128²
    Orszag-Tang field, exact=True, CG takes 370 iterations to 1e-3 against 367 in float64,
    and 2529 to 1e-10 against 2515; on the 24² one 96 to 1e-3 as in float64, 379 to 1e-10
    against 320: the replaced residuals cost some of CG's superlinear convergence.)"""
    vdot = lambda u, v: jnp.sum(u * v)
    atol2 = jnp.maximum(tol * tol * vdot(b, b), atol * atol)
    if w is None:
        project = lambda z: z
    else:
        wAw = vdot(w, Aw)
        project = lambda z: z - w * (vdot(Aw, z) / jnp.where(wAw > 0, wAw, 1.0))

    def cond(v):
        *_, k, rr, _ = v
        return (rr > atol2) & (k < maxiter)

    def body(v):
        x, r, gamma, p, k, rr, rr_true = v
        Ap = A(p)
        alpha = gamma / vdot(p, Ap)
        x, r = x + alpha * p, r - alpha * Ap
        rr = vdot(r, r)
        if A_true is not None:
            refresh = (rr <= atol2) | (rr < RELIABLE * RELIABLE * rr_true)
            r = jax.lax.cond(refresh, lambda: b - A_true(x), lambda: r)
            rr = jnp.where(refresh, vdot(r, r), rr)
            rr_true = jnp.where(refresh, rr, rr_true)
        z = project(M(r))
        gamma_new = vdot(r, z)
        return x, r, gamma_new, z + (gamma_new / gamma) * p, k + 1, rr, rr_true

    z0 = project(M(r0))
    rr0 = vdot(r0, r0)
    x, *_, k, _, _ = jax.lax.while_loop(cond, body, (x0, r0, vdot(r0, z0), z0, jnp.asarray(0, jnp.int32),
                                                     rr0, rr0))
    return x, k


def solve(m, x, nl_idx, fluid: Fluid, config: Config, tol, maxiter, exact=False, phi0=None, eps_tol=0.0,
          mixed=True):
    """B = B* - G(φ) with L φ = D(B*) solved by preconditioned CG (module docstring);
    B* = ``fluid.B``.

    ``exact`` False: φ and the right-hand side restricted to zero volume-weighted mean
    (D(B) is left uniform); True: D(B) = 0, CG deflated by the constant.  ``phi0``: a
    guess for φ (None: 0), scaled by the factor that minimises the initial error's energy
    norm (one more operator application), so the start is never further from ψ in that
    norm than ψ = 0; the iterations can still grow where its error lies in the slowly
    converging modes.  ``eps_tol``: CG also stops at ‖D(B)‖_V ≤ eps_tol ‖|B|/h‖_V (module
    docstring).  ``mixed``: with float64 pair weights, the CG iterations apply A with
    float32 copies of them, the true residual recomputed in float64 (``_pcg``).  Returns
    (B (N, 3), φ (N,), D(B*), D(B), CG iterations).  Traceable and differentiable; ``tol``,
    ``maxiter``, ``exact`` and ``eps_tol`` may be traced (a Python bool ``exact`` leaves
    the other mode's projections out of the iterations)."""
    d = config.ndim
    vol = m / fluid.rho
    s = jnp.sqrt(vol)
    u = s / jnp.sqrt(jnp.sum(s * s))            # S·1 normalised: the constant, in ψ = S φ
    if isinstance(exact, bool):
        deflate = None if exact else 1.0        # mean-free: the constant projected out
    else:
        deflate = jnp.where(exact, 0.0, 1.0)
    mean_free = (lambda v: v) if deflate is None else (lambda v: v - (deflate * jnp.dot(u, v)) * u)
    n, capacity = nl_idx.shape
    A_lo = None
    if weights_bytes(n, capacity, d, m.dtype, mixed) <= WEIGHTS_BUDGET:
        wts = pair_weights(m, x, nl_idx, fluid, config)
        div = lambda B_t: weighted_divergence(wts, B_t)
        grad = lambda phi: weighted_gradient(wts, phi)
        diag = weighted_diagonal(wts, vol)
        # the iterations apply A = (-S D)(G S⁻¹) from pre-scaled weights, over the used
        # slots only (the same sums; not differentiated), in float32 with ``mixed``
        lo = jnp.float32 if mixed and m.dtype == jnp.float64 else m.dtype
        div_it, grad_it = _scaled(*jax.lax.stop_gradient((wts, s)), lo)
        scaled = lambda psi: weighted_divergence(div_it, weighted_gradient(grad_it, psi.astype(lo), True),
                                                 True).astype(m.dtype)
        if lo == m.dtype:
            laplacian_fast = scaled
        else:
            laplacian_fast = lambda psi: -s * weighted_divergence(wts, weighted_gradient(wts, psi / s, True), True)
            A_lo = lambda p: mean_free(scaled(p))
    else:
        div = lambda B_t: difference_divergence(B_t, m, x, nl_idx, fluid, config)
        grad = lambda phi: symmetric_gradient(phi, m, x, nl_idx, fluid, config)
        diag = laplacian_diagonal(m, x, nl_idx, fluid, config)
        laplacian_fast = lambda psi: -s * div(grad(psi / s))
    div0 = div(fluid.B.T[:d])
    B_h = jax.lax.stop_gradient(jnp.sqrt(jnp.sum(fluid.B * fluid.B, axis=1)) * s / fluid.h)
    floor = jnp.maximum(ROUNDOFF * jnp.finfo(m.dtype).eps, eps_tol) * jnp.sqrt(jnp.sum(B_h * B_h))
    # Jacobi: A = -S L S⁻¹ has the diagonal -L_aa (> 0 wherever a has a neighbour in its support)
    inv_diag = jax.lax.stop_gradient(jnp.where(diag < 0, -1.0 / jnp.where(diag < 0, diag, -1.0), 0.0))
    precondition = lambda r: mean_free(inv_diag * r)      # r is mean-free already
    A = lambda p: mean_free(-s * div(grad(mean_free(p) / s)))
    b = mean_free(-s * div0)
    # the operators the solves iterate with: A, the matvec custom_linear_solve passes (and
    # differentiates), evaluated the fast way, and its float32 copy (the solves' vectors
    # stay mean-free, so the projection is needed after the operator only)
    A_fast = lambda p: mean_free(laplacian_fast(p))
    A_iter, A_true = (A_fast, None) if A_lo is None else (A_lo, A_fast)
    # exact=True: CG deflated by the constant, the slowest mode of A (the eigenvalue of
    # S·1 is |G(1)|²_V/V, G(1) the zeroth-order error of the symmetric estimate); the
    # mean-free system is solved orthogonally to it, and nothing is deflated
    if deflate is None:
        w = jax.lax.stop_gradient(u)
        Aw = jax.lax.stop_gradient(A_fast(u))
    elif isinstance(deflate, float):
        w = Aw = None
    else:
        w = jax.lax.stop_gradient((1.0 - deflate) * u)
        Aw = jax.lax.stop_gradient((1.0 - deflate) * A_fast(u))

    def pcg(rhs, x0, r0):
        if w is not None:
            wAw = jnp.dot(w, Aw)
            c = jnp.dot(w, r0) / jnp.where(wAw > 0, wAw, 1.0)
            x0, r0 = x0 + c * w, r0 - c * Aw
        return _pcg(A_iter, rhs, x0, r0, precondition, tol, floor, maxiter, A_true, w, Aw)

    def forward(_, rhs):
        if phi0 is None:
            return pcg(rhs, jnp.zeros_like(rhs), rhs)
        guess = jax.lax.stop_gradient(mean_free(s * phi0))
        A_guess = A_fast(guess)
        q = jnp.dot(guess, A_guess)
        scale = jnp.where(q > 0, jnp.dot(rhs, guess) / jnp.where(q > 0, q, 1.0), 0.0)
        return pcg(rhs, scale * guess, rhs - scale * A_guess)

    def adjoint(_, rhs):
        # the same floor: a cotangent at round-off level (E_mag is stationary at the projection,
        # so its cotangent is) is not chased
        return pcg(rhs, jnp.zeros_like(rhs), rhs)

    psi, iterations = jax.lax.custom_linear_solve(A, b, forward, adjoint, symmetric=True, has_aux=True)
    phi = mean_free(psi) / s
    B = fluid.B - jnp.pad(grad(phi).T, ((0, 0), (0, 3 - d)))
    return B, phi, div0, div(B.T[:d]), iterations


def _info(state: State, fluid: Fluid, B, div0, div1, params: Params, exact, iterations, phi) -> ProjectionInfo:
    vol = state.m / fluid.rho
    norm = lambda f: jnp.sqrt(jnp.sum(vol * f * f) / jnp.sum(vol))
    dev = lambda f: f - jnp.where(exact, 0.0, jnp.sum(vol * f) / jnp.sum(vol))

    def eps(Bf, div):
        Bmag = jnp.sqrt(jnp.sum(Bf * Bf, axis=1))
        e = jnp.where(Bmag > 0, fluid.h * jnp.abs(div) / jnp.where(Bmag > 0, Bmag, 1.0), 0.0)
        return jnp.mean(e), jnp.max(e)

    e_mag = lambda Bf: jnp.sum(vol * jnp.sum(Bf * Bf, axis=1)) / (2 * params.mu0)
    (mean0, max0), (mean1, max1) = eps(fluid.B, div0), eps(B, div1)
    r0 = norm(dev(div0))
    return ProjectionInfo(residual=norm(dev(div1)) / jnp.where(r0 > 0, r0, 1.0), divB_before=norm(div0),
                          divB_after=norm(div1), eps_mean_before=mean0, eps_mean_after=mean1,
                          eps_max_before=max0, eps_max_after=max1, E_mag_before=e_mag(fluid.B),
                          E_mag_after=e_mag(B), iterations=iterations, phi=phi)


def _projected(state: State, fluid: Fluid, nl_idx, params, config, tol, maxiter, exact, reset_psi, phi0, eps_tol):
    """The projected State and its ProjectionInfo; ``fluid`` holds ρ, h, Ω at the state's
    positions, and the field B* = ``state.B`` is projected."""
    fluid = eqx.tree_at(lambda f: f.B, fluid, state.B)
    B, phi, div0, div1, iterations = solve(state.m, state.x, nl_idx, fluid, config, tol, maxiter, exact, phi0,
                                           eps_tol)
    psi = None if state.psi is None else jnp.where(reset_psi, 0.0, state.psi)
    new = dataclasses.replace(state, B=B, psi=psi)
    return new, _info(state, fluid, B, div0, div1, params, exact, iterations, phi)


def check_options(config: Config, tol=1e-10, maxiter=None, eps_tol=0.0, phi0=None, n=None, exact=False,
                  reset_psi=True):
    """A one-line ValueError naming the first of ``project``'s options that is not valid
    for ``config`` (``phi0`` is checked against ``n`` particles)."""
    if not isinstance(config, Config) or not config.mhd:
        got = "mhd=False" if isinstance(config, Config) else type(config).__name__
        raise ValueError(f"projection: config must be a Config with mhd=True (got {got}): there is no field to project")
    if config.potential_field:
        raise ValueError(f"projection: Config.induction={config.induction!r} derives B from potentials; "
                         "its field is not evolved, so there is nothing to project (project a 'B/rho' or 'B' run)")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or not 0.0 < tol < 1.0:
        raise ValueError(f"projection: tol={tol!r} must be a number in (0, 1)")
    if maxiter is not None and (isinstance(maxiter, bool) or not isinstance(maxiter, int) or maxiter < 1):
        raise ValueError(f"projection: maxiter={maxiter!r} must be a positive int or None (10 N)")
    if isinstance(eps_tol, bool) or not isinstance(eps_tol, (int, float)) or not 0.0 <= eps_tol < math.inf:
        raise ValueError(f"projection: eps_tol={eps_tol!r} must be a finite number >= 0")
    for name, value in (("exact", exact), ("reset_psi", reset_psi)):
        if not isinstance(value, bool):
            raise ValueError(f"projection: {name}={value!r} must be True or False")
    if phi0 is not None and tuple(jnp.shape(phi0)) != (n,):
        raise ValueError(f"projection: phi0 has shape {tuple(jnp.shape(phi0))}, expected ({n},): one φ per particle")


@partial(jax.jit, static_argnames=("config", "exact"))
def _project_state(state, params, nl, config, tol, maxiter, exact, reset_psi, phi0, eps_tol):
    nl, _, dens, stale, _ = integrate.locate(state.x, state.h, state.m, nl, config, params)
    fluid = fluid_state(state.u, mhd.to_evolved(state.B, dens.rho, config.induction), dens, config, params)
    new, info = _projected(eqx.tree_at(lambda s: s.h, state, dens.h), fluid, nl.idx, params, config, tol,
                           maxiter, exact, reset_psi, phi0, eps_tol)
    return new, info, dens.converged & ~stale & ~nl.overflow


def project(state: State, params: Params, config: Config, nl: NeighbourList | None = None, *,
            tol: float = 1e-10, maxiter: int | None = None, exact: bool = False, reset_psi: bool = True,
            phi0=None, eps_tol: float = 0.0):
    """Project ``state.B``: B = B* - G(φ) with D(G(φ)) = D(B*), φ of zero volume mean
    (``exact=True``: φ unrestricted, D(B) = 0; module docstring).  Returns
    (State, ProjectionInfo).

    ρ, h and Ω are solved at the state's positions on the neighbour list ``nl``
    (``integrate.locate``, which rebuilds it inside if the state's h needs that);
    ``nl=None`` allocates one (``integrate.allocate_neighbours``, outside jit: the state
    must then be concrete).  With ``nl`` given the call is traceable (jit, grad, vmap).
    A concrete call whose list misses kernel supports or whose h did not converge raises
    ValueError.  ``tol``: CG stops at a residual (``ProjectionInfo.residual``) ≤ ``tol``,
    at ‖∇·B‖_V ≤ ``eps_tol`` ‖|B|/h‖_V, or at the round-off floor (``ROUNDOFF``);
    ``maxiter``: iterations at most (None: 10 N).  ``phi0``: (N,) a guess for φ, e.g. the
    previous projection's ``ProjectionInfo.phi`` (``solve``).  ``reset_psi``: set ψ/c_h to
    zero.  The returned state carries the converged h; continue a run from it with
    ``integrate.start``, or use ``project_carry``.
    """
    check_options(config, tol, maxiter, eps_tol, phi0, state.n, bool(exact), bool(reset_psi))
    if nl is None:
        nl = integrate.allocate_neighbours(state, config)
    maxiter = 10 * state.n if maxiter is None else maxiter
    new, info, ok = _project_state(state, params, nl, config, tol, maxiter, bool(exact), bool(reset_psi), phi0,
                                   eps_tol)
    if not isinstance(ok, jax.core.Tracer) and not bool(ok):
        raise ValueError("projection: nl does not cover the kernel supports at the converged h, or the h "
                         "iteration did not converge; pass nl=None, or a list allocated at the converged h")
    return new, info


_projected_jit = jax.jit(_projected, static_argnames=("config", "exact"))


def project_carry(carry: Carry, params: Params, config: Config, *, tol: float = 1e-10,
                  maxiter: int | None = None, exact: bool = False, reset_psi: bool = True, phi0=None,
                  eps_tol: float = 0.0):
    """``project`` on a run's Carry, with its neighbour list, ρ, h and Ω (the projection
    does no search and no density solve; ``carry.state.B`` is projected, not the predicted
    field in ``carry.fluid``).  The carry is then rebuilt at the projected state by
    ``integrate.start_compiled``, the program ``integrate.prepare`` uses (the rates, the
    next Δt and the checks depend on B; no second compilation of the rates), keeping its
    step counters.  Returns (Carry, ProjectionInfo).  ``driver.run(project_every=N)`` calls
    it between chunks; ``phi0`` = the last projection's ``ProjectionInfo.phi`` warm-starts
    CG."""
    check_options(config, tol, maxiter, eps_tol, phi0, carry.state.n, bool(exact), bool(reset_psi))
    maxiter = 10 * carry.state.n if maxiter is None else maxiter
    state, info = _projected_jit(carry.state, carry.fluid, carry.nl.idx, params, config, tol, maxiter,
                                 bool(exact), bool(reset_psi), phi0, eps_tol)
    new = integrate.start_compiled(state, params, config, carry.nl)
    new = eqx.tree_at(lambda c: (c.n_steps, c.n_builds, c.n_sts, c.status.step), new,
                      (carry.n_steps, carry.n_builds, carry.n_sts, carry.n_steps))
    return new, info
