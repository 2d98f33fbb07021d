"""Matplotlib figures for snapshots and runs (headless-safe: the Agg backend is used
when no display is set)."""
from __future__ import annotations

import functools
import os

import matplotlib

if not os.environ.get("DISPLAY") and matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .kernels import get_kernel  # noqa: E402

LABELS = {"rho": r"$\rho$", "vx": r"$v_x$", "vy": r"$v_y$", "vz": r"$v_z$", "P": r"$P$", "u": r"$u$",
          "By": r"$B_y$", "Bz": r"$B_z$", "h": r"$h$", "alpha": r"$\alpha$"}


def particle_fields(snap) -> dict:
    """Per-particle 1D fields (numpy) from a snapshot dict or a RunResult, in the order of
    the particles' ids."""
    if hasattr(snap, "carry"):
        s, f = snap.carry.state, snap.carry.fluid
        snap = dict(x=s.x, v=s.v, B=s.B, rho=f.rho, P=f.P, u=s.u, h=s.h, alpha=s.alpha, time=s.time, id=s.id)
    x = np.asarray(snap["x"])
    order = np.argsort(np.asarray(snap["id"]), kind="stable") if snap.get("id") is not None else np.arange(len(x))
    x = x[order]
    v = np.asarray(snap["v"])[order]
    out = dict(x=x[:, 0], vx=v[:, 0], vy=v[:, 1], vz=v[:, 2])
    if snap.get("B") is not None:   # hydrodynamics carries no field
        B = np.asarray(snap["B"])[order]
        out |= dict(Bx=B[:, 0], By=B[:, 1], Bz=B[:, 2])
    for k in ("rho", "P", "u", "h", "alpha"):
        out[k] = np.asarray(snap[k])[order]
    out["time"] = float(snap["time"])
    return out


def shock_tube_figure(snap, exact=None, fields=("rho", "vx", "P", "u"), window=None, path=None, title=None):
    """Particle values against x with the exact solution (a dict of arrays on ``exact['x']``)."""
    f = particle_fields(snap)
    sel = np.ones_like(f["x"], bool) if window is None else (f["x"] >= window[0]) & (f["x"] <= window[1])
    fig, axes = plt.subplots(2, (len(fields) + 1) // 2, figsize=(5 * ((len(fields) + 1) // 2), 7), squeeze=False)
    for ax, name in zip(axes.flat, fields):
        ax.plot(f["x"][sel], f[name][sel], ".", ms=3, color="C0", label="SPH particles")
        if exact is not None and name in exact:
            ax.plot(exact["x"], exact[name], "-", lw=1, color="k", label="reference")
        ax.set_xlabel("x")
        ax.set_ylabel(f"{LABELS.get(name, name)} [{UNITS}]")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize=8)
    fig.suptitle(title or f"t = {f['time']:.3g}")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


# legend entries of the ``diagnostics.summary`` keys
SUMMARY_LABELS = {"E_kin": r"$E_{\rm kin}$", "E_th": r"$E_{\rm th}$", "E_tot": r"$E_{\rm tot}$",
                  "E_mag": r"$E_{\rm mag}$", "E_psi": r"$E_\psi$", "divB_mean": r"mean $h|\nabla\cdot B|/|B|$",
                  "divB_median": r"median $h|\nabla\cdot B|/|B|$", "divB_max": r"max $h|\nabla\cdot B|/|B|$",
                  "mean_alpha": r"mean $\alpha$", "mean_neighbours": "mean neighbours"}


