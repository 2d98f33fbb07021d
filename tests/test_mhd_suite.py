"""The 1D MHD shock-tube suite against the Athena++ references shipped in spmhd_jax/data:
Brio & Wu (1988) with γ = 2 (also Ryu & Jones 5A) and Ryu & Jones (1995) 1A, 1B, 2A, 2B,
3A, 4A–4D, each preset at its own γ and t_end (the γ = 5/3 Brio-Wu tube is
tests/test_brio_wu.py).

Norm: ``shocktube_scene.l1_errors``, the mean |q - q_ref(x)| over the particles with
-0.4 < x < 0.4 (the reference interpolated linearly); fields ρ, v_x, B_y, and B_z where
the reference's is not zero.  ``nx`` is the number of left-state particles across
[-0.5, 0]; tubes whose states move along x run with boundary particles
(``boundary='auto'``).  Project defaults (M4, h_fact 1.2, B/ρ, Børve correction β̂ = ½,
Price et al. 2018 resistivity, cleaning, Morris & Monaghan switch, conductivity).
"""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from spmhd_jax import driver, setups
from spmhd_jax.setups import shocktube_scene
from spmhd_jax.setups.shocktube import PRESETS

ROOT = Path(__file__).resolve().parent.parent

# measured L1 at three resolutions (1D; nx = 50, 100, 200 for 1A and 3A, whose fast
# flows make their steps short, else 100, 200, 400); the bound at each resolution is 1.3x
# the measured figure.  The default run checks the coarsest; ratios between doublings
# measured 0.35-0.80 (4C, whose L1 is dominated by the ringing behind its switch-off
# slow shock, is the slowest: 0.62-0.79).
MEASURED = {
    "brio-wu-gamma2": {
        100: dict(rho=1.741e-02, vx=3.317e-02, By=4.499e-02),
        200: dict(rho=1.250e-02, vx=2.097e-02, By=2.383e-02),
        400: dict(rho=7.052e-03, vx=1.129e-02, By=1.336e-02),
    },
    "rj-1a": {
        50: dict(rho=4.277e-02, vx=1.219e-01, By=7.034e-02),
        100: dict(rho=2.322e-02, vx=6.632e-02, By=4.280e-02),
        200: dict(rho=1.287e-02, vx=3.136e-02, By=2.811e-02),
    },
    "rj-1b": {
        100: dict(rho=1.188e-01, vx=1.191e-01, By=1.572e-01),
        200: dict(rho=7.239e-02, vx=4.231e-02, By=1.050e-01),
        400: dict(rho=4.520e-02, vx=1.869e-02, By=5.588e-02),
    },
    "rj-2a": {
        100: dict(rho=9.340e-03, vx=5.711e-03, By=1.186e-02, Bz=1.250e-02),
        200: dict(rho=4.988e-03, vx=2.466e-03, By=7.102e-03, Bz=8.884e-03),
        400: dict(rho=2.846e-03, vx=1.529e-03, By=4.370e-03, Bz=6.055e-03),
    },
    "rj-2b": {
        100: dict(rho=1.231e-01, vx=1.040e-01, By=1.983e-01, Bz=2.110e-02),
        200: dict(rho=8.265e-02, vx=3.997e-02, By=1.322e-01, Bz=1.453e-02),
        400: dict(rho=5.178e-02, vx=2.025e-02, By=7.335e-02, Bz=1.094e-02),
    },
    "rj-3a": {
        50: dict(rho=9.669e-03, vx=5.111e-01, By=2.700e-02, Bz=5.399e-02),
        100: dict(rho=5.260e-03, vx=3.564e-01, By=1.419e-02, Bz=2.837e-02),
        200: dict(rho=2.360e-03, vx=1.249e-01, By=7.744e-03, Bz=1.549e-02),
    },
    "rj-4a": {
        100: dict(rho=1.366e-02, vx=2.785e-02, By=2.111e-02),
        200: dict(rho=7.483e-03, vx=1.622e-02, By=1.250e-02),
        400: dict(rho=3.916e-03, vx=9.320e-03, By=8.358e-03),
    },
    "rj-4b": {
        100: dict(rho=4.248e-03, vx=4.560e-03, By=1.289e-02),
        200: dict(rho=2.409e-03, vx=2.369e-03, By=8.039e-03),
        400: dict(rho=1.339e-03, vx=1.229e-03, By=4.984e-03),
    },
    "rj-4c": {
        100: dict(rho=4.549e-03, vx=3.096e-03, By=1.309e-02),
        200: dict(rho=2.821e-03, vx=1.962e-03, By=9.849e-03),
        400: dict(rho=1.992e-03, vx=1.517e-03, By=7.804e-03),
    },
    "rj-4d": {
        100: dict(rho=1.279e-02, vx=1.351e-02, By=1.675e-02, Bz=1.912e-02),
        200: dict(rho=7.091e-03, vx=7.579e-03, By=1.251e-02, Bz=9.715e-03),
        400: dict(rho=4.016e-03, vx=4.373e-03, By=8.107e-03, Bz=7.785e-03),
    },
}
SUITE = tuple(MEASURED)


