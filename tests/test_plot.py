"""Plots: kernel-interpolated maps (2D, 3D slices and columns), convergence and cost plots.

Snapshots are dicts as ``io.load_snapshot`` returns them, on cubic lattices with
ρ = 1 (m = Δx^d) and h = 1.2 Δx (M4), so the SPH interpolant of a constant is the
kernel's partition of unity Σ_b (m_b/ρ_b) W_ab.  Norm: max over pixels.
"""
import matplotlib.image
import numpy as np
import pytest

from spmhd_jax import io, plot
from spmhd_jax.config import Config
from spmhd_jax.setups.lattice import make_lattice


def _snapshot(lo, hi, dx, periodic=True, hfact=1.2):
    lat = make_lattice("cubic", lo, hi, dx)
    n, d = lat.n, len(lo)
    box = io.config_to_dict(Config(box=lat.box))
    box["box"]["periodic"] = [periodic] * d
    rng = np.random.default_rng(0)
    B = rng.standard_normal((n, 3))
    return dict(x=lat.x, v=np.zeros((n, 3)), B=B, rho=np.ones(n), u=np.ones(n), h=np.full(n, hfact * dx),
                m=np.full(n, dx ** d), time=0.25, meta=dict(config=box, params=dict(hfact=hfact)))


def _nontrivial_png(path):
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 300
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 100 and img[..., :3].std() > 0.05


def test_constant_field_interpolates_to_the_constant():
    """Partition of unity of M4 (h = 1.2Δx) on a 32² lattice, 128² pixels: max |q - 1|
    measured 2.5e-3 everywhere in a periodic box and inside 20 pixels (5 spacings) of
    the edges of an open one (tolerance 4e-3; at an open edge it falls to 0.33);
    normalised (Shepard) it is 1 to round-off (1e-12) up to the edge."""
    periodic = _snapshot((0, 0), (1, 1), 1 / 32)
    img, extent = plot.interpolate_grid(periodic, np.ones(32 * 32), npix=128)
    assert extent == (0.0, 1.0, 0.0, 1.0) and img.shape == (128, 128)
    assert np.max(np.abs(img - 1)) < 4e-3
    open_box = _snapshot((0, 0), (1, 1), 1 / 32, periodic=False)
    img, _ = plot.interpolate_grid(open_box, np.ones(32 * 32), npix=128)
    assert np.max(np.abs(img[20:-20, 20:-20] - 1)) < 4e-3 and img.min() < 0.5
    img, _ = plot.interpolate_grid(open_box, np.ones(32 * 32), npix=128, normalise=True)
    assert np.max(np.abs(img[2:-2, 2:-2] - 1)) < 1e-12


def test_smooth_field_and_3d_slice_and_column():
    """sin 2πx on the 32² lattice: max error 9.7e-3 (the kernel's smoothing; tolerance
    1.5e-2).  3D slab 24×24×6 (Δx = 1/24, thickness 0.25), 96² pixels: the slice
    z = 0.1 of ρ = 1 is 1 to 1.4e-3 (tolerance 3e-3); the column ∫ρ dz is 0.25 to a
    relative 2.0e-3 (tolerance 4e-3) and its mean over the map 0.25 to 1.3e-6
    (tolerance 1e-5: the tabulated line-of-sight kernel integrates to 1)."""
    s = _snapshot((0, 0), (1, 1), 1 / 32)
    img, _ = plot.interpolate_grid(s, np.sin(2 * np.pi * s["x"][:, 0]), npix=128)
    xc = (np.arange(128) + 0.5) / 128
    assert np.max(np.abs(img - np.sin(2 * np.pi * xc)[None, :])) < 1.5e-2
    slab = _snapshot((0, 0, 0), (1, 1, 0.25), 1 / 24)
    img, _ = plot.interpolate_grid(slab, "rho", z=0.1, npix=96)
    assert np.max(np.abs(img - 1)) < 3e-3
    img, _ = plot.interpolate_grid(slab, "rho", column=True, npix=96)
    assert np.max(np.abs(img / 0.25 - 1)) < 4e-3 and abs(img.mean() / 0.25 - 1) < 1e-5


def test_maps_make_pictures_and_bad_requests_are_named(tmp_path):
    """cross_section and column_map each write a PNG with more than 100 colours and a
    pixel standard deviation above 0.05 (a map, not a blank canvas), for named fields
    (B_x, |B| of random fields) on a 2D snapshot and a 3D one."""
    s = _snapshot((0, 0), (1, 1), 1 / 32)
    plot.cross_section(s, "Bx", path=tmp_path / "bx.png")
    _nontrivial_png(tmp_path / "bx.png")
    slab = _snapshot((0, 0, 0), (1, 1, 0.25), 1 / 24)
    plot.column_map(slab, "|B|", path=tmp_path / "col.png")
    _nontrivial_png(tmp_path / "col.png")
    plot.cross_section(slab, "By", z=0.12, path=tmp_path / "slice.png")
    _nontrivial_png(tmp_path / "slice.png")
    with pytest.raises(ValueError, match="field='divB' is not in this snapshot"):
        plot.interpolate_grid(s, "divB")
    with pytest.raises(ValueError, match="column=True needs a 3D snapshot"):
        plot.column_map(s)
    with pytest.raises(ValueError, match="an array needs shape"):
        plot.interpolate_grid(s, np.ones(3))


