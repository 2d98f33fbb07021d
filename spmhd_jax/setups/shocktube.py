r"""Generic (magneto)hydrodynamic shock tube in 1, 2 or 3 dimensions (plain numpy).

Layout (periodic on all axes, no boundary particles)
----------------------------------------------------
Let ``L = x_max - x_min``.  Along ``x`` the box is
``[x_interface - L, x_interface + L)``: the left state fills
``[x_interface - L, x_interface)`` and the right state
``[x_interface, x_interface + L)``.  The periodic wrap creates a second interface
(right | left) at ``x_interface + L == x_interface - L`` (mod ``2L``).  Waves from it
reach ``x_max`` after travelling ``x_interface - x_min`` and ``x_min`` after
travelling ``x_max - x_interface``, so the region of interest ``[x_min, x_max]`` sees
only the main Riemann problem until

    t_valid = min(x_interface - x_min, x_max - x_interface) / max_speed

(:meth:`ShockTubeIC.valid_until`; subtract a few smoothing lengths with ``margin``
because an SPH jump is a few ``h`` wide).  The seam is itself the Riemann problem
``right | left``; :func:`front_speeds` gives the speeds of its outermost fronts and
``shocktube_scene.check_signals`` refuses a ``t_end`` they reach the region by.
Without boundary particles the total momentum and energy are conserved exactly by a
conservative SPH scheme.
This doubles the domain of the usual setup (e.g. Price 2012, J. Comput. Phys. 231,
759, §5.1), in exchange for an exactly periodic, boundary-free problem.

Particles (equal masses)
------------------------
* ``lattice`` (in 1D every lattice is the uniform line):

  - ``close_packed_x`` (default): the close-packed lattice with its rows along x, as
    :func:`~spmhd_jax.setups.lattice.close_packed_lattice` builds it: sites ``a``
    apart along each row, rows ``b = (sqrt(3)/2) a`` apart in y, alternate rows
    shifted ``a/2`` along x; in 3D hcp layers ``c = sqrt(2/3) a`` apart in z, the B
    layers shifted by ``(a/2, b/3)``.  The sites of a row sit at
    ``lo + (i + 1/4)a`` or ``lo + (i + 3/4)a`` from their block's end, so the
    projected x-planes are ``a/2`` apart and the last left plane is ``a_L/4`` before
    ``x_interface``, the first right plane ``a_R/4`` after it.  Why: the particles of
    a planar tube keep their x-planes, and a rarefaction stretches them along x only.
    Sod's star state (2.35x stretched) has cubic planes 1.36 h apart at
    ``hfact = 1.2`` (M4): a kernel reaches one plane either side, and the contact
    cannot hold pressure balance (the left star state sits at rho ~ 0.51 instead of
    0.426); with planes ``a/2`` apart they are ~0.8 h apart.
    3D: both blocks are hcp, each with its own ``a``.  2D: the denser (finer) block is
    the hexagonal lattice; the other (coarser) block puts its rows on the finer
    block's rows (:func:`_mirror_rows_2d`): on every row, alternating as the finer
    one does, when the density ratio ``q = rho_fine / rho_coarse < sqrt(2 sqrt(3))
    = 1.86`` (``row_step = 1``, along-row spacing ``q a_f``); else on every other row
    (the even ones), all in one x-phase (``row_step = 2``, a rectangular block of
    ``(q/2) a_f x sqrt(3) a_f``).  Then every row is a mirror line of the whole
    tube, so a uniform stress gives no transverse force on any particle: the tube
    stays planar to round-off, and a strong field along the normal (whose isotropic
    magnetic pressure B^2/2 is not removed by the tensile correction) cannot push
    particles across the rows.  This is exact only for ``row_step`` 1 or 2 (the
    reflections about two neighbouring rows give a translation by two rows, which a
    coarser row set must share), so the coarser block is anisotropic by a factor
    ``q`` (``row_step = 1``) or ``max(q, 2 sqrt(3)) / min(q, 2 sqrt(3))``
    (``row_step = 2``; 2.3 for Sod's 8).  The hcp lattice has no mirror plane
    across its rows, so 3D tubes carry a small transverse noise near the interface.
  - ``cubic``: planes of constant x spaced ``s_x``, a square/cubic lattice in them.
  - ``close_packed`` (2D/3D): the close-packed lattice oriented so that its rows
    (2D) / hexagonal layers (3D) are planes of constant x: 2D rows spaced
    ``(sqrt(3)/2) a`` in x, sites ``a`` apart in y, alternate rows shifted by
    ``a/2``; 3D hcp layers spaced ``sqrt(2/3) a`` in x, each a hexagonal layer with
    rows along y (sites ``a`` apart) spaced ``(sqrt(3)/2) a`` in z (even number of
    rows), B layers shifted by ``(a/2, b/3)``.  The right block continues the
    left's row/layer alternation (ABAB...), so for equal densities the two blocks
    form one perfect lattice (as they do for ``close_packed_x``).

  For ``cubic`` and ``close_packed`` every particle of the plane next to an
  interface is exactly half a plane spacing from it.
* Left state: ``nx`` is the number of left-state cells along x across
  ``[x_min, x_interface]``: sites per row for ``close_packed_x`` (whose projected
  x-planes are twice as many), planes for ``cubic`` and ``close_packed``.  The
  nominal x cell spacing ``(x_interface - x_min) / nx`` is adjusted so that an
  integer number ``n_xL`` of cells tiles ``[x_interface - L, x_interface)`` exactly
  (``n_xL = 2 nx`` for a centred interface; the spacing is adjusted, never the box).
  The left lattice is undistorted (or, for a 2D ``close_packed_x`` tube whose left
  state is the less dense, the coarser block above): its nearest-neighbour distance
  is ``a_L = s_Lx / f`` with ``f = 1`` (cubic, close_packed_x), ``sqrt(3)/2`` (2D
  close_packed), ``sqrt(2/3)`` (3D close_packed).
* Mass per particle ``m = rho_L V_L``, ``V_L = prod_k s_Lk`` the left lattice's
  volume per particle; with ``kernel`` given, ``m = rho_L V_L / S`` where ``S`` is the
  ratio of the lattice's summation density to its number density times m
  (:func:`summation_factor`), so the undisturbed states start at their summation
  density instead of 0.3 % (3D close-packed, M4, h_fact 1.2) or 0.18 % (1D) off it.
* Transverse width ``W_k = n_Lk s_Lk``: ``transverse_layers`` left-state rows along
  each transverse axis (an int for all axes, or one per axis).  2D
  ``close_packed_x``: see :func:`_mirror_rows_2d` (default: the fewest rows with 6
  coarser rows, an even number of finer rows and a width of at least
  ``5 hfact (m / rho_coarse)^(1/2)``).  Otherwise the default is 6 rows of
  the *coarser* lattice (the right state for the usual ``rho_L > rho_R``; more where
  6 rows span fewer than 5 of its nearest-neighbour distances, :func:`_min_rows`), the
  other lattice's count rounded to fit (:func:`~spmhd_jax.setups.lattice.choose_cells`);
  if the two then disagree by more than 1% in width, the coarser count is raised
  (by up to 6) to the first one that fits within 1%, or the best fit
  (:func:`_default_layers`).
  The right lattice has nominal nearest-neighbour distance
  ``a_R = a_L (rho_L/rho_R)^(1/ndim)`` (equal masses); its transverse spacings are
  adjusted to fit an integer number ``n_Rk`` of rows into ``W_k`` (even along z for
  3D close_packed, along y and z for close_packed_x) and its x spacing is then set
  by mass equality,
  ``s_Rx = m / (rho_R prod_{k>0} s_Rk)``, so the number density on each side is
  exactly ``rho / m`` (the right lattice is slightly anisotropic when the counts do
  not fit exactly).
* The right lattice has ``n_xR`` planes of spacing ``s_Rx`` starting at
  ``x_interface``.  If ``L / s_Rx`` is not an integer (``rho_L/rho_R`` not a ratio
  of lattice counts) the right block cannot tile ``L`` with equal masses *and*
  exact density; the spacing is kept (exact density) and the residual
  ``seam_offset = L - n_xR s_Rx`` (``|seam_offset| < s_Rx``) sits at the far seam
  ``x_interface + L``, away from ``[x_min, x_max]``.  ``n_xR`` is the count with the
  smallest ``|seam_offset|`` that does not make the seam tighter than the main
  interface or the finer nearest-neighbour distance.  Example (the review's 3D Brio-Wu,
  §3.2.1): ``nx = 800``, ``transverse_layers = 20``, density ratio 8, cubic: 800 x
  20 x 20 left and 400 x 10 x 10 right particles in ``[x_min, x_max]``,
  ``seam_offset = 0``.
* At the main interface the blocks meet with their outermost x-planes a quarter
  (close_packed_x) or half (cubic, close_packed) of their x spacing from it: the
  last left plane ``s_Lx/4`` or ``s_Lx/2`` before ``x_interface``, the first right
  plane ``s_Rx/4`` or ``s_Rx/2`` after it.  There is no smoothing of the initial
  discontinuity (as in the review).

Per-particle fields: ``v`` and ``B`` (3 components always, units with ``mu0 = 1``,
magnetic pressure ``B^2/2``, as in the reference README); specific internal energy
``u = P / ((gamma - 1) rho)``; smoothing length ``h = hfact (m / rho)^(1/ndim)`` from
the initial density of the particle's side.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from spmhd_jax.box import Box
from spmhd_jax.riemann import wave_pattern
from spmhd_jax.setups.lattice import choose_cells, lattice_points

__all__ = [
    "LATTICES",
    "PrimitiveState",
    "SOD",
    "BRIO_WU",
    "Preset",
    "PRESETS",
    "fast_speed",
    "is_hydrodynamic",
    "front_speeds",
    "ShockTubeIC",
    "TubeLayout",
    "tube_layout",
    "shock_tube",
    "preset_shock_tube",
]


_SQRT3_2 = np.sqrt(3.0) / 2.0
_SQRT2_3 = np.sqrt(2.0 / 3.0)

#: Tube lattices, the default first: ``close_packed_x`` (rows along x), ``cubic``,
#: ``close_packed`` (rows/layers parallel to the interface).
LATTICES = ("close_packed_x", "cubic", "close_packed")


def _frame(lattice: str, ndim: int):
    """Shock-tube lattice frame.

    Returns ``(f_x, f_t, even_t)``: the x cell spacing in units of the
    nearest-neighbour distance ``a``, the transverse spacings in units of ``a`` and
    whether each transverse count must be even.  cubic: ``1, (1, 1)``.
    close_packed_x: rows along x (sites ``a`` apart), spaced ``(sqrt(3)/2) a`` in y
    and, in 3D, layers spaced ``sqrt(2/3) a`` in z (even counts: the row and layer
    alternations are periodic).  close_packed 2D: rows of constant x spaced
    ``(sqrt(3)/2) a``, sites ``a`` apart in y, alternate rows shifted ``a/2``.
    close_packed 3D: hcp layers of constant x spaced ``sqrt(2/3) a``; within a layer
    rows along y (sites ``a`` apart) spaced ``(sqrt(3)/2) a`` in z (even number of rows).
    """
    if lattice == "cubic" or ndim == 1:
        return 1.0, (1.0,) * (ndim - 1), (False,) * (ndim - 1)
    if lattice == "close_packed_x":
        return 1.0, (_SQRT3_2, _SQRT2_3)[: ndim - 1], (True,) * (ndim - 1)
    if ndim == 2:
        return _SQRT3_2, (1.0,), (False,)
    return _SQRT2_3, (1.0, _SQRT3_2), (False, True)


def _default_layers(sL: float, sR: float, even: bool, n_min: int = 6) -> int:
    """Default number of left rows across a transverse axis.

    The coarser lattice gets ``n_c`` rows, ``n_c = n_min, n_min + 1, ..., n_min + 6``
    (even only, when ``even``), the finer one the count that fits best; the first
    ``n_c`` for which the right lattice's transverse spacing ``W / n_R`` is within 1% of
    its nominal ``sR`` is taken, else the best of them.  (``n_min`` rows when the
    counts fit exactly, e.g. 12 | 6 for the 3D density ratio 8 on a cubic lattice.)
    """
    best = None
    for n_c in range(n_min, n_min + 7, 2 if even else 1):
        if sR >= sL:
            nL = choose_cells(n_c * sR, sL, even=even)
        else:
            nL = n_c
        W = nL * sL
        nR = choose_cells(W, sR, even=even)
        err = abs(W / (nR * sR) - 1.0)
        if err <= 0.01:
            return nL
        if best is None or err < best[0] - 1e-12:
            best = (err, nL)
    return best[1]


def _min_rows(f_t: float, even: bool, width: float = 5.0) -> int:
    """Fewest default rows of the coarser lattice across a transverse axis: 6, and at
    least ``width`` of its nearest-neighbour distances ``a`` (rows ``f_t a`` apart), so
    that a kernel of ``h ~ hfact (m/rho)^(1/ndim)`` fits the periodic width with room for
    the neighbour search's skin (5; more with fixed boundaries, whose outermost particles
    see half a kernel of neighbours and take an h up to 2^(1/ndim) larger); even when the
    lattice needs it."""
    n = max(6, int(np.ceil(width / f_t - 1e-12)))
    return n + (n % 2) if even else n


def _nn_distance(lattice: str, s) -> float:
    """Nearest-neighbour distance of a lattice with shock-tube-frame spacings ``s``
    (slightly distorted close-packed lattices included)."""
    s = np.asarray(s, dtype=np.float64)
    ndim = s.size
    if lattice == "cubic" or ndim == 1:
        return float(s.min())
    if lattice == "close_packed_x":
        a, b = s[0], s[1]  # along the rows (x), row spacing (y)
        nn = min(a, np.hypot(a / 2, b))
        if ndim == 3:  # B layers shifted (a/2, b/3), spaced c in z
            c = s[2]
            nn = min(nn, np.sqrt((a / 2) ** 2 + (b / 3) ** 2 + c**2), np.hypot(2 * b / 3, c))
        return float(nn)
    if ndim == 2:  # rows of constant x spaced s[0], sites s[1] apart, alternate shift s[1]/2
        return float(min(s[1], np.hypot(s[1] / 2, s[0])))
    c, a, b = s  # x: layer spacing; y: along rows; z: row spacing
    return float(
        min(a, np.hypot(a / 2, b), np.sqrt((a / 2) ** 2 + (b / 3) ** 2 + c**2), np.hypot(2 * b / 3, c))
    )


def _interface_gap(lattice: str, sLx: float, sRx: float, ndim: int) -> float:
    """x distance between the last left and the first right x-plane: ``(s_L + s_R)/4``
    for close_packed_x (its projected x-planes are half a row spacing apart and the
    outermost sit a quarter spacing from the block's ends), ``(s_L + s_R)/2`` otherwise."""
    if lattice == "close_packed_x" and ndim > 1:
        return 0.25 * (sLx + sRx)
    return 0.5 * (sLx + sRx)


#: Density ratio (finer / coarser block) below which a 2D ``close_packed_x`` tube gives
#: the coarser block every row of the finer one, above which every other row: the two
#: anisotropies ``q`` and ``q / (2 sqrt(3))`` (see :func:`_mirror_rows_2d`) are equal here.
_ROW_STEP_SWITCH = float(np.sqrt(2.0 * np.sqrt(3.0)))


def _mirror_rows_2d(left, right, a_L: float, hfact: float, n_rows):
    """Transverse layout of a 2D ``close_packed_x`` tube (module docstring).

    The denser (finer) block is the hexagonal lattice with rows along x, rows
    ``b_f = (sqrt(3)/2) a_f`` apart; the other (coarser) block puts its rows on the
    finer block's rows: on every row, with the same alternation, when
    ``q = rho_fine / rho_coarse < sqrt(2 sqrt(3))``, else on every other row with one
    x-phase (``row_step`` 1 or 2).  Its along-row spacing follows from equal masses,
    ``a_c = q a_f / row_step``.  ``n_rows`` is the left block's row count (None: the
    fewest with at least 6 coarse rows, an even number of fine rows and a width
    ``W >= 5 hfact (m / rho_coarse)^(1/2)``).

    Returns ``(s_L, s_R, rows_L, rows_R, row_step)`` with ``s = (a, b)``.
    """
    left_fine = left.rho >= right.rho
    q = left.rho / right.rho if left_fine else right.rho / left.rho
    step = 1 if q < _ROW_STEP_SWITCH else 2
    # a_L is the left block's along-row spacing, fine or coarse
    a_f = a_L if left_fine else a_L * step / q
    a_c = a_f * q / step
    b_f = _SQRT3_2 * a_f
    b_c = step * b_f
    if n_rows is None:
        m = (left.rho if left_fine else right.rho) * a_f * b_f
        w_min = 5.0 * hfact * np.sqrt(m / min(left.rho, right.rho))
        n_f = max(6 * step, int(np.ceil(w_min / b_f - 1e-9)))
        n_f += n_f % 2
    else:
        n_f = n_rows if left_fine else n_rows * step
        if n_f % 2 or n_f % step:
            need = "an even number" if left_fine or step == 1 else "any number"
            raise ValueError(
                f"transverse_layers={n_rows!r}; a 2D close_packed_x tube with density ratio {q:.4g} needs "
                f"{need} of left rows (the finer block's rows must alternate periodically)"
            )
    n_c = n_f // step
    fine, coarse = ((a_f, b_f), n_f), ((a_c, b_c), n_c)
    (sL, nL), (sR, nR) = (fine, coarse) if left_fine else (coarse, fine)
    return np.array(sL), np.array(sR), nL, nR, step


def _block_nn(lattice: str, s, row_step: int, coarse: bool) -> float:
    """Nearest-neighbour distance of one block: :func:`_nn_distance`, or ``min(a, b)``
    for the rectangular coarser block of a 2D ``close_packed_x`` tube (``row_step = 2``)."""
    if row_step == 2 and coarse:
        return float(np.min(s))
    return _nn_distance(lattice, s)


def _block_points(lattice: str, lo, s, cells, rect_phase: float | None = None) -> np.ndarray:
    """Sites of one block: :func:`_points`, or with ``rect_phase`` a rectangular block
    of one x-phase (the coarser block of a 2D ``close_packed_x`` tube with
    ``row_step = 2``): ``x = lo_x + (i + rect_phase) a``, ``y = lo_y + (k + 1/4) b``,
    i.e. on every other row of the finer block."""
    if rect_phase is None:
        return _points(lattice, lo, s, cells)
    i, k = np.meshgrid(np.arange(cells[0]), np.arange(cells[1]), indexing="ij")
    return np.stack([lo[0] + (i.ravel() + rect_phase) * s[0], lo[1] + (k.ravel() + 0.25) * s[1]], axis=-1)


@partial(jax.jit, static_argnums=(2, 3))
def _kernel_sum(r, h, kernel, ndim):
    return jnp.sum(kernel.w(r, h, ndim))


def summation_factor(lattice: str, spacing, hfact: float, kernel, rect_phase: float | None = None) -> float:
    """S = ρ_sum / (m / V) of the perfect lattice of one block, V = prod(spacing) the
    volume per particle: the summation density ρ_sum = m Σ_b W(|r_ab|, h) (self term
    included) with h = hfact (m / ρ_sum)^(1/ndim) solved with it, over the number
    density 1/V.  Scale-free (a lattice of another spacing has the same S), and the
    same for every site of the lattices built here (the mean over the sites near the
    centre of a sample block is returned).  M4 at h_fact 1.2: 0.99708 on the 3D
    ``close_packed_x`` lattice, 1.00176 on the 1D line.  ``kernel``: a
    ``kernels.Kernel``."""
    s = np.asarray(spacing, dtype=float)
    ndim = s.size
    V = float(np.prod(s))
    reach = kernel.radius * hfact * V ** (1.0 / ndim) * 1.5
    cells = [2 * int(np.ceil(reach / sk)) + 4 for sk in s]
    pts = _block_points(lattice, [0.0] * ndim, s, cells, rect_phase)
    centre = 0.5 * np.asarray(cells) * s
    d_centre = np.linalg.norm(pts - centre, axis=1)
    sites = pts[d_centre <= d_centre.min() + float(np.max(s))]
    r = np.linalg.norm(pts[None, :, :] - sites[:, None, :], axis=-1).ravel()
    r = r[r < reach]
    # padded to a power of two beyond the support: few distinct programs to compile
    r = np.concatenate([r, np.full((1 << int(r.size - 1).bit_length()) - r.size, np.inf)])
    S = 1.0
    for _ in range(100):
        h = hfact * (V / S) ** (1.0 / ndim)
        S_new = V * float(_kernel_sum(r, h, kernel, ndim)) / len(sites)
        if abs(S_new - S) < 1e-14:
            return S_new
        S = S_new
    raise RuntimeError(f"summation_factor: the lattice sum did not settle (S = {S})")


def _points(lattice: str, lo, s, cells, first_phase: int = 0) -> np.ndarray:
    """Lattice sites in the shock-tube frame (see :func:`_frame`).

    ``first_phase = 1`` starts the x stacking with a B row/layer (close_packed only).
    """
    ndim = len(lo)
    if lattice == "cubic" or ndim == 1:
        return lattice_points("cubic", lo, s, cells)
    if lattice == "close_packed_x":  # the library's close-packed lattice: rows along x
        return lattice_points("close_packed", lo, s, cells)
    if first_phase % 2:  # one extra plane in front, then drop it
        lo1 = [lo[0] - s[0], *lo[1:]]
        pts = _points(lattice, lo1, s, [cells[0] + 1, *cells[1:]])
        return pts[pts[:, 0] > lo[0]]
    # lattice frame (X along rows, Y across rows, Z across layers) -> physical axes
    perm = [1, 0] if ndim == 2 else [1, 2, 0]  # physical axis of each lattice axis
    inv = np.argsort(perm)
    lo_l = [lo[p] for p in perm]
    s_l = [s[p] for p in perm]
    c_l = [cells[p] for p in perm]
    pts = lattice_points("close_packed", lo_l, s_l, c_l, require_even=False)
    return pts[:, inv]


@dataclass(frozen=True)
class PrimitiveState:
    """Uniform primitive state: density, pressure, velocity and magnetic field.

    ``rho > 0`` and ``P > 0``; every component finite (ValueError otherwise).
    ``B`` in units with ``mu0 = 1``.
    """

    rho: float
    P: float
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    Bx: float = 0.0
    By: float = 0.0
    Bz: float = 0.0

    def __post_init__(self):
        for name in ("rho", "P", "vx", "vy", "vz", "Bx", "By", "Bz"):
            val = getattr(self, name)
            try:
                f = float(val)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"PrimitiveState.{name}={val!r}; allowed: a finite real number") from exc
            if not np.isfinite(f):
                raise ValueError(f"PrimitiveState.{name}={val!r}; allowed: finite")
            object.__setattr__(self, name, f)
        if not self.rho > 0:
            raise ValueError(f"PrimitiveState.rho={self.rho}; allowed: > 0")
        if not self.P > 0:
            raise ValueError(f"PrimitiveState.P={self.P}; allowed: > 0")

    @property
    def v(self) -> np.ndarray:
        return np.array([self.vx, self.vy, self.vz])

    @property
    def B(self) -> np.ndarray:
        return np.array([self.Bx, self.By, self.Bz])