def _l1(preset, nx):
    scene = setups.make_scene("shocktube", preset=preset, nx=nx)
    t_end = scene.meta["t_end"]
    result = driver.run(scene, t_end, chunk_steps=200)
    assert abs(float(result.state.time) - t_end) < 1e-12
    return shocktube_scene.l1_errors(result, scene)


def _check(preset, nx, errs):
    for k, m in MEASURED[preset][nx].items():
        assert errs[k] < 1.3 * m, (preset, nx, k, errs[k], m)


@pytest.mark.parametrize("preset", SUITE)
def test_l1_against_athena_reference(preset):
    """The coarsest resolution of each tube (a few seconds each)."""
    nx = min(MEASURED[preset])
    _check(preset, nx, _l1(preset, nx))


@pytest.mark.slow
@pytest.mark.parametrize("preset", SUITE)
def test_l1_falls_with_resolution(preset):
    """At the three resolutions every field is below its bound and falls by at least 10 %
    per doubling."""
    nxs = sorted(MEASURED[preset])
    errs = {nx: _l1(preset, nx) for nx in nxs}
    for nx, e in errs.items():
        _check(preset, nx, e)
    for k in MEASURED[preset][nxs[0]]:
        for lo, hi in zip(nxs, nxs[1:]):
            assert errs[hi][k] < 0.9 * errs[lo][k], (preset, k, lo, hi, errs)


EXPECTED_FILE = {"brio-wu-gamma2": "brio_wu_gamma2_t0.1.npz", "rj-5a": "brio_wu_gamma2_t0.1.npz",
                 **{p: f"{p.replace('-', '_')}_t{PRESETS[p].t_end:g}.npz"
                    for p in ("rj-1a", "rj-1b", "rj-2a", "rj-2b", "rj-3a", "rj-4a", "rj-4b", "rj-4c", "rj-4d")}}


def _l1_rho_1d_3d(preset, **kw_3d):
    errs = {}
    for ndim in (1, 3):
        scene = setups.make_scene("shocktube", preset=preset, nx=100, ndim=ndim, boundary="fixed",
                                  **(kw_3d if ndim == 3 else {}))
        result = driver.run(scene, scene.meta["t_end"], chunk_steps=200)
        errs[ndim] = shocktube_scene.l1_errors(result, scene)["rho"]
    return errs


@pytest.mark.slow
def test_brio_wu_in_3d_is_as_accurate_as_in_1d():
    """nx = 100 with boundary particles along x, the default lattice in 3D (32,000
    particles, 3 min on 2 cores).  Measured L1(ρ): 1D 1.90e-2, 3D 1.12e-2."""
    errs = _l1_rho_1d_3d("brio-wu")
    assert errs[3] < 1.5 * errs[1] and errs[1] < 1.3 * 1.90e-2, errs


@pytest.mark.slow
def test_ryu_jones_2a_in_3d_is_within_one_and_a_half_times_1d():
    """nx = 100, boundaries along x, the close_packed lattice in 3D (layers parallel to
    the interface; 14,560 particles, 1 min).  Measured L1(ρ): 1D 9.34e-3, 3D 1.09e-2
    (1.16×); on the default close_packed_x lattice 1.40e-2 (1.50×, docs/validation.md)."""
    errs = _l1_rho_1d_3d("rj-2a", lattice="close_packed")
    assert errs[3] < 1.5 * errs[1] and errs[1] < 1.2 * 9.34e-3, errs


