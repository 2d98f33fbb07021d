"""Host cell-list neighbour search (numba): the native backend's search when h is nearly
uniform.

It returns the rows of ``neighbours`` eq. (1), every ``b ≠ a`` with

    |r_ab| < f max(h_a, h_b),        f = (1 + s) R,

``r_ab`` the minimum image, as padded ``(N, K)`` int32 rows (padding ``N``) and the
true counts.  The test is computed bit for bit as the k-d tree path's filter does it
(``rows.pair_distance_squared``: the same separations, the squares summed axis by
axis, the same radius), so both paths give the same pair set; only the order of the
entries in a row differs.

Cells.  The box is cut into cells of width ``w ≥ r_q / m`` along every axis, with
``r_q = f max(h)`` (inflated by 1e-6 against rounding) and ``m = 2`` cells per search
radius: a partner of ``a`` lies at most ``m`` cells away along each axis, so particle
``a`` visits the ``(2m + 1)^d`` cells around its own (all cells of an axis with fewer
than ``2m + 1``, each once).  Along a periodic axis of length L there are
``floor(m L / r_q)`` cells that wrap; along an open axis, cells of width ``r_q / m``
from the smallest coordinate.  The candidate volume is ``(2m+1)^d (r_q/m)^d``, 3.7× the
search sphere in 3D for ``m = 2`` (6.4× for ``m = 1``), and the candidates of a cell are
contiguous in memory (positions copied in cell order).

Periodic images.  The stencil of a cell along a periodic axis is one run of consecutive
cells, or two where it wraps; every candidate of the wrapped run lies one period away, so
its separation is ``(x_b − x_a) ∓ L`` and that of the other run ``x_b − x_a``: a shift
per run instead of a minimum-image test per candidate.  With positions inside
[lo, lo + L) and at least 2m + 2 = 6 cells the shift is the one the minimum image takes
(``_minimum_image``'s test |d| > L/2 with rint(d/L) = ±1) for every candidate that could
lie within r_q ≤ L/3, and the same floating-point operations give the same bits.  An axis with fewer cells, or with a
position outside the box, falls back to the minimum image of each candidate.

Per-particle radii.  The cell width follows the largest h, so a particle with a smaller
h tests more candidates than its own sphere holds, by ``(max h / h_a)^d``.  ``applies``
therefore accepts a search only when ``max h ≤ 2 min h`` (at most 8× in 3D) and the grid
has at most 8 cells per particle (an open box with a few distant clumps would otherwise
allocate an empty grid); otherwise the k-d tree with its levels of h is used.

Order and threads.  Rows are filled in parallel over columns of cells (numba
``prange``); each row is written by one thread, its entries in the order of the cells
visited and, inside a cell, of the particles' cell order, so the rows do not depend on
the number of threads.  Rows with more than K partners keep the first K (``count``
holds the true number, so the caller's overflow check sees it).

The first call in a fresh environment compiles the kernel; numba caches it on disk.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..box import Box

# cells per search radius along each axis
CELLS_PER_RADIUS = 2
# the cell list is used when max(h) <= H_RATIO min(h) and it has at most
# MAX_CELLS_PER_PARTICLE cells per particle
H_RATIO = 2.0
MAX_CELLS_PER_PARTICLE = 8
# relative widening of the cells against rounding in the binning
_GUARD = 1e-6


def grid(x, h, box: Box, factor):
    """Cell counts per axis (3,; 1 for the axes beyond ndim) and each particle's flat
    cell index (N,), binned from its coordinates with periodic axes wrapped and open
    ones counted from their minimum."""
    n, d = x.shape
    rq = factor * float(h.max()) * (1.0 + _GUARD)
    m = CELLS_PER_RADIUS
    ncell = np.ones(3, np.int64)
    cell = np.zeros(n, np.int64)
    for k in range(d):
        if box.periodic[k]:
            L = box.size[k]
            v = np.mod(x[:, k] - box.lo[k], L)
            ncell[k] = max(1, int(math.floor(m * L / rq)))
            w = L / ncell[k]
        else:
            v = x[:, k] - x[:, k].min()
            w = rq / m
            ncell[k] = int(float(v.max()) / w) + 1
        ck = np.minimum((v / w).astype(np.int64), ncell[k] - 1)
        cell = cell * ncell[k] + np.maximum(ck, 0)
    return ncell, cell


def applies(x, h, box: Box, factor) -> bool:
    """True when the cell list is the better search for (x, h): max h ≤ H_RATIO min h and
    at most MAX_CELLS_PER_PARTICLE cells per particle."""
    hmin, hmax = float(h.min()), float(h.max())
    if not hmax <= H_RATIO * hmin:
        return False
    rq = factor * hmax * (1.0 + _GUARD)
    cells = 1.0
    for k in range(x.shape[1]):
        ext = box.size[k] if box.periodic[k] else float(np.ptp(x[:, k]))
        cells *= max(1.0, CELLS_PER_RADIUS * ext / rq + 1.0)
    return cells <= MAX_CELLS_PER_PARTICLE * x.shape[0] + 64


def _axis_runs(n, m, periodic, L):
    """Per cell coordinate c along one axis, the cells to visit as up to two runs
    [first, last] of consecutive cells (a second run where a periodic stencil wraps);
    (-1, -1) marks an unused run; and the shift of each run, (n, 2): the multiple of
    the period that the minimum image subtracts from x_b - x_a for every partner in it
    (``_minimum_image``; valid for positions inside the box and at least 2m + 2 cells, see
    the module docstring)."""
    runs = np.full((n, 2, 2), -1, np.int64)
    shifts = np.zeros((n, 2))
    for c in range(n):
        lo, hi = c - m, c + m
        if n < 2 * m + 1:
            runs[c, 0] = (0, n - 1)
        elif not periodic:
            runs[c, 0] = (max(lo, 0), min(hi, n - 1))
        elif lo < 0:
            runs[c, 0] = (0, hi)
            runs[c, 1] = (lo + n, n - 1)
            shifts[c, 1] = L      # the wrapped cells lie a period above: x_b - x_a ≈ +L
        elif hi >= n:
            runs[c, 0] = (lo, n - 1)
            runs[c, 1] = (0, hi - n)
            shifts[c, 1] = -L
        else:
            runs[c, 0] = (lo, hi)
    return runs, shifts


@numba.njit(inline="always")
def _minimum_image(d, L, half):
    """The minimum image of a separation d along a periodic axis of length L, as
    ``Box.minimum_image`` gives it (the rint branch only where |d| > L/2, where it is not
    zero): the test of each candidate where the runs' shifts do not apply."""
    if d > half or d < -half:
        d -= L * np.rint(d / L)
    return d


