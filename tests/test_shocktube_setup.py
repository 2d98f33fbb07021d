"""Tests for spmhd_jax.setups.shocktube: densities, tiling, counts, fields, validation."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from spmhd_jax import setups
from spmhd_jax.setups import shocktube_scene
from spmhd_jax.setups.shocktube import (
    BRIO_WU,
    PRESETS,
    SOD,
    PrimitiveState,
    ShockTubeIC,
    fast_speed,
    front_speeds,
    is_hydrodynamic,
    preset_shock_tube,
    shock_tube,
)

SQ3_2 = np.sqrt(3) / 2
SQ2_3 = np.sqrt(2 / 3)


def periodic_nn(ic: ShockTubeIC, k=1):
    lo = np.array(ic.box.lo)
    L = np.array(ic.box.size)
    y = ic.x - lo
    d, _ = cKDTree(y, boxsize=L).query(y, k=k + 1)
    return d[:, 1:]


def lattice_nn(ic: ShockTubeIC, s, coarse=False):
    """Nearest-neighbour distance of a (possibly slightly distorted) lattice with
    cell spacings s in the shock-tube frame (``coarse``: the 2D close_packed_x block
    whose rows lie on every ``row_step``-th row of the other)."""
    s = np.asarray(s)
    if ic.lattice == "cubic" or ic.ndim == 1 or (coarse and ic.row_step == 2):
        return s.min()
    if ic.lattice == "close_packed_x":  # rows along x: sites s[0] apart, rows s[1] apart, shifted s[0]/2
        nn = min(s[0], np.hypot(s[0] / 2, s[1]))
        if ic.ndim == 3:
            nn = min(nn, np.sqrt((s[0] / 2) ** 2 + (s[1] / 3) ** 2 + s[2] ** 2), np.hypot(2 * s[1] / 3, s[2]))
        return nn
    if ic.ndim == 2:  # rows of constant x spaced s[0], sites s[1] apart, shifted s[1]/2
        return min(s[1], np.hypot(s[1] / 2, s[0]))
    c, a, b = s  # x: layer spacing, y: along rows, z: row spacing
    return min(a, np.hypot(a / 2, b), np.sqrt((a / 2) ** 2 + (b / 3) ** 2 + c**2), np.hypot(2 * b / 3, c))


def side_masks(ic):
    i = np.arange(ic.n)
    return i < ic.n_left, i >= ic.n_left


def slab_number_density(ic, a, b):
    sel = (ic.x[:, 0] >= a) & (ic.x[:, 0] < b)
    W = np.prod(ic.box.size[1:]) if ic.ndim > 1 else 1.0
    return sel.sum() / ((b - a) * W)


CONFIGS = [
    # (left, right, gamma, ndim, lattice, nx, x_interface)
    (*SOD, 1.4, 1, "cubic", 40, 0.0),
    (*SOD, 1.4, 1, "cubic", 74, 0.13),
    (*SOD, 1.4, 2, "cubic", 24, 0.0),
    (*SOD, 1.4, 2, "close_packed", 24, 0.0),
    (*SOD, 1.4, 3, "cubic", 16, 0.0),
    (*SOD, 1.4, 3, "close_packed", 16, -0.1),
    (*SOD, 1.4, 2, "close_packed_x", 24, 0.0),
    (*SOD, 1.4, 3, "close_packed_x", 16, 0.0),
    (PrimitiveState(1.0, 1.0), PrimitiveState(0.3, 0.2), 1.4, 2, "close_packed_x", 20, 0.1),
    (PrimitiveState(1.0, 1.0), PrimitiveState(0.7, 0.2), 1.4, 2, "close_packed_x", 20, 0.0),
    (PrimitiveState(0.125, 0.1), PrimitiveState(1.0, 1.0), 1.4, 2, "close_packed_x", 12, 0.0),
    (PrimitiveState(0.5, 1.0), PrimitiveState(1.7, 0.2), 1.4, 3, "close_packed_x", 16, 0.05),
    (*BRIO_WU, 5 / 3, 3, "cubic", 16, 0.0),
    (PrimitiveState(1.0, 1.0), PrimitiveState(0.3, 0.2), 1.4, 1, "cubic", 30, 0.1),
    (PrimitiveState(1.0, 1.0), PrimitiveState(0.3, 0.2), 1.4, 2, "close_packed", 20, 0.1),
    (PrimitiveState(1.0, 1.0), PrimitiveState(0.5, 0.2), 1.4, 3, "cubic", 16, 0.0),
    (PrimitiveState(0.5, 1.0), PrimitiveState(1.7, 0.2), 1.4, 3, "close_packed", 16, 0.05),
]


@pytest.fixture(scope="module", params=range(len(CONFIGS)))
def ic(request):
    left, right, gamma, ndim, lattice, nx, xi = CONFIGS[request.param]
    return shock_tube(left, right, gamma, ndim=ndim, nx=nx, lattice=lattice, x_interface=xi)


def test_number_density_exact(ic):
    """Particles per volume in slabs away from both interfaces = rho / m (< 1e-10)."""
    m = ic.m[0]
    assert np.all(ic.m == m)
    xi = ic.x_interface
    sLx, sRx = ic.spacing_left[0], ic.spacing_right[0]
    nL_in = int((xi - ic.x_min) / sLx)
    nR_in = int((ic.x_max - xi) / sRx)
    assert nL_in >= 6 and nR_in >= 4
    # slab boundaries on lattice-plane boundaries, >= 1 plane from the interface
    nL = slab_number_density(ic, xi - (nL_in - 1) * sLx, xi - 1 * sLx)
    nR = slab_number_density(ic, xi + 1 * sRx, xi + (nR_in - 1) * sRx)
    assert nL == pytest.approx(ic.left.rho / m, rel=1e-10)
    assert nR == pytest.approx(ic.right.rho / m, rel=1e-10)
    # total mass on each side: left exact, right up to the seam residual
    W = np.prod(ic.box.size[1:]) if ic.ndim > 1 else 1.0
    L = ic.x_max - ic.x_min
    isL, isR = side_masks(ic)
    assert m * isL.sum() == pytest.approx(ic.left.rho * L * W, rel=1e-12)
    assert m * isR.sum() == pytest.approx(ic.right.rho * (L - ic.seam_offset) * W, rel=1e-12)
    assert abs(ic.seam_offset) < sRx


def _block_bonds(ic, s, coarse):
    """(coordination, longest of those bonds) of one block's bulk lattice."""
    s = np.asarray(s)
    if ic.lattice == "cubic" or ic.ndim == 1:
        return 2 * ic.ndim, s.max()
    if coarse and ic.row_step == 2:  # rectangular
        return 4, s.max()
    if coarse and ic.row_step == 1:  # hexagonal stretched along the rows
        return 6, max(s[0], np.hypot(s[0] / 2, s[1]))
    return (6 if ic.ndim == 2 else 12), None