@dataclass(frozen=True)
class Preset:
    """A standard shock tube: left/right states, adiabatic index, the end time of the
    published solution and the source of the numbers.  Every preset has its interface
    at the centre of its published domain ``[0, 1]``, i.e. ``x = 0`` in the default
    region of interest ``[-0.5, 0.5]`` (positions shift by -0.5)."""

    left: PrimitiveState
    right: PrimitiveState
    gamma: float
    t_end: float
    source: str


#: Sod (1978) shock tube; gamma = 1.4.
SOD = (PrimitiveState(1.0, 1.0), PrimitiveState(0.125, 0.1))
#: Brio & Wu (1988) states with gamma = 5/3, as in the review's §3.2.1 and
#: spmhd_jax/data/README.md: B_L = (0.75, 1, 0), B_R = (0.75, -1, 0), v = 0.
BRIO_WU = (
    PrimitiveState(1.0, 1.0, Bx=0.75, By=1.0),
    PrimitiveState(0.125, 0.1, Bx=0.75, By=-1.0),
)

_G53 = 5.0 / 3.0
_S4PI = np.sqrt(4.0 * np.pi)  # Ryu & Jones quote 1A-3A's B in Gaussian units: divided by sqrt(4 pi) here
_RJ = "Ryu & Jones 1995, ApJ 442, 228, Fig. {} (states as in Athena's tst/1D-mhd/athinput.rj{})"
_TORO = "Toro 2009, Riemann Solvers and Numerical Methods for Fluid Dynamics, 3rd ed., Table 4.1, test {}"