def _stencil_width(runs):
    """The most cells of one axis that a stencil visits (the widest pair of runs)."""
    width = (runs[:, :, 1] - runs[:, :, 0] + 1) * (runs[:, :, 0] >= 0)
    return int(width.sum(axis=1).max()) if len(runs) else 1


@numba.njit(parallel=True, cache=True)
def _fill(xs, hs, order, cell_start, ncell, runs0, runs1, runs2, shifts0, shifts1, shifts2,
          each, size, factor, near_factor, K, pad, cap, queried, first, idx, count, near_count):
    """Rows ``idx[a - first]``, counts and near counts of the particles a in
    [first, first + len(idx)), parallel over columns (c0, c1) of cells (``queried``: the
    cells that hold one of them).  ``xs`` (N, 3), ``hs``: positions and h in cell order (``order[i]``
    the particle at cell-order position i); ``cell_start`` the CSR offsets of the cells;
    ``cap`` at least the candidates of any stencil.

    Per cell, the stencil's candidates are copied once, in the order visited, into
    contiguous buffers with their runs' shifts; each particle of the cell then tests them
    all in loops without a branch that depends on the candidate (vectorised, unlike
    tests inside the runs' nested loops), one axis at a time so that the squares are
    summed in the same order as ``rows.pair_distance_squared``.  The partners
    are appended to a near and a far list, and a row is the near list, then the far one,
    each in the order visited (a row with more than K partners: the first K visited, near
    ones first)."""
    n0, n1, n2 = ncell[0], ncell[1], ncell[2]
    n_rows = idx.shape[0]
    half = 0.5 * size
    for col in numba.prange(n0 * n1):
        c0 = col // n1
        c1 = col - c0 * n1
        fnear = np.empty(K + 1, np.int64)   # the near partners (particle indices)
        ffar = np.empty(K + 1, np.int64)    # and the others
        cand = np.empty(cap, np.int64)      # the stencil's candidates (particle indices)
        bx = np.empty((3, cap))             # their coordinates
        shift = np.empty((3, cap))          # and their runs' shifts
        bh = np.empty(cap)
        d2 = np.empty(cap)
        kept = np.empty(cap, np.bool_)
        close = np.empty(cap, np.bool_)
        for c2 in range(n2):
            cell = col * n2 + c2
            if not queried[cell]:
                continue
            M = 0
            for r0 in range(2):
                if runs0[c0, r0, 0] < 0:
                    continue
                for i0 in range(runs0[c0, r0, 0], runs0[c0, r0, 1] + 1):
                    for r1 in range(2):
                        if runs1[c1, r1, 0] < 0:
                            continue
                        for i1 in range(runs1[c1, r1, 0], runs1[c1, r1, 1] + 1):
                            base = (i0 * n1 + i1) * n2
                            for r2 in range(2):
                                if runs2[c2, r2, 0] < 0:
                                    continue
                                for ib in range(cell_start[base + runs2[c2, r2, 0]],
                                                cell_start[base + runs2[c2, r2, 1] + 1]):
                                    cand[M] = order[ib]
                                    for k in range(3):
                                        bx[k, M] = xs[ib, k]
                                    shift[0, M] = shifts0[c0, r0]
                                    shift[1, M] = shifts1[c1, r1]
                                    shift[2, M] = shifts2[c2, r2]
                                    bh[M] = hs[ib]
                                    M += 1
            for ia in range(cell_start[cell], cell_start[cell + 1]):
                a = order[ia]
                if a < first or a >= first + n_rows:
                    continue
                for k in range(3):
                    xa, L, hk, bk, sk = xs[ia, k], size[k], half[k], bx[k], shift[k]
                    if each[k]:
                        for t in range(M):
                            d = _minimum_image(bk[t] - xa, L, hk)
                            d2[t] = d * d if k == 0 else d2[t] + d * d
                    elif k == 0:
                        for t in range(M):
                            d = (bk[t] - xa) - sk[t]
                            d2[t] = d * d
                    else:
                        for t in range(M):
                            d = (bk[t] - xa) - sk[t]
                            d2[t] += d * d
                ha = hs[ia]
                for t in range(M):
                    hm = max(ha, bh[t])
                    rm, rn = factor * hm, near_factor * hm
                    kept[t] = (d2[t] < rm * rm) & (cand[t] != a)
                    close[t] = d2[t] < rn * rn
                # branch-free appends to the near and the far list: a slot is
                # overwritten unless its pair joins that list
                nn = 0
                nf = 0
                for t in range(M):
                    fnear[min(nn, K)] = cand[t]
                    ffar[min(nf, K)] = cand[t]
                    nn += kept[t] & close[t]
                    nf += kept[t] & ~close[t]
                na = nn + nf
                r = a - first
                if na <= K:
                    for j in range(nn):
                        idx[r, j] = fnear[j]
                    for j in range(nf):
                        idx[r, nn + j] = ffar[j]
                    for j in range(na, K):
                        idx[r, j] = pad
                else:   # overflow: the first K partners visited, near ones first
                    j = 0
                    for near_pass in (True, False):
                        listed = 0
                        for t in range(M):
                            if kept[t]:
                                if listed == K:
                                    break
                                listed += 1
                                if close[t] == near_pass:
                                    idx[r, j] = cand[t]
                                    j += 1
                count[r] = na
                near_count[r] = nn


