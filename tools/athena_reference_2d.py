"""Make the 2D MHD reference maps of ``spmhd_jax/data`` with Athena++.

For each named problem this writes an Athena++ input file with the package setup's
parameters (``spmhd_jax.setups.mhd_rotor``, ``orszag_tang``, ``mhd_blast``), runs an
Athena++ build for that problem at ``--cells`` cells across x, reads its VTK output at
the end time, block-averages ρ and the magnetic pressure B²/2 (of the cell-centred
field) to ``--store`` cells across x (float32) and writes
``spmhd_jax/data/<problem>_t<t_end>.npz`` in the format of
``spmhd_jax/data/README.md``: arrays ``rho`` and ``pmag`` of shape (ny, nx)
(row j is y, column i is x, cell averages), ``lo``, ``hi`` (the box in the package
setup's coordinates), scalars ``time``, ``gamma``; ``metadata``, a JSON string.

The problems (μ0 = 1, magnetic pressure B²/2; Athena++ runs each centred on the origin,
the maps are shifted to the package setup's box):

- ``mhd-rotor``: the first rotor problem of Tóth (2000, J. Comput. Phys. 161, 605) with
  its density and velocity tapers; γ = 1.4, P = 1, B = (5/√(4π), 0, 0), and with r the
  distance from the centre, f = (r1 - r)/(r1 - r0), r0 = 0.1, r1 = 0.115, u0 = 2:
  ρ = 10, v = u0 (-y, x)/r0 for r < r0; ρ = 1 + 9f, v = f u0 (-y, x)/r for
  r0 ≤ r < r1; ρ = 1, v = 0 outside; t = 0.15.  Box [-0.5, 0.5]², periodic as the
  particle setup (the fast waves do not reach the edges by t = 0.15; the tool checks that
  the outermost cells are still at the initial state), stored on [0, 1]².  Athena++'s own
  ``rotor.cpp`` sets the taper's momentum rather than its velocity and applies no taper
  at its input's r1 < 0, so this problem needs a problem generator of its own, not
  shipped with Athena++ or this repository: a ``MeshBlock::ProblemGenerator`` that reads
  ``u0``, ``p0``, ``bx0``, ``r0``, ``r1``, ``rho_in``, ``rho_out`` from ``<problem>``,
  sets the cell-centre values of the formulas above (ρ, ρv, total energy
  P/(γ-1) + ρv²/2 + B²/2) and the face fields B_x = bx0, B_y = B_z = 0, saved as
  ``src/pgen/rotor_toth.cpp`` and built with ``--prob rotor_toth``.
- ``orszag-tang``: Athena++'s ``orszag_tang.cpp`` (γ = 5/3, ρ = 25/(36π),
  P = 5/(12π), v = (sin 2πy, -sin 2πx), B = (sin 2πy, sin 4πx)/√(4π) from a vector
  potential) on [-0.5, 0.5]², periodic: the package setup's v = (-sin 2πy, sin 2πx),
  B = (-sin 2πy, sin 4πx)/√(4π) on [0, 1]² with x - 1/2 for x, so the same grid is
  stored on [0, 1]²; t = 0.5.
- ``mhd-blast``: Athena++'s ``blast.cpp`` with the MHD parameters of Gardiner & Stone
  (2005): ρ = 1, P = 0.1, P = 10 for r < 0.1 (no ramp), B = (1, 1)/√2 (b0 = 1 at 45°),
  γ = 5/3, box [-0.5, 0.5] × [-0.75, 0.75], periodic; t = 0.2.

Athena++ is not part of this repository; build one executable per problem (ideal MHD,
HLLD)::

    python configure.py --prob orszag_tang -b --flux hlld && make    # blast, rotor_toth likewise

then, from the repository root::

    python tools/athena_reference_2d.py orszag-tang --athena /path/to/athena/bin/athena \\
        --commit <40-hex commit> --version "<git describe>" --cells 1024

The run: uniform cells (one mesh block), second-order piecewise-linear reconstruction in
the primitive variables, van Leer predictor-corrector, constrained transport, HLLD, CFL
0.4, double precision (the VTK output is single precision).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from athena_reference import athinput  # noqa: E402
from spmhd_jax.setups import mhd_blast, mhd_rotor, orszag_tang  # noqa: E402

#: per problem: Athena++ problem generator, the package setup's box, the shift from
#: Athena++'s box (centred on the origin) to it, γ, t_end, the <problem> block.
PROBLEMS = {
    "mhd-rotor": dict(
        pgen="rotor_toth (a problem generator of its own: see the docstring)",
        lo=(0.0, 0.0), hi=(1.0, 1.0), shift=(0.5, 0.5), gamma=mhd_rotor.GAMMA,
        t_end=mhd_rotor.T_END,
        problem=dict(u0=mhd_rotor.U0, p0=mhd_rotor.PRESSURE, bx0=float(mhd_rotor.B0), r0=mhd_rotor.R0,
                     r1=mhd_rotor.R1, rho_in=mhd_rotor.RHO_DISC, rho_out=mhd_rotor.RHO_AMB),
        initial_conditions=("Toth (2000) rotor with tapers: rho=10, v=u0(-y,x)/r0 for r<r0; rho=1+9f, "
                            "v=f u0(-y,x)/r, f=(r1-r)/(r1-r0) for r0<=r<r1; rho=1, v=0 outside; P=1, "
                            "B=(5/sqrt(4 pi),0,0); r0=0.1, r1=0.115, u0=2; gamma=1.4; centre (0.5, 0.5) "
                            "of the stored box")),
    "orszag-tang": dict(
        pgen="orszag_tang (Athena++)",
        lo=(0.0, 0.0), hi=(1.0, 1.0), shift=(0.5, 0.5), gamma=orszag_tang.GAMMA,
        t_end=orszag_tang.T_END, problem={},
        initial_conditions=("rho=25/(36 pi), P=5/(12 pi), v=(-sin 2 pi y, sin 2 pi x, 0), "
                            "B=(-sin 2 pi y, sin 4 pi x, 0)/sqrt(4 pi) on the stored box [0,1]^2 "
                            "(Athena++'s orszag_tang on [-0.5,0.5]^2, x - 1/2 for x); gamma=5/3")),
    "mhd-blast": dict(
        pgen="blast (Athena++)",
        lo=mhd_blast.LO, hi=mhd_blast.HI, shift=(0.0, 0.0), gamma=mhd_blast.GAMMA,
        t_end=mhd_blast.T_END,
        problem=dict(pamb=mhd_blast.DEFAULTS["p_out"], prat=mhd_blast.DEFAULTS["p_in"] / mhd_blast.DEFAULTS["p_out"],
                     radius=mhd_blast.R_BLAST, damb=mhd_blast.RHO, drat=1.0, ramp=0.0,
                     b0=mhd_blast.DEFAULTS["b0"], angle=45.0),
        initial_conditions=("rho=1, P=0.1, P=10 for r<0.1 (no ramp), v=0, B=(1,1,0)/sqrt(2); gamma=5/3; "
                            "box [-0.5,0.5]x[-0.75,0.75]")),
}


def reference_name(problem: str) -> str:
    """File name of a problem's map: ``<problem with _>_t<t_end>.npz``."""
    return f"{problem.replace('-', '_')}_t{PROBLEMS[problem]['t_end']:g}.npz"