def _rj(fig: str, t_end: float, left: dict, right: dict) -> Preset:
    return Preset(PrimitiveState(**left), PrimitiveState(**right), _G53, t_end, _RJ.format(fig, fig.lower()))


def _toro(test: int, t_end: float, left: tuple, right: tuple) -> Preset:
    (rL, uL, pL), (rR, uR, pR) = left, right
    return Preset(PrimitiveState(rL, pL, vx=uL), PrimitiveState(rR, pR, vx=uR), 1.4, t_end, _TORO.format(test))


#: Named shock tubes (data only).  Ryu & Jones (1995): gamma = 5/3, B with mu0 = 1
#: (magnetic pressure B^2/2) as in Athena's inputs; 5A is the Brio & Wu (1988) problem
#: with gamma = 2.
#: Toro (2009) tests 1-5: gamma = 1.4, the end times of his Figs. 4.7-4.11.  The tubes
#: whose states move along x (RJ 1A, 2A, 3A, 4B, 4C; Toro 5) launch fast waves from the
#: far interface of the periodic double tube that reach the region of interest before
#: their t_end in the default box: ``shocktube_scene.check_signals`` refuses them (a
#: longer tube, i.e. a wider [x_min, x_max], or a smaller t_end runs them).
PRESETS = {
    "sod": Preset(*SOD, 1.4, 0.2, "Sod 1978, J. Comput. Phys. 27, 1"),
    "brio-wu": Preset(*BRIO_WU, _G53, 0.1, "Brio & Wu 1988 states with gamma = 5/3 (review §3.2.1)"),
    "brio-wu-gamma2": Preset(*BRIO_WU, 2.0, 0.1, "Brio & Wu 1988, J. Comput. Phys. 75, 400 (gamma = 2)"),
    "rj-1a": _rj("1a", 0.08, dict(rho=1.0, P=20.0, vx=10.0, Bx=5 / _S4PI, By=5 / _S4PI),
                 dict(rho=1.0, P=1.0, vx=-10.0, Bx=5 / _S4PI, By=5 / _S4PI)),
    "rj-1b": _rj("1b", 0.03, dict(rho=1.0, P=1.0, Bx=3 / _S4PI, By=5 / _S4PI),
                 dict(rho=0.1, P=10.0, Bx=3 / _S4PI, By=2 / _S4PI)),
    "rj-2a": _rj("2a", 0.2, dict(rho=1.08, P=0.95, vx=1.2, vy=0.01, vz=0.5, Bx=2 / _S4PI, By=3.6 / _S4PI, Bz=2 / _S4PI),
                 dict(rho=1.0, P=1.0, Bx=2 / _S4PI, By=4 / _S4PI, Bz=2 / _S4PI)),
    "rj-2b": _rj("2b", 0.035, dict(rho=1.0, P=1.0, Bx=3 / _S4PI, By=6 / _S4PI),
                 dict(rho=0.1, P=10.0, vy=2.0, vz=1.0, Bx=3 / _S4PI, By=1 / _S4PI)),
    "rj-3a": _rj("3a", 0.01, dict(rho=0.1, P=0.4, vx=50.0, By=-1 / _S4PI, Bz=-2 / _S4PI),
                 dict(rho=0.1, P=0.2, By=1 / _S4PI, Bz=2 / _S4PI)),
    "rj-4a": _rj("4a", 0.15, dict(rho=1.0, P=1.0, Bx=1.0, By=1.0), dict(rho=0.2, P=0.1, Bx=1.0)),
    "rj-4b": _rj("4b", 0.15, dict(rho=0.4, P=0.52467, vx=-0.66991, vy=0.98263, Bx=1.3, By=0.0025293),
                 dict(rho=1.0, P=1.0, Bx=1.3, By=1.0)),
    "rj-4c": _rj("4c", 0.15, dict(rho=0.65, P=0.5, vx=0.667, vy=-0.257, Bx=0.75, By=0.55),
                 dict(rho=1.0, P=0.75, vx=0.4, vy=-0.94, Bx=0.75)),
    "rj-4d": _rj("4d", 0.16, dict(rho=1.0, P=1.0, Bx=0.7), dict(rho=0.3, P=0.2, vz=1.0, Bx=0.7, By=1.0)),
    "rj-5a": Preset(*BRIO_WU, 2.0, 0.1, "Ryu & Jones 1995, ApJ 442, 228, Fig. 5a (the Brio & Wu 1988 problem)"),
    "toro-1": _toro(1, 0.25, (1.0, 0.0, 1.0), (0.125, 0.0, 0.1)),
    "toro-2": _toro(2, 0.15, (1.0, -2.0, 0.4), (1.0, 2.0, 0.4)),
    "toro-3": _toro(3, 0.012, (1.0, 0.0, 1000.0), (1.0, 0.0, 0.01)),
    "toro-4": _toro(4, 0.035, (1.0, 0.0, 0.01), (1.0, 0.0, 100.0)),
    "toro-5": _toro(5, 0.035, (5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950)),
}