def test_convergence_and_cost_plots(tmp_path):
    """The fitted order of e = 3 n^-2 (and of 0.5 n^-1) is recovered to 1e-12;
    both plots write non-trivial PNGs; non-positive errors are refused."""
    n = [32, 64, 128, 256]
    errs = [dict(rho=3.0 * k ** -2.0, vx=0.5 / k) for k in n]
    _, orders = plot.convergence_plot(n, errs, path=tmp_path / "conv.png")
    assert abs(orders["rho"] - 2) < 1e-12 and abs(orders["vx"] - 1) < 1e-12
    _nontrivial_png(tmp_path / "conv.png")
    plot.cost_accuracy_plot({"M4": ([1.0, 4.0, 16.0], [1e-2, 5e-3, 2.5e-3]),
                             "M6": ([2.0, 8.0, 32.0], [5e-3, 1.2e-3, 3e-4])},
                            annotate={"M4": ["50", "100", "200"]}, path=tmp_path / "cost.png")
    _nontrivial_png(tmp_path / "cost.png")
    with pytest.raises(ValueError, match="need >= 2 positive"):
        plot.fit_order([1, 2], [0.1, 0.0])


def test_periodic_images_cover_faces_and_corners():
    """Box.images against brute force: every shift by a multiple of the box length
    (along periodic axes) that lands within ``reach`` of the box, for reach below and
    above the box length; none along an open axis or for reach 0."""
    from spmhd_jax.box import Box

    rng = np.random.default_rng(1)
    box = Box((0.0, -1.0), (1.0, 1.0), (True, True))
    x = rng.uniform(box.lo, box.hi, size=(50, 2))
    for reach in (0.15, 1.3):
        pos, index = box.images(x, reach)
        m = int(np.ceil(reach / min(box.size)))
        want = set()
        for i, p in enumerate(x):
            for sx in range(-m, m + 1):
                for sy in range(-m, m + 1):
                    q = p + np.array([sx * box.size[0], sy * box.size[1]])
                    if (sx or sy) and np.all(q >= np.array(box.lo) - reach) and np.all(q < np.array(box.hi) + reach):
                        want.add((i, sx, sy))
        got = {(int(i), int(round((q[0] - x[i, 0]) / box.size[0])), int(round((q[1] - x[i, 1]) / box.size[1])))
               for q, i in zip(pos, index)}
        assert got == want and len(pos) == len(want), reach
    open_y = Box((0.0, 0.0), (1.0, 1.0), (True, False))
    pos, index = open_y.images(x % 1.0, 0.2)
    assert np.array_equal(pos[:, 1], (x % 1.0)[index, 1])
    assert len(box.images(x, 0.0)[0]) == 0
    with pytest.raises(ValueError, match="reach=-1.0"):
        box.images(x, -1.0)


def test_signed_fields_on_a_centred_diverging_map_and_history_from_the_start():
    """map_panels: B_x (signed) on RdBu_r from -max|q| to max|q|, |B| on viridis, one
    colour bar each labelled in code units; history_panel: the curve starts at the first
    row, and a first value at round-off (1e-18) leaves the log axis starting at 1e-5
    (later values 1e-4 … 1e-2) with the value written on the axis."""
    s = _snapshot((0, 0), (1, 1), 1 / 32)
    fig, axes = plot.plt.subplots(1, 3)
    images = plot.map_panels(axes[:2], s, ["Bx", "|B|"], npix=64)
    bx, bmag = axes[0].images[0], axes[1].images[0]
    assert bx.get_cmap().name == "RdBu_r" and bx.norm.vmin == -bx.norm.vmax == -np.max(np.abs(images[0]))
    assert bmag.get_cmap().name == "viridis" and bmag.norm.vmin == images[1].min() > 0
    labels = [a.child_axes[0].get_ylabel() for a in axes[:2]]   # the colour bars
    assert labels == [r"$B_x$ [code units]", r"$|B|$ [code units]"]
    history = [dict(time=t, eps=e) for t, e in ((0.0, 1e-18), (0.1, 1e-4), (0.2, 1e-3), (0.3, 1e-2))]
    plot.history_panel(axes[2], history, ["eps"], log=True)
    line = axes[2].lines[0]
    assert line.get_xdata()[0] == 0.0 and axes[2].get_xlim()[0] == 0.0
    assert axes[2].get_ylim()[0] == pytest.approx(1e-5) and "1.0e-18" in axes[2].texts[0].get_text()
    plot.plt.close(fig)