def rows(x, h, box: Box, factor, K, n_threads, near_factor, out=None, queries=None):
    """Padded rows (M, K) int32, true counts (M,) int32 of eq. (1) and near counts (M,)
    int32 of the query particles ``queries`` = (first, last) (all N by default; M =
    last - first), searched among all N with the cell list in ``n_threads`` threads (x
    float64 (N, ndim), h float64 (N,)).  The near partners, |r_ab| < ``near_factor``
    max(h_a, h_b), come first in each row (``near_count`` of them, counted over all
    partners also where a row is truncated).  A particle's row is the same whatever the
    query range and the thread count.  ``out``: the three arrays to fill instead of new
    ones (the output buffers of the FFI call, ``host_ffi``), returned."""
    n, d = x.shape
    ncell, cell = grid(x, h, box, factor)
    order = np.argsort(cell, kind="stable")
    cell_start = np.searchsorted(cell[order], np.arange(int(np.prod(ncell)) + 1))
    xs = np.zeros((n, 3))
    xs[:, :d] = x[order]
    periodic = np.zeros(3, np.bool_)
    size = np.ones(3)
    for k in range(d):
        periodic[k] = box.periodic[k]
        size[k] = box.size[k] if box.periodic[k] else 1.0
    runs, shifts = zip(*[_axis_runs(int(ncell[k]), CELLS_PER_RADIUS if k < d else 0,
                                    bool(periodic[k]), float(size[k])) for k in range(3)])
    # the minimum image candidate by candidate along a periodic axis with too few cells
    # for the shifts of the runs, or with positions outside [lo, lo + L)
    each = np.array([bool(periodic[k]) and (
        ncell[k] < 2 * CELLS_PER_RADIUS + 2
        or not np.all((x[:, k] >= box.lo[k]) & (x[:, k] < box.lo[k] + box.size[k])))
        for k in range(3)])
    first, last = (0, n) if queries is None else queries
    queried = np.zeros(int(np.prod(ncell)), np.bool_)
    queried[cell[first:last]] = True
    if out is None:
        m = last - first
        out = np.empty((m, K), np.int32), np.empty(m, np.int32), np.empty(m, np.int32)
    idx, count, near_count = out
    numba.set_num_threads(max(1, min(n_threads, numba.config.NUMBA_NUM_THREADS)))
    _fill(xs, h[order], order.astype(np.int64), cell_start, ncell, runs[0], runs[1], runs[2],
          shifts[0], shifts[1], shifts[2], each, size, float(factor), float(near_factor), int(K), n,
          int(np.diff(cell_start).max(initial=0)) * _stencil_width(runs[0]) * _stencil_width(runs[1])
          * _stencil_width(runs[2]) + 1, queried, int(first), idx, count, near_count)
    return idx, count, near_count
