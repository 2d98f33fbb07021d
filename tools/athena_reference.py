"""Make the MHD shock-tube reference solutions of ``spmhd_jax/data`` with Athena++.

For each named preset (``spmhd_jax.setups.shocktube.PRESETS``) this writes an Athena++
input file with the preset's own states, γ and end time on ``[x_min, x_max]`` (interface
at ``x_interface``), runs a ``shock_tube`` build of Athena++ on it, reads the tabular
primitive output at the end time and writes ``spmhd_jax/data/<file>.npz`` in the format
the package reads (``spmhd_jax/data/README.md``): arrays ``x``, ``rho``, ``P``, ``vx``,
``vy``, ``vz``, ``By``, ``Bz``; scalars ``Bx``, ``time``, ``gamma``; ``metadata``, a JSON
string.

Athena++ is not part of this repository; build it elsewhere (ideal MHD, HLLD)::

    python configure.py --prob shock_tube -b --flux hlld && make

then, from the repository root::

    python tools/athena_reference.py --athena /path/to/athena/bin/athena \\
        --commit <40-hex commit> --version "<git describe>" --cells 10000 rj-1a rj-1b ...

The run: uniform cells, outflow (zero-gradient) boundaries, second-order piecewise-linear
reconstruction in the primitive variables, van Leer predictor-corrector, CFL 0.4.  The
arrays are stored as float32 (``--dtype float64`` keeps double precision) in a
compressed ``.npz`` that ``numpy.load`` reads without pickles.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from spmhd_jax.setups.shocktube import PRESETS  # noqa: E402

_TAB_COLUMNS = {"x1v": "x", "rho": "rho", "press": "P", "vel1": "vx", "vel2": "vy", "vel3": "vz",
                "Bcc1": "Bx", "Bcc2": "By", "Bcc3": "Bz"}
_ARRAYS = ("x", "rho", "P", "vx", "vy", "vz", "By", "Bz")


def reference_name(preset: str) -> str:
    """File name of a preset's reference: ``<preset with _>_t<t_end>.npz``."""
    return f"{preset.replace('-', '_')}_t{PRESETS[preset].t_end:g}.npz"


def _state_text(s) -> str:
    return (f"rho={s.rho:.17g}, P={s.P:.17g}, v=({s.vx:.17g}, {s.vy:.17g}, {s.vz:.17g}), "
            f"B=({s.Bx:.17g}, {s.By:.17g}, {s.Bz:.17g})")


def input_text(preset: str, cells: int, x_min: float, x_max: float, x_interface: float, cfl: float) -> str:
    """The Athena++ input file for ``preset`` (its states, γ and t_end)."""
    p = PRESETS[preset]
    if p.left.Bx != p.right.Bx:
        raise ValueError(f"{preset}: B_x differs across the interface ({p.left.Bx} | {p.right.Bx})")
    if not x_min < x_interface < x_max:
        raise ValueError(f"x_interface={x_interface} is not inside ({x_min}, {x_max})")
    blocks = {
        "job": dict(problem_id="tube"),
        "output1": dict(file_type="tab", variable="prim", data_format="% .17e", dt=p.t_end),
        "time": dict(cfl_number=cfl, nlim=-1, tlim=p.t_end, integrator="vl2", xorder=2, ncycle_out=1000),
        "mesh": dict(nx1=cells, x1min=x_min, x1max=x_max, ix1_bc="outflow", ox1_bc="outflow",
                     nx2=1, x2min=-0.5, x2max=0.5, ix2_bc="periodic", ox2_bc="periodic",
                     nx3=1, x3min=-0.5, x3max=0.5, ix3_bc="periodic", ox3_bc="periodic"),
        "hydro": dict(gamma=f"{p.gamma:.17g}"),
        "problem": dict(shock_dir=1, xshock=x_interface),
    }
    for side, s in (("l", p.left), ("r", p.right)):
        blocks["problem"].update({f"d{side}": s.rho, f"p{side}": s.P, f"u{side}": s.vx, f"v{side}": s.vy,
                                  f"w{side}": s.vz, f"bx{side}": s.Bx, f"by{side}": s.By, f"bz{side}": s.Bz})
    return athinput(blocks)


def athinput(blocks: dict) -> str:
    """The text of an Athena++ input file: one ``<block>`` per key of ``blocks``, its
    ``name = value`` lines (floats to 17 significant digits)."""
    lines = []
    for block, values in blocks.items():
        lines.append(f"<{block}>")
        lines += [f"{k} = {v:.17g}" if isinstance(v, float) else f"{k} = {v}" for k, v in values.items()]
        lines.append("")
    return "\n".join(lines)