def fast_speed(state: PrimitiveState, gamma: float) -> float:
    r"""Fast magnetosonic speed along x of a uniform state (mu0 = 1):

    .. math:: c_f^2 = \tfrac12\left(a^2 + b^2 + \sqrt{(a^2 + b^2)^2 - 4 a^2 b_x^2}\right),

    ``a^2 = gamma P / rho``, ``b^2 = |B|^2 / rho``, ``b_x^2 = B_x^2 / rho``; the sound
    speed ``a`` when B = 0."""
    a2 = gamma * state.P / state.rho
    b2 = float(state.B @ state.B) / state.rho
    bx2 = state.Bx**2 / state.rho
    return float(np.sqrt(0.5 * (a2 + b2 + np.sqrt(max((a2 + b2) ** 2 - 4.0 * a2 * bx2, 0.0)))))


def is_hydrodynamic(left: PrimitiveState, right: PrimitiveState) -> bool:
    """True when the Riemann problem is that of a gas: no transverse field on either side
    and, if ``B_x != 0``, equal transverse velocities (else the jump in ``v_t`` bends the
    field lines and launches Alfvén waves).  A uniform ``B_x`` then stays passive."""
    no_bt = not (left.By or left.Bz or right.By or right.Bz)
    return no_bt and (left.Bx == 0.0 and right.Bx == 0.0 or (left.vy == right.vy and left.vz == right.vz))


