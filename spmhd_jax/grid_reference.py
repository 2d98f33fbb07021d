"""2D runs against the grid-code reference maps shipped in ``spmhd_jax/data``.

The MHD rotor, the 2D Orszag-Tang vortex and the MHD blast each have an Athena++ map
of ρ and the magnetic pressure B²/2 at their end time (``spmhd_jax/data/README.md``:
made at 1024 cells across x, stored as cell averages on 256 across x).  A run is
compared on that grid: the particles are kernel-interpolated to the map's cell centres
(``plot.interpolate_grid``: q(r) = Σ_b (m_b/ρ_b) q_b W(|r - r_b|, h_b), Monaghan 1992)
and the error of q over the region R of the problem (:data:`MAPS`) is the relative L1

    L1_rel(q) = Σ_{cells in R} |q_SPH - q_ref| / Σ_{cells in R} |q_ref|.
"""
from __future__ import annotations

import json
from importlib import resources

import numpy as np

#: Maps shipped in ``spmhd_jax/data``: file name -> the setup and time it solves, the
#: setup keys that must have these values (the others are numerical choices), and the
#: compared region ((x0, y0), (x1, y1)).
MAPS = {
    "mhd_rotor_t0.15.npz": dict(setup="mhd-rotor", time=0.15, values=dict(taper=True),
                                region=((0.2, 0.2), (0.8, 0.8))),
    "orszag_tang_t0.5.npz": dict(setup="orszag-tang", time=0.5, values=dict(ndim=2),
                                 region=((0.0, 0.0), (1.0, 1.0))),
    "mhd_blast_t0.2.npz": dict(setup="mhd-blast", time=0.2, values=dict(p_in=10.0, p_out=0.1, b0=1.0),
                               region=((-0.4, -0.6), (0.4, 0.6))),
}
FIELDS = ("rho", "pmag")
LABELS = {"rho": r"$\rho$", "pmag": r"$B^2/2$"}


def load_map(name: str) -> dict:
    """Arrays of the shipped map ``name`` (a key of :data:`MAPS`): ``rho``, ``pmag``
    (ny, nx), ``lo``, ``hi``, ``time``, ``gamma`` and ``metadata`` (a dict)."""
    if name not in MAPS:
        raise ValueError(f"reference map {name!r} is not shipped; available: {sorted(MAPS)}")
    with resources.files("spmhd_jax").joinpath("data", name).open("rb") as fh:
        with np.load(fh) as d:
            out = {k: d[k] for k in d.files}
    out["metadata"] = json.loads(str(out["metadata"]))
    return out


def find_map(scene, t: float):
    """``(name, None)`` of the shipped map of the scene's setup and keys at time ``t``,
    else ``(None, reason)`` with a one-line reason."""
    setup = scene.meta.get("setup")
    values = scene.meta.get("values", {})
    reasons = []
    for name, spec in MAPS.items():
        if spec["setup"] != setup:
            continue
        wrong = [f"{k}={values.get(k)!r} (the map's is {v!r})" for k, v in spec["values"].items()
                 if values.get(k) != v]
        if float(scene.params.mu0) != 1.0:
            wrong.append(f"mu0={float(scene.params.mu0):g} (the map's is 1)")
        if abs(t - spec["time"]) > 1e-9:
            wrong.append(f"t={t:.6g} (the map's is {spec['time']:g})")
        if not wrong:
            return name, None
        reasons.append(f"{name}: {', '.join(wrong)}")
    if not reasons:
        shipped = ", ".join(sorted({s["setup"] for s in MAPS.values()}))
        return None, f"no reference map for setup {setup!r}; maps exist for {shipped}"
    return None, "no reference map matches: " + "; ".join(reasons)


