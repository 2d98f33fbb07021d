"""Same-machine A/B timing of the step of two source trees, alternated round by round.

    python -m benchmarks.ab --old PATH_A --new PATH_B [--nx 64] [--nz 24] [--rounds 10]

Starts one worker process per tree (``PYTHONPATH=<tree>``: each imports its own
``spmhd_jax``), each builds the 3D Orszag-Tang slab (close-packed, ``nz`` layers),
compiles a chunk of ``--steps`` steps and runs it once; then the rounds alternate
between the two workers (A, B, A, B, ...), each round timing the same chunk from the
same carry, so both trees see the machine at the same minutes.  Prints ns per
particle-step per round, the fastest and the median of each tree and their ratio, the
carry's leaf count and the compiled chunk's argument, output and temporary sizes, and
writes them as JSON (``benchmarks.write_results``).  ``--physics hydro`` runs the same
slab without the field (Config.mhd off).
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
import jax, jax.numpy as jnp
jax.config.update("jax_compilation_cache_dir", None)
from spmhd_jax import integrate, setups
nx, nz, steps, physics = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
kw = dict(nx=nx, nz=nz, lattice="close_packed")
scene = setups.make_scene("orszag-tang", **kw)
if physics == "hydro":   # the same slab without the field (a tree that drops unused fields drops them)
    import dataclasses
    s = dataclasses.replace(scene.state, B=jnp.zeros_like(scene.state.B), psi=jnp.zeros_like(scene.state.psi))
    scene = type(scene)(s, scene.config.replace(mhd=False, cleaning=False, resistivity="none"),
                        scene.params, scene.meta)
carry = integrate.prepare(scene)
t0 = time.perf_counter()
program = integrate.advance.lower(carry, scene.params, jnp.inf, 0.0, scene.config, steps).compile()
compile_s = time.perf_counter() - t0
jax.block_until_ready(program(carry, scene.params, jnp.inf, 0.0))
ma = program.memory_analysis()
memory = {k: int(getattr(ma, k)) for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")
          if ma is not None and hasattr(ma, k)}
print(json.dumps(dict(ready=True, n=scene.state.n, compile_s=compile_s, carry_leaves=len(jax.tree.leaves(carry)),
                      memory=memory)), flush=True)
for line in sys.stdin:
    t0 = time.perf_counter()
    out = jax.block_until_ready(program(carry, scene.params, jnp.inf, 0.0))
    wall = time.perf_counter() - t0
    taken = int(out.n_steps) - int(carry.n_steps)
    assert int(out.status.code) == 0 and taken == steps
    print(json.dumps(dict(ns=1e9 * wall / (taken * scene.state.n))), flush=True)
"""


def _start(tree, args):
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree), SPMHD_JAX_CACHE="off")
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(args.nx), str(args.nz), str(args.steps), args.physics],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd="/")
    return proc


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="source tree A (a checkout's root)")
    ap.add_argument("--new", required=True, help="source tree B")
    ap.add_argument("--nx", type=int, default=64)
    ap.add_argument("--nz", type=int, default=24)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--physics", choices=("mhd", "hydro"), default="mhd")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.steps < 1:
        ap.error("--rounds and --steps must be >= 1")
    trees = {"old": args.old, "new": args.new}
    procs = {}
    info = {}
    for name, tree in trees.items():   # one at a time: the two compiles do not overlap
        procs[name] = _start(tree, args)
        info[name] = read_reply(procs[name])
    times = {name: [] for name in trees}
    for r in range(args.rounds):
        for name in (("old", "new") if r % 2 == 0 else ("new", "old")):
            procs[name].stdin.write("go\n")
            procs[name].stdin.flush()
            times[name].append(read_reply(procs[name])["ns"])
        print(f"round {r + 1}: old {times['old'][-1]:.0f}  new {times['new'][-1]:.0f} ns/particle-step", flush=True)
    for p in procs.values():
        p.stdin.close()
        p.wait()
    summary = {name: dict(fastest=min(t), median=statistics.median(t), rounds=t, compile_s=info[name]["compile_s"],
                          carry_leaves=info[name]["carry_leaves"], memory=info[name]["memory"])
               for name, t in times.items()}
    ratio = summary["new"]["fastest"] / summary["old"]["fastest"]
    print(f"N = {info['old']['n']}, {args.physics}: fastest old {summary['old']['fastest']:.0f}, "
          f"new {summary['new']['fastest']:.0f} ns/particle-step; new/old = {ratio:.3f} "
          f"(medians {summary['new']['median'] / summary['old']['median']:.3f}); compile old "
          f"{summary['old']['compile_s']:.1f} s, new {summary['new']['compile_s']:.1f} s")
    for name in trees:
        mem = ", ".join(f"{k.split('_size')[0]} {v / 2**20:.1f} MiB" for k, v in summary[name]["memory"].items())
        print(f"{name}: {summary[name]['carry_leaves']} carry leaves; compiled chunk {mem}")
    write_results(f"ab_{args.physics}", dict(args=vars(args), n=info["old"]["n"], ratio_fastest=ratio, **summary))


if __name__ == "__main__":
    main()