def front_speeds(left: PrimitiveState, right: PrimitiveState, gamma: float) -> dict:
    """Speeds of the outermost waves of the Riemann problem ``left | right``.

    Returns ``minus`` (the left-going front, moving into ``left``), ``plus`` (the
    right-going front, into ``right``), ``exact`` and, for MHD, the estimates
    ``minus_estimate``/``plus_estimate``.

    * Gas (:func:`is_hydrodynamic`): exact, from :func:`spmhd_jax.riemann.wave_pattern`
      (a shock's speed, or a rarefaction head's ``u -+ a``; with vacuum the heads).
    * MHD: ``v_x -+ c_f`` of the undisturbed state (:func:`fast_speed`).  A fast
      rarefaction's head moves exactly so; a fast shock is faster (Lax: it outruns the
      characteristics ahead of it), so these are bounds from below on how fast the fronts
      move.  The estimates add the excess of the shock speed over ``u -+ a`` in the gas
      problem with the total pressure ``P + B^2/2`` (the magnetic pressure drives the
      shock too); no exact MHD Riemann solution is used, so they are estimates, not bounds.
    """
    g = float(gamma)
    if is_hydrodynamic(left, right):
        try:
            w = wave_pattern(left, right, g)
            return dict(minus=w["S_L_head"], plus=w["S_R_head"], exact=True)
        except ValueError:  # vacuum: two rarefactions, heads at u -+ a
            return dict(minus=left.vx - fast_speed(left, g), plus=right.vx + fast_speed(right, g), exact=True)
    minus = left.vx - fast_speed(left, g)
    plus = right.vx + fast_speed(right, g)
    tl = PrimitiveState(left.rho, left.P + 0.5 * float(left.B @ left.B), vx=left.vx)
    tr = PrimitiveState(right.rho, right.P + 0.5 * float(right.B @ right.B), vx=right.vx)
    try:
        w = wave_pattern(tl, tr, g)
        ex_minus = min(0.0, w["S_L_head"] - (tl.vx - np.sqrt(g * tl.P / tl.rho)))
        ex_plus = max(0.0, w["S_R_head"] - (tr.vx + np.sqrt(g * tr.P / tr.rho)))
    except ValueError:
        ex_minus = ex_plus = 0.0
    return dict(minus=minus, plus=plus, exact=False, minus_estimate=minus + ex_minus, plus_estimate=plus + ex_plus)