def particle_maps(result, scene, ref: dict) -> dict:
    """ρ and B²/(2μ0) of a run (a RunResult with its ``scene``, or a snapshot) interpolated
    to the cell centres of the map ``ref`` (:func:`load_map`): ``{field: (ny, nx)}``."""
    from .io import snapshot_arrays
    from .plot import interpolate_grid

    a = snapshot_arrays(result, scene)
    if a["x"].shape[1] != 2:
        raise ValueError(f"grid_reference: needs a 2D run, got {a['x'].shape[1]}D")
    ny, nx = ref["rho"].shape
    lo, hi = tuple(ref["lo"]), tuple(ref["hi"])
    pmag = 0.5 * np.sum(a["B"] ** 2, axis=1) / float(scene.params.mu0)
    out = {}
    for field, q in (("rho", "rho"), ("pmag", pmag)):
        image, _ = interpolate_grid(result, q, scene=scene, npix=max(nx, ny), lo=lo, hi=hi)
        if image.shape != (ny, nx):
            raise ValueError(f"grid_reference: the map is {ny} x {nx} but its box gives {image.shape}")
        out[field] = image
    return out


def region_mask(ref: dict, region) -> np.ndarray:
    """The cells of the map ``ref`` whose centres lie in ``region`` ((x0, y0), (x1, y1))."""
    ny, nx = ref["rho"].shape
    lo, hi = np.asarray(ref["lo"]), np.asarray(ref["hi"])
    xc = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
    yc = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
    (x0, y0), (x1, y1) = region
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"grid_reference: region={region}; need x0 < x1 and y0 < y1")
    mask = ((yc >= y0) & (yc <= y1))[:, None] & ((xc >= x0) & (xc <= x1))[None, :]
    if not mask.any():
        raise ValueError(f"grid_reference: region={region} holds no cell of the map")
    return mask


def relative_l1(maps: dict, ref: dict, region) -> dict:
    """Σ|q - q_ref| / Σ|q_ref| over the cells of ``region``, for each field of ``maps``."""
    mask = region_mask(ref, region)
    return {k: float(np.sum(np.abs(maps[k] - ref[k])[mask]) / np.sum(np.abs(ref[k][mask]))) for k in maps}


def compare(result, scene, region=None) -> dict:
    """The run against its shipped map (:func:`find_map`; ValueError with the reason if
    none matches): ``{"reference": name, "region": region, "L1": {"rho": …, "pmag": …},
    "maps": {field: image}, "ref": the map}``; ``region`` defaults to the map's
    (:data:`MAPS`)."""
    from .io import snapshot_arrays

    t = float(snapshot_arrays(result, scene)["time"])
    name, reason = find_map(scene, t)
    if name is None:
        raise ValueError(f"grid_reference: {reason}")
    ref = load_map(name)
    region = MAPS[name]["region"] if region is None else region
    maps = particle_maps(result, scene, ref)
    return dict(reference=name, region=region, L1=relative_l1(maps, ref, region), maps=maps, ref=ref)


def comparison_figure(rows, path, title=None, region=None):
    """Maps side by side: a row of panels per field, a column per entry of ``rows``, a
    list of ``(label, maps)`` with ``maps`` as :func:`particle_maps` returns (a reference
    from :func:`load_map` is such a dict too, and one must be given: its box places the
    maps); each field on one colour scale; ``region`` ((x0, y0), (x1, y1)) drawn dashed."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    ny, nx = rows[0][1]["rho"].shape
    fields = [f for f in FIELDS if all(f in m for _, m in rows)]
    extent = None
    for _, m in rows:
        if "lo" in m:
            extent = (m["lo"][0], m["hi"][0], m["lo"][1], m["hi"][1])
    if extent is None:
        raise ValueError("comparison_figure: one of the rows must be a reference map (with lo, hi)")
    aspect = ny / nx
    fig, axes = plt.subplots(len(fields), len(rows), figsize=(3.1 * len(rows) + 0.6, 3.0 * aspect * len(fields) + 0.6),
                             squeeze=False)
    for i, field in enumerate(fields):
        vmin = min(float(np.min(m[field])) for _, m in rows)
        vmax = max(float(np.max(m[field])) for _, m in rows)
        for j, (label, m) in enumerate(rows):
            ax = axes[i, j]
            im = ax.imshow(m[field], origin="lower", extent=extent, vmin=vmin, vmax=vmax, cmap="viridis",
                           interpolation="nearest")
            ax.set_title(f"{label}: {LABELS[field]}", fontsize=9)
            if region is not None:
                (x0, y0), (x1, y1) = region
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=0.7, ec="w"))
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(im, ax=list(axes[i]), shrink=0.9, pad=0.01)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
