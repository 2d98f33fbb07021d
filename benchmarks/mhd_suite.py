"""L1 errors of the 1D MHD shock-tube suite against its Athena++ references, per resolution.

    python -m benchmarks.mhd_suite [--presets brio-wu rj-1a ...] [--nx 200 400 800]

Each preset (default: every MHD preset that has a shipped reference,
``setups.shocktube_scene.REFERENCES``, one per reference) runs in 1D at the project defaults
(``setups.make_scene("shocktube", preset=..., nx=...)``: boundary particles where a state
moves along x) to its own t_end, for each ``nx`` (left-state particles across
[x_min, x_interface]).  The error of each field is ``shocktube_scene.l1_errors``: the mean
|q - q_ref(x)| over the particles with -0.4 < x < 0.4, the reference interpolated
linearly; ρ, v_x, v_y, B_y, and v_z, B_z where the reference's are not zero.  ``order``
is the slope of log L1 against log nx between consecutive resolutions (1 for first order).

Prints one table (a row per preset and resolution, with the wall time of the run
including its compilation) and writes ``benchmarks/results/mhd_suite.json``.
"""
from __future__ import annotations

import argparse
import math
import time

from . import write_results


def suite_presets() -> list[str]:
    """The MHD presets whose states, γ and t_end match a shipped reference, one per
    reference (``rj-5a`` is ``brio-wu-gamma2``'s problem and is left out)."""
    from spmhd_jax import setups
    from spmhd_jax.setups import shocktube_scene
    from spmhd_jax.setups.shocktube import PRESETS

    names, seen = [], set()
    for name, p in PRESETS.items():
        if not (p.left.B.any() or p.right.B.any()):
            continue
        scene = setups.make_scene("shocktube", preset=name, nx=8)
        ref = shocktube_scene.find_reference(scene, p.t_end)[0]
        if ref is not None and ref not in seen:
            names.append(name)
            seen.add(ref)
    return names


def measure(preset: str, nx: int) -> dict:
    from spmhd_jax import driver, setups
    from spmhd_jax.setups import shocktube_scene

    scene = setups.make_scene("shocktube", preset=preset, nx=nx)
    t_end = scene.meta["t_end"]
    t0 = time.perf_counter()
    result = driver.run(scene, t_end, chunk_steps=400)
    wall = time.perf_counter() - t0
    name, reason = shocktube_scene.find_reference(scene, float(result.state.time))
    if name is None:
        raise ValueError(f"{preset}: {reason}")
    return dict(preset=preset, nx=nx, n_particles=scene.state.n, t_end=t_end, boundary=scene.meta["boundary"],
                reference=name, steps=int(result.carry.n_steps), wall_s=wall,
                L1=shocktube_scene.l1_errors(result, scene))


def orders(rows: list[dict]) -> None:
    """Add ``order`` (per field, against the previous row of the same preset)."""
    last = {}
    for row in rows:
        prev = last.get(row["preset"])
        if prev is not None:
            row["order"] = {k: -math.log(row["L1"][k] / prev["L1"][k]) / math.log(row["nx"] / prev["nx"])
                            for k in row["L1"] if row["L1"][k] > 0 and prev["L1"][k] > 0}
        last[row["preset"]] = row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=None, help="default: every MHD preset with a reference")
    ap.add_argument("--nx", nargs="+", type=int, default=[200, 400, 800])
    args = ap.parse_args(argv)
    presets = args.presets or suite_presets()
    rows = []
    fields = ("rho", "vx", "vy", "By", "vz", "Bz")
    print(f"{'preset':16s} {'nx':>5s} {'N':>6s} {'wall s':>7s} " + " ".join(f"{k:>9s}" for k in fields))
    for preset in presets:
        for nx in sorted(args.nx):
            row = measure(preset, nx)
            rows.append(row)
            cells = " ".join(f"{row['L1'][k]:9.3e}" if k in row["L1"] else f"{'-':>9s}" for k in fields)
            print(f"{preset:16s} {nx:5d} {row['n_particles']:6d} {row['wall_s']:7.1f} {cells}", flush=True)
    orders(rows)
    write_results("mhd_suite", dict(rows=rows), argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
