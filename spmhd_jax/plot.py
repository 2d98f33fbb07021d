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
        ax.plot(f["x"][sel], f[name][sel], ".", ms=2, color="C0", label="SPH")
        if exact is not None and name in exact:
            ax.plot(exact["x"], exact[name], "-", lw=1, color="k", label="reference")
        ax.set_xlabel("x")
        ax.set_ylabel(LABELS.get(name, name))
    axes.flat[0].legend(loc="best", fontsize=8)
    fig.suptitle(title or f"t = {f['time']:.3g}")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def time_series(history, keys=("E_kin", "E_th", "E_tot"), path=None):
    """Diagnostics from ``RunResult.history`` against time."""
    t = np.array([h["time"] for h in history])
    fig, ax = plt.subplots(figsize=(6, 4))
    for k in keys:
        ax.plot(t, [h[k] for h in history], label=k)
    ax.set_xlabel("t")
    ax.legend()
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def particle_maps(x, panels, lo, hi, title, path, figsize=(11, 5)):
    """Side-by-side 2D maps of particles coloured by per-particle values.

    ``panels``: a list of (values, label, cmap); ``lo``, ``hi``: the plotted (x, y) range.
    """
    fig, axes = plt.subplots(1, len(panels), figsize=figsize, squeeze=False)
    for ax, (q, label, cmap) in zip(axes.flat, panels):
        sc = ax.scatter(x[:, 0], x[:, 1], c=q, s=2, cmap=cmap, linewidths=0)
        fig.colorbar(sc, ax=ax, label=label, shrink=0.8)
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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


@functools.lru_cache(maxsize=8)
def _column_kernel_table(kernel_name: str, n: int = 1001):
    """F(q) = σ₃ ∫ f(√(q² + s²)) ds over the chord: the 3D kernel integrated along a
    line of sight, so ∫ W₃(r, h) dz = F(R_xy/h)/h² (Gauss–Legendre, 64 points on the chord)."""
    kern = get_kernel(kernel_name)
    R = kern.radius
    q = np.linspace(0.0, R, n)
    s, w = np.polynomial.legendre.leggauss(64)
    half = np.sqrt(np.maximum(R * R - q * q, 0.0))
    ss = half[:, None] * s[None, :]
    f = np.asarray(kern.f(np.sqrt(q[:, None] ** 2 + ss ** 2), 3))
    return q, kern.norm(3) * np.sum(f * w[None, :], axis=1) * half


def _ghosts(x, h, values, lo, hi, periodic, reach):
    """Periodic images of the particles within ``reach`` of a periodic face (axes in turn,
    so corners are covered)."""
    for k in range(x.shape[1]):
        if not periodic[k]:
            continue
        L = hi[k] - lo[k]
        near_lo, near_hi = x[:, k] < lo[k] + reach, x[:, k] > hi[k] - reach
        shift_lo, shift_hi = x[near_lo].copy(), x[near_hi].copy()
        shift_lo[:, k] += L
        shift_hi[:, k] -= L
        x = np.concatenate([x, shift_lo, shift_hi])
        h = np.concatenate([h, h[near_lo], h[near_hi]])
        values = np.concatenate([values, values[near_lo], values[near_hi]], axis=0)
    return x, h, values