def grid_shape(problem: str, cells: int) -> tuple[int, int]:
    """(nx, ny) of a grid with ``cells`` cells across x and square cells."""
    p = PROBLEMS[problem]
    ny = cells * (p["hi"][1] - p["lo"][1]) / (p["hi"][0] - p["lo"][0])
    if abs(ny - round(ny)) > 1e-9:
        raise ValueError(f"{problem}: {cells} cells across x give {ny} across y; need a whole number")
    return cells, int(round(ny))


def input_text(problem: str, cells: int, cfl: float) -> str:
    """The Athena++ input file for ``problem`` at ``cells`` cells across x."""
    p = PROBLEMS[problem]
    nx, ny = grid_shape(problem, cells)
    blocks = {
        "job": dict(problem_id="ref"),
        "output1": dict(file_type="vtk", variable="prim", dt=p["t_end"]),
        "time": dict(cfl_number=cfl, nlim=-1, tlim=p["t_end"], integrator="vl2", xorder=2, ncycle_out=100),
        "mesh": dict(nx1=nx, x1min=p["lo"][0] - p["shift"][0], x1max=p["hi"][0] - p["shift"][0],
                     ix1_bc="periodic", ox1_bc="periodic",
                     nx2=ny, x2min=p["lo"][1] - p["shift"][1], x2max=p["hi"][1] - p["shift"][1],
                     ix2_bc="periodic", ox2_bc="periodic",
                     nx3=1, x3min=-0.5, x3max=0.5, ix3_bc="periodic", ox3_bc="periodic"),
        "meshblock": dict(nx1=nx, nx2=ny, nx3=1),
        "hydro": dict(gamma=float(p["gamma"])),
        "problem": dict(p["problem"]),
    }
    return athinput(blocks)


