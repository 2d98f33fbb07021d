"""The step with the particles in three orders and with Morton reordering, alternated round by round.

    python -m benchmarks.ordering [--nx 64] [--nz 24] [--t-mix 0.3] [--snapshot PATH]
                                  [--steps 3] [--rounds 8]

The 3D Orszag-Tang slab (close-packed, ``nz`` layers) is run to ``--t-mix`` once (its
final snapshot is kept at ``--snapshot``, default ``/tmp/spmhd_ordering/ot<nx>_nz<nz>_t<t>.npz``,
and reused when it exists; the run takes minutes).  From that mixed state the same chunk
of ``--steps`` steps is timed, in one process, with the particles (each order with its
list built afresh in that order):

- ``lattice``: in the order of their ids, the setup's lattice order, now mixed by the
  flow (the realistic unsorted case), ``Config.particle_order='none'``;
- ``shuffled``: in a random order (the worst case), ``'none'``;
- ``curve``: in Morton order, sorted once before the chunk, ``'none'`` (the locality
  of the curve without the cost of keeping it);
- ``morton``: from the lattice order with ``particle_order='morton'``, the option as a
  run uses it: the particles are put in Morton order at each rebuild of the chunk.

Each round times every case once, in an order that rotates from round to round, so all
cases see the machine at the same minutes; the neighbour build (``NeighbourSearch.build``)
and the rates pass (``integrate.rates_at``) are timed alone in each order too, and the
reordering itself (``integrate.reorder`` of the arrays a step relabels; the keys and
their sort alone).  Prints and writes (``benchmarks.write_results``) ns per
particle-step of wall time and of the process's CPU time (all threads; steadier than
the wall time on a machine shared with other work), the fastest and the median of the
rounds, the median index distance |a − b| of the neighbour pairs in each order, and the
largest difference of the chunk's end states between the orders (in the order of the
ids).
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

from benchmarks import write_results


def _mixed_snapshot(args) -> Path:
    from spmhd_jax import driver, setups

    path = Path(args.snapshot or f"/tmp/spmhd_ordering/ot{args.nx}_nz{args.nz}_t{args.t_mix:g}.npz")
    if path.exists():
        return path
    scene = setups.make_scene("orszag-tang", nx=args.nx, nz=args.nz, lattice="close_packed")
    print(f"running the slab (N = {scene.state.n}) to t = {args.t_mix} for {path} ...", flush=True)
    result = driver.run(scene, args.t_mix, out_dir=path.parent / (path.stem + "_run"))
    src = Path(result.snapshots[-1])
    path.parent.mkdir(parents=True, exist_ok=True)
    src.replace(path)
    print(f"written {path} after {int(result.carry.n_steps)} steps, {result.wall_time:.0f} s", flush=True)
    return path


def _timed(fn, *args):
    """(wall s, process CPU s) of one call."""
    import jax

    t0, c0 = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0, time.process_time() - c0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=64)
    ap.add_argument("--nz", type=int, default=24)
    ap.add_argument("--t-mix", type=float, default=0.3)
    ap.add_argument("--snapshot", default=None, help="the mixed state (made and kept here when missing)")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.steps < 1:
        ap.error("--rounds and --steps must be >= 1")

    import jax
    import jax.numpy as jnp
    import numpy as np

    from spmhd_jax import integrate, io, ordering
    from spmhd_jax.density import Density

    path = _mixed_snapshot(args)
    scene, carry, _ = io.restart(path)
    n = scene.state.n
    plain = scene.config.replace(particle_order="none")
    morton = scene.config.replace(particle_order="morton")
    lattice = carry.in_id_order()
    perm = jnp.asarray(np.random.default_rng(args.seed).permutation(n), jnp.int32)
    search = integrate.neighbour_search(plain)

    def in_order(p):
        """The carry relabelled by ``p``, its list built afresh in that order."""
        c = lattice.permuted(p)
        return dataclasses.replace(c, nl=search.allocate(c.nl.x_build, c.nl.h_build, capacity=c.nl.capacity))

    carries = dict(lattice=in_order(jnp.arange(n, dtype=jnp.int32)), shuffled=in_order(perm),
                   curve=in_order(ordering.curve_order(lattice.state.x, scene.config.box)))
    carries["morton"] = carries["lattice"]

    def spread(nl):
        """Median |a − b| over the neighbour pairs (a, b) of the rows."""
        idx = np.asarray(nl.idx)
        a = np.broadcast_to(np.arange(n)[:, None], idx.shape)
        return float(np.median(np.abs(a - idx)[idx < n]))

    locality = {k: spread(carries[k].nl) for k in ("lattice", "shuffled", "curve")}
    configs = dict(lattice=plain, shuffled=plain, curve=plain, morton=morton)
    compile_s, programs = {}, {}
    for config in (plain, morton):
        t0 = time.perf_counter()
        programs[config] = integrate.advance.lower(lattice, scene.params, jnp.inf, 0.0, config, args.steps).compile()
        compile_s[config.particle_order] = time.perf_counter() - t0

    build = jax.jit(lambda c: search.build(c.state.x, c.state.h * (1.0 + plain.h_margin), c.nl))
    rates = jax.jit(lambda c: integrate.rates_at(
        c.state.x, integrate.evolved_variables(c.state, plain, c.fluid.rho), c.state,
        Density(h=c.fluid.h, rho=c.fluid.rho, omega=c.fluid.omega, n_iter=jnp.int32(0),
                          converged=jnp.bool_(True)),
        c.nl.idx, None, plain, scene.params)[1])

    def step_arrays(c):   # what integrate.step relabels at a rebuild
        return (c.state, c.rates.evolved, integrate.evolved_variables(c.state, morton, c.fluid.rho), c.state.x,
                c.state.h)

    sort = jax.jit(lambda c: integrate.reorder(c.state.x, step_arrays(c), morton))
    keys = jax.jit(lambda c: ordering.curve_order(c.state.x, morton.box))

    # warm-up: every program once, and the end states compared in the order of the ids
    ends = {}
    builds = {}
    for name, c in carries.items():
        out = jax.block_until_ready(programs[configs[name]](c, scene.params, jnp.inf, 0.0))
        assert int(out.status.code) == 0 and int(out.n_steps) - int(c.n_steps) == args.steps, name
        ends[name] = out.in_id_order().state
        builds[name] = (int(out.n_builds) - int(c.n_builds)) / args.steps
    for name in ("lattice", "shuffled", "curve"):
        jax.block_until_ready((build(carries[name]), rates(carries[name])))
    jax.block_until_ready((sort(lattice), keys(lattice)))

    def rel(a, b):
        return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))

    agreement = {name: max(rel(getattr(ends[name], f), getattr(ends["lattice"], f)) for f in ("x", "v", "u", "B"))
                 for name in carries if name != "lattice"}

    names = list(carries)
    alone = ("lattice", "shuffled", "curve")
    times = {(part, k): ([], []) for k in names for part in ("step", "build", "rates")}
    times |= {(part, None): ([], []) for part in ("reorder", "keys")}

    def record(part, name, timing, per):
        for t, seconds in zip(times[(part, name)], timing):
            t.append(1e9 * seconds / per)

    for r in range(args.rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for name in order:
            record("step", name, _timed(programs[configs[name]], carries[name], scene.params, jnp.inf, 0.0),
                   args.steps * n)
            if name in alone:
                record("build", name, _timed(build, carries[name]), n)
                record("rates", name, _timed(rates, carries[name]), n)
        record("reorder", None, _timed(sort, lattice), n)
        record("keys", None, _timed(keys, lattice), n)
        print(f"round {r + 1}: " + "  ".join(f"{k} {times[('step', k)][0][-1]:.0f}" for k in names)
              + f" ns/particle-step (wall); reorder {times[('reorder', None)][0][-1]:.0f} ns/particle", flush=True)

    def summary(part, name=None):
        wall, cpu = times[(part, name)]
        return dict(fastest=min(wall), median=statistics.median(wall), rounds=wall,
                    cpu_fastest=min(cpu), cpu_median=statistics.median(cpu), cpu_rounds=cpu)

    payload = dict(args=vars(args), snapshot=str(path), n=n, time=float(carry.state.time),
                   compile_s=compile_s, rebuilds_per_step=builds, agreement_with_lattice=agreement,
                   median_index_distance_of_neighbours=locality,
                   step={k: summary("step", k) for k in names},
                   neighbour_build={k: summary("build", k) for k in alone},
                   rates_pass={k: summary("rates", k) for k in alone},
                   reorder=summary("reorder"), keys_and_sort=summary("keys"))

    def fmt(v):
        return f"{v['fastest']:.0f} ({v['median']:.0f}), CPU {v['cpu_fastest']:.0f} ({v['cpu_median']:.0f})"

    print(f"N = {n}, t = {float(carry.state.time):.3f}, {args.steps}-step chunks, {args.rounds} rounds "
          "(ns per particle-step, wall fastest (median), CPU fastest (median)):")
    for k in names:
        print(f"  step {k:>9}: {fmt(payload['step'][k])}; rebuilds/step {builds[k]:.2f}"
              + ("" if k == "lattice" else f"; end state vs lattice {agreement[k]:.1e}"))
    print("  median |a - b| over the neighbour pairs: " + ", ".join(f"{k} {v:.0f}" for k, v in locality.items()))
    for part in ("neighbour_build", "rates_pass"):
        for k, v in payload[part].items():
            print(f"  {part} {k:>9}: {fmt(v)}")
    print(f"  reorder per rebuild: {fmt(payload['reorder'])} ns/particle; keys and sort alone "
          f"{fmt(payload['keys_and_sort'])}")
    write_results("ordering", payload)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