def interpolate_grid(snap, field="rho", *, scene=None, z=None, column=False, npix=200, lo=None, hi=None,
                     normalise=False):
    r"""Kernel interpolation of ``field`` onto a pixel grid (2D maps, 3D slices and columns).

    q(r) = Σ_b (m_b/ρ_b) q_b W(|r - r_b|, h_b) (Monaghan 1992, ARA&A 30, 543; Price 2007,
    PASA 24, 159 for the rendering), with our kernel (``kernels.py``, from the snapshot's
    Config); in 3D either the slice z = ``z`` (default: the middle of the box) or, with
    ``column=True``, the column ∫ q dz = Σ_b (m_b/ρ_b) q_b F(R_b/h_b)/h_b² with F the
    line-of-sight integral of the 3D kernel.  ``normalise`` divides by the same sum of
    q = 1 (Shepard): exact for constants also near open edges; for a column it gives
    the volume-weighted mean of q along the line of sight.  Periodic axes of the
    snapshot's box wrap.  ``lo``, ``hi``: the (x, y) window (default: the box, or the
    particles' extent); ``npix``: pixels along the longer side.

    Returns ``(image (ny, nx), extent (x0, x1, y0, y1))``.
    """
    from scipy.spatial import cKDTree

    from .io import snapshot_arrays

    a = snapshot_arrays(snap, scene)
    x, h, m, rho = a["x"], a["h"], a["m"], a["rho"]
    d = x.shape[1]
    if d == 1:
        raise ValueError("interpolate_grid: needs a 2D or 3D snapshot (1D: use shock_tube_figure)")
    if column and d != 3:
        raise ValueError("interpolate_grid: column=True needs a 3D snapshot (a 2D snapshot is already a map)")
    q = field_values(a, field)
    kern = get_kernel(a["kernel"] or "m4")
    R = kern.radius
    box = a["box"]
    periodic = box.periodic if box is not None else (False,) * d
    blo = np.asarray(box.lo if box is not None else x.min(axis=0))
    bhi = np.asarray(box.hi if box is not None else x.max(axis=0))
    lo = blo[:2] if lo is None else np.asarray(lo, dtype=float)
    hi = bhi[:2] if hi is None else np.asarray(hi, dtype=float)
    if not np.all(hi > lo):
        raise ValueError(f"interpolate_grid: need lo < hi, got lo={lo.tolist()}, hi={hi.tolist()}")
    if not (isinstance(npix, (int, np.integer)) and npix >= 2):
        raise ValueError(f"interpolate_grid: npix={npix!r}; need an int >= 2")
    span = hi - lo
    nx, ny = (npix, max(2, int(round(npix * span[1] / span[0])))) if span[0] >= span[1] else \
        (max(2, int(round(npix * span[0] / span[1]))), npix)
    px = lo[0] + (np.arange(nx) + 0.5) * span[0] / nx
    py = lo[1] + (np.arange(ny) + 0.5) * span[1] / ny
    pix = np.stack(np.meshgrid(px, py), axis=-1).reshape(-1, 2)

    vol_q = np.stack([m / rho * q, m / rho], axis=1)
    reach = R * h
    if d == 3 and not column:
        z0 = 0.5 * (blo[2] + bhi[2]) if z is None else float(z)
        dz = x[:, 2] - z0
        if periodic[2]:
            Lz = bhi[2] - blo[2]
            dz -= Lz * np.round(dz / Lz)
        sel = np.abs(dz) < reach
        x, h, vol_q, dz, reach = x[sel], h[sel], vol_q[sel], dz[sel], reach[sel]
        extra = np.stack([dz, h], axis=1)
    else:
        extra = h[:, None]
    xy, _, vals = _ghosts(x[:, :2], h, np.concatenate([vol_q, extra], axis=1), blo, bhi, periodic[:2],
                          float(reach.max()) if reach.size else 0.0)
    vol_q, extra = vals[:, :2], vals[:, 2:]
    hh = extra[:, -1]
    radius = R * hh if not (d == 3 and not column) else np.sqrt(np.maximum((R * hh) ** 2 - extra[:, 0] ** 2, 0))
    tree = cKDTree(pix)
    hits = tree.query_ball_point(xy, radius)
    counts = np.fromiter((len(r) for r in hits), dtype=np.int64, count=len(hits))
    image = np.zeros((ny * nx, 2))
    if counts.sum():
        part = np.repeat(np.arange(len(hits)), counts)
        pixel = np.concatenate([np.asarray(r, dtype=np.int64) for r in hits if r])
        r2 = np.sum((pix[pixel] - xy[part]) ** 2, axis=1)
        if d == 3 and not column:
            w = np.asarray(kern.w(np.sqrt(r2 + extra[part, 0] ** 2), hh[part], 3))
        elif column:
            qtab, ftab = _column_kernel_table(kern.name)
            w = np.interp(np.sqrt(r2) / hh[part], qtab, ftab, right=0.0) / hh[part] ** 2
        else:
            w = np.asarray(kern.w(np.sqrt(r2), hh[part], 2))
        for k in range(2):
            image[:, k] = np.bincount(pixel, weights=w * vol_q[part, k], minlength=ny * nx)
    out = image[:, 0]
    if normalise:
        out = np.divide(out, image[:, 1], out=np.zeros_like(out), where=image[:, 1] > 0)
    return out.reshape(ny, nx), (lo[0], hi[0], lo[1], hi[1])


def _map_figure(image, extent, label, title, path, ax, cmap, log):
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 5))
    norm = None
    if log:
        from matplotlib.colors import LogNorm
        positive = image[image > 0]
        norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if positive.size else None
    im = ax.imshow(image, origin="lower", extent=extent, cmap=cmap, norm=norm, aspect="equal")
    ax.figure.colorbar(im, ax=ax, label=label, shrink=0.85)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title)
    fig = fig or ax.figure
    if path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def _label(field):
    return FIELD_LABELS.get(field, field) if isinstance(field, str) else "q"


def cross_section(snap, field="rho", *, scene=None, z=None, npix=200, lo=None, hi=None, normalise=False,
                  ax=None, path=None, cmap="viridis", log=False, title=None):
    """Kernel-interpolated map of ``field`` (``interpolate_grid``): the 2D plane, or the
    slice z = ``z`` of a 3D snapshot.  One line on a snapshot (dict or path) or a
    RunResult (with ``scene=``): ``plot.cross_section(result, "By", scene=scene, path="by.png")``.
    Draws into ``ax`` if given; returns the figure."""
    image, extent = interpolate_grid(snap, field, scene=scene, z=z, npix=npix, lo=lo, hi=hi, normalise=normalise)
    t = _time_of(snap)
    where = "" if z is None else f", z = {z:.3g}"
    return _map_figure(image, extent, _label(field), title or f"t = {t:.3g}{where}", path, ax, cmap, log)


def column_map(snap, field="rho", *, scene=None, npix=200, lo=None, hi=None, ax=None, path=None,
               cmap="magma", log=False, title=None):
    """Column-integrated map ∫ ``field`` dz of a 3D snapshot (``interpolate_grid(column=True)``;
    for ρ the surface density).  One line: ``plot.column_map("out/snap_final.npz", path="sigma.png")``."""
    image, extent = interpolate_grid(snap, field, scene=scene, column=True, npix=npix, lo=lo, hi=hi)
    label = r"$\int$" + _label(field) + r"$\,dz$"
    return _map_figure(image, extent, label, title or f"t = {_time_of(snap):.3g}", path, ax, cmap, log)


def _time_of(snap):
    from .io import load_snapshot

    if hasattr(snap, "carry"):
        return float(snap.carry.state.time)
    if not isinstance(snap, dict):
        snap = load_snapshot(snap)
    return float(snap.get("time", 0.0))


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
        ax.loglog(n, fit, "-", color=f"C{i}", lw=1, label=f"{_label(label)}: order {p:.2f}")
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