def test_tiling_no_overlaps_or_gaps(ic):
    """Bulk particles see their own lattice (full coordination across the periodic
    walls); nothing anywhere is closer than the finer lattice's nn distance."""
    coarse_L = ic.row_step > 0 and ic.left.rho < ic.right.rho
    coarse_R = ic.row_step > 0 and ic.right.rho <= ic.left.rho
    nnL = lattice_nn(ic, ic.spacing_left, coarse_L)
    nnR = lattice_nn(ic, ic.spacing_right, coarse_R)
    d = periodic_nn(ic, k=12)
    isL, isR = side_masks(ic)
    L = ic.x_max - ic.x_min
    sx = max(ic.spacing_left[0], ic.spacing_right[0])
    dist_if = np.abs(ic.x[:, 0] - ic.x_interface)
    dist_seam = np.abs(dist_if - L)
    bulk = (dist_if > 2.5 * sx) & (dist_seam > 2.5 * sx)
    np.testing.assert_allclose(d[bulk & isL, 0], nnL, rtol=1e-10)
    np.testing.assert_allclose(d[bulk & isR, 0], nnR, rtol=1e-10)
    # no gaps: the coord nearest neighbours are within the lattice's largest nn bond
    # (close-packed: all within a few % of a; an undistorted left lattice exactly)
    for side, s, nn, coarse in ((isL, ic.spacing_left, nnL, coarse_L), (isR, ic.spacing_right, nnR, coarse_R)):
        coord, bond = _block_bonds(ic, s, coarse)
        if bond is None:
            bond = nn * (1 + 1e-10 if side is isL and not coarse_R else 1.2)
        assert d[bulk & side, coord - 1].max() <= bond * (1 + 1e-10)
    # no overlaps anywhere (main interface and far seam included): nothing closer than
    # the finer lattice's nn distance or the x gap between the outermost planes at the
    # interface ((s_L + s_R)/2; (s_L + s_R)/4 for close_packed_x)
    quarter = ic.lattice == "close_packed_x" and ic.ndim > 1
    near_gap = (0.25 if quarter else 0.5) * (ic.spacing_left[0] + ic.spacing_right[0])
    floor = min(nnL, nnR, near_gap)
    if ic.lattice == "cubic" or ic.ndim == 1:
        assert floor == min(nnL, nnR)
    assert d[:, 0].min() >= floor * (1 - 1e-10)
    # every particle has its nearest neighbour no farther than its own lattice's
    assert np.all(d[isL, 0] <= nnL * (1 + 1e-10)) and np.all(d[isR, 0] <= nnR * (1 + 1e-10))


