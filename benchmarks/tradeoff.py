"""The speed–accuracy trade: L1 error against wall time per kernel, resolution and precision.

    python -m benchmarks.tradeoff [--ndim 2] [--problems brio-wu alfven]

Problems (2D by default, ``--ndim 1`` for a quick look; every other option at the
project defaults):

- ``brio-wu``: the Brio & Wu shock tube (γ = 5/3) to t = 0.1 against the grid-code
  reference shipped in ``spmhd_jax/data/brio_wu_gamma53_t0.1.npz``; the error is the mean of
  the L1 errors of ρ, v_x, v_y and B_y over -0.4 < x < 0.4 (the reference README's
  norm), ``nx`` the number of particles across the left state (2D: cubic lattices with
  24 transverse layers, so that every kernel's support fits in the periodic width; the
  recorded results were measured so).
- ``alfven``: the travelling circularly polarised Alfvén wave (Tóth 2000) to t = 1
  against its exact solution (``setups.alfven_wave.l1_error``), ``nx`` particles per
  wavelength (2D: the wave inclined at atan 2 to the x axis).

For each kernel (M4, M6, Wendland C4 at their Phantom h_fact) × resolution (4 levels)
× float64/float32 a short run to 2 % of t_end compiles the chunked step (its time is
``compile_s``), then the full run is timed (``wall_s``, the cost a user pays once the
step is compiled; the same jitted chunk is reused).  Prints one table, writes
``benchmarks/results/tradeoff_<ndim>d.json`` and the log–log Pareto plot
``benchmarks/results/tradeoff_<ndim>d.png`` (error against wall time, one line per kernel and
precision; the lower-left envelope is the best buy).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
REFERENCE = "brio_wu_gamma53_t0.1.npz"
KERNELS = ("m4", "m6", "wendland_c4")
LEVELS = {1: {"brio-wu": (100, 200, 400, 800), "alfven": (16, 32, 64, 128)},
          2: {"brio-wu": (50, 100, 150, 200), "alfven": (16, 32, 48, 64)}}
T_END = {"brio-wu": 0.1, "alfven": 1.0}


def _scene(problem: str, kernel: str, nx: int, dtype: str, ndim: int):
    import jax.numpy as jnp

    from spmhd_jax import setups

    if problem == "brio-wu":
        # cubic, 24 transverse layers in 2D: wide enough for the M6 and Wendland C4 supports
        extra = dict(transverse_layers=24, lattice="cubic") if ndim == 2 else {}
        scene = setups.make_scene("shocktube", preset="brio-wu", ndim=ndim, nx=nx, kernel=kernel, **extra)
    else:
        scene = setups.make_scene("alfven-wave", ndim=ndim, nx=nx, kernel=kernel)
    dt_ = jnp.float32 if dtype == "float32" else jnp.float64
    return scene.astype(dt_)


def _error(problem: str, result, scene) -> float:
    if problem == "alfven":
        from spmhd_jax.setups import alfven_wave

        return alfven_wave.l1_error(result, scene)
    from spmhd_jax.plot import particle_fields

    from spmhd_jax.setups.shocktube_scene import load_reference

    f = particle_fields(result)
    ref = load_reference(REFERENCE)
    sel = (f["x"] > -0.4) & (f["x"] < 0.4)
    return float(np.mean([np.mean(np.abs(f[k][sel] - np.interp(f["x"][sel], ref["x"], ref[k])))
                          for k in ("rho", "vx", "vy", "By")]))


def measure(problem: str, kernel: str, nx: int, dtype: str, ndim: int) -> dict:
    from spmhd_jax import driver

    scene = _scene(problem, kernel, nx, dtype, ndim)
    t0 = time.perf_counter()
    driver.run(scene, 0.02 * T_END[problem], chunk_steps=200)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = driver.run(scene, T_END[problem], chunk_steps=200)
    wall = time.perf_counter() - t0
    return dict(problem=problem, ndim=ndim, kernel=kernel, nx=nx, dtype=dtype, particles=scene.state.n,
                steps=int(result.carry.n_steps), wall_s=wall, compile_s=first,
                ns_per_particle_step=1e9 * wall / (scene.state.n * max(int(result.carry.n_steps), 1)),
                error=_error(problem, result, scene))


def pareto_plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problems = sorted({r["problem"] for r in rows})
    fig, axes = plt.subplots(1, len(problems), figsize=(5.5 * len(problems), 4.5), squeeze=False)
    colours = dict(zip(KERNELS, ("C0", "C1", "C2")))
    for ax, problem in zip(axes[0], problems):
        for kernel in KERNELS:
            for dtype, style in (("float64", "o-"), ("float32", "s--")):
                sel = sorted((r for r in rows if r["problem"] == problem and r["kernel"] == kernel
                              and r["dtype"] == dtype), key=lambda r: r["nx"])
                if sel:
                    ax.loglog([r["wall_s"] for r in sel], [r["error"] for r in sel], style,
                              color=colours[kernel], mfc="none" if dtype == "float32" else colours[kernel],
                              label=f"{kernel} {dtype}")
        ax.set_xlabel("wall time of the run (s, compiled)")
        ax.set_ylabel("L1 error")
        ax.set_title({"brio-wu": "Brio-Wu vs reference (t = 0.1)", "alfven": "Alfvén wave vs exact (t = 1)"}[problem])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", nargs="+", choices=("brio-wu", "alfven"), default=["brio-wu", "alfven"])
    ap.add_argument("--kernels", nargs="+", choices=KERNELS, default=list(KERNELS))
    ap.add_argument("--dtypes", nargs="+", choices=("float64", "float32"), default=["float64", "float32"])
    ap.add_argument("--ndim", type=int, choices=(1, 2), default=2)
    args = ap.parse_args(argv)
    levels = LEVELS[args.ndim]
    rows = []
    print(f"{'problem':>8} {'kernel':>12} {'nx':>5} {'N':>6} {'dtype':>8} {'steps':>6} {'wall s':>8} "
          f"{'compile s':>9} {'ns/p/step':>9} {'L1':>10}")
    for problem in args.problems:
        for kernel in args.kernels:
            for dtype in args.dtypes:
                for nx in levels[problem]:
                    r = measure(problem, kernel, nx, dtype, args.ndim)
                    rows.append(r)
                    print(f"{problem:>8} {kernel:>12} {nx:>5} {r['particles']:>6} {dtype:>8} {r['steps']:>6} "
                          f"{r['wall_s']:>8.2f} {r['compile_s']:>9.2f} {r['ns_per_particle_step']:>9.0f} {r['error']:>10.3e}",
                          flush=True)
    RESULTS.mkdir(exist_ok=True)
    meta = dict(machine=platform.machine(), cpus=os.cpu_count(), python=platform.python_version(),
                argv=sys.argv[1:] if argv is None else list(argv))
    name = f"tradeoff_{args.ndim}d"
    (RESULTS / f"{name}.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=2))
    pareto_plot(rows, RESULTS / f"{name}.png")
    print(f"written {RESULTS / (name + '.json')} and {RESULTS / (name + '.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
