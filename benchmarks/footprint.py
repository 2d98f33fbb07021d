"""Peak memory and time per particle-step of a run as the command line makes it, for
1D, 2D and 3D hydrodynamics and MHD: the constants of ``spmhd_jax.sizing``.

    python -m benchmarks.footprint [--cases 1h 1m 2h 2m 3h 3m] [--small] [--steps 3] [--chunks 4]

Cases (the project defaults: M4, h_fact 1.2, the viscosity switch, conductivity, the
native search; MHD adds B/ρ induction, the Børve correction, Price et al. 2018
resistivity and cleaning): ``1h`` the Sod tube and ``1m`` the Brio-Wu tube (periodic
double tubes, N ≈ 2.25 nx), ``2h``/``2m`` the 2D Orszag-Tang vortex without and with
its field (nx² particles), ``3h``/``3m`` the 3D slab on its cubic lattice with 12 layers
(12 nx²).  Each case runs at two sizes, each in a fresh process that exposes one CPU
device per core (as ``spmhd run`` does) and lets ``driver.run`` choose the devices:
``--chunks`` chunks of ``--steps`` steps, the first of which compiles, and the restart
snapshot written at the end.  The peak resident set (``getrusage``) of the two
processes gives the memory per particle (the slope) and the start-up footprint (the
intercept: JAX, the compiled programs); the chunks after the first give the wall and
process CPU (all threads) time per particle-step at the larger size (their medians: a
chunk that reallocated an overflowing neighbour list compiled a new program too).  On a
machine shared with other work the wall time grows and the CPU time much less.

Prints one table and writes ``benchmarks/results/footprint.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from . import run_child, write_results

# case -> (setup, keys, resolution key, (small, large) resolutions, field on)
CASES = {
    "1h": ("shocktube", dict(preset="sod", ndim=1), "nx", (20_000, 80_000), False),
    "1m": ("shocktube", dict(preset="brio-wu", ndim=1), "nx", (20_000, 80_000), True),
    "2h": ("orszag-tang", dict(ndim=2), "nx", (150, 400), False),
    "2m": ("orszag-tang", dict(ndim=2), "nx", (150, 400), True),
    "3h": ("orszag-tang", dict(ndim=3, nz=12), "nx", (48, 112), False),
    "3m": ("orszag-tang", dict(ndim=3, nz=12), "nx", (48, 112), True),
}
# --small: the smoke test's sizes
SMALL = {"1h": (200, 400), "1m": (200, 400), "2h": (16, 24), "2m": (16, 24), "3h": (16, 20), "3m": (16, 20)}


def measure(case: str, resolution: int, steps: int, chunks: int) -> dict:
    """One process: the case at ``resolution``, run as ``spmhd run`` runs it."""
    import resource
    import time

    from spmhd_jax.devices import cores, use_cpu_devices

    use_cpu_devices(cores())
    import jax

    from spmhd_jax import driver, io, setups
    from spmhd_jax.devices import choose
    from spmhd_jax.scene import Scene
    from spmhd_jax.state import restricted_to

    name, keys, key, _, field = CASES[case]
    scene = setups.make_scene(name, check_memory=False, **keys, **{key: resolution})
    if scene.config.mhd and not field:
        hydro = scene.config.replace(mhd=False)
        scene = Scene(restricted_to(scene.state, hydro), hydro, scene.params, scene.meta)

    class Stop(Exception):
        pass

    class Chunks(driver.Hook):
        keeps_carry = False

        def init(self, carry, scene):
            self.times, self.cpu, self.steps = [time.perf_counter()], [time.process_time()], [int(carry.n_steps)]

        def after_chunk(self, carry, scene):
            self.times.append(time.perf_counter())
            self.cpu.append(time.process_time())
            self.steps.append(int(carry.n_steps))
            if len(self.times) > chunks:
                self.carry = carry
                raise Stop
            return carry

    hook = Chunks()
    try:
        driver.run(scene, 1e9, chunk_steps=steps, hooks=[hook])
    except Stop:
        pass
    with tempfile.TemporaryDirectory() as out:
        io.write_snapshot(Path(out) / "snap_final.npz", hook.carry, scene)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    n = scene.state.n
    # the chunks after the first, each as ns per particle-step; a chunk that reallocated
    # an overflowing list also compiled a program, so the median is reported
    def median(times):
        per_chunk = sorted(1e9 * (t1 - t0) / max((s1 - s0) * n, 1) for t0, t1, s0, s1 in
                           zip(times[1:], times[2:], hook.steps[1:], hook.steps[2:]))
        return per_chunk[len(per_chunk) // 2]
    return dict(case=case, setup=name, resolution=resolution, particles=n, ndim=scene.config.ndim,
                mhd=scene.config.mhd, devices=choose(n),
                peak_rss_bytes=peak, steps=hook.steps[-1] - hook.steps[0],
                chunk_seconds=[b - a for a, b in zip(hook.times, hook.times[1:])],
                wall_ns_per_particle_step=median(hook.times), cpu_ns_per_particle_step=median(hook.cpu),
                cores=cores())


def _one(case, resolution, steps, chunks):
    cmd = [sys.executable, "-m", "benchmarks.footprint", "--one", case, str(resolution), "--steps", str(steps),
           "--chunks", str(chunks)]
    return run_child(cmd, f"footprint: case {case} at {resolution}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(CASES))
    ap.add_argument("--small", action="store_true", help="the smallest sizes (a smoke run)")
    ap.add_argument("--steps", type=int, default=3, help="steps per chunk")
    ap.add_argument("--chunks", type=int, default=4, help="chunks per run (the first compiles)")
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)   # internal: one case in-process
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(measure(args.one[0], int(args.one[1]), args.steps, args.chunks)))
        return 0
    rows, fits = [], {}
    print(f"{'case':>4} {'N small':>8} {'N large':>8} {'peak small GB':>13} {'peak large GB':>13} "
          f"{'bytes/particle':>14} {'start-up GB':>11} {'wall ns/p-step':>14} {'CPU ns/p-step':>13}", flush=True)
    for case in args.cases:
        sizes = SMALL[case] if args.small else CASES[case][3]
        a, b = (_one(case, r, args.steps, args.chunks) for r in sizes)
        rows += [a, b]
        slope = (b["peak_rss_bytes"] - a["peak_rss_bytes"]) / (b["particles"] - a["particles"])
        start = a["peak_rss_bytes"] - slope * a["particles"]
        fits[case] = dict(ndim=a["ndim"], mhd=a["mhd"], bytes_per_particle=slope, startup_bytes=start,
                          wall_ns_per_particle_step=b["wall_ns_per_particle_step"],
                          cpu_ns_per_particle_step=b["cpu_ns_per_particle_step"], devices=b["devices"])
        print(f"{case:>4} {a['particles']:>8} {b['particles']:>8} {a['peak_rss_bytes'] / 1e9:>13.3f} "
              f"{b['peak_rss_bytes'] / 1e9:>13.3f} {slope:>14.0f} {start / 1e9:>11.3f} "
              f"{b['wall_ns_per_particle_step']:>14.0f} {b['cpu_ns_per_particle_step']:>13.0f}", flush=True)
    write_results("footprint", dict(rows=rows, fits=fits), argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
