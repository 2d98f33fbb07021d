"""Particle lattices for initial conditions (plain numpy, built outside jit).

Two lattices fill an axis-aligned box ``[lo, hi)`` in 1, 2 or 3 dimensions so that
the arrangement is periodic with the box as period:

``cubic``
    Cell-centred cubic (square in 2D, uniform line in 1D) lattice.  Along axis ``k``
    there are ``n_k`` cells of width ``s_k = L_k / n_k`` and the particles sit at the
    cell centres ``x = lo_k + (i + 1/2) s_k``, ``i = 0 .. n_k - 1``.  The number
    density is ``1 / prod(s_k)``.

``close_packed``
    2D: hexagonal (triangular) lattice with rows along ``x``: nearest-neighbour
    distance ``a`` along a row, rows spaced ``b = (sqrt(3)/2) a`` in ``y`` and every
    other row shifted by ``a/2`` in ``x``.
    3D: hexagonal close packing (ABAB stacking) of such layers, layers spaced
    ``c = sqrt(2/3) a`` in ``z``, the B layers shifted by ``(a/2, b/3)``, the centroid
    of an A triangle, so every particle has 12 neighbours at distance ``a``.
    Within a row the particles sit at ``lo_x + (i + 1/4 + (j mod 2)/2 [+ 1/2 in B
    layers]) a`` (mod ``L_x``), so the two row phases are ``a/4`` from the walls of
    the box; rows at ``lo_y + (j + 1/2) b``, layers at ``lo_z + (k + 1/2) c``.
    The number of rows (``y``) and of layers (``z``) must be even for the
    alternation to be periodic.  One particle per ``a b`` (2D) or ``a b c`` (3D), so
    the number density is ``2 / (sqrt(3) a^2)`` (2D) and ``sqrt(2) / a^3`` (3D) for
    the undistorted lattice.  In 1D the close-packed lattice is the cubic one.

Rule when ``[lo, hi)`` is not an exact multiple of the spacing
--------------------------------------------------------------
**The spacing is adjusted, never the box.**  Along every axis the number of cells
``n`` is the integer (``n >= 1``; for close-packed rows and layers an even
``n >= 2``) for which the realised spacing ``L / n`` is closest to the nominal one
(``dx`` for cubic; ``dx``, ``(sqrt(3)/2) dx``, ``sqrt(2/3) dx`` along ``x, y, z`` for
close-packed); ties go to the larger ``n``.  Each axis is adjusted independently,
so a close-packed lattice in a box that does not fit it is very slightly stretched
or squeezed along some axes (it stays periodic; nearest-neighbour distances differ
from ``dx`` by the relative adjustment).  The realised spacings and the number
density are returned so that masses can be set from them exactly.

References: the cubic and close-packed lattices are the standard starting
arrangements for SPH tests, e.g. Price (2012), J. Comput. Phys. 231, 759, §5;
the SPMHD review (Tricco 2023, "Smoothed particle magnetohydrodynamics",
§3.2.1: cubic lattices for the 3D Brio-Wu shock tube).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from spmhd_jax.box import Box

__all__ = [
    "KINDS",
    "Lattice",
    "cubic_lattice",
    "close_packed_lattice",
    "perturb",
    "make_lattice",
    "nominal_spacings",
    "choose_cells",
    "cell_counts",
    "lattice_points",
]

KINDS = ("cubic", "close_packed")

_SQRT3_2 = np.sqrt(3.0) / 2.0
_SQRT2_3 = np.sqrt(2.0 / 3.0)


# --------------------------------------------------------------------------- validation
def _as_bounds(lo, hi, name_lo: str = "lo", name_hi: str = "hi"):
    lo = np.atleast_1d(np.asarray(lo, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(hi, dtype=np.float64))
    if lo.ndim != 1 or not 1 <= lo.size <= 3:
        raise ValueError(f"{name_lo} has shape {lo.shape}; allowed: a scalar or 1, 2 or 3 components")
    if hi.shape != lo.shape:
        raise ValueError(
            f"{name_hi} has {hi.size} components but {name_lo} has {lo.size}; they must match"
        )
    for k in range(lo.size):
        if not (np.isfinite(lo[k]) and np.isfinite(hi[k])):
            raise ValueError(f"{name_lo}/{name_hi} axis {k}: lo={lo[k]}, hi={hi[k]}; need finite values")
        if not lo[k] < hi[k]:
            raise ValueError(f"{name_lo}/{name_hi} axis {k}: lo={lo[k]} >= hi={hi[k]}; need lo < hi")
    return lo, hi


def _as_spacing(dx, ndim: int, name: str = "dx") -> np.ndarray:
    arr = np.atleast_1d(np.asarray(dx, dtype=np.float64))
    if arr.ndim != 1 or arr.size not in (1, ndim):
        raise ValueError(f"{name} has shape {np.shape(dx)}; allowed: a scalar or {ndim} components")
    if arr.size == 1:
        arr = np.repeat(arr, ndim)
    for k, v in enumerate(arr):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}={dx!r} (axis {k}: {v}); allowed: finite and > 0")
    return arr


def _check_kind(kind) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}; allowed: {', '.join(repr(k) for k in KINDS)}")
    return kind


# --------------------------------------------------------------------------- cell counts
def choose_cells(length: float, spacing: float, even: bool = False) -> int:
    """Number of cells ``n`` whose width ``length / n`` is closest to ``spacing``.

    ``n >= 1`` (``n >= 2`` and even when ``even``).  Of the two candidates bracketing
    ``length / spacing`` the one minimising ``|length/n - spacing|`` wins; ties go to
    the larger ``n``.
    """
    length = float(length)
    spacing = float(spacing)
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"length={length}; allowed: finite and > 0")
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing={spacing}; allowed: finite and > 0")
    step = 2 if even else 1
    q = length / (spacing * step)
    cands = {max(1, int(np.floor(q))), max(1, int(np.ceil(q)))}
    best = min(cands, key=lambda n: (abs(length / (n * step) - spacing), -n))
    return best * step


def nominal_spacings(kind: str, dx: float, ndim: int) -> np.ndarray:
    """Nominal lattice spacings along each axis for nearest-neighbour distance ``dx``.

    cubic: ``(dx, dx, dx)``; close-packed: ``(dx, (sqrt(3)/2) dx, sqrt(2/3) dx)``
    (row spacing of a hexagonal layer, layer spacing of hcp), truncated to ``ndim``.
    """
    _check_kind(kind)
    if kind == "cubic" or ndim == 1:
        return np.full(ndim, float(dx))
    return float(dx) * np.array([1.0, _SQRT3_2, _SQRT2_3])[:ndim]


def _even_axes(kind: str, ndim: int) -> tuple[bool, ...]:
    if kind == "cubic" or ndim == 1:
        return (False,) * ndim
    return (False,) + (True,) * (ndim - 1)


def cell_counts(kind: str, lo, hi, dx) -> tuple[int, ...]:
    """The cells per axis of the ``kind`` lattice :func:`make_lattice` builds in
    ``[lo, hi)`` for the nominal spacing ``dx``, without building it: the lattice has
    ``prod(cells)`` particles.  The same checks (ValueError) as :func:`make_lattice`."""
    _check_kind(kind)
    lo, hi = _as_bounds(lo, hi)
    ndim = lo.size
    L = hi - lo
    if kind == "cubic":
        dx = _as_spacing(dx, ndim)
        return tuple(choose_cells(L[k], dx[k]) for k in range(ndim))
    dx = np.atleast_1d(np.asarray(dx, dtype=np.float64))
    if dx.size != 1:
        raise ValueError(f"dx={dx!r}; a close-packed lattice takes one nearest-neighbour distance (a scalar)")
    _as_spacing(dx, 1)
    nominal = nominal_spacings("close_packed", float(dx[0]), ndim)
    even = _even_axes("close_packed", ndim)
    return tuple(choose_cells(L[k], nominal[k], even=even[k]) for k in range(ndim))


def lattice_points(kind: str, lo, spacing, cells, *, require_even: bool = True) -> np.ndarray:
    """Particle positions of a lattice with given origin, spacings and cell counts.

    The lattice occupies ``[lo, lo + cells * spacing)``: cubic sites at
    ``lo + (i + 1/2) s``; close-packed sites as described in the module docstring
    (row phase ``1/4 + (j mod 2)/2``, plus ``1/2`` in ``x`` and ``1/3`` row in ``y``
    for the B layers of hcp, all taken modulo the box).  ``spacing`` here are the
    *cell* spacings ``(a, b, c)``, not the nearest-neighbour distance.  Positions are
    ordered with ``x`` varying slowest.  For close-packed the counts along ``y`` and
    ``z`` must be even for the lattice to be periodic (ValueError otherwise, unless
    ``require_even=False``: then the alternation is simply cut at the box edge, for
    callers that do not need periodicity along that axis).
    """
    _check_kind(kind)
    lo = np.atleast_1d(np.asarray(lo, dtype=np.float64))
    s = np.atleast_1d(np.asarray(spacing, dtype=np.float64))
    n = np.atleast_1d(np.asarray(cells)).astype(np.int64)
    ndim = lo.size
    if s.size != ndim or n.size != ndim:
        raise ValueError("lattice_points: lo, spacing and cells must have the same number of components")
    if np.any(n < 1):
        raise ValueError(f"cells={tuple(n)}; allowed: integers >= 1")
    even = _even_axes(kind, ndim)
    for k in range(ndim):
        if require_even and even[k] and n[k] % 2:
            raise ValueError(
                f"cells[{k}]={n[k]}; a close-packed lattice needs an even number of rows/layers "
                "along y and z to be periodic"
            )
    idx = np.meshgrid(*[np.arange(m, dtype=np.float64) for m in n], indexing="ij")
    idx = [a.reshape(-1) for a in idx]
    if kind == "cubic" or ndim == 1:
        frac = [i + 0.5 for i in idx]
    else:
        j = idx[1]
        layer_b = (idx[2] % 2) if ndim == 3 else np.zeros_like(j)
        fx = np.mod(idx[0] + 0.25 + 0.5 * (j % 2) + 0.5 * layer_b, n[0])
        fy = np.mod(j + 0.5 + layer_b / 3.0, n[1])
        frac = [fx, fy] + ([idx[2] + 0.5] if ndim == 3 else [])
    return np.stack([lo[k] + frac[k] * s[k] for k in range(ndim)], axis=-1)


# --------------------------------------------------------------------------- public lattices
def cubic_lattice(lo, hi, dx):
    """Cell-centred cubic lattice filling ``[lo, hi)``, periodic with the box.

    Parameters
    ----------
    lo, hi : float or sequence of 1-3 floats
        Box corners, ``lo < hi`` on every axis.
    dx : float or sequence
        Nominal spacing (one value, or one per axis).

    Along each axis ``n_k = choose_cells(L_k, dx_k)`` cells, realised spacing
    ``s_k = L_k / n_k`` (the spacing is adjusted to fit, never the box), sites
    ``lo_k + (i + 1/2) s_k``.  Number density ``1 / prod(s_k)``.

    Returns
    -------
    x : ndarray (N, ndim), N = prod(n_k), ordered with x varying slowest
    spacing : ndarray (ndim,), the realised spacing per axis
    """
    lo, hi = _as_bounds(lo, hi)
    cells = cell_counts("cubic", lo, hi, dx)
    s = (hi - lo) / np.asarray(cells, dtype=np.float64)
    return lattice_points("cubic", lo, s, cells), s


def _close_packed(lo, hi, dx):
    lo, hi = _as_bounds(lo, hi)
    cells = cell_counts("close_packed", lo, hi, dx)
    s = (hi - lo) / np.asarray(cells, dtype=np.float64)
    return lattice_points("close_packed", lo, s, cells), s, cells


def close_packed_lattice(lo, hi, dx):
    """Hexagonal (2D) / hexagonal-close-packed (3D) lattice filling ``[lo, hi)``.

    Nominal nearest-neighbour distance ``dx``: rows along ``x`` with spacing
    ``a ~ dx``, rows in ``y`` spaced ``b ~ (sqrt(3)/2) dx`` (even number of rows),
    layers in ``z`` spaced ``c ~ sqrt(2/3) dx`` (even number of layers, ABAB
    stacking).  Each of ``a, b, c`` is adjusted independently to ``L_k / n_k`` so the
    lattice tiles the box periodically (the box is never changed).  In 1D this is the
    cubic lattice.

    Returns
    -------
    x : ndarray (N, ndim)
    number_density : float, ``N / V = 1 / (a b c)`` (realised, including adjustments;
        ``2/(sqrt(3) dx^2)`` in 2D and ``sqrt(2)/dx^3`` in 3D for a box that fits).
    """
    x, s, _ = _close_packed(lo, hi, dx)
    return x, float(1.0 / np.prod(s))


# --------------------------------------------------------------------------- perturbation
def _wrap_np(x: np.ndarray, box: Box) -> np.ndarray:
    lo = np.asarray(box.lo, dtype=np.float64)
    hi = np.asarray(box.hi, dtype=np.float64)
    L = hi - lo
    per = np.asarray(box.periodic, dtype=bool)
    w = lo + np.mod(x - lo, L)
    w = np.where(w >= hi, lo, w)  # np.mod can round up to L for tiny negative offsets
    return np.where(per, w, x)


def perturb(x, amplitude: float, seed=0, box: Box | None = None) -> np.ndarray:
    """Randomly displace each particle by up to ``amplitude`` per axis.

    ``x' = x + amplitude * U(-1, 1)`` independently per particle and axis, drawn
    from ``numpy.random.default_rng(seed)`` (``seed`` may be an int or a
    ``numpy.random.Generator``), so the result is reproducible.  ``amplitude`` is an
    absolute length.  Along the periodic axes of ``box`` the result is wrapped into
    ``[lo, hi)``; open axes (or ``box=None``) are left unwrapped.  Returns a new
    array; ``x`` is not modified.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise ValueError(f"x has shape {x.shape}; allowed: (N, ndim) with ndim 1, 2 or 3")
    amplitude = float(amplitude)
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise ValueError(f"amplitude={amplitude}; allowed: finite and >= 0")
    if box is not None and box.ndim != x.shape[1]:
        raise ValueError(f"box has ndim={box.ndim} but x has {x.shape[1]} components")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    out = x + amplitude * rng.uniform(-1.0, 1.0, size=x.shape)
    if box is not None:
        out = _wrap_np(out, box)
    return out