@pytest.mark.parametrize("preset", sorted(EXPECTED_FILE))
def test_each_mhd_preset_finds_its_reference(preset):
    """find_reference picks the file of the preset's states, γ and t_end (5A is the γ = 2
    Brio-Wu problem), and none at another time."""
    scene = setups.make_scene("shocktube", preset=preset, nx=8)
    t_end = PRESETS[preset].t_end
    assert shocktube_scene.find_reference(scene, t_end) == (EXPECTED_FILE[preset], None)
    name, reason = shocktube_scene.find_reference(scene, 0.5 * t_end)
    assert name is None and "no reference" in reason


def test_every_mhd_preset_has_a_reference():
    mhd = {p for p, s in PRESETS.items() if s.left.B.any() or s.right.B.any()}
    assert mhd == set(EXPECTED_FILE) | {"brio-wu"}


@pytest.mark.parametrize("name", sorted(set(EXPECTED_FILE.values())))
def test_reference_file_solves_its_registry_entry(name):
    """γ, t, B_x and the recorded initial states are those of the registry entry; the
    outermost cells still hold the left and right states (no wave has left the grid);
    the arrays are float32 on 10000 uniform cells of [-0.5, 0.5]."""
    r = shocktube_scene.REFERENCES[name]
    d = shocktube_scene.load_reference(name)
    assert float(d["gamma"]) == pytest.approx(r["gamma"], rel=1e-12)
    assert float(d["time"]) == pytest.approx(r["time"], rel=1e-12)
    assert float(d["Bx"]) == pytest.approx(r["left"].Bx, rel=1e-12) and r["left"].Bx == r["right"].Bx
    meta = json.loads(str(d["metadata"]))
    assert meta["code"] == "Athena++" and meta["stored_as"] == "float32" and meta["domain"] == [-0.5, 0.5]
    assert PRESETS[meta["preset"]].left == r["left"] and PRESETS[meta["preset"]].right == r["right"]
    x = d["x"].astype(np.float64)
    assert x.size == 10000 and d["rho"].dtype == np.float32
    np.testing.assert_allclose(np.diff(x), 1e-4, atol=1e-7)
    for i, state in ((0, r["left"]), (-1, r["right"])):
        for k, want in (("rho", state.rho), ("P", state.P), ("vx", state.vx), ("vy", state.vy),
                        ("vz", state.vz), ("By", state.By), ("Bz", state.Bz)):
            assert float(d[k][i]) == pytest.approx(want, rel=1e-3, abs=1e-3), (name, i, k)


def _tool():
    spec = importlib.util.spec_from_file_location("athena_reference", ROOT / "tools" / "athena_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reference_tool_writes_the_preset_into_the_input_and_reads_tables(tmp_path):
    """tools/athena_reference.py: the Athena++ input carries the preset's states, γ and
    t_end; the tabular reader maps Athena++'s column names; names match the registry."""
    tool = _tool()
    p = PRESETS["rj-2a"]
    text = tool.input_text("rj-2a", 64, -0.5, 0.5, 0.0, 0.4)
    values = dict(line.split(" = ") for line in text.splitlines() if " = " in line)
    assert float(values["tlim"]) == p.t_end and float(values["gamma"]) == p.gamma and values["nx1"] == "64"
    assert float(values["bzl"]) == p.left.Bz and float(values["wl"]) == p.left.vz and float(values["ur"]) == p.right.vx
    assert values["ix1_bc"] == values["ox1_bc"] == "outflow" and values["integrator"] == "vl2"
    with pytest.raises(ValueError, match="x_interface"):
        tool.input_text("rj-2a", 64, -0.5, 0.5, 0.7, 0.4)
    tab = tmp_path / "tube.block0.out1.00001.tab"
    tab.write_text("# Athena++ data at time=2.000000e-01  cycle=12  variables=prim \n"
                   "# i       x1v     rho      press      vel1      vel2      vel3      Bcc1      Bcc2      Bcc3\n"
                   "0002 -0.25 1.0 2.0 3.0 4.0 5.0 0.5 6.0 7.0\n"
                   "0003  0.25 1.5 2.5 3.5 4.5 5.5 0.5 6.5 7.5\n")
    cols, time, cycle = tool.read_tab(tab)
    assert time == 0.2 and cycle == 12
    assert list(cols["P"]) == [2.0, 2.5] and list(cols["Bz"]) == [7.0, 7.5] and list(cols["x"]) == [-0.25, 0.25]
    assert {tool.reference_name(p) for p in EXPECTED_FILE if p != "rj-5a"} | {"brio_wu_gamma53_t0.1.npz"} \
        == set(shocktube_scene.REFERENCES)