def read_tab(path: Path) -> tuple[dict, float, int]:
    """Columns of an Athena++ 1D tabular file by package name, its time and cycle."""
    with open(path) as fh:
        first = fh.readline()
        names = fh.readline().lstrip("#").split()
    head = dict(item.split("=", 1) for item in first.lstrip("#").split() if "=" in item)
    data = np.loadtxt(path, comments="#")
    if data.shape[1] != len(names):
        raise ValueError(f"{path}: {data.shape[1]} columns but {len(names)} names in the header")
    cols = {_TAB_COLUMNS[n]: data[:, i] for i, n in enumerate(names) if n in _TAB_COLUMNS}
    missing = set(_TAB_COLUMNS.values()) - set(cols)
    if missing:
        raise ValueError(f"{path}: columns {sorted(missing)} are missing")
    return cols, float(head["time"]), int(head["cycle"])


def make_reference(preset: str, athena: Path, commit: str, version: str, cells: int, x_min: float,
                   x_max: float, x_interface: float, cfl: float, dtype: str, out_dir: Path) -> Path:
    p = PRESETS[preset]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "athinput").write_text(input_text(preset, cells, x_min, x_max, x_interface, cfl))
        subprocess.run([str(athena), "-i", "athinput"], cwd=tmp, check=True, stdout=subprocess.DEVNULL)
        tabs = sorted(tmp.glob("tube.block0.out1.*.tab"))
        if not tabs:
            raise RuntimeError(f"{preset}: Athena++ wrote no tabular output in {tmp}")
        cols, time, cycle = read_tab(tabs[-1])
    if not np.isclose(time, p.t_end, rtol=1e-5):
        raise RuntimeError(f"{preset}: the last output is at t = {time}, not t_end = {p.t_end}")
    if cols["x"].size != cells:
        raise RuntimeError(f"{preset}: {cols['x'].size} cells in the output, {cells} asked for")
    if np.ptp(cols["Bx"]) > 1e-12 * max(1.0, abs(p.left.Bx)):
        raise RuntimeError(f"{preset}: B_x is not uniform in the output (spread {np.ptp(cols['Bx'])})")
    meta = {
        "code": "Athena++",
        "version": version,
        "commit": commit,
        "preset": preset,
        "source": p.source,
        "solver": ("ideal adiabatic MHD, constrained transport; Riemann solver HLLD; reconstruction: "
                   "2nd-order piecewise-linear (xorder=2, primitive variables); time integrator: van Leer "
                   f"predictor-corrector (vl2); CFL={cfl:g}; double precision"),
        "units": "magnetic pressure = B^2/2 (mu0=1, no 4pi); total pressure = P + B^2/2",
        "gamma": p.gamma,
        "time": p.t_end,
        "ncycles": cycle,
        "resolution": f"{cells} cells, uniform, dx={(x_max - x_min) / cells:.6g}",
        "domain": [x_min, x_max],
        "boundaries": "outflow (zero-gradient) at both ends",
        "initial_conditions": (f"left (x<{x_interface:g}): {_state_text(p.left)}; right: {_state_text(p.right)}; "
                               f"gamma={p.gamma:.17g}; interface x={x_interface:g}"),
        "stored_as": dtype,
        "arrays": ("x: cell centres; rho, P, vx, vy, vz, By, Bz: cell-averaged primitive variables "
                   "(By, Bz cell-centred); Bx: scalar (constant)"),
    }
    arrays = {k: cols[k].astype(dtype) for k in _ARRAYS}
    path = out_dir / reference_name(preset)
    np.savez_compressed(path, **arrays, Bx=np.float64(p.left.Bx), time=np.float64(p.t_end),
                        gamma=np.float64(p.gamma), metadata=np.array(json.dumps(meta)))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("presets", nargs="+", help="preset names (spmhd list shows them)")
    ap.add_argument("--athena", type=Path, required=True, help="the Athena++ executable (shock_tube, -b, hlld)")
    ap.add_argument("--commit", required=True, help="the Athena++ commit it was built from (recorded)")
    ap.add_argument("--version", required=True, help="its git describe string (recorded)")
    ap.add_argument("--cells", type=int, default=10000)
    ap.add_argument("--x-min", type=float, default=-0.5)
    ap.add_argument("--x-max", type=float, default=0.5)
    ap.add_argument("--x-interface", type=float, default=0.0)
    ap.add_argument("--cfl", type=float, default=0.4)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "spmhd_jax" / "data")
    args = ap.parse_args(argv)
    for preset in args.presets:
        if preset not in PRESETS:
            ap.error(f"preset {preset!r} is not one of {sorted(PRESETS)}")
        if not (PRESETS[preset].left.B.any() or PRESETS[preset].right.B.any()):
            ap.error(f"preset {preset!r} is hydrodynamic: the exact Riemann solver (spmhd_jax.riemann) is its reference")
    faces = (args.x_interface - args.x_min) / (args.x_max - args.x_min) * args.cells
    if args.cells < 2 or abs(faces - round(faces)) > 1e-9:
        ap.error(f"--cells={args.cells}: the interface x={args.x_interface:g} must lie on a cell face")
    for preset in args.presets:
        path = make_reference(preset, args.athena.resolve(), args.commit, args.version, args.cells, args.x_min,
                              args.x_max, args.x_interface, args.cfl, args.dtype, args.out_dir)
        print(f"{preset}: {path} ({path.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
