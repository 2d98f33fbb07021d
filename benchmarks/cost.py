"""Cost of 3D SPH hydrodynamics and ideal SPMHD per particle per step.

    python -m benchmarks.cost [--scene ot|box] [--sizes 32 64 128] [--layers 24]
                              [--lattice close_packed|cubic] [--physics mhd hydro]
                              [--dtype float64 float32] [--steps 20] [--repeats 3] [--cache]

Scenes.  ``ot`` (default): the 3D Orszag-Tang slab of review §5.1.1 at t = 0, nx
particles along x, ``--layers`` layers in z, on a close-packed lattice (24 layers:
Phantom's ``orstang`` setup, 27,648 / 113,664 / 454,656 particles at nx = 32, 64, 128)
or the review's cubic one (12 layers); ``hydro`` is the same flow without the field.
``box``: a periodic unit box with an n³ cubic lattice perturbed by 5 % of the spacing,
random velocities (rms 0.1 c_s) and, for ``mhd``, a uniform field (β ≈ 1.7).
Physics: the project defaults (M4, h_fact 1.2, Morris & Monaghan switch, conductivity,
native neighbour search); ``mhd`` adds B/ρ induction, the Børve correction, Price et
al. (2018) resistivity and hyperbolic/parabolic cleaning.

Each case runs in a fresh subprocess (so its peak memory is its own) and reports:

- compile time of the chunked step, cold; with ``--cache`` the case is run twice with
  one fresh JAX persistent compilation cache directory and the second compile time is
  the cached one, if the first run wrote the step to the cache (JAX persists no program
  that holds a Python callback: the native search is an FFI call for that reason,
  ``spmhd_jax.host_ffi``),
- wall and process-CPU ns per particle per step over ``--steps`` steps (the chunk compiled
  as ``driver.run`` runs it, ``advance_in_place``): the fastest of ``--repeats``
  consecutive chunks, and the median wall time (a shared machine's speed can vary by 2×
  between minutes; the minimum is the machine's cost of the step),
- neighbour-list rebuilds per step and the share of one step that one rebuild, the
  density/h solve and the rates take (each jitted alone, so the shares add up to about,
  not exactly, 1 with rebuilds amortised); the solve and the rates on the row prefixes
  of the last state (``NeighbourSearch.support_prefix``, whose mean length is reported),
- peak resident memory per particle (kB), total and above the footprint after import
  and set-up.

Prints one table and writes ``benchmarks/results/cost.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

from . import run_child, write_results


def _timed(fn, *args, repeats=3):
    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def _scene(kind: str, n: int, layers: int, lattice: str, with_mhd: bool, dtype: str, skin: float | None = None):
    import jax.numpy as jnp
    import numpy as np

    from spmhd_jax import setups
    from spmhd_jax.config import Config, default_params
    from spmhd_jax.scene import Scene
    from spmhd_jax.setups.lattice import make_lattice
    from spmhd_jax.state import make_state, restricted_to

    dt_ = jnp.float32 if dtype == "float32" else jnp.float64
    if kind == "ot":
        scene = setups.make_scene("orszag-tang", ndim=3, nx=n, nz=layers, lattice=lattice)
        if not with_mhd:
            hydro = scene.config.replace(mhd=False)
            scene = Scene(restricted_to(scene.state, hydro), hydro, scene.params, scene.meta)
    else:
        lat = make_lattice("cubic", (0.0,) * 3, (1.0,) * 3, 1.0 / n, perturbation=0.05 / n, seed=1)
        v = 0.1 * np.random.default_rng(2).standard_normal((lat.n, 3))
        config = Config(box=lat.box, mhd=with_mhd)
        B = np.tile([0.5, 0.3, 0.2], (lat.n, 1)) if with_mhd else None
        state = make_state(lat.x, v, np.full(lat.n, 1.0 / lat.n), 1.0, 1.2 / n, alpha=1.0, B=B)
        scene = Scene(state, config, default_params(config, gamma=5.0 / 3.0))
    if skin is not None:
        scene = Scene(scene.state, scene.config.replace(neighbour_skin=skin), scene.params, scene.meta)
    return scene.astype(dt_)


def step_parts(carry, config, params):
    """The three parts of a step, each jitted alone, at ``carry``'s state and list:
    ({'build': (fn, args), 'density': ..., 'rates': ...}, the rows' support prefixes at
    the solved h, the solved density).  The density/h solve starts from the state's h
    on the prefixes at it, the rates run on the prefixes at the solved h
    (``NeighbourSearch.support_prefix``), as ``integrate.locate`` runs them."""
    import jax

    from spmhd_jax import density, integrate
    from spmhd_jax.rates import compute_rates, fluid_state

    s, nl = carry.state, carry.nl
    search = integrate.neighbour_search(config)
    build = jax.jit(lambda x, h, nl: search.build(x, h, nl))
    solve = jax.jit(lambda h, m, hf, x, idx, length: density.solve_density(
        h, m, hf, x, idx, config.box, config.kernel_fn, config.ndim, config.h_tol, config.h_max_iter, length=length))
    prefix = jax.jit(search.support_prefix)
    guess = prefix(s.x, s.h, nl)
    dens = solve(s.h, s.m, params.hfact, s.x, nl.idx, guess)
    rates = jax.jit(lambda v, u, a, aB, psi, m, x, idx, w, d, length: compute_rates(
        v, u, a, aB, psi, m, x, idx, fluid_state(u, w, d, config, params), config, params, length=length))
    length = prefix(s.x, dens.h, nl)
    w = s.B / dens.rho[:, None] if config.mhd else s.B
    jobs = {"build": (build, (s.x, s.h, nl)),
            "density": (solve, (s.h, s.m, params.hfact, s.x, nl.idx, guess)),
            "rates": (rates, (s.v, s.u, s.alpha, s.alpha_B, s.psi, s.m, s.x, nl.idx, w, dens, length))}
    return jobs, length, dens


def measure(kind: str, n: int, layers: int, lattice: str, steps: int, dtype: str, with_mhd: bool,
            skin: float | None = None, repeats: int = 1) -> dict:
    import jax
    import jax.numpy as jnp

    from spmhd_jax import integrate
    from spmhd_jax.carry import NEIGHBOUR_OVERFLOW

    scene = _scene(kind, n, layers, lattice, with_mhd, dtype, skin)
    config, params = scene.config, scene.params
    t0 = time.perf_counter()
    carry = integrate.prepare(scene)
    prepare_s = time.perf_counter() - t0
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t_end = jnp.asarray(1e9, carry.state.x.dtype)
    t0 = time.perf_counter()
    compiled = integrate.compiled_chunk(integrate.advance_in_place, carry, params, t_end, 0.0, config, steps)
    compile_s = time.perf_counter() - t0
    # the lattice's neighbour counts grow once it moves: an overflowing list is reallocated
    # at the last good state (integrate.reallocated, as driver.run does between chunks)
    # and the step recompiled; the warm-up and the timed chunk are repeated until a whole
    # chunk runs through
    def reallocated(c):
        c = integrate.reallocated(c, config)
        return c, integrate.compiled_chunk(integrate.advance_in_place, c, params, t_end, 0.0, config, steps)

    out = None
    for _ in range(6):
        # a donated carry may not hold one buffer twice (a list rebuilt or reallocated at
        # state.x can share its buffer): copied as driver.run does before each chunk
        carry = jax.block_until_ready(compiled(integrate.distinct_buffers(carry), params, t_end, 0.0, jnp.inf))   # warm-up chunk
        if int(carry.status.code) == NEIGHBOUR_OVERFLOW:
            carry, compiled = reallocated(carry)
            continue
        steps0, builds0 = int(carry.n_steps), int(carry.n_builds)   # carry is donated below
        carry = integrate.distinct_buffers(carry)
        c0, w0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(compiled(carry, params, t_end, 0.0, jnp.inf))
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if int(out.status.code) != NEIGHBOUR_OVERFLOW:
            break
        carry, compiled = reallocated(out)
    if out is None:
        raise RuntimeError("benchmark run failed: the warm-up overflowed its neighbour list 6 times")
    done = int(out.n_steps) - steps0
    if int(out.status.code) != 0 or done != steps:
        raise RuntimeError(f"benchmark run failed: {out.status.message} after {done} steps")
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss   # the run's, before the shares' programs
    chunks = [(wall, cpu, int(out.n_builds) - builds0)]
    for _ in range(repeats - 1):
        # further chunks, each from a copy of the last good one's end (a chunk that cannot
        # run through, e.g. one whose rows overflow, ends the repeats)
        steps1, builds1 = int(out.n_steps), int(out.n_builds)
        start = jax.block_until_ready(jax.tree.map(jnp.copy, out))
        c0, w0 = time.process_time(), time.perf_counter()
        nxt = jax.block_until_ready(compiled(start, params, t_end, 0.0, jnp.inf))
        wall1, cpu1 = time.perf_counter() - w0, time.process_time() - c0
        if int(nxt.status.code) != 0 or int(nxt.n_steps) - steps1 != steps:
            break
        out = nxt
        chunks.append((wall1, cpu1, int(nxt.n_builds) - builds1))
    walls = sorted(c[0] for c in chunks)
    wall, cpu, _ = min(chunks)

    jobs, length, dens = step_parts(out, config, params)
    t_build, t_solve, t_rates = (_timed(fn, *a) for fn, a in jobs.values())
    s, nl = out.state, out.nl
    per_step = wall / steps
    npart = s.n
    return dict(
        scene=kind, lattice=lattice if kind == "ot" else "cubic", layers=layers if kind == "ot" else n,
        skin=config.neighbour_skin, n=n, particles=npart, dtype=dtype, physics="mhd" if with_mhd else "hydro", steps=steps,
        capacity=nl.capacity, mean_prefix=float(jnp.mean(length)), mean_neighbours=float(jnp.mean(nl.count)), h_iterations_last=int(dens.n_iter),
        rebuilds_per_step=sum(c[2] for c in chunks) / (steps * len(chunks)), chunks_timed=len(chunks),
        wall_ns_per_particle_step_median=1e9 * walls[len(walls) // 2] / steps / npart,
        prepare_s=prepare_s, compile_s=compile_s,
        wall_ns_per_particle_step=1e9 * per_step / npart,
        cpu_ns_per_particle_step=1e9 * cpu / steps / npart,
        share_neighbour_build=t_build / per_step, share_density=t_solve / per_step,
        share_rates=t_rates / per_step,
        peak_rss_kb_per_particle=peak_kb / npart,
        run_rss_kb_per_particle=max(peak_kb - base_kb, 0) / npart,
    )


def _run_case(args, n, physics, dtype, cache_dir=None):
    cmd = [sys.executable, "-m", "benchmarks.cost", "--one", str(n), "--scene", args.scene,
           "--layers", str(args.layers), "--lattice", args.lattice, "--steps", str(args.steps),
           "--dtype", dtype, "--physics", physics, "--repeats", str(args.repeats)] + ([] if args.skin is None else ["--skin", str(args.skin)])
    env = dict(os.environ)
    if cache_dir is not None:
        env.update(JAX_COMPILATION_CACHE_DIR=str(cache_dir), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return run_child(cmd, f"cost: {physics} {dtype} n={n}", env)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", choices=("ot", "box"), default="ot")
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--layers", type=int, default=24, help="z layers of the Orszag-Tang slab")
    ap.add_argument("--lattice", choices=("close_packed", "cubic"), default="close_packed")
    ap.add_argument("--physics", nargs="+", choices=("mhd", "hydro"), default=["mhd", "hydro"])
    ap.add_argument("--dtype", nargs="+", choices=("float64", "float32"), default=["float64"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="timed chunks of --steps steps (the fastest is reported)")
    ap.add_argument("--skin", type=float, help="neighbour-list skin (default: Config's)")
    ap.add_argument("--cache", action="store_true", help="also time the compile from a persistent cache")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # internal: measure one case in-process
    args = ap.parse_args(argv)
    if args.one is not None:
        import jax

        if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
            jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        print(json.dumps(measure(args.scene, args.one, args.layers, args.lattice, args.steps,
                                 args.dtype[0], args.physics[0] == "mhd", args.skin, args.repeats)))
        return 0
    rows = []
    for physics in args.physics:
        for dtype in args.dtype:
            for n in args.sizes:
                if args.cache:
                    with tempfile.TemporaryDirectory() as cache:
                        first = _run_case(args, n, physics, dtype, cache)
                        # JAX persists no program that holds a Python callback (as the native
                        # search was before it became an FFI call): then the second compile
                        # is cold too, and no cached figure is reported
                        persisted = any(p.name.startswith("jit__advance") for p in Path(cache).iterdir())
                        row = _run_case(args, n, physics, dtype, cache)
                    row["compile_cold_s"] = first["compile_s"]
                    row["compile_cached_s"] = row["compile_s"] if persisted else None
                    row["step_persisted"] = persisted
                    if not persisted:
                        print("the step was not written to the persistent cache (JAX keeps no program that "
                              "holds a Python callback); every compile is cold", flush=True)
                else:
                    row = _run_case(args, n, physics, dtype)
                    row["compile_cold_s"], row["compile_cached_s"] = row["compile_s"], None
                rows.append(row)
                _print_row(row, header=len(rows) == 1)
    write_results("cost", dict(rows=rows), argv)
    return 0


def _print_row(r, header):
    if header:
        print(f"{'scene':>5} {'lattice':>12} {'physics':>7} {'n':>4} {'N':>7} {'dtype':>7} {'K':>4} {'nbrs':>5} {'pref':>5} "
              f"{'compile s':>9} {'cached s':>8} {'wall ns/p/st':>12} {'median':>6} {'cpu ns/p/st':>11} {'reb/st':>6} "
              f"{'nbr':>5} {'dens':>5} {'rates':>5} {'kB/p':>6} {'run kB/p':>8}")
    cached = "-" if r["compile_cached_s"] is None else f"{r['compile_cached_s']:.1f}"
    print(f"{r['scene']:>5} {r['lattice']:>12} {r['physics']:>7} {r['n']:>4} {r['particles']:>7} {r['dtype']:>7} "
          f"{r['capacity']:>4} {r['mean_neighbours']:>5.1f} {r['mean_prefix']:>5.1f} {r['compile_cold_s']:>9.1f} {cached:>8} "
          f"{r['wall_ns_per_particle_step']:>12.0f} {r['wall_ns_per_particle_step_median']:>6.0f} "
          f"{r['cpu_ns_per_particle_step']:>11.0f} "
          f"{r['rebuilds_per_step']:>6.2f} {r['share_neighbour_build']:>5.2f} {r['share_density']:>5.2f} "
          f"{r['share_rates']:>5.2f} {r['peak_rss_kb_per_particle']:>6.1f} {r['run_rss_kb_per_particle']:>8.1f}",
          flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