def read_vtk(path: Path) -> tuple[dict, float, int, tuple[int, int]]:
    """Cell data of an Athena++ legacy VTK file (rectilinear grid, big-endian float32):
    ``{name: array (ny, nx) or (ny, nx, 3)}``, its time, cycle and (nx, ny)."""
    raw = path.read_bytes()
    pos = 0

    def line():
        nonlocal pos
        end = raw.index(b"\n", pos)
        text = raw[pos:end].decode()
        pos = end + 1
        return text

    def floats(n):
        nonlocal pos
        a = np.frombuffer(raw, dtype=">f4", count=n, offset=pos)
        pos += 4 * n
        return a.astype(np.float64)

    line()
    head = line()
    fields = dict(item.split("=", 1) for item in head.lstrip("#").split() if "=" in item)
    if line().strip() != "BINARY" or line().strip() != "DATASET RECTILINEAR_GRID":
        raise ValueError(f"{path}: not a binary rectilinear-grid VTK file")
    dims = [int(v) for v in line().split()[1:]]
    for _ in range(3):
        n = int(line().split()[1])
        floats(n)
        line()
    cells = int(line().split()[1])
    nx, ny = dims[0] - 1, dims[1] - 1
    if nx * ny != cells:
        raise ValueError(f"{path}: {cells} cells, but the grid is {nx} x {ny}")
    out = {}
    while pos < len(raw):
        text = line()
        if not text.strip():
            continue
        kind, name, _ = text.split()
        if kind == "SCALARS":
            line()   # LOOKUP_TABLE default
            out[name] = floats(cells).reshape(ny, nx)
        elif kind == "VECTORS":
            out[name] = floats(3 * cells).reshape(ny, nx, 3)
        else:
            raise ValueError(f"{path}: unexpected section {text!r}")
    return out, float(fields["time"]), int(fields["cycle"]), (nx, ny)


def cpu_seconds(log: str) -> float:
    """The CPU time Athena++ reports at the end of its standard output (``cpu time used``)."""
    for line in log.splitlines():
        if line.strip().startswith("cpu time used"):
            return float(line.split("=")[1])
    raise ValueError("the Athena++ output has no 'cpu time used' line (did the run finish?)")


