"""An ensemble as one vmapped or mapped program versus sequential runs, and over host devices.

    python -m benchmarks.ensemble [--nx 16] [--members 8] [--steps 50] [--devices 2]

The 2D Orszag-Tang vortex (nx² particles, MHD with cleaning and resistivity), members
with seeded 1 % velocity perturbations (``ensemble.make_ensemble``), ``--steps`` steps.
Cases, each timed (wall and process CPU) on its second call, after compilation:

- ``sequential``: the members one after another (one jitted ``integrate.run_steps``),
- ``vmap_shared``: ``ensemble.run`` (one program, shared rebuild schedule),
- ``vmap_select``: ``ensemble.run(shared_rebuild=False)`` (per-member decisions: the
  cond becomes a select and every member rebuilds every step),
- ``map``: ``ensemble.run(batching='map')`` (the CPU default: one program that runs
  the members one after another),
- ``vmap_shared_<K>dev``, ``map_<K>dev``: the same over K forced host devices, in
  a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=K``.

Prints the table with the ratios to ``sequential`` and writes
``benchmarks/results/ensemble.json``.  On a loaded machine the CPU ratio is the
steadier figure.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from . import write_results


def _timed(fn):
    import jax

    jax.block_until_ready(fn())
    w, c = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - w, time.process_time() - c


def _cases(nx, members, steps, devices) -> list[dict]:
    import jax
    import numpy as np

    from spmhd_jax import ensemble, integrate, setups

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    ens = ensemble.make_ensemble(scene, seeds=list(range(members)), v_noise=0.01)
    rows = []

    def row(name, out, wall, cpu):
        rows.append(dict(case=name, nx=nx, particles=nx * nx, members=members, steps=steps, wall_s=wall, cpu_s=cpu,
                         builds=np.asarray(out.n_builds).ravel().tolist(),
                         ok=bool(np.all(np.asarray(out.status.code) == 0))))
        print(json.dumps(rows[-1]), flush=True)

    if devices == 1:
        seq = jax.jit(integrate.run_steps, static_argnames=("config", "n_steps"))
        parts = [ensemble.member(ens, i) for i in range(members)]

        def sequential():
            return ensemble.stack([seq(s, p, ens.config, nl, steps) for s, p, nl in parts])
        row("sequential", *_timed(sequential))
        row("vmap_shared", *_timed(lambda: ensemble.run(ens, steps, batching="vmap")))
        row("vmap_select", *_timed(lambda: ensemble.run(ens, steps, batching="vmap", shared_rebuild=False)))
        row("map", *_timed(lambda: ensemble.run(ens, steps, batching="map")))
    else:
        devs = jax.devices()[:devices]
        row(f"vmap_shared_{devices}dev", *_timed(lambda: ensemble.run(ens, steps, devices=devs, batching="vmap")))
        row(f"map_{devices}dev", *_timed(lambda: ensemble.run(ens, steps, devices=devs, batching="map")))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=16)
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--inner", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.inner:
        print("RESULT " + json.dumps(_cases(args.nx, args.members, args.steps, args.inner)))
        return
    rows = []
    for k in (1, args.devices):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={k}")
        proc = subprocess.run([sys.executable, "-m", "benchmarks.ensemble", "--nx", str(args.nx), "--members",
                               str(args.members), "--steps", str(args.steps), "--inner", str(k)],
                              env=env, capture_output=True, text=True)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode != 0 or not lines:
            print(f"devices={k} failed:\n{proc.stderr[-2000:]}")
            continue
        rows += json.loads(lines[-1][len("RESULT "):])
    base = next((r for r in rows if r["case"] == "sequential"), None)
    print(f"\n{'case':>18} {'wall s':>8} {'CPU s':>8} {'wall/seq':>8} {'CPU/seq':>8} {'rebuilds/member':>15}")
    for r in rows:
        rw = r["wall_s"] / base["wall_s"] if base else float("nan")
        rc = r["cpu_s"] / base["cpu_s"] if base else float("nan")
        r.update(wall_ratio=rw, cpu_ratio=rc)
        print(f"{r['case']:>18} {r['wall_s']:>8.2f} {r['cpu_s']:>8.2f} {rw:>8.2f} {rc:>8.2f} "
              f"{sum(r['builds']) / len(r['builds']):>15.1f}")
    write_results("ensemble", dict(rows=rows), argv)


if __name__ == "__main__":
    main()