@dataclass(frozen=True, eq=False)
class ShockTubeIC:
    """Initial conditions of a shock tube (see the module docstring for the layout).

    x (N, ndim), v (N, 3), B (N, 3), m (N,) equal masses, u (N,) specific internal
    energy, h (N,) smoothing lengths; ``box`` periodic on all axes; left particles
    first (``n_left`` of them), then right.  Extra bookkeeping: the lattice kind, the
    realised cell spacings and counts of each lattice, ``seam_offset`` (see
    module docstring; 0 when the right lattice tiles its half exactly) and
    ``row_step`` (2D close_packed_x: the coarser block's rows lie on every
    ``row_step``-th row of the finer block; 0 for the other lattices and in 1D/3D).
    """

    x: np.ndarray
    v: np.ndarray
    B: np.ndarray
    m: np.ndarray
    u: np.ndarray
    h: np.ndarray
    box: Box
    left: PrimitiveState
    right: PrimitiveState
    gamma: float
    x_interface: float
    x_min: float
    x_max: float
    lattice: str = "close_packed_x"
    hfact: float = 1.2
    spacing_left: tuple[float, ...] = field(default=())
    spacing_right: tuple[float, ...] = field(default=())
    cells_left: tuple[int, ...] = field(default=())
    cells_right: tuple[int, ...] = field(default=())
    seam_offset: float = 0.0
    boundary: str = "periodic"
    row_step: int = 0

    @property
    def ndim(self) -> int:
        return int(self.x.shape[1])

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_left(self) -> int:
        return int(np.prod(self.cells_left))

    @property
    def n_right(self) -> int:
        return int(np.prod(self.cells_right))

    @property
    def rho(self) -> np.ndarray:
        """Initial density of each particle's side, (N,)."""
        return np.where(np.arange(self.n) < self.n_left, self.left.rho, self.right.rho)

    def valid_until(self, max_speed: float, margin: float = 0.0) -> float:
        """Time until waves from the far seam reach ``[x_min, x_max]``.

        ``t = (min(x_interface - x_min, x_max - x_interface) - margin) / max_speed``:
        the seam at ``x_interface + L`` is ``x_interface - x_min`` from ``x_max`` and
        (through the periodic wrap, at ``x_interface - L``) ``x_max - x_interface``
        from ``x_min``.  ``max_speed`` is the fastest signal speed (e.g. the fastest
        magnetosonic speed plus flow speed) and ``margin`` an optional distance (a
        few smoothing lengths) to keep the wave front's width out of the region.
        """
        max_speed = float(max_speed)
        if not (np.isfinite(max_speed) and max_speed > 0):
            raise ValueError(f"max_speed={max_speed}; allowed: finite and > 0")
        dist = min(self.x_interface - self.x_min, self.x_max - self.x_interface)
        margin = float(margin)
        if not (np.isfinite(margin) and 0 <= margin < dist):
            raise ValueError(f"margin={margin}; allowed: 0 <= margin < {dist}")
        return (dist - margin) / max_speed


def _layers_arg(transverse_layers, ndim: int, even: bool):
    if ndim == 1:
        if transverse_layers is not None:
            raise ValueError(f"transverse_layers={transverse_layers!r}; allowed only for ndim 2 or 3 (ndim=1)")
        return ()
    if transverse_layers is None:
        return None
    vals = np.atleast_1d(np.asarray(transverse_layers))
    if vals.ndim != 1 or vals.size not in (1, ndim - 1):
        raise ValueError(
            f"transverse_layers={transverse_layers!r}; allowed: an integer or {ndim - 1} integers"
        )
    vals = np.repeat(vals, ndim - 1) if vals.size == 1 else vals
    out = []
    for v in vals:
        if not (float(v) == int(v) and int(v) >= (2 if even else 1)) or (even and int(v) % 2):
            allowed = "even integers >= 2 (close_packed)" if even else "integers >= 1"
            raise ValueError(f"transverse_layers={transverse_layers!r}; allowed: {allowed}")
        out.append(int(v))
    return tuple(out)


@dataclass(frozen=True)
class TubeLayout:
    """The lattices of a shock tube, without their positions (:func:`tube_layout`):
    the realised cell spacings and counts of the left and right blocks, the equal
    particle mass, the box, ``seam_offset`` and ``row_step`` (module docstring).  ``n``
    is the number of particles :func:`shock_tube` places."""

    lattice: str
    spacing_left: tuple
    spacing_right: tuple
    cells_left: tuple
    cells_right: tuple
    mass: float
    box: Box
    seam_offset: float
    L: float
    L_left: float
    fixed: bool
    row_step: int

    @property
    def n(self) -> int:
        return int(np.prod(self.cells_left)) + int(np.prod(self.cells_right))