def block_average(a: np.ndarray, factor: int) -> np.ndarray:
    """Means over ``factor`` × ``factor`` blocks of a (ny, nx) array."""
    ny, nx = a.shape
    if ny % factor or nx % factor:
        raise ValueError(f"a {ny} x {nx} grid does not divide into {factor} x {factor} blocks")
    return a.reshape(ny // factor, factor, nx // factor, factor).mean(axis=(1, 3))


def make_reference(problem: str, athena: Path, commit: str, version: str, cells: int, store: int, cfl: float,
                   out_dir: Path) -> tuple[Path, float, float]:
    p = PROBLEMS[problem]
    if cells % store:
        raise ValueError(f"--cells={cells} is not a multiple of --store={store}")
    nx, ny = grid_shape(problem, cells)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "athinput").write_text(input_text(problem, cells, cfl))
        t0 = time.perf_counter()
        with open(tmp / "athena.log", "w") as log:
            subprocess.run(["nice", "-n", "19", str(athena), "-i", "athinput"], cwd=tmp, check=True, stdout=log)
        wall = time.perf_counter() - t0
        cpu = cpu_seconds((tmp / "athena.log").read_text())
        vtks = sorted(tmp.glob("ref.block0.out1.*.vtk"))
        if not vtks:
            raise RuntimeError(f"{problem}: Athena++ wrote no VTK output in {tmp}")
        data, t, cycle, shape = read_vtk(vtks[-1])
    if not math.isclose(t, p["t_end"], rel_tol=1e-5):
        raise RuntimeError(f"{problem}: the last output is at t = {t}, not t_end = {p['t_end']}")
    if shape != (nx, ny):
        raise RuntimeError(f"{problem}: the output is {shape[0]} x {shape[1]}, {nx} x {ny} asked for")
    rho = data["rho"]
    pmag = 0.5 * np.sum(data["Bcc"] ** 2, axis=-1)
    if problem == "mhd-rotor":   # the edges must not have been reached: then periodic = outflow
        edge = np.concatenate([rho[0], rho[-1], rho[:, 0], rho[:, -1]])
        if np.max(np.abs(edge - mhd_rotor.RHO_AMB)) > 1e-4:
            raise RuntimeError(f"{problem}: the box edges are disturbed (max |rho - 1| = "
                               f"{np.max(np.abs(edge - 1.0)):.3g}); the periodic box is too small")
    factor = cells // store
    meta = {
        "code": "Athena++",
        "version": version,
        "commit": commit,
        "problem": problem,
        "problem_generator": p["pgen"],
        "solver": ("ideal adiabatic MHD, constrained transport; Riemann solver HLLD; reconstruction: "
                   "2nd-order piecewise-linear (xorder=2, primitive variables); time integrator: van Leer "
                   f"predictor-corrector (vl2); CFL={cfl:g}; double precision, VTK output in single precision"),
        "units": "magnetic pressure = B^2/2 (mu0=1, no 4pi)",
        "gamma": float(p["gamma"]),
        "time": float(p["t_end"]),
        "ncycles": cycle,
        "cpu_s": round(cpu, 1),
        "wall_s": round(wall, 1),
        "resolution": f"{nx} x {ny} cells, uniform, dx={(p['hi'][0] - p['lo'][0]) / nx:.6g}, one mesh block",
        "stored": f"{nx // factor} x {ny // factor} cells: means of {factor} x {factor} blocks, float32",
        "box": [list(p["lo"]), list(p["hi"])],
        "boundaries": "periodic",
        "initial_conditions": p["initial_conditions"],
        "problem_block": p["problem"],
        "arrays": ("rho: cell-averaged density; pmag: cell average of |B_cc|^2/2 (B_cc the cell-centred field); "
                   "shape (ny, nx), row j at y = lo[1] + (j + 1/2) dy, column i at x = lo[0] + (i + 1/2) dx"),
    }
    path = out_dir / reference_name(problem)
    np.savez_compressed(path, rho=block_average(rho, factor).astype(np.float32),
                        pmag=block_average(pmag, factor).astype(np.float32),
                        lo=np.asarray(p["lo"], dtype=np.float64), hi=np.asarray(p["hi"], dtype=np.float64),
                        time=np.float64(p["t_end"]), gamma=np.float64(p["gamma"]),
                        metadata=np.array(json.dumps(meta)))
    return path, wall, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", choices=sorted(PROBLEMS))
    ap.add_argument("--athena", type=Path, required=True, help="the Athena++ executable built for this problem")
    ap.add_argument("--commit", required=True, help="the Athena++ commit it was built from (recorded)")
    ap.add_argument("--version", required=True, help="its git describe string (recorded)")
    ap.add_argument("--cells", type=int, default=1024, help="cells across x (square cells)")
    ap.add_argument("--store", type=int, default=256, help="cells across x of the stored map")
    ap.add_argument("--cfl", type=float, default=0.4)
    ap.add_argument("--out-dir", type=Path, default=ROOT / "spmhd_jax" / "data")
    ap.add_argument("--print-input", action="store_true", help="print the Athena++ input file and stop")
    args = ap.parse_args(argv)
    if args.cells < 2 or args.store < 2 or args.cells % args.store:
        ap.error(f"--cells={args.cells} must be a multiple of --store={args.store} (both >= 2)")
    if args.print_input:
        print(input_text(args.problem, args.cells, args.cfl))
        return 0
    path, wall, cpu = make_reference(args.problem, args.athena.resolve(), args.commit, args.version, args.cells,
                                args.store, args.cfl, args.out_dir)
    print(f"{args.problem}: {path} ({path.stat().st_size} bytes), Athena++ ran {wall:.0f} s ({cpu:.0f} s CPU)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