def test_interface_planes(ic):
    """The last left plane is s_L/2 before the interface, the first right plane s_R/2
    after (s/4 for close_packed_x, whose projected x-planes are s/2 apart)."""
    isL, isR = side_masks(ic)
    xi = ic.x_interface
    f = 0.25 if ic.lattice == "close_packed_x" and ic.ndim > 1 else 0.5
    assert ic.x[isL, 0].max() == pytest.approx(xi - f * ic.spacing_left[0], abs=1e-12)
    assert ic.x[isR, 0].min() == pytest.approx(xi + f * ic.spacing_right[0], abs=1e-12)
    assert np.all(ic.x >= np.array(ic.box.lo)) and np.all(ic.x < np.array(ic.box.hi))
    if f == 0.25:  # the projected x-planes of each block are half a cell apart
        for side, s in ((isL, ic.spacing_left[0]), (isR, ic.spacing_right[0])):
            planes = np.unique(np.round(ic.x[side, 0], 10))
            gaps = np.diff(planes)
            step = 1.0 if ic.row_step == 2 and side is (isR if ic.right.rho <= ic.left.rho else isL) else 0.5
            np.testing.assert_allclose(gaps, step * s, rtol=0, atol=1e-9)


def test_fields(ic):
    g = ic.gamma
    isL, isR = side_masks(ic)
    assert ic.x.shape == (ic.n, ic.ndim)
    assert ic.v.shape == (ic.n, 3) and ic.B.shape == (ic.n, 3)
    assert ic.m.shape == ic.u.shape == ic.h.shape == (ic.n,)
    np.testing.assert_array_equal(ic.v[isL], np.broadcast_to(ic.left.v, (isL.sum(), 3)))
    np.testing.assert_array_equal(ic.B[isR], np.broadcast_to(ic.right.B, (isR.sum(), 3)))
    np.testing.assert_allclose(ic.u[isL], ic.left.P / ((g - 1) * ic.left.rho), rtol=1e-15)
    np.testing.assert_allclose(ic.u[isR], ic.right.P / ((g - 1) * ic.right.rho), rtol=1e-15)
    np.testing.assert_allclose(ic.h[isR], 1.2 * (ic.m[isR] / ic.right.rho) ** (1 / ic.ndim), rtol=1e-14)
    np.testing.assert_allclose(ic.h[isL], 1.2 * (ic.m[isL] / ic.left.rho) ** (1 / ic.ndim), rtol=1e-14)
    # h ~ hfact x the mean interparticle spacing
    np.testing.assert_allclose(ic.h[isL], 1.2 * np.prod(ic.spacing_left) ** (1 / ic.ndim), rtol=1e-12)
    assert ic.box.periodic == (True,) * ic.ndim
    L = ic.x_max - ic.x_min
    assert ic.box.lo[0] == pytest.approx(ic.x_interface - L) and ic.box.hi[0] == pytest.approx(ic.x_interface + L)
    np.testing.assert_allclose(ic.rho[isL], ic.left.rho)


