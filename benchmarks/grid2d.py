"""The 2D MHD problems against their Athena++ maps: relative L1 of ρ and B²/2 per resolution.

    python -m benchmarks.grid2d [--problems mhd-rotor orszag-tang mhd-blast] [--nx 64 128 256]
        [--snapshots DIR] [--images docs/images] [--replot]

Each problem (the rotor, with Tóth's taper; the Orszag-Tang vortex with ``ndim=2``; the
MHD blast) runs at the project defaults to the time of its map
(``spmhd_jax.grid_reference.MAPS``) for each ``nx`` (particles across x of the ambient
lattice), and its end state is written to ``DIR/<problem>_<nx>.npz`` (default
``benchmarks/results/grid2d``).  The error is ``grid_reference.compare``: the particles
kernel-interpolated to the map's 256-across cells, Σ|q - q_ref| / Σ|q_ref| over the
problem's region.  ``order`` is the slope of log L1 against log nx between consecutive
resolutions.  For the rotor the table also gives the dense ring of the azimuthally
averaged density (:func:`ring`) of the run and of the map.

Prints one table (a row per problem and resolution, with the wall time of the run
including its compilation), writes ``benchmarks/results/grid2d.json`` and, with
``--images``, one figure per problem, ``grid2d-<problem>.png``: the maps of ρ and B²/2 at
each resolution beside Athena++'s.  ``--replot`` reads the end states instead of running.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from . import RESULTS, write_results

KEYS = {"mhd-rotor": {}, "orszag-tang": dict(ndim=2), "mhd-blast": {}}
TITLES = {"mhd-rotor": "MHD rotor (Tóth 2000), t = 0.15", "orszag-tang": "Orszag-Tang vortex, t = 0.5",
          "mhd-blast": "MHD blast, t = 0.2"}


def ring(image: np.ndarray, lo, hi, centre=(0.5, 0.5), threshold: float = 2.0) -> dict:
    """The dense ring of a rotor density map, the cells with ρ > ``threshold``: their
    area, their excess mass Σ (ρ - 1) dA, the excess-mass-weighted mean distance from
    ``centre`` and the largest distance of such a cell (the ring's outer tip)."""
    ny, nx = image.shape
    dx, dy = (hi[0] - lo[0]) / nx, (hi[1] - lo[1]) / ny
    xc = lo[0] + (np.arange(nx) + 0.5) * dx
    yc = lo[1] + (np.arange(ny) + 0.5) * dy
    r = np.hypot(*np.meshgrid(xc - centre[0], yc - centre[1]))
    dense = image > threshold
    w = (image - 1.0)[dense]
    return dict(area=float(dense.sum() * dx * dy), excess_mass=float(w.sum() * dx * dy),
                r_mean=float(np.sum(w * r[dense]) / w.sum()), r_max=float(r[dense].max()))


def scene_for(problem: str, nx: int):
    from spmhd_jax import setups

    return setups.make_scene(problem, nx=nx, **KEYS[problem])


def measure(problem: str, nx: int, snapshots: Path, replot: bool) -> tuple[dict, dict]:
    from spmhd_jax import driver, grid_reference, io

    scene = scene_for(problem, nx)
    path = snapshots / f"{problem}_{nx}.npz"
    name = next(n for n, s in grid_reference.MAPS.items() if s["setup"] == problem)
    t_end = grid_reference.MAPS[name]["time"]
    row = dict(problem=problem, nx=nx, n_particles=scene.state.n, t_end=t_end)
    if replot:
        result = io.load_snapshot(path)
    else:
        t0 = time.perf_counter()
        run = driver.run(scene, t_end, chunk_steps=200)
        row.update(wall_s=time.perf_counter() - t0, steps=int(run.carry.n_steps))
        snapshots.mkdir(parents=True, exist_ok=True)
        io.write_snapshot(path, run.carry, scene)
        result = run
    cmp = grid_reference.compare(result, scene)
    row.update(reference=cmp["reference"], region=cmp["region"], L1=cmp["L1"])
    if problem == "mhd-rotor":
        row["ring"] = ring(cmp["maps"]["rho"], cmp["ref"]["lo"], cmp["ref"]["hi"])
        row["ring_reference"] = ring(cmp["ref"]["rho"], cmp["ref"]["lo"], cmp["ref"]["hi"])
    return row, cmp


def orders(rows: list[dict]) -> None:
    """Add ``order`` (per field, against the previous row of the same problem)."""
    last = {}
    for row in rows:
        prev = last.get(row["problem"])
        if prev is not None:
            row["order"] = {k: -math.log(row["L1"][k] / prev["L1"][k]) / math.log(row["nx"] / prev["nx"])
                            for k in row["L1"]}
        last[row["problem"]] = row


def main(argv=None) -> int:
    from spmhd_jax import grid_reference

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=list(KEYS), choices=list(KEYS))
    ap.add_argument("--nx", nargs="+", type=int, default=[64, 128, 256])
    ap.add_argument("--snapshots", type=Path, default=RESULTS / "grid2d")
    ap.add_argument("--images", type=Path, default=None, help="write grid2d-<problem>.png here")
    ap.add_argument("--replot", action="store_true", help="read the end states of an earlier run instead of running")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'problem':12s} {'nx':>4s} {'N':>6s} {'wall s':>7s} {'L1 rho':>9s} {'L1 pmag':>9s}")
    for problem in args.problems:
        panels = []
        for nx in sorted(args.nx):
            row, cmp = measure(problem, nx, args.snapshots, args.replot)
            rows.append(row)
            panels.append((f"SPMHD {nx}²", cmp["maps"]))
            wall = f"{row['wall_s']:7.0f}" if "wall_s" in row else f"{'-':>7s}"
            extra = ""
            if "ring" in row:
                a, b = row["ring"], row["ring_reference"]
                extra = (f"  ring area {a['area']:.4f} mass {a['excess_mass']:.4f} <r> {a['r_mean']:.4f} "
                         f"r_max {a['r_max']:.4f} (Athena++ {b['area']:.4f} {b['excess_mass']:.4f} "
                         f"{b['r_mean']:.4f} {b['r_max']:.4f})")
            print(f"{problem:12s} {nx:4d} {row['n_particles']:6d} {wall} {row['L1']['rho']:9.3e} "
                  f"{row['L1']['pmag']:9.3e}{extra}", flush=True)
        if args.images is not None:
            ref = cmp["ref"]
            panels.append((f"Athena++ {ref['metadata']['resolution'].split(' cells')[0]}", ref))
            args.images.mkdir(parents=True, exist_ok=True)
            grid_reference.comparison_figure(panels, args.images / f"grid2d-{problem}.png", title=TITLES[problem],
                                             region=cmp["region"])
    orders(rows)
    write_results("grid2d", dict(rows=rows), argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
