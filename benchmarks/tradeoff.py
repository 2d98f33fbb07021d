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
``benchmarks/results/tradeoff_<ndim>d.png`` (error against wall time: colour the kernel,
marker the resolution, filled float64 and open float32; the Pareto front, the runs no
faster run matches within 1 % in error, drawn and labelled: the best buys).
``--replot benchmarks/results/tradeoff_2d.json`` redraws the plot from a results file.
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


TITLES = {"brio-wu": "Brio-Wu shock tube vs reference (t = 0.1)", "alfven": "Alfvén wave vs exact (t = 1)"}
MARKERS = ("o", "s", "^", "D", "v", "P")


def pareto_front(rows, tolerance: float = 0.01) -> list:
    """The rows no other row beats: none both faster (``wall_s``) and within
    ``tolerance`` (relative) of its ``error`` or better; sorted by wall time."""
    front = [r for r in rows if not any(q["wall_s"] < r["wall_s"] and q["error"] <= (1 + tolerance) * r["error"]
                                       for q in rows)]
    return sorted(front, key=lambda r: r["wall_s"])


def pareto_plot(rows, path):
    """Error against wall time, log–log, one panel per problem: colour the kernel, marker
    the resolution (nx), filled float64 and open float32, the Pareto front (``pareto_front``)
    a grey band through its points, each labelled with its kernel, nx and precision."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    problems = [p for p in ("alfven", "brio-wu") if any(r["problem"] == p for r in rows)]
    fig, axes = plt.subplots(1, len(problems), figsize=(6.6 * len(problems), 5.4), squeeze=False)
    colours = dict(zip(KERNELS, ("C0", "C1", "C2")))
    short = {"m4": "M4", "m6": "M6", "wendland_c4": "WC4"}
    for ax, problem in zip(axes[0], problems):
        mine = [r for r in rows if r["problem"] == problem]
        levels = sorted({r["nx"] for r in mine})
        marker = dict(zip(levels, MARKERS))
        front = pareto_front(mine)
        ax.plot([r["wall_s"] for r in front], [r["error"] for r in front], "-", color="0.8", lw=9,
                solid_capstyle="round", zorder=0)
        for kernel in KERNELS:
            for dtype, style in (("float64", "-"), ("float32", "--")):
                sel = sorted((r for r in mine if r["kernel"] == kernel and r["dtype"] == dtype), key=lambda r: r["nx"])
                if not sel:
                    continue
                ax.plot([r["wall_s"] for r in sel], [r["error"] for r in sel], style, color=colours[kernel], lw=1)
                for r in sel:
                    ax.plot(r["wall_s"], r["error"], marker[r["nx"]], ms=7, color=colours[kernel],
                            mfc=colours[kernel] if dtype == "float64" else "white", mew=1.2)
        for i, r in enumerate(front):
            ax.annotate(f"{short[r['kernel']]} {r['nx']}{'' if r['dtype'] == 'float64' else ' f32'}",
                        (r["wall_s"], r["error"]), textcoords="offset points",
                        xytext=(-8, -13) if i % 2 else (7, 5), ha="right" if i % 2 else "left", fontsize=7,
                        color="0.25")
        ax.set_xscale("log")
        ax.set_yscale("log")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("wall time of the compiled run [s]")
        ax.set_ylabel("L1 error")
        ax.set_title(TITLES[problem], fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        handles = [Line2D([], [], color=colours[k], lw=1.5, label=short[k] + (" (Wendland C4)" if k == "wendland_c4"
                                                                               else "")) for k in KERNELS]
        handles += [Line2D([], [], color="k", ls="-", marker="o", label="float64 (filled)"),
                    Line2D([], [], color="k", ls="--", marker="o", mfc="white", label="float32 (open)"),
                    Line2D([], [], color="0.8", lw=9, label="Pareto front")]
        handles += [Line2D([], [], ls="none", marker=marker[n], color="0.3", label=f"nx = {n}") for n in levels]
        ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=2, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", nargs="+", choices=("brio-wu", "alfven"), default=["brio-wu", "alfven"])
    ap.add_argument("--kernels", nargs="+", choices=KERNELS, default=list(KERNELS))
    ap.add_argument("--dtypes", nargs="+", choices=("float64", "float32"), default=["float64", "float32"])
    ap.add_argument("--ndim", type=int, choices=(1, 2), default=2)
    ap.add_argument("--replot", default=None, metavar="JSON",
                    help="redraw the plot from the rows of a results file (no runs); the PNG is written beside it")
    args = ap.parse_args(argv)
    if args.replot is not None:
        source = Path(args.replot)
        try:
            rows = json.loads(source.read_text())["rows"]
        except (OSError, ValueError, KeyError) as err:
            ap.error(f"--replot {source}: not a results file with rows ({err})")
        pareto_plot(rows, source.with_suffix(".png"))
        print(f"written {source.with_suffix('.png')}")
        return 0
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