def time_series(history, keys=("E_kin", "E_th", "E_tot"), path=None, ylabel=None, log=False):
    """Diagnostics from ``RunResult.history`` against time, one labelled curve per key,
    from the history's first row (the CLI's history starts with the initial state)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    energies = all(k.startswith("E_") for k in keys)
    history_panel(ax, history, list(keys), labels=[SUMMARY_LABELS.get(k, k) for k in keys], log=log,
                  ylabel=ylabel or (f"energy [{UNITS}]" if energies else None))
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


# ----------------------------------------------------------------------------------
# kernel-interpolated maps
# ----------------------------------------------------------------------------------
FIELD_LABELS = {"rho": r"$\rho$", "P": r"$P$", "u": r"$u$", "h": r"$h$", "psi": r"$\psi/c_h$",
                "alpha": r"$\alpha$", "alpha_B": r"$\alpha_B$", "divB": r"$\nabla\cdot B$",
                "|B|": r"$|B|$", "|v|": r"$|v|$",
                **{f"{q}{ax}": f"${q}_{ax}$" for q in ("v", "B") for ax in "xyz"}}


def field_values(a: dict, field) -> np.ndarray:
    """Per-particle values of ``field`` from ``io.snapshot_arrays`` output: a name
    (rho, P, u, h, psi, alpha, alpha_B, divB, vx … vz, Bx … Bz, |v|, |B|) or an array."""
    if not isinstance(field, str):
        q = np.asarray(field, dtype=np.float64)
        if q.shape != a["m"].shape:
            raise ValueError(f"field: an array needs shape {a['m'].shape}, got {q.shape}")
        return q
    if field in ("|v|", "|B|"):
        return np.linalg.norm(a[field[1]], axis=1)
    if len(field) == 2 and field[0] in "vB" and field[1] in "xyz":
        return a[field[0]][:, "xyz".index(field[1])]
    if field not in a or np.ndim(a[field]) != 1:
        names = sorted(k for k, v in a.items() if np.ndim(v) == 1) + ["vx..vz", "Bx..Bz", "|v|", "|B|"]
        raise ValueError(f"field={field!r} is not in this snapshot; available: {names}")
    return np.asarray(a[field], dtype=np.float64)


@functools.lru_cache(maxsize=16)
def _kernel_table(kernel_name: str, ndim: int, n: int = 4097):
    """(q, f(q)) of a kernel's shape function on ``n`` points of [0, R] (numpy): the maps
    interpolate it linearly (relative error below 1e-6 for M4 at this spacing)."""
    import jax

    kern = get_kernel(kernel_name)
    q = np.linspace(0.0, kern.radius, n)
    return q, np.asarray(jax.jit(kern.f, static_argnums=1)(q, ndim), dtype=np.float64)   # one compiled call


@functools.lru_cache(maxsize=8)
def _column_kernel_table(kernel_name: str, n: int = 1001):
    """F(q) = σ₃ ∫ f(√(q² + s²)) ds over the chord: the 3D kernel integrated along a
    line of sight, so ∫ W₃(r, h) dz = F(R_xy/h)/h² (Gauss–Legendre, 64 points on the chord)."""
    import jax

    kern = get_kernel(kernel_name)
    R = kern.radius
    q = np.linspace(0.0, R, n)
    s, w = np.polynomial.legendre.leggauss(64)
    half = np.sqrt(np.maximum(R * R - q * q, 0.0))
    ss = half[:, None] * s[None, :]
    f = np.asarray(jax.jit(kern.f, static_argnums=1)(np.sqrt(q[:, None] ** 2 + ss ** 2), 3))
    return q, kern.norm(3) * np.sum(f * w[None, :], axis=1) * half


# pixel-particle pairs evaluated per block of the stencil loop
_BLOCK_PAIRS = 1 << 21


def _splat(xy, radius, weight, lo, span, nx, ny, values):
    """Σ_b values_b w_b(pixel) over the particles at ``xy`` (M, 2) whose weight is
    non-zero within ``radius`` (M,) of their centre: ``weight(rows, r2)`` gives the kernel
    weights of the particles ``rows`` at squared distances ``r2`` (rows × pixels).  Each
    particle visits the pixels around it that can lie within its radius (the stencil of
    that radius in pixels), the particles grouped by stencil size; returns (ny·nx, k)
    sums, one column per value."""
    dpx = np.array([span[0] / nx, span[1] / ny])
    out = np.zeros((ny * nx, values.shape[1]))
    centre = np.floor((xy - lo) / dpx).astype(np.int64)   # the pixel holding the particle
    half = np.ceil(radius / dpx.min()).astype(np.int64)   # covers the pixel centres within radius
    for k in np.unique(half):
        rows = np.flatnonzero(half == k)
        off = np.arange(-k, k + 1)
        ox, oy = (a.ravel() for a in np.meshgrid(off, off))
        # a pixel o away is at least max(|o| - 1/2, 0) pixels from the particle, per axis
        near = np.maximum(np.abs(ox) - 0.5, 0) ** 2 + np.maximum(np.abs(oy) - 0.5, 0) ** 2 <= k * k
        ox, oy = ox[near], oy[near]
        per_block = max(1, _BLOCK_PAIRS // ox.size)
        for b0 in range(0, rows.size, per_block):
            r = rows[b0:b0 + per_block]
            ix, iy = centre[r, 0, None] + ox[None, :], centre[r, 1, None] + oy[None, :]
            dx = lo[0] + (ix + 0.5) * dpx[0] - xy[r, 0, None]
            dy = lo[1] + (iy + 0.5) * dpx[1] - xy[r, 1, None]
            r2 = dx * dx + dy * dy
            keep = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (r2 < radius[r, None] ** 2)
            w = np.where(keep, weight(r, r2), 0.0)
            pixel = np.where(keep, iy * nx + ix, 0).ravel()
            for c in range(values.shape[1]):
                out[:, c] += np.bincount(pixel, weights=(w * values[r, c, None]).ravel(), minlength=ny * nx)
    return out


def interpolate_grids(snap, fields=("rho",), *, scene=None, z=None, column=False, npix=200, lo=None, hi=None,
                      normalise=False):
    r"""Kernel interpolation of each of ``fields`` onto one pixel grid (2D maps, 3D slices
    and columns); the pixel-particle weights are evaluated once for all of them.

    q(r) = Σ_b (m_b/ρ_b) q_b W(|r - r_b|, h_b) (Monaghan 1992, ARA&A 30, 543; Price 2007,
    PASA 24, 159 for the rendering), with our kernel (``kernels.py``, from the snapshot's
    Config); in 3D either the slice z = ``z`` (default: the middle of the box) or, with
    ``column=True``, the column ∫ q dz = Σ_b (m_b/ρ_b) q_b F(R_b/h_b)/h_b² with F the
    line-of-sight integral of the 3D kernel.  ``normalise`` divides by the same sum of
    q = 1 (Shepard): exact for constants also near open edges; for a column it gives
    the volume-weighted mean of q along the line of sight.  Periodic axes of the
    snapshot's box wrap (the particles' periodic images, ``Box.images``, contribute).
    ``lo``, ``hi``: the (x, y) window (default: the box, or the particles' extent);
    ``npix``: pixels along the longer side.  A field is a name (``field_values``) or a
    per-particle array.  Each particle visits the pixels its support can reach; the
    weights are the kernel's shape function tabulated on 4097 points.

    Returns ``(images, extent)``: a list of (ny, nx) arrays, one per field, and
    (x0, x1, y0, y1).
    """
    from .box import Box
    from .io import snapshot_arrays

    if isinstance(fields, str) or not isinstance(fields, (list, tuple)):
        raise ValueError(f"interpolate_grids: fields={fields!r}; give a list of fields (interpolate_grid: one)")
    a = snapshot_arrays(snap, scene)
    x, h, m, rho = a["x"], a["h"], a["m"], a["rho"]
    d = x.shape[1]
    if d == 1:
        raise ValueError("interpolate_grid: needs a 2D or 3D snapshot (1D: use shock_tube_figure)")
    if column and d != 3:
        raise ValueError("interpolate_grid: column=True needs a 3D snapshot (a 2D snapshot is already a map)")
    q = np.stack([field_values(a, f) for f in fields], axis=1) if fields else np.zeros((len(m), 0))
    kern = get_kernel(a["kernel"] or "m4")
    R = kern.radius
    box = a["box"]
    periodic = box.periodic if box is not None else (False,) * d
    blo = np.asarray(box.lo if box is not None else x.min(axis=0))
    bhi = np.asarray(box.hi if box is not None else x.max(axis=0))
    lo = blo[:2] if lo is None else np.asarray(lo, dtype=float)
    hi = bhi[:2] if hi is None else np.asarray(hi, dtype=float)
    if lo.shape != (2,) or hi.shape != (2,) or not np.all(hi > lo):
        raise ValueError(f"interpolate_grid: need lo < hi (x, y), got lo={lo.tolist()}, hi={hi.tolist()}")
    if not (isinstance(npix, (int, np.integer)) and npix >= 2):
        raise ValueError(f"interpolate_grid: npix={npix!r}; need an int >= 2")
    span = hi - lo
    nx, ny = (npix, max(2, int(round(npix * span[1] / span[0])))) if span[0] >= span[1] else \
        (max(2, int(round(npix * span[0] / span[1]))), npix)

    vol = m / rho
    values = np.concatenate([vol[:, None] * q, vol[:, None]], axis=1)
    reach = R * h
    if d == 3 and not column:
        z0 = 0.5 * (blo[2] + bhi[2]) if z is None else float(z)
        dz = x[:, 2] - z0
        if periodic[2]:
            Lz = bhi[2] - blo[2]
            dz -= Lz * np.round(dz / Lz)
        sel = np.abs(dz) < reach
        x, h, values, dz, reach = x[sel], h[sel], values[sel], dz[sel], reach[sel]
    else:
        dz = np.zeros_like(h)
    xy = x[:, :2]
    if box is not None and any(periodic[:2]) and reach.size:
        plane = Box(tuple(blo[:2]), tuple(bhi[:2]), tuple(periodic[:2]))
        ghost_xy, index = plane.images(xy, float(reach.max()))
        xy = np.concatenate([xy, ghost_xy])
        h, values, dz = (np.concatenate([v, v[index]]) for v in (h, values, dz))
    radius = np.sqrt(np.maximum((R * h) ** 2 - dz ** 2, 0.0))
    inside = np.all((xy > lo - radius[:, None]) & (xy < hi + radius[:, None]), axis=1)   # touches the window
    xy, h, values, dz, radius = xy[inside], h[inside], values[inside], dz[inside], radius[inside]
    if column:
        qtab, ftab = _column_kernel_table(kern.name)
        weight = lambda r, r2: np.interp(np.sqrt(r2) / h[r, None], qtab, ftab, right=0.0) / h[r, None] ** 2
    else:
        dim = 3 if d == 3 else 2
        qtab, ftab = _kernel_table(kern.name, dim)
        sigma = kern.norm(dim)
        weight = lambda r, r2: (sigma / h[r, None] ** dim) * np.interp(
            np.sqrt(r2 + dz[r, None] ** 2) / h[r, None], qtab, ftab, right=0.0)
    sums = _splat(xy, radius, weight, lo, span, nx, ny, values)
    images = []
    for k in range(q.shape[1]):
        out = sums[:, k]
        if normalise:
            out = np.divide(out, sums[:, -1], out=np.zeros_like(out), where=sums[:, -1] > 0)
        images.append(out.reshape(ny, nx))
    return images, (lo[0], hi[0], lo[1], hi[1])


def interpolate_grid(snap, field="rho", *, scene=None, z=None, column=False, npix=200, lo=None, hi=None,
                     normalise=False):
    """``interpolate_grids`` of one field: returns ``(image (ny, nx), extent (x0, x1, y0, y1))``."""
    images, extent = interpolate_grids(snap, [field], scene=scene, z=z, column=column, npix=npix, lo=lo, hi=hi,
                                       normalise=normalise)
    return images[0], extent


# fields that take both signs: drawn with a diverging colour map centred on 0
SIGNED = ("vx", "vy", "vz", "Bx", "By", "Bz", "divB", "psi")
UNITS = "code units"


def field_label(field, units: bool = True) -> str:
    """The colour-bar or axis label of a field name: its symbol and, with ``units``, the
    units (code units: ``docs/conventions.md``, B with μ0 = 1)."""
    name = FIELD_LABELS.get(field, field) if isinstance(field, str) else "q"
    return f"{name} [{UNITS}]" if units else name


def map_npix(n_plane: int, lo=200, hi=500) -> int:
    """Pixels along the longer side of a map of ``n_plane`` particles in its plane:
    about 2 per particle spacing, between ``lo`` and ``hi``."""
    return int(np.clip(2.0 * np.sqrt(max(n_plane, 1)), lo, hi))


def draw_map(ax, image, extent, label, *, signed=False, cmap=None, log=False, title=None):
    """One interpolated map in ``ax``: ``imshow`` of ``image`` over ``extent`` (x0, x1,
    y0, y1) with a colour bar labelled ``label``, the axes labelled x and y.  ``signed``:
    a diverging map (``RdBu_r`` unless ``cmap``) centred on 0, from -max|q| to max|q|;
    else ``cmap`` (default viridis), on a log scale if ``log``.  Returns the image artist."""
    from matplotlib.colors import LogNorm

    norm, vmin, vmax = None, None, None
    if signed:
        cmap = cmap or "RdBu_r"
        top = float(np.max(np.abs(image))) if image.size else 0.0
        vmin, vmax = (-top, top) if top > 0 else (-1.0, 1.0)
    elif log:
        positive = image[image > 0]
        norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if positive.size else None
    im = ax.imshow(image, origin="lower", extent=extent, cmap=cmap or "viridis", norm=norm, vmin=vmin, vmax=vmax,
                   aspect="equal", interpolation="nearest")
    # beside the map and as tall as it (an inset of the axes follows its aspect; the
    # layout counts it with the axes)
    cax = ax.inset_axes([1.03, 0.0, 0.045, 1.0])
    ax.figure.colorbar(im, cax=cax, label=label)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if title:
        ax.set_title(title, fontsize=10)
    return im


def map_panels(axes, snap, fields, *, scene=None, z=None, column=False, npix=None, labels=None, signed=None,
               cmaps=None, logs=None, titles=None, normalise=None):
    """Kernel-interpolated maps of ``fields`` (names or per-particle arrays), one per axis
    of ``axes``, from one interpolation (``interpolate_grids``): 2D maps, or the slice
    z = ``z`` (default: the middle of the box) of a 3D snapshot, or with ``column`` the
    column.  ``labels``, ``signed``, ``cmaps``, ``logs``, ``titles``: per field (None:
    ``field_label``; signed for the names in ``SIGNED`` and for arrays with both signs;
    ``draw_map``'s defaults).  ``npix``: default ``map_npix`` of the particles;
    ``normalise``: default True where the box has an open axis in the plane (Shepard:
    no dark edges there).  Returns the images."""
    from .io import snapshot_arrays

    a = snapshot_arrays(snap, scene)
    n = len(fields)
    labels, signed, cmaps, logs, titles = ([None] * n if v is None else list(v)
                                           for v in (labels, signed, cmaps, logs, titles))
    box = a["box"]
    if npix is None:
        d = a["x"].shape[1]
        n_plane = len(a["m"]) if d == 2 or box is None else len(a["m"]) * min(
            1.0, float(np.mean(a["h"])) * 2 / box.size[2])
        npix = map_npix(int(n_plane))
    if normalise is None:
        normalise = box is None or not all(box.periodic[:2])
    images, extent = interpolate_grids(a, fields, z=z, column=column, npix=npix, normalise=normalise)
    for k, (ax, field, image) in enumerate(zip(np.ravel(axes), fields, images)):
        is_signed = signed[k]
        if is_signed is None:
            is_signed = field in SIGNED if isinstance(field, str) else bool(
                np.min(field) < 0 < np.max(field))
        label = labels[k] or (r"$\int$" + field_label(field, False) + rf"$\,dz$ [{UNITS}]" if column
                              else field_label(field))
        draw_map(ax, image, extent, label, signed=is_signed, cmap=cmaps[k], log=bool(logs[k]), title=titles[k])
    return images


def history_panel(ax, history, keys, *, labels=None, ylabel=None, log=False, band=None, title=None,
                  scale=None):
    """Time series of the ``diagnostics.summary`` rows ``history`` (a run's history, which
    the CLI starts with the row of the initial state), one curve per key of ``keys``
    (``labels``: their legend entries), divided by ``scale`` if given; ``band``: (low key,
    high key, label) drawn as a shaded band.  ``log``: a log y axis; where the first value
    lies more than a decade below every later one (ε_divB at round-off, 1e-18, at t = 0)
    the axis starts at the power of 10 half a decade or more below the later ones, so
    that it does not span 15 decades, and the first value is written on the axis.
    Returns the axis."""
    t = np.array([row["time"] for row in history], dtype=float)
    labels = list(keys) if labels is None else list(labels)
    scale = 1.0 if scale is None else float(scale)
    later = []
    for key, label in zip(keys, labels):
        y = np.array([row[key] for row in history], dtype=float) / scale
        ax.plot(t, y, "-", marker="." if len(t) < 40 else None, label=label)
        later.append(y[1:])
    if band is not None:
        lo_, hi_ = (np.array([row[k] for row in history], dtype=float) / scale for k in band[:2])
        ax.fill_between(t, lo_, hi_, alpha=0.3, label=band[2])
        later += [lo_[1:], hi_[1:]]
    if log:
        ax.set_yscale("log")
        rest = np.concatenate(later) if later else np.zeros(0)
        rest = rest[rest > 0]
        first = [row[keys[0]] / scale for row in history[:1]]
        if rest.size and first and first[0] < 0.1 * rest.min():
            ax.set_ylim(bottom=10.0 ** np.floor(np.log10(rest.min()) - 0.5))
            ax.text(0.98, 0.03, f"t = {t[0]:.3g}: {first[0]:.1e} (round-off, below the axis)",
                    transform=ax.transAxes, fontsize=8, color="0.3", ha="right")
    ax.set_xlabel("t")
    if ylabel:
        ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.set_xlim(left=t[0] if t.size else None)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def save(fig, path, title=None) -> None:
    """``fig`` with the suptitle ``title`` laid out (``tight_layout``), written to
    ``path`` (120 dpi) and closed."""
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _map_figure(image, extent, label, title, path, ax, cmap, log, signed):
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 5))
    draw_map(ax, image, extent, label, signed=signed, cmap=cmap, log=log, title=title)
    fig = fig or ax.figure
    if path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def _is_signed(field, image) -> bool:
    return field in SIGNED if isinstance(field, str) else bool(np.min(image) < 0 < np.max(image))


def cross_section(snap, field="rho", *, scene=None, z=None, npix=200, lo=None, hi=None, normalise=False,
                  ax=None, path=None, cmap=None, log=False, title=None):
    """Kernel-interpolated map of ``field`` (``interpolate_grid``): the 2D plane, or the
    slice z = ``z`` (default: the middle of the box) of a 3D snapshot.  A signed field
    (``SIGNED``, or an array with both signs) is drawn with a diverging map centred on
    0, any other with ``cmap`` (default viridis).  One line on a snapshot (dict or path)
    or a RunResult (with ``scene=``): ``plot.cross_section(result, "By", scene=scene,
    path="by.png")``.  Draws into ``ax`` if given; returns the figure."""
    from .io import snapshot_arrays

    a = snapshot_arrays(snap, scene)
    image, extent = interpolate_grid(a, field, z=z, npix=npix, lo=lo, hi=hi, normalise=normalise)
    where = ""
    if a["x"].shape[1] == 3:
        box = a["box"]
        z0 = z if z is not None else 0.5 * (box.lo[2] + box.hi[2]) if box is not None else None
        where = "" if z0 is None else f", slice z = {z0:.3g}"
    return _map_figure(image, extent, field_label(field), title or f"t = {a['time']:.3g}{where}", path, ax,
                       cmap, log, _is_signed(field, image))


def column_map(snap, field="rho", *, scene=None, npix=200, lo=None, hi=None, ax=None, path=None,
               cmap="magma", log=False, title=None):
    """Column-integrated map ∫ ``field`` dz of a 3D snapshot (``interpolate_grid(column=True)``;
    for ρ the surface density).  One line: ``plot.column_map("out/snap_final.npz", path="sigma.png")``."""
    from .io import snapshot_arrays

    a = snapshot_arrays(snap, scene)
    image, extent = interpolate_grid(a, field, column=True, npix=npix, lo=lo, hi=hi)
    label = r"$\int$" + field_label(field, False) + rf"$\,dz$ [{UNITS}]"
    return _map_figure(image, extent, label, title or f"t = {a['time']:.3g}", path, ax, cmap, log,
                       _is_signed(field, image))


# ----------------------------------------------------------------------------------
# convergence and cost
# ----------------------------------------------------------------------------------
def fit_order(resolution, error) -> float:
    """Order p of error ∝ resolution^(-p): least squares on log error against log resolution."""
    n, e = np.asarray(resolution, dtype=float), np.asarray(error, dtype=float)
    if n.shape != e.shape or n.size < 2 or np.any(n <= 0) or np.any(e <= 0):
        raise ValueError(f"fit_order: need >= 2 positive (resolution, error) pairs, got {n.tolist()}, {e.tolist()}")
    return float(-np.polyfit(np.log(n), np.log(e), 1)[0])


def _finish_loglog(fig, ax, xlabel, ylabel, title, path):
    """Labels, legend, title; saved to ``path`` (and closed) if given."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)


def convergence_plot(resolution, errors, *, xlabel="particles across x", ylabel="L1 error", path=None,
                     title=None):
    """Error against resolution, log-log, with the fitted order in the legend.

    ``errors``: a list of numbers, a list of dicts (one per resolution, e.g. the
    setups' ``l1_errors``: one line per key) or a dict {label: list}.  One line:
    ``plot.convergence_plot([50, 100, 200], [l1(r) for r in runs], path="conv.png")``.
    Returns (figure, {label: order})."""
    if isinstance(errors, dict):
        series = {k: list(v) for k, v in errors.items()}
    elif len(errors) and isinstance(errors[0], dict):
        series = {k: [e[k] for e in errors] for k in errors[0]}
    else:
        series = {ylabel: list(errors)}
    n = np.asarray(resolution, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    orders = {}
    for i, (label, e) in enumerate(series.items()):
        p = fit_order(n, e)
        orders[label] = p
        ax.loglog(n, e, "o", color=f"C{i}")
        fit = np.exp(np.polyval(np.polyfit(np.log(n), np.log(e), 1), np.log(n)))
        ax.loglog(n, fit, "-", color=f"C{i}", lw=1, label=f"{field_label(label, False)}: order {p:.2f}")
    _finish_loglog(fig, ax, xlabel, ylabel, title, path)
    return fig, orders


def cost_accuracy_plot(series: dict, *, xlabel="wall time [s]", ylabel="L1 error", path=None, title=None,
                       annotate=None):
    """Error against cost, log-log: ``series`` maps a label (a method) to (costs, errors);
    a cost may be a number or a RunResult (its ``wall_time``).  ``annotate``: an optional
    {label: list of strings} written beside the points (e.g. the resolutions).
    One line: ``plot.cost_accuracy_plot({"M4": (runs_m4, err_m4), "M6": (runs_m6, err_m6)}, path="cost.png")``."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for i, (label, (costs, errs)) in enumerate(series.items()):
        c = np.array([getattr(v, "wall_time", v) for v in costs], dtype=float)
        e = np.asarray(errs, dtype=float)
        if c.shape != e.shape or np.any(c <= 0) or np.any(e <= 0):
            raise ValueError(f"cost_accuracy_plot: {label!r} needs as many positive costs as errors, "
                             f"got {c.tolist()}, {e.tolist()}")
        ax.loglog(c, e, "o-", color=f"C{i}", label=str(label))
        for xc, ye, text in zip(c, e, (annotate or {}).get(label, ())):
            ax.annotate(str(text), (xc, ye), textcoords="offset points", xytext=(4, 4), fontsize=7)
    _finish_loglog(fig, ax, xlabel, ylabel, title, path)
    return fig