def tube_layout(
    left: PrimitiveState,
    right: PrimitiveState,
    gamma: float,
    ndim: int = 1,
    nx: int = 100,
    x_min: float = -0.5,
    x_max: float = 0.5,
    x_interface: float = 0.0,
    lattice: str = "close_packed_x",
    hfact: float = 1.2,
    transverse_layers: int | Sequence[int] | None = None,
    boundary: str = "periodic",
    reservoir: tuple[float, float] = (0.0, 0.0),
) -> TubeLayout:
    """The checks and the lattice layout of :func:`shock_tube` (same arguments), without
    the positions: the particle count of a tube is ``tube_layout(...).n``."""
    # ---------------------------------------------------------------- validation
    if not isinstance(left, PrimitiveState):
        raise TypeError(f"left must be a PrimitiveState; got {type(left).__name__}")
    if not isinstance(right, PrimitiveState):
        raise TypeError(f"right must be a PrimitiveState; got {type(right).__name__}")
    if isinstance(ndim, bool) or not isinstance(ndim, (int, np.integer)) or not 1 <= ndim <= 3:
        raise ValueError(f"ndim={ndim!r}; allowed: 1, 2 or 3")
    ndim = int(ndim)
    if isinstance(nx, bool) or not isinstance(nx, (int, np.integer)) or nx < 4:
        raise ValueError(f"nx={nx!r}; allowed: integer >= 4")
    nx = int(nx)
    gamma_f = float(gamma)
    if not (np.isfinite(gamma_f) and gamma_f > 1.0):
        raise ValueError(f"gamma={gamma!r}; allowed: finite and > 1")
    x_min, x_max, x_interface = float(x_min), float(x_max), float(x_interface)
    if not (np.isfinite(x_min) and np.isfinite(x_max)) or not x_min < x_max:
        raise ValueError(f"x_min={x_min}, x_max={x_max}; allowed: finite with x_min < x_max")
    if not (np.isfinite(x_interface) and x_min < x_interface < x_max):
        raise ValueError(f"x_interface={x_interface}; allowed: x_min < x_interface < x_max = ({x_min}, {x_max})")
    if lattice not in LATTICES:
        raise ValueError(f"lattice={lattice!r}; allowed: {', '.join(repr(k) for k in LATTICES)}")
    hfact_f = float(hfact)
    if not (np.isfinite(hfact_f) and hfact_f > 0):
        raise ValueError(f"hfact={hfact!r}; allowed: finite and > 0")
    layers = _layers_arg(transverse_layers, ndim, even=False)  # evenness checked per axis below
    if boundary not in ("periodic", "fixed"):
        raise ValueError(f"boundary={boundary!r}; allowed: 'periodic', 'fixed'")
    depth = tuple(float(d) for d in reservoir)
    if len(depth) != 2 or not all(np.isfinite(d) and d >= 0 for d in depth):
        raise ValueError(f"reservoir={reservoir!r}; allowed: two finite depths >= 0")
    fixed = boundary == "fixed"

    # ---------------------------------------------------------------- left lattice
    f_x, f_t, even_t = _frame(lattice, ndim)
    L = x_max - x_min
    # lengths of the left and right blocks along x
    L_left = (x_interface - x_min) + depth[0] if fixed else L
    L_right = (x_max - x_interface) + depth[1] if fixed else L
    n_xL = choose_cells(L_left, (x_interface - x_min) / nx)
    sL = np.empty(ndim)
    sL[0] = L_left / n_xL  # plane spacing along x; nearest-neighbour distance a_L = sL[0]/f_x
    a_L = sL[0] / f_x
    sL[1:] = a_L * np.asarray(f_t)
    ratio = left.rho / right.rho
    a_R = a_L * ratio ** (1.0 / ndim)  # nominal right nearest-neighbour distance (equal masses)
    sR_nom = a_R * np.asarray((f_x, *f_t))

    cells_L = [n_xL]
    cells_R = [0]
    sR = np.empty(ndim)
    row_step = 0
    if lattice == "close_packed_x" and ndim == 2:
        sL, sR, nL, nR, row_step = _mirror_rows_2d(left, right, a_L, hfact_f, None if layers is None else layers[0])
        cells_L.append(nL)
        cells_R.append(nR)
    for k in range(1, ndim if row_step == 0 else 1):
        ev = even_t[k - 1]
        if layers is None:
            width = 5.0 * 2.0 ** (1.0 / ndim) if fixed else 5.0
            nL = _default_layers(sL[k], sR_nom[k], ev, _min_rows(f_t[k - 1], ev, width))
        else:
            nL = layers[k - 1]
            if ev and nL % 2:
                raise ValueError(
                    f"transverse_layers={transverse_layers!r}; the {lattice} lattice needs an even "
                    f"number of rows along axis {k} (allowed: even integers >= 2)"
                )
        W = nL * sL[k]
        nR = choose_cells(W, sR_nom[k], even=ev)
        cells_L.append(nL)
        cells_R.append(nR)
        sR[k] = W / nR
    m = left.rho * float(np.prod(sL))  # mass = rho_L x volume per left particle
    sR[0] = m / (right.rho * float(np.prod(sR[1:])))  # exact right density

    # ---------------------------------------------------------------- right count along x
    q = L_right / sR[0]
    nq = int(round(q))
    if fixed:   # an open end: the nearest whole number of planes
        n_xR, seam_offset = max(nq, 1), 0.0
    elif nq >= 1 and abs(q - nq) < 1e-9 * max(1.0, q):
        n_xR = nq
        seam_offset = 0.0
    else:
        # the seam's x gap is the main interface's (_interface_gap) + seam_offset; never
        # let it be tighter than the main interface's gap or the finer nn distance,
        # whichever is smaller
        near_gap = _interface_gap(lattice, sL[0], sR[0], ndim)
        nn_fine = min(_block_nn(lattice, sL, row_step, left.rho < right.rho),
                      _block_nn(lattice, sR, row_step, right.rho < left.rho))
        allowed_dev = min(0.0, nn_fine - near_gap)
        cands = [n for n in (int(np.floor(q)), int(np.ceil(q))) if n >= 1 and L - n * sR[0] >= allowed_dev]
        if not cands:
            raise ValueError(
                f"density ratio rho_L/rho_R={ratio} too large for nx={nx}: the right-state spacing "
                f"{sR[0]} exceeds the half box {L}; increase nx"
            )
        n_xR = min(cands, key=lambda n: abs(L - n * sR[0]))
        seam_offset = float(L - n_xR * sR[0])
    cells_R[0] = n_xR

    W = [cells_L[k] * sL[k] for k in range(1, ndim)]
    box = Box(
        lo=(x_interface - L_left, *[-0.5 * w for w in W]),
        hi=(x_interface + (n_xR * sR[0] if fixed else L), *[0.5 * w for w in W]),
        periodic=(not fixed,) + (True,) * (ndim - 1),
    )
    return TubeLayout(lattice=lattice, spacing_left=tuple(float(v) for v in sL),
                      spacing_right=tuple(float(v) for v in sR), cells_left=tuple(int(c) for c in cells_L),
                      cells_right=tuple(int(c) for c in cells_R), mass=float(m), box=box,
                      seam_offset=float(seam_offset), L=float(L), L_left=float(L_left), fixed=fixed,
                      row_step=int(row_step))


