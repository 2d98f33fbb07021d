"""sarracen interoperability: snapshot → SarracenDataFrame → sarracen's render → State,
and a Phantom dump (written by sarracen's writer) read back as initial conditions.

Norm: every State field equal under np.array_equal (exact: the round trip copies
float64 columns).  sarracen's numba render compiles on first use (about 7 s).
"""
import warnings

import numpy as np
import pytest

sarracen = pytest.importorskip("sarracen")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from spmhd_jax import integrate, interop, io, setups  # noqa: E402

FIELDS = ("x", "v", "m", "u", "h", "alpha", "alpha_B", "B", "psi", "time")


def _assert_same_state(a, b):
    """Equal fields; a field one state does not carry (None) is zeros in the other."""
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        if x is None or y is None:
            assert not np.any(np.asarray(y if x is None else x)), k
            continue
        assert np.array_equal(np.asarray(x), np.asarray(y)), k


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16)
    carry = integrate.prepare(scene)
    path = io.write_snapshot(tmp_path_factory.mktemp("snap") / "snap.npz", carry, scene)
    return carry, io.load_snapshot(path)


def test_round_trip_through_sarracen_and_its_render(snapshot, tmp_path):
    """Columns and params as documented; sarracen renders the t = 0 Orszag-Tang maps
    (64² pixels on the unit square) which match the initial condition up to the edges
    of the periodic box (its ghost rows; sarracen's normalisation off): max |ρ -
    25/(36π)| measured 5.6e-4 (tolerance 1.5e-3), max |v_y - sin 2πx| 0.035 (the kernel
    smoothing of a 16-particle wavelength; tolerance 0.06); back to a State equal to the
    snapshot's (the ghost rows left out)."""
    carry, snap = snapshot
    sdf = interop.to_sarracen(snap)
    assert {"x", "y", "vx", "vy", "vz", "Bx", "By", "Bz", "rho", "P", "u", "h", "psi", "divB",
            "ghost"} <= set(sdf.columns)
    assert "z" not in sdf.columns and "m" not in sdf.columns
    assert sdf.params["mass"] == float(snap["m"][0]) and sdf.params["hfact"] == 1.2
    assert sdf.params["kernel"] == "m4" and isinstance(sdf.kernel, sarracen.kernels.CubicSplineKernel)
    xc = (np.arange(64) + 0.5) / 64
    X, _ = np.meshgrid(xc, xc)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, target, exact, tol in ((axes[0], "rho", 25 / (36 * np.pi), 1.5e-3),
                                   (axes[1], "vy", np.sin(2 * np.pi * X), 0.06)):
        sdf.render(target, ax=ax, x_pixels=64, y_pixels=64, xlim=(0, 1), ylim=(0, 1), normalize=False)
        image = np.asarray(ax.images[0].get_array())
        assert image.shape == (64, 64)
        assert np.max(np.abs(image - exact)) < tol, target
    fig.savefig(tmp_path / "sarracen_maps.png")
    plt.close(fig)
    _assert_same_state(interop.from_sarracen(sdf), carry.state)


def test_periodic_ghosts_keep_the_edges_of_renders(snapshot):
    """The ghost rows are the periodic images within 2 h_max of a face (each a shifted
    copy of a particle; 144 for the 16² Orszag-Tang lattice); without them sarracen's
    render of ρ falls at the box's edges to a third of the value (measured min 0.074
    against 0.221; tolerance: below 0.8 ρ0), with them it stays within 1.5e-3 of ρ0."""
    _, snap = snapshot
    sdf = interop.to_sarracen(snap)
    ghost = np.asarray(sdf["ghost"])
    n = len(snap["m"])
    assert not ghost[:n].any() and ghost[n:].all() and len(sdf) > n
    assert sdf.params["box_lo"] == [0.0, 0.0] and sdf.params["box_hi"] == [1.0, 1.0]
    reach = 2 * float(np.max(snap["h"]))
    xy = np.stack([np.asarray(sdf["x"]), np.asarray(sdf["y"])], axis=1)[n:]
    assert np.all((xy > -reach) & (xy < 1 + reach)) and np.any((xy < 0) | (xy > 1), axis=1).all()
    rho0 = 25 / (36 * np.pi)
    edges = {}
    for ghosts in (True, False):
        frame = interop.to_sarracen(snap, ghosts=ghosts)
        fig, ax = plt.subplots()
        frame.render("rho", ax=ax, x_pixels=64, y_pixels=64, xlim=(0, 1), ylim=(0, 1), normalize=False)
        edges[ghosts] = np.asarray(ax.images[0].get_array())
        plt.close(fig)
    assert "ghost" not in interop.to_sarracen(snap, ghosts=False).columns
    assert np.max(np.abs(edges[True] - rho0)) < 1.5e-3
    assert edges[False].min() < 0.8 * rho0


def test_unequal_masses_go_to_a_column_and_missing_fields_are_named(snapshot):
    carry, snap = snapshot
    snap = dict(snap, m=snap["m"] * np.linspace(1, 2, len(snap["m"])))
    sdf = interop.to_sarracen(snap)
    assert "m" in sdf.columns and "mass" not in sdf.params
    np.testing.assert_array_equal(np.asarray(interop.from_sarracen(sdf).m), snap["m"])
    with pytest.raises(ValueError, match=r"no column\(s\) \['h'\]"):
        interop.from_sarracen(sdf.drop(columns=["h"]))
    with pytest.raises(ValueError, match="no column 'u'"):
        interop.from_sarracen(sdf.drop(columns=["u"]))
    assert float(interop.from_sarracen(sdf.drop(columns=["u"]), u=2.0).u[0]) == 2.0
    with pytest.raises(ValueError, match="no masses"):
        interop.from_sarracen(sarracen.SarracenDataFrame({"x": [0.0, 1.0], "h": [1.0, 1.0], "u": [1.0, 1.0]}))
    with pytest.raises(ValueError, match="snapshot_arrays: the snapshot has no field"):
        interop.to_sarracen({"x": snap["x"]})


def test_phantom_dump_as_initial_conditions(tmp_path):
    """A 3D Orszag-Tang slab (16×16×6) → to_sarracen → sarracen.write_phantom →
    interop.read_phantom: the same State (the mass travels as the header's massoftype);
    ndim=2 keeps x and y.  No Phantom-written dump is available here, so the dump is
    the one sarracen's writer makes (the same binary format its reader parses)."""
    state = setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6).state
    snap = {k: np.asarray(getattr(state, k)) for k in ("x", "v", "B", "u", "h", "m", "psi", "alpha", "alpha_B")
            if getattr(state, k) is not None}
    snap |= dict(rho=np.ones(state.n), time=0.0, psi=np.linspace(-1.0, 1.0, state.n))
    expected = state.__class__(**{k: getattr(state, k) for k in state.__dataclass_fields__} | {"psi": snap["psi"]})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="params is missing 'udist'")
        sarracen.write_phantom(str(tmp_path / "dump_00000"), interop.to_sarracen(snap))
    _assert_same_state(interop.read_phantom(tmp_path / "dump_00000"), expected)
    planar = interop.read_phantom(tmp_path / "dump_00000", ndim=2)
    np.testing.assert_array_equal(np.asarray(planar.x), np.asarray(state.x)[:, :2])
    with pytest.raises(FileNotFoundError):
        interop.read_phantom(tmp_path / "missing_00000")