# --------------------------------------------------------------------------- counts
def test_left_count_across_region():
    ic = shock_tube(*SOD, 1.4, ndim=1, nx=48)
    sel = (ic.x[:, 0] >= ic.x_min) & (ic.x[:, 0] < ic.x_interface)
    assert sel.sum() == 48 and ic.cells_left == (96,)
    assert ic.cells_right == (96 // 8,) and ic.seam_offset == 0.0
    ic = shock_tube(*SOD, 1.4, ndim=1, nx=50)  # 100/8 = 12.5 right cells: residual at the seam
    assert ic.cells_left == (100,) and ic.cells_right == (12,)
    assert ic.seam_offset == pytest.approx(0.5 * ic.spacing_right[0])
    ic2 = shock_tube(*SOD, 1.4, ndim=1, nx=48, x_interface=0.2)  # off-centre: spacing adjusted
    assert ic2.spacing_left[0] == pytest.approx(1.0 / ic2.cells_left[0], rel=1e-15)
    n_in = ((ic2.x[:, 0] >= ic2.x_min) & (ic2.x[:, 0] < ic2.x_interface)).sum()
    assert abs(n_in - 48) <= 1
    assert ic2.spacing_left[0] == pytest.approx(0.7 / 48, rel=0.01)


@pytest.mark.parametrize("nx, layers", [(80, 2), (160, 4)])
def test_review_brio_wu_3d_counts(nx, layers):
    """Review §3.2.1: 800x20x20 left | 400x10x10 right, cubic, density ratio 8.
    Reduced: nx=80 with 2 layers -> 80x2x2 | 40x1x1 in [x_min, x_max]."""
    p = PRESETS["brio-wu"]
    left, right, gamma = p.left, p.right, p.gamma
    ic = shock_tube(left, right, gamma, ndim=3, nx=nx, transverse_layers=layers, lattice="cubic")
    x = ic.x[:, 0]
    inL = (x >= ic.x_min) & (x < ic.x_interface)
    inR = (x >= ic.x_interface) & (x < ic.x_max)
    assert inL.sum() == nx * layers * layers
    assert inR.sum() == (nx // 2) * (layers // 2) ** 2
    assert ic.cells_left == (2 * nx, layers, layers)
    assert ic.cells_right == (nx, layers // 2, layers // 2)
    assert ic.seam_offset == 0.0
    np.testing.assert_allclose(ic.spacing_right, 2 * np.array(ic.spacing_left), rtol=1e-14)
    np.testing.assert_array_equal(ic.B[0], [0.75, 1.0, 0.0])
    np.testing.assert_array_equal(ic.B[-1], [0.75, -1.0, 0.0])
    assert gamma == pytest.approx(5 / 3)


def test_review_brio_wu_3d_full_size_counts():
    ic = preset_shock_tube("brio-wu", ndim=3, nx=800, transverse_layers=20, lattice="cubic")
    x = ic.x[:, 0]
    assert ((x >= -0.5) & (x < 0.0)).sum() == 800 * 20 * 20
    assert ((x >= 0.0) & (x < 0.5)).sum() == 400 * 10 * 10
    assert ic.cells_left == (1600, 20, 20) and ic.cells_right == (800, 10, 10)


def test_default_transverse_layers():
    ic = preset_shock_tube("brio-wu", ndim=3, nx=16, lattice="cubic")
    assert ic.cells_left[1:] == (12, 12) and ic.cells_right[1:] == (6, 6)  # 6 layers of the right lattice
    ic2 = preset_shock_tube("sod", ndim=2, nx=16, lattice="cubic")
    assert ic2.cells_right[1] == 6 and ic2.cells_left[1] == 17  # 6 * sqrt(8) = 16.97
    # denser right state: the left (coarser) lattice gets >= 6 layers
    ic3 = shock_tube(PrimitiveState(0.125, 0.1), PrimitiveState(1.0, 1.0), 1.4, ndim=3, nx=16, lattice="cubic")
    assert ic3.cells_left[1:] == (6, 6) and ic3.cells_right[1:] == (12, 12)
    # close_packed_x, 3D: 6 right rows along y (5.2 a_R), 8 layers along z (6 would span
    # 4.9 a_R < 5 a_R); 2D: 20 | 10 rows, W = 17.3 a_L >= 5 hfact sqrt(m / rho_R) = 15.8 a_L
    ic4 = preset_shock_tube("sod", ndim=3, nx=16)
    assert ic4.cells_left[1:] == (12, 16) and ic4.cells_right[1:] == (6, 8) and ic4.row_step == 0
    ic5 = preset_shock_tube("sod", ndim=2, nx=16)
    assert ic5.cells_left[1] == 20 and ic5.cells_right[1] == 10 and ic5.row_step == 2
    np.testing.assert_allclose(ic5.spacing_right, [4 * ic5.spacing_left[0], 2 * ic5.spacing_left[1]], rtol=1e-14)


def test_close_packed_3d_even_rows():
    ic = shock_tube(*SOD, 1.4, ndim=3, nx=12, lattice="close_packed", transverse_layers=(5, 4))
    assert ic.cells_left[1:] == (5, 4)
    assert ic.cells_right[2] % 2 == 0
    # undistorted left hcp: 12 neighbours at a = s_x / sqrt(2/3)
    a = ic.spacing_left[0] / SQ2_3
    np.testing.assert_allclose(ic.spacing_left[1:], [a, SQ3_2 * a], rtol=1e-14)


@pytest.mark.parametrize("lattice", ["close_packed", "close_packed_x"])
@pytest.mark.parametrize("ndim", [2, 3])
def test_close_packed_equal_density_is_one_perfect_lattice(ndim, lattice):
    st = PrimitiveState(1.0, 1.0)
    ic = shock_tube(st, PrimitiveState(1.0, 0.5), 1.4, ndim=ndim, nx=8, lattice=lattice)
    coord = 6 if ndim == 2 else 12
    a = ic.spacing_left[0] / (1.0 if lattice == "close_packed_x" else SQ3_2 if ndim == 2 else SQ2_3)
    d = periodic_nn(ic, k=coord + 1)
    np.testing.assert_allclose(d[:, :coord], a, rtol=1e-10)  # interface and seam included
    assert d[:, coord].min() > 1.3 * a


def _mirror_mismatch(ic, y0):
    """Largest distance from a particle reflected about the line y = y0 to the nearest
    particle (0 when the tube is mirror symmetric about that line)."""
    lo = np.array(ic.box.lo)
    L = np.array(ic.box.size)
    y = ic.x.copy()
    y[:, 1] = 2 * y0 - y[:, 1]
    y = np.mod(y - lo, L)
    d, _ = cKDTree(ic.x - lo, boxsize=L).query(np.where(y >= L, 0.0, y))
    return d.max()


@pytest.mark.parametrize("right", [SOD[1], PrimitiveState(0.7, 0.2), PrimitiveState(0.3, 0.2), PrimitiveState(8.0, 1.0)])
def test_close_packed_x_2d_rows_are_mirror_lines(right):
    """2D close_packed_x: the coarser block's rows lie on the finer block's rows (every
    row below the density ratio 1.86, else every other), so every row is a mirror
    line of the whole tube: the SPH gradient of a uniform field has no y component on
    any particle, and a planar tube stays planar."""
    ic = shock_tube(PrimitiveState(1.0, 1.0), right, 1.4, ndim=2, nx=16)
    q = max(ic.left.rho / right.rho, right.rho / ic.left.rho)
    assert ic.row_step == (1 if q < 1.86 else 2)
    fine = ic.rho == max(ic.left.rho, right.rho)
    _, first = np.unique(np.round(ic.x[fine, 1], 9), return_index=True)
    rows = ic.x[fine, 1][first]
    # no coarse row off a fine row
    assert np.abs(ic.x[~fine, 1][:, None] - rows[None, :]).min(axis=1).max() < 1e-12
    assert max(_mirror_mismatch(ic, y0) for y0 in rows) < 1e-12


def test_non_commensurate_ratio_seam():
    """rho ratio 1/0.3: densities exact, the residual sits at the far seam and the
    seam is no tighter than the main interface."""
    ic = shock_tube(PrimitiveState(1.0, 1.0), PrimitiveState(0.3, 0.2), 1.4, ndim=1, nx=31, x_interface=0.1)
    assert ic.seam_offset != 0.0
    assert 0 <= ic.seam_offset or ic.seam_offset >= -abs(ic.spacing_right[0] - ic.spacing_left[0]) / 2
    isL, isR = side_masks(ic)
    L = ic.x_max - ic.x_min
    gap_seam = (ic.x[isL, 0].min() + 2 * L) - ic.x[isR, 0].max()
    gap_main = ic.x[isR, 0].min() - ic.x[isL, 0].max()
    assert gap_main == pytest.approx(0.5 * (ic.spacing_left[0] + ic.spacing_right[0]), rel=1e-12)
    assert gap_seam == pytest.approx(gap_main + ic.seam_offset, rel=1e-10)
    assert gap_seam >= min(ic.spacing_left[0], ic.spacing_right[0]) * (1 - 1e-12)


def test_valid_until():
    ic = shock_tube(*SOD, 1.4, nx=20, x_min=-0.5, x_max=0.5, x_interface=0.1)
    # far seam at 0.1 + 1 = 1.1 ~ -0.9: reaches x_max=0.5 after 0.6 and x_min after 0.4
    assert ic.valid_until(2.0) == pytest.approx(min(0.6, 0.4) / 2.0)
    assert ic.valid_until(2.0, margin=0.1) == pytest.approx(0.3 / 2.0)
    with pytest.raises(ValueError, match="max_speed"):
        ic.valid_until(0.0)
    with pytest.raises(ValueError, match="margin"):
        ic.valid_until(1.0, margin=0.5)


def test_presets():
    assert PRESETS["sod"].gamma == 1.4 and PRESETS["brio-wu"].gamma == pytest.approx(5 / 3)
    assert PRESETS["brio-wu-gamma2"].gamma == 2.0 and PRESETS["rj-5a"].gamma == 2.0
    assert SOD[0] == PrimitiveState(1.0, 1.0) and SOD[1] == PrimitiveState(0.125, 0.1)
    assert BRIO_WU[0].Bx == BRIO_WU[1].Bx == 0.75 and BRIO_WU[0].By == 1.0 and BRIO_WU[1].By == -1.0
    ic = preset_shock_tube("sod", nx=8)
    assert ic.gamma == 1.4
    with pytest.raises(ValueError, match="name"):
        preset_shock_tube("noh")


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ndim": 0}, "ndim"),
        ({"ndim": 4}, "ndim"),
        ({"ndim": 2.0}, "ndim"),
        ({"nx": 3}, "nx"),
        ({"nx": 10.5}, "nx"),
        ({"x_min": 0.5, "x_max": 0.5}, "x_min"),
        ({"x_min": 1.0, "x_max": 0.0}, "x_min"),
        ({"x_interface": -0.5}, "x_interface"),
        ({"x_interface": 0.7}, "x_interface"),
        ({"gamma": 1.0}, "gamma"),
        ({"gamma": np.nan}, "gamma"),
        ({"lattice": "fcc"}, "lattice"),
        ({"hfact": 0.0}, "hfact"),
        ({"transverse_layers": 4}, "transverse_layers"),  # ndim=1
        ({"ndim": 2, "transverse_layers": 0}, "transverse_layers"),
        ({"ndim": 3, "transverse_layers": (2, 2, 2)}, "transverse_layers"),
        ({"ndim": 3, "lattice": "close_packed", "transverse_layers": 3}, "transverse_layers"),
        ({"ndim": 3, "transverse_layers": (4, 3)}, "transverse_layers"),
        ({"ndim": 2, "transverse_layers": 7}, "transverse_layers"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"left": SOD[0], "right": SOD[1], "gamma": 1.4, "nx": 8}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        shock_tube(**args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rho": 0.0, "P": 1.0}, "rho"),
        ({"rho": -1.0, "P": 1.0}, "rho"),
        ({"rho": 1.0, "P": 0.0}, "P"),
        ({"rho": 1.0, "P": np.inf}, "P"),
        ({"rho": 1.0, "P": 1.0, "By": np.nan}, "By"),
        ({"rho": 1.0, "P": 1.0, "vx": "fast"}, "vx"),
    ],
)
def test_primitive_state_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PrimitiveState(**kwargs)


def test_density_ratio_too_large():
    with pytest.raises(ValueError, match="nx"):
        shock_tube(PrimitiveState(1e6, 1.0), PrimitiveState(1.0, 1.0), 1.4, nx=4)


# --------------------------------------------------------------------------- far-interface signals
RJ_TYPE = {**{f"left.{k}": v for k, v in dict(rho=1.0, P=20.0, vx=10.0, Bx=5 / np.sqrt(4 * np.pi),
                                             By=5 / np.sqrt(4 * np.pi)).items()},
           **{f"right.{k}": v for k, v in dict(rho=1.0, P=1.0, vx=-10.0, Bx=5 / np.sqrt(4 * np.pi),
                                              By=5 / np.sqrt(4 * np.pi)).items()}}


def test_colliding_flows_tube_is_refused():
    """Ryu & Jones 1A-type states (v_x = ±10) at t = 0.08: the seam's diverging flows send
    a fast front at 10 + c_f ≈ 16 into the window, 0.5 away, by t ≈ 0.031."""
    with pytest.raises(ValueError, match=r"far \(periodic\) interface.*speed 15\.9.*t_end = 0\.08.*longer tube") as err:
        setups.make_scene("shocktube", preset="sod", nx=8, gamma=5 / 3, t_end=0.08, boundary="periodic", **RJ_TYPE)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="far"):
        setups.make_scene("shocktube", preset="rj-1a", nx=8, boundary="periodic")
    # a smaller t_end, or a long enough tube, passes; by default moving states get boundaries
    setups.make_scene("shocktube", preset="rj-1a", nx=8, t_end=0.03, boundary="periodic")
    setups.make_scene("shocktube", preset="rj-1a", nx=8, x_min=-1.3, x_max=1.3, boundary="periodic")
    assert setups.make_scene("shocktube", preset="rj-1a", nx=8).config.boundary_x == (-0.5, 0.5)


@pytest.mark.parametrize("ndim, lattice, preset", [(1, "cubic", "rj-2a"), (3, "close_packed_x", "rj-2a"),
                                                    (3, "cubic", "sod"), (2, "close_packed_x", "brio-wu")])
def test_undisturbed_states_start_at_their_summation_density(ndim, lattice, preset):
    """mass='summation' (the default) scales the equal masses by the left lattice's
    summation factor: the solved density of the undisturbed left state is rho_L to
    round-off, where mass='volume' (m = rho_L V_L) leaves it 0.29 % low on the 3D
    close-packed lattice and 0.18 % high in 1D (M4, h_fact 1.2).  The right lattice,
    of the same shape but for 2D close_packed_x, is within 2e-4 of rho_R."""
    from spmhd_jax import driver

    medians = {}
    for mass in ("summation", "volume"):
        scene = setups.make_scene("shocktube", preset=preset, nx=12, ndim=ndim, lattice=lattice, mass=mass,
                                  boundary="fixed")
        x = np.asarray(scene.state.x)[:, 0]
        rho = np.asarray(driver.run(scene, 1e-12).fluid.rho)
        medians[mass] = [float(np.median(rho[(x > -0.35) & (x < -0.15)])) / scene.meta["left"].rho,
                         float(np.median(rho[(x > 0.15) & (x < 0.35)])) / scene.meta["right"].rho]
        medians[mass + " m"] = float(np.asarray(scene.state.m)[0])
    assert medians["summation"][0] == pytest.approx(1.0, abs=1e-12), medians
    # the summation density of a uniform lattice is linear in m
    assert medians["volume m"] / medians["summation m"] == pytest.approx(medians["volume"][0], rel=1e-10)
    if ndim == 3:
        assert medians["summation"][1] == pytest.approx(1.0, abs=2e-4), medians
    expected = {1: 1.00176, 3: 0.99708 if lattice == "close_packed_x" else None, 2: None}[ndim]
    if expected is not None:
        assert medians["volume"][0] == pytest.approx(expected, abs=2e-5), medians


def test_sod_in_the_default_box_passes():
    scene = setups.make_scene("shocktube", preset="sod", nx=8)
    t = shocktube_scene.check_signals(scene, 0.2)
    # the far problem is Sod mirrored: its shock (1.7522) reaches x_max when the main one does
    assert t["t_far"] == pytest.approx(0.5 / 1.7522, rel=1e-4) and t["t_main"] == pytest.approx(t["t_far"])
    with pytest.raises(ValueError, match="t_end = 0.3"):
        shocktube_scene.check_signals(scene, 0.3)


def test_gas_fronts_are_exact_and_mhd_fronts_bounded():
    """Gas: the fronts are the exact shock speed / rarefaction head.  MHD: v_x ∓ c_f of
    the undisturbed states, the shock estimate never slower.  A uniform B_x with no
    transverse field leaves the gas problem."""
    left, right = SOD
    f = front_speeds(left, right, 1.4)
    assert f["exact"] and f["minus"] == pytest.approx(-np.sqrt(1.4)) and f["plus"] == pytest.approx(1.7522, rel=1e-4)
    bx = dict(Bx=3.0)
    fb = front_speeds(PrimitiveState(1.0, 1.0, **bx), PrimitiveState(0.125, 0.1, **bx), 1.4)
    assert fb["exact"] and fb["plus"] == f["plus"]
    for name in ("brio-wu", "rj-1a", "rj-2a", "rj-4d"):
        p = PRESETS[name]
        m = front_speeds(p.left, p.right, p.gamma)
        assert not m["exact"]
        assert m["minus"] == pytest.approx(p.left.vx - fast_speed(p.left, p.gamma))
        assert m["plus"] == pytest.approx(p.right.vx + fast_speed(p.right, p.gamma))
        assert m["minus_estimate"] <= m["minus"] and m["plus_estimate"] >= m["plus"]
    # Brio-Wu right state: c_f^2 = (a^2 + b^2 + sqrt((a^2 + b^2)^2 - 4 a^2 bx^2)) / 2
    a2, b2, bx2 = 5 / 3 * 0.1 / 0.125, 1.5625 / 0.125, 0.5625 / 0.125
    assert fast_speed(BRIO_WU[1], 5 / 3) == pytest.approx(np.sqrt(0.5 * (a2 + b2 + np.sqrt((a2 + b2) ** 2 - 4 * a2 * bx2))))


def test_main_fan_leaving_the_window_warns():
    """Toro test 2 at t = 0.19: the rarefaction heads (u ∓ a = ∓2.75) leave [-0.5, 0.5] at
    t = 0.18; the far shocks are still far away."""
    scene = setups.make_scene("shocktube", preset="toro-2", nx=8, boundary="periodic")
    with pytest.warns(UserWarning, match="main interface's front"):
        shocktube_scene.check_signals(scene, 0.19)
    # with boundary particles: the front reaches them (a warning), and the reservoirs
    # were sized for the t_end the tube was built for (a refusal past it)
    fixed = setups.make_scene("shocktube", preset="toro-2", nx=8, t_end=0.19)
    with pytest.warns(UserWarning, match="reaches the boundary particles"):
        shocktube_scene.check_signals(fixed, 0.19)
    with pytest.raises(ValueError, match="reservoirs were sized for t_end = 0.19"):
        shocktube_scene.check_signals(fixed, 0.3)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_build_or_are_refused(name):
    """Each preset builds for its own t_end in the default box (boundary particles where
    a state moves along x); in the periodic double tube those whose far interface is
    certainly too close are refused (normal flows: RJ 1A, 2A, 3A; Toro 5)."""
    refused = {"rj-1a", "rj-2a", "rj-3a", "toro-5"}
    p = PRESETS[name]
    assert p.t_end > 0 and p.source
    moving = p.left.vx != 0 or p.right.vx != 0
    scene = setups.make_scene("shocktube", preset=name, nx=8)
    assert (scene.config.boundary_x is not None) == moving
    if name in refused:
        with pytest.raises(ValueError, match="far"):
            setups.make_scene("shocktube", preset=name, nx=8, boundary="periodic")
    else:
        scene = setups.make_scene("shocktube", preset=name, nx=8)
        assert scene.meta["t_end"] == p.t_end and scene.config.mhd == (not is_hydrodynamic(p.left, p.right))


@pytest.mark.parametrize("key, match", [("t_end", "t_end=0.0"), ("gamma", "gamma=0.0"), ("hfact", "hfact=0.0")])
def test_zero_setup_values_are_refused_not_replaced_by_defaults(key, match):
    with pytest.raises(ValueError, match=match):
        setups.make_scene("shocktube", nx=8, **{key: 0.0})
