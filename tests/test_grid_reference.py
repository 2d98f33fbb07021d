"""2D MHD problems against their Athena++ maps (``spmhd_jax.grid_reference``).

Measured (relative L1 over each map's region, ``python -m benchmarks.grid2d``; the
figures are in docs/validation.md):
MEASURED_TABLE

The default run checks the maps, the tool that makes them and the comparison on exact
fields (the 2D Orszag-Tang vortex at 64² is checked against its map in
tests/test_orszag_tang.py, on the run its other tests share); behind ``-m slow`` the
rotor and the vortex at 64², 128², 256², whose L1 of ρ must fall at each doubling.
"""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from spmhd_jax import driver, grid_reference, integrate, setups

ROOT = Path(__file__).resolve().parent.parent


def _tool():
    spec = importlib.util.spec_from_file_location("athena_reference_2d", ROOT / "tools" / "athena_reference_2d.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(grid_reference.MAPS))
def test_the_maps_are_shipped_with_their_provenance(name):
    spec = grid_reference.MAPS[name]
    ref = grid_reference.load_map(name)
    meta = ref["metadata"]
    lo, hi = ref["lo"], ref["hi"]
    ny, nx = ref["rho"].shape
    assert nx == 256 and ny == round(256 * (hi[1] - lo[1]) / (hi[0] - lo[0]))
    assert ref["rho"].dtype == ref["pmag"].dtype == np.float32 and ref["pmag"].shape == (ny, nx)
    assert np.all(ref["rho"] > 0) and np.all(ref["pmag"] >= 0) and np.all(np.isfinite(ref["pmag"]))
    assert float(ref["time"]) == spec["time"] == meta["time"]
    assert meta["code"] == "Athena++" and len(meta["commit"]) == 40 and "HLLD" in meta["solver"]
    cells = int(meta["resolution"].split(" x ")[0])
    assert cells >= 4 * 256, meta["resolution"]
    readme = (ROOT / "spmhd_jax" / "data" / "README.md").read_text()
    assert f"`{name}`" in readme


def test_the_tool_writes_the_setups_into_the_inputs_and_reads_vtk(tmp_path):
    """tools/athena_reference_2d.py: each input carries the setup's γ, t_end, box and
    parameters; the VTK reader and the block average; file names match the registry."""
    from spmhd_jax.setups import mhd_blast, mhd_rotor

    tool = _tool()
    assert {tool.reference_name(p) for p in tool.PROBLEMS} == set(grid_reference.MAPS)

    def values(problem):
        text = tool.input_text(problem, 64, 0.4)
        return dict(line.split(" = ") for line in text.splitlines() if " = " in line)

    rotor = values("mhd-rotor")
    assert float(rotor["tlim"]) == mhd_rotor.T_END and float(rotor["gamma"]) == mhd_rotor.GAMMA
    assert float(rotor["bx0"]) == pytest.approx(5 / np.sqrt(4 * np.pi)) and float(rotor["r1"]) == mhd_rotor.R1
    assert (float(rotor["x1min"]), float(rotor["x1max"])) == (-0.5, 0.5)
    ot = values("orszag-tang")
    assert float(ot["tlim"]) == 0.5 and float(ot["gamma"]) == pytest.approx(5 / 3)
    assert (float(ot["x2min"]), float(ot["x2max"])) == (-0.5, 0.5)
    blast = values("mhd-blast")
    assert (blast["nx1"], blast["nx2"]) == ("64", "96") and float(blast["x2max"]) == mhd_blast.HI[1]
    assert float(blast["pamb"]) * float(blast["prat"]) == pytest.approx(10.0) and float(blast["angle"]) == 45.0
    assert all(v["integrator"] == "vl2" and v["ix1_bc"] == "periodic" for v in (rotor, ot, blast))
    with pytest.raises(ValueError, match="whole number"):
        tool.input_text("mhd-blast", 65, 0.4)

    nx, ny = 4, 2
    rho = np.arange(nx * ny, dtype=">f4")
    B = np.tile(np.array([1.0, 2.0, 0.0], dtype=">f4"), nx * ny)
    head = (f"# vtk DataFile Version 2.0\n# Athena++ data at time=1.500000e-01  cycle=7  variables=prim \n"
            f"BINARY\nDATASET RECTILINEAR_GRID\nDIMENSIONS {nx + 1} {ny + 1} 1\n").encode()
    body = b"X_COORDINATES 5 float\n" + np.zeros(5, ">f4").tobytes() + b"\nY_COORDINATES 3 float\n" + \
        np.zeros(3, ">f4").tobytes() + b"\nZ_COORDINATES 1 float\n" + np.zeros(1, ">f4").tobytes() + \
        f"\nCELL_DATA {nx * ny}\nSCALARS rho float\nLOOKUP_TABLE default\n".encode() + rho.tobytes() + \
        b"\nVECTORS Bcc float\n" + B.tobytes()
    (tmp_path / "a.vtk").write_bytes(head + body)
    data, t, cycle, shape = tool.read_vtk(tmp_path / "a.vtk")
    assert (t, cycle, shape) == (0.15, 7, (4, 2))
    assert data["rho"][1, 0] == 4.0 and np.all(data["Bcc"][..., 1] == 2.0)
    assert tool.block_average(data["rho"], 2).tolist() == [[2.5, 4.5]]
    with pytest.raises(ValueError, match="blocks"):
        tool.block_average(data["rho"], 3)


def test_find_map_names_what_differs():
    ot = setups.make_scene("orszag-tang", ndim=2, nx=16)
    assert grid_reference.find_map(ot, 0.5) == ("orszag_tang_t0.5.npz", None)
    name, reason = grid_reference.find_map(ot, 0.4)
    assert name is None and "t=0.4" in reason
    name, reason = grid_reference.find_map(setups.make_scene("orszag-tang", ndim=3, nx=16, nz=6), 0.5)
    assert name is None and "ndim=3" in reason
    name, reason = grid_reference.find_map(setups.make_scene("mhd-rotor", nx=20, taper=False), 0.15)
    assert name is None and "taper=False" in reason
    name, reason = grid_reference.find_map(setups.make_scene("mhd-blast", nx=16, p_in=5.0), 0.2)
    assert name is None and "p_in=5.0" in reason
    name, reason = grid_reference.find_map(setups.make_scene("current-loop", nx=16), 0.5)
    assert name is None and "maps exist for" in reason
    with pytest.raises(ValueError, match="not shipped"):
        grid_reference.load_map("rotor.npz")


def test_the_comparison_of_exact_fields():
    """L1 is 0 for the map itself, |c| for a map scaled by 1 + c; a uniform lattice's
    interpolated density is its ρ to the lattice's kernel-sum error (periodic images
    included at the edges)."""
    ref = grid_reference.load_map("orszag_tang_t0.5.npz")
    region = ((0.0, 0.0), (1.0, 1.0))
    same = {k: ref[k].astype(np.float64) for k in grid_reference.FIELDS}
    assert grid_reference.relative_l1(same, ref, region) == {"rho": 0.0, "pmag": 0.0}
    scaled = {k: 1.03 * v for k, v in same.items()}
    assert grid_reference.relative_l1(scaled, ref, region)["pmag"] == pytest.approx(0.03, rel=1e-6)
    assert grid_reference.region_mask(ref, ((0.25, 0.0), (0.5, 0.5))).sum() == 64 * 128
    with pytest.raises(ValueError, match="x0 < x1"):
        grid_reference.region_mask(ref, ((0.5, 0.0), (0.25, 0.5)))
    scene = setups.make_scene("orszag-tang", ndim=2, nx=32)
    carry = integrate.prepare(scene)
    maps = grid_reference.particle_maps(driver.RunResult(carry=carry), scene, ref)
    rho0 = float(np.asarray(carry.fluid.rho).mean())
    assert np.max(np.abs(maps["rho"] / rho0 - 1)) < 5e-3


def _run(problem, nx, **keys):
    scene = setups.make_scene(problem, nx=nx, **keys)
    name = grid_reference.find_map(scene, next(s["time"] for s in grid_reference.MAPS.values()
                                                if s["setup"] == problem))[0]
    result = driver.run(scene, grid_reference.MAPS[name]["time"], chunk_steps=200)
    return grid_reference.compare(result, scene)["L1"]


@pytest.mark.slow
@pytest.mark.parametrize("problem, keys", [("mhd-rotor", {}), ("orszag-tang", dict(ndim=2))])
def test_l1_of_rho_falls_with_resolution(problem, keys):
    """64², 128², 256²: L1(ρ) falls by at least 10 % at each doubling (the 256² vortex
    takes about an hour on 2 cores)."""
    errs = {nx: _run(problem, nx, **keys) for nx in (64, 128, 256)}
    for lo, hi in ((64, 128), (128, 256)):
        assert errs[hi]["rho"] < 0.9 * errs[lo]["rho"], (problem, errs)