def shock_tube(
    left: PrimitiveState,
    right: PrimitiveState,
    gamma: float,
    ndim: int = 1,
    nx: int = 100,
    x_min: float = -0.5,
    x_max: float = 0.5,
    x_interface: float = 0.0,
    lattice: str = "close_packed_x",
    hfact: float = 1.2,
    transverse_layers: int | Sequence[int] | None = None,
    boundary: str = "periodic",
    reservoir: tuple[float, float] = (0.0, 0.0),
    kernel=None,
) -> ShockTubeIC:
    """Build a shock tube with equal-mass particles: periodic and boundary-free, or
    with fixed-state boundary particles at its ends.

    Parameters
    ----------
    left, right : PrimitiveState
        States for ``x < x_interface`` and ``x >= x_interface``.
    gamma : float > 1
        Adiabatic index (``u = P / ((gamma-1) rho)``).
    ndim : 1, 2 or 3
    nx : int >= 4
        Number of left-state cells along x across ``[x_min, x_interface]`` (sites per
        row for close_packed_x, planes for cubic and close_packed); the spacing is
        adjusted slightly when ``(x_max - x_min) nx / (x_interface - x_min)`` is not
        an integer.
    x_min, x_max : float
        Region of interest; the box along x is ``[x_interface - L, x_interface + L)``.
    x_interface : float in (x_min, x_max)
    lattice : 'close_packed_x' (default), 'cubic' or 'close_packed' (module
        docstring; in 1D all are the uniform line)
    hfact : float > 0
        ``h = hfact (m/rho)^(1/ndim)``.
    transverse_layers : int or (ndim-1) ints, optional
        Transverse box width in left-state lattice rows per transverse axis (even
        along z for 3D close_packed, along y and z for 3D close_packed_x; 2D
        close_packed_x: even for the finer block).  Default: see the module docstring.
    boundary : 'periodic' or 'fixed'
        'periodic': the double tube of the module docstring.  'fixed': the left state
        fills ``[x_min - reservoir[0], x_interface)`` and the right state
        ``[x_interface, x_max + reservoir[1])`` in a box open along x; the particles
        outside ``[x_min, x_max]`` are the boundary particles that hold the far-field
        states (``Config.boundary_x``, ``spmhd_jax.boundary``).
    reservoir : (float, float) >= 0
        Depths of the boundary regions beyond ``x_min`` and ``x_max`` ('fixed' only).
    kernel : kernels.Kernel, optional
        Given, the particle mass is ``rho_L V_L / S`` with ``S`` the left lattice's
        :func:`summation_factor` for this kernel and ``hfact``, so that the summation
        density of the undisturbed left state is ``rho_L`` (and that of the right state
        ``rho_R`` where the two lattices have the same shape).  None: ``m = rho_L V_L``.

    Returns
    -------
    ShockTubeIC

    Raises ValueError naming the parameter, its value and the allowed range for bad
    input (ndim not in 1..3, nx < 4, x_min >= x_max, interface outside
    (x_min, x_max), gamma <= 1, unknown lattice, hfact <= 0, bad transverse_layers,
    a density ratio too large for the resolution).
    """
    # ---------------------------------------------------------------- positions
    lay = tube_layout(left, right, gamma, ndim=ndim, nx=nx, x_min=x_min, x_max=x_max, x_interface=x_interface,
                      lattice=lattice, hfact=hfact, transverse_layers=transverse_layers, boundary=boundary,
                      reservoir=reservoir)
    ndim, gamma_f, hfact_f = len(lay.cells_left), float(gamma), float(hfact)
    x_min, x_max, x_interface = float(x_min), float(x_max), float(x_interface)
    sL, sR = np.asarray(lay.spacing_left), np.asarray(lay.spacing_right)
    cells_L, cells_R, L, L_left, fixed, m = lay.cells_left, lay.cells_right, lay.L, lay.L_left, lay.fixed, lay.mass
    n_xL, box, row_step = cells_L[0], lay.box, lay.row_step
    lo_t = list(box.lo[1:])
    rect_L = 0.75 if row_step == 2 and left.rho < right.rho else None   # the coarser block: last plane a/4
    if kernel is not None:
        m = m / summation_factor(lattice, sL, hfact_f, kernel, rect_L)
    rect_R = 0.25 if row_step == 2 and right.rho <= left.rho else None  # before / first plane a/4 after x_i
    xL = _block_points(lattice, [x_interface - L_left, *lo_t], sL, cells_L, rect_L)
    # close-packed: the right block continues the left's row/layer alternation
    # (ABAB...), so equal densities give one perfect lattice across the interface
    xR = (_block_points(lattice, [x_interface, *lo_t], sR, cells_R, rect_R) if rect_R is not None
          else _points(lattice, [x_interface, *lo_t], sR, cells_R, first_phase=n_xL % 2))
    x = np.concatenate([xL, xR], axis=0)
    # right sites past x_interface + L (only when seam_offset < 0) wrap to the far seam
    if not fixed:
        hi_x = x_interface + L
        x[:, 0] = np.where(x[:, 0] >= hi_x, x[:, 0] - 2.0 * L, x[:, 0])

    nLtot, nRtot = xL.shape[0], xR.shape[0]
    N = nLtot + nRtot
    v = np.concatenate([np.tile(left.v, (nLtot, 1)), np.tile(right.v, (nRtot, 1))])
    B = np.concatenate([np.tile(left.B, (nLtot, 1)), np.tile(right.B, (nRtot, 1))])
    rho = np.concatenate([np.full(nLtot, left.rho), np.full(nRtot, right.rho)])
    P = np.concatenate([np.full(nLtot, left.P), np.full(nRtot, right.P)])
    masses = np.full(N, m)
    u = P / ((gamma_f - 1.0) * rho)
    h = hfact_f * (masses / rho) ** (1.0 / ndim)

    return ShockTubeIC(
        x=x,
        v=v,
        B=B,
        m=masses,
        u=u,
        h=h,
        box=box,
        left=left,
        right=right,
        gamma=gamma_f,
        x_interface=x_interface,
        x_min=x_min,
        x_max=x_max,
        lattice=lattice,
        hfact=hfact_f,
        spacing_left=lay.spacing_left,
        spacing_right=lay.spacing_right,
        cells_left=cells_L,
        cells_right=cells_R,
        seam_offset=lay.seam_offset,
        boundary=boundary,
        row_step=row_step,
    )


def preset_shock_tube(name: str, **kwargs) -> ShockTubeIC:
    """``shock_tube(p.left, p.right, p.gamma, **kwargs)`` with ``p = PRESETS[name]``."""
    if name not in PRESETS:
        raise ValueError(f"name={name!r}; allowed: {', '.join(repr(k) for k in PRESETS)}")
    p = PRESETS[name]
    return shock_tube(p.left, p.right, p.gamma, **kwargs)