# --------------------------------------------------------------------------- front door
@dataclass(frozen=True)
class Lattice:
    """Result of :func:`make_lattice`.

    x : (N, ndim) positions; kind; spacing : realised cell spacings per axis
    (``s_k`` for cubic, ``(a, b, c)`` for close-packed); cells : cells per axis;
    number_density : ``N / V``; box : the (periodic) box it tiles.
    """

    x: np.ndarray
    kind: str
    spacing: tuple[float, ...]
    cells: tuple[int, ...]
    number_density: float
    box: Box

    @property
    def n(self) -> int:
        return int(self.x.shape[0])


def make_lattice(
    kind: str,
    lo,
    hi,
    dx,
    *,
    perturbation: float = 0.0,
    seed=0,
    periodic: bool | Sequence[bool] = True,
) -> Lattice:
    """Single front door: build a ``kind`` lattice in ``[lo, hi)``.

    Parameters
    ----------
    kind : 'cubic' or 'close_packed'
    lo, hi : box corners (1-3 components), ``lo < hi``
    dx : nominal spacing (cubic; scalar or per axis) or nearest-neighbour distance
        (close_packed; scalar), ``> 0``.  Adjusted per axis to tile the box exactly.
    perturbation : optional random displacement amplitude (absolute length, ``>= 0``),
        see :func:`perturb`; ``seed`` makes it reproducible.
    periodic : periodic flag(s) for the returned :class:`~spmhd_jax.box.Box` (the
        lattice itself always tiles the box periodically; this only decides where a
        perturbed particle is wrapped).

    Raises ValueError naming the parameter and its allowed values for a bad ``kind``,
    ``dx <= 0``, ``lo >= hi``, mismatched dimensions or a negative perturbation.
    """
    _check_kind(kind)
    lo_a, hi_a = _as_bounds(lo, hi)
    ndim = lo_a.size
    if kind == "cubic":
        _as_spacing(dx, ndim)
        x, s = cubic_lattice(lo_a, hi_a, dx)
        cells = tuple(int(round(v)) for v in (hi_a - lo_a) / s)
    else:
        x, s, cells = _close_packed(lo_a, hi_a, dx)
        cells = tuple(int(c) for c in cells)
    box = Box(tuple(lo_a), tuple(hi_a), periodic)
    perturbation = float(perturbation)
    if not (np.isfinite(perturbation) and perturbation >= 0):
        raise ValueError(f"perturbation={perturbation}; allowed: finite and >= 0")
    if perturbation > 0:
        x = perturb(x, perturbation, seed=seed, box=box)
    return Lattice(
        x=x,
        kind=kind,
        spacing=tuple(float(v) for v in s),
        cells=cells,
        number_density=float(x.shape[0] / box.volume),
        box=box,
    )
