"""The step on 1 and on D devices of one machine, alternated round by round.

    python -m benchmarks.devices [--nx 64] [--nz 24] [--devices 2] [--steps 3] [--rounds 8]

Starts one worker process per device count, each exposing ``--devices`` CPU devices
(``devices.use_cpu_devices``) and building the 3D Orszag-Tang slab (close-packed, ``nz``
layers); each compiles a chunk of ``--steps`` steps on its particle mesh (1 or D devices)
and runs it once; then the rounds alternate between the workers, each timing the same
chunk from the same carry, so both see the machine in the same minutes.  Prints ns per
particle-step per round, the fastest and median of each and their ratio, the compile
times, the wall/CPU ratio of the timed chunks, and writes them as JSON
(``benchmarks.write_results``).  The two runs give the same bits (checked).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

from benchmarks import read_reply, write_results

WORKER = r"""
import json, sys, time
from spmhd_jax import devices
nx, nz, steps, n_dev, exposed = (int(a) for a in sys.argv[1:6])
devices.use_cpu_devices(exposed)
import jax, jax.numpy as jnp, numpy as np
from spmhd_jax import integrate, setups
scene = setups.make_scene("orszag-tang", nx=nx, nz=nz, lattice="close_packed")
with devices.on(n_dev) as mesh:
    carry = devices.place(integrate.prepare(scene), scene.state.n, mesh)
    t0 = time.perf_counter()
    program = integrate.advance.lower(carry, scene.params, jnp.inf, 0.0, scene.config, steps).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(program(carry, scene.params, jnp.inf, 0.0))
    check = float(np.asarray(out.state.v).sum() + np.asarray(out.state.x).sum())
    print(json.dumps(dict(ready=True, n=scene.state.n, compile_s=compile_s, check=check)), flush=True)
    for line in sys.stdin:
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(program(carry, scene.params, jnp.inf, 0.0))
        wall = time.perf_counter() - t0
        taken = int(out.n_steps) - int(carry.n_steps)
        assert int(out.status.code) == 0 and taken == steps
        print(json.dumps(dict(ns=1e9 * wall / (taken * scene.state.n), cpu=(time.process_time() - c0) / wall)),
              flush=True)
"""


def _start(n_dev, args):
    env = dict(os.environ, SPMHD_JAX_CACHE="off")
    return subprocess.Popen([sys.executable, "-c", WORKER, str(args.nx), str(args.nz), str(args.steps), str(n_dev),
                             str(args.devices)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=64)
    ap.add_argument("--nz", type=int, default=24)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=8)
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.steps < 1 or args.devices < 2:
        ap.error("--rounds and --steps must be >= 1, --devices >= 2")
    counts = (1, args.devices)
    procs, info = {}, {}
    for k in counts:   # one at a time: the compiles do not overlap
        procs[k] = _start(k, args)
        info[k] = read_reply(procs[k])
    if info[1]["check"] != info[args.devices]["check"]:
        raise RuntimeError(f"the runs differ: {info[1]['check']!r} against {info[args.devices]['check']!r}")
    times = {k: [] for k in counts}
    cpu = {k: [] for k in counts}
    for r in range(args.rounds):
        for k in (counts if r % 2 == 0 else counts[::-1]):
            procs[k].stdin.write("go\n")
            procs[k].stdin.flush()
            row = read_reply(procs[k])
            times[k].append(row["ns"])
            cpu[k].append(row["cpu"])
        print(f"round {r + 1}: " + "  ".join(f"{k} device(s) {times[k][-1]:.0f}" for k in counts)
              + " ns/particle-step", flush=True)
    for p in procs.values():
        p.stdin.close()
        p.wait()
    summary = {str(k): dict(fastest=min(times[k]), median=statistics.median(times[k]), rounds=times[k],
                            cpu_per_wall=statistics.median(cpu[k]), compile_s=info[k]["compile_s"]) for k in counts}
    one, many = summary["1"], summary[str(args.devices)]
    print(f"N = {info[1]['n']}: fastest 1 device {one['fastest']:.0f}, {args.devices} devices {many['fastest']:.0f} "
          f"ns/particle-step: speed-up {one['fastest'] / many['fastest']:.2f} (medians "
          f"{one['median'] / many['median']:.2f}); CPU/wall {one['cpu_per_wall']:.2f} and {many['cpu_per_wall']:.2f}; "
          f"compile {one['compile_s']:.1f} s and {many['compile_s']:.1f} s")
    write_results("devices", dict(args=vars(args), n=info[1]["n"], speedup_fastest=one["fastest"] / many["fastest"],
                                  **summary))


if __name__ == "__main__":
    main()
