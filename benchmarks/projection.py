"""Cost of projection cleaning (``spmhd_jax.projection``) against time steps with
hyperbolic/parabolic cleaning, 2D Orszag-Tang.

    python -m benchmarks.projection [--sizes 32 64 128] [--time 0.1] [--steps 10] [--tol 1e-3]
                                    [--repeats 5] [--run-sizes 64 128] [--run-time 0.5]
                                    [--every 10] [--run-tol 1e-3] [--run-exact] [--quick]

Scene: the 2D Orszag-Tang vortex, nx² particles, the project defaults (M4, Morris &
Monaghan switch, conductivity, Price et al. 2018 resistivity, B/ρ induction and
hyperbolic/parabolic cleaning with the global c_h).

One projection (``rows``).  The scene is run (``driver.run``) from its lattice to
t = ``--time``, where ∇·B ≠ 0 and the shocks are forming.  At that state, for the
mean-free projection (``exact=False``, the default) and the exact one (``exact=True``,
D(B) = 0), each with CG to ``--tol``, one row:

- ``iterations``: CG iterations (``ProjectionInfo.iterations``),
- ``divb_reduction``: ‖∇·B‖ after / before (the difference estimate, volume-weighted
  rms, its uniform part included; ``residual``: that of its non-uniform part),
- ``emag_ratio``: E_mag after / before,
- ``cost_in_steps``: the wall time of ``project_carry`` (the projection and the carry's
  rebuild, ``integrate.start_compiled``) over the wall time of one step (``advance``
  over ``--steps`` steps), each the best of ``--repeats`` calls made in turn in the same
  process (the machine may be shared: the calls alternate so that a change of load
  reaches both); ``rebuild_in_steps``: the rebuild alone.

Projecting every few steps (``runs``).  For each of ``--run-sizes``, the scene is run
to ``--run-time`` with hyperbolic/parabolic cleaning alone and with a projection after
every ``--every`` steps as well (``driver.Projection``, what ``run(project_every=...)``
calls: CG to ``--run-tol``, mean-free unless ``--run-exact``, from the last φ), both
in one-step chunks so that the history has the mean ε = h|∇·B|/|B| after every step (a
projection step's row is taken before its projection).  Per size: the median ε of either run and their ratio
(``eps_ratio``), the median ε right after a projection, the CG iterations, and the
cost: ``projection_in_steps``, the median wall time of a projection (the first ones,
which compile, are in the warm-up before) over one step's, from a run of ``--every``-step
chunks with hyperbolic cleaning alone (the wall time from the end of its first chunk to
its end over the steps in between), and ``extra_wall`` = that over ``--every``.

``--quick``: 16² to t = 0.01, 2 timed steps, one repeat, and no runs (the smoke test).
Prints the tables and writes ``benchmarks/results/projection.json``.
"""
from __future__ import annotations

import argparse
import time

from . import write_results


def _best_alternating(fns: dict, repeats: int) -> dict:
    """The best wall time of each of ``fns`` (name -> function of no arguments), the
    functions called in turn ``repeats`` times after one call each (compilation)."""
    import jax

    for fn in fns.values():
        jax.block_until_ready(fn())
    best = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def measure(nx: int, t_evolve: float, steps: int, tol: float, repeats: int) -> list[dict]:
    import equinox as eqx
    import jax.numpy as jnp

    from spmhd_jax import driver, integrate, projection, setups

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    config, params = scene.config, scene.params
    carry = driver.run(scene, t_evolve, chunk_steps=steps).carry
    # a fresh list (capacity from the current counts, as ``prepare`` sizes it) for the timed steps
    carry = eqx.tree_at(lambda c: c.nl, carry, integrate.allocate_neighbours(carry.state, config))
    t_end = jnp.asarray(1e9)
    timed = integrate.advance(carry, params, t_end, 0.0, config, steps)
    if int(timed.status.code) != 0:
        raise RuntimeError(f"projection benchmark: the timed steps failed ({timed.status.message}); "
                           "lower --steps")
    n = carry.state.n
    fns = {"steps": lambda: integrate.advance(carry, params, t_end, 0.0, config, steps),
           "rebuild": lambda: integrate.start_compiled(carry.state, params, config, carry.nl)}
    for exact in (False, True):
        fns[exact] = lambda exact=exact: projection.project_carry(carry, params, config, tol=tol, exact=exact)
    t0 = time.perf_counter()
    infos = {exact: fns[exact]()[1] for exact in (False, True)}
    first_s = time.perf_counter() - t0
    best = _best_alternating(fns, repeats)
    step_s = best["steps"] / steps
    rows = []
    for exact in (False, True):
        info, proj_s = infos[exact], best[exact]
        f = lambda a: float(a)
        rows.append(dict(
            n=nx, particles=n, exact=exact, time=float(carry.state.time), tol=tol,
            iterations=int(info.iterations), divb_reduction=f(info.divB_after) / f(info.divB_before),
            residual=f(info.residual), cost_in_steps=proj_s / step_s, rebuild_in_steps=best["rebuild"] / step_s,
            emag_ratio=f(info.E_mag_after) / f(info.E_mag_before),
            eps_mean_before=f(info.eps_mean_before), eps_mean_after=f(info.eps_mean_after),
            step_ns_per_particle=1e9 * step_s / n, projection_ns_per_particle=1e9 * proj_s / n,
            ns_per_particle_per_iteration=1e9 * proj_s / n / max(int(info.iterations), 1),
            projections_first_calls_s=first_s,
        ))
    return rows


def _hooks():
    """(Clock, Every): ``driver.Hook`` classes.  Clock notes the wall time and step count
    after each chunk (``marks``); Every(k, options) projects after every k-th chunk with
    ``driver.Projection`` (what ``run(project_every=...)`` calls), noting each
    projection's wall time (``times``)."""
    import jax

    from spmhd_jax import driver

    class Clock(driver.Hook):
        keeps_carry = False

        def __init__(self):
            self.marks = []

        def after_chunk(self, carry, scene):
            self.marks.append((time.perf_counter(), int(carry.n_steps)))
            return carry

    class Every(driver.Hook):
        keeps_carry = False

        def __init__(self, every, options):
            self.every, self.projection, self.chunks, self.times = every, driver.Projection(options), 0, []

        def after_chunk(self, carry, scene):
            self.chunks += 1
            if self.chunks % self.every:
                return carry
            t = time.perf_counter()
            carry = jax.block_until_ready(self.projection.after_chunk(carry, scene))
            self.times.append(time.perf_counter() - t)
            return carry

    return Clock, Every


def measure_runs(nx: int, t_end: float, every: int, tol: float, exact: bool = False) -> dict:
    import numpy as np

    from spmhd_jax import driver, setups

    Clock, Every = _hooks()
    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    options = dict(tol=tol, exact=exact)
    # the projection's programs compiled (from no guess and from one) before anything is timed
    driver.run(scene, 0.01, chunk_steps=1, hooks=(Every(1, options),))
    clock = Clock()
    driver.run(scene, t_end, chunk_steps=every, hooks=(clock,))
    (t_first, s_first), (t_last, s_last) = clock.marks[0], clock.marks[-1]
    step_s = (t_last - t_first) / (s_last - s_first)
    base = driver.run(scene, t_end, chunk_steps=1)
    projector = Every(every, options)
    projected = driver.run(scene, t_end, chunk_steps=1, hooks=(projector,))
    eps = lambda res: np.array([row["divB_mean"] for row in res.history])
    e0, e1 = eps(base), eps(projected)
    its = [row["iterations"] for row in projector.projection.rows]
    after = [row["eps_mean_after"] for row in projector.projection.rows]
    projection_s = float(np.median(projector.times))
    return dict(n=nx, particles=scene.state.n, t_end=t_end, every=every, tol=tol, exact=exact,
                eps_median_hyperbolic=float(np.median(e0)), eps_median_projected=float(np.median(e1)),
                eps_ratio=float(np.median(e0) / np.median(e1)), eps_after_median=float(np.median(after)),
                steps=len(e1), projections=len(its), iterations_first=its[0],
                iterations_median=float(np.median(its)), iterations_max=int(max(its)),
                step_s=step_s, projection_s=projection_s, projection_in_steps=projection_s / step_s,
                extra_wall=projection_s / (every * step_s))


def _print_row(r, header):
    if header:
        print(f"{'nx':>4} {'N':>6} {'exact':>5} {'CG it':>6} {'divB after/before':>17} {'residual':>8} "
              f"{'E_mag ratio':>14} {'steps':>6} {'rebuild':>7} {'step ns/p':>9} {'ns/p/it':>7}")
    print(f"{r['n']:>4} {r['particles']:>6} {str(r['exact']):>5} {r['iterations']:>6} {r['divb_reduction']:>17.2e} "
          f"{r['residual']:>8.1e} {r['emag_ratio']:>14.8f} {r['cost_in_steps']:>6.2f} {r['rebuild_in_steps']:>7.2f} "
          f"{r['step_ns_per_particle']:>9.0f} {r['ns_per_particle_per_iteration']:>7.0f}", flush=True)


def _print_run(r):
    print(f"{r['n']}², every {r['every']} steps to t = {r['t_end']}{' (exact)' if r['exact'] else ''}: median ε {r['eps_median_hyperbolic']:.2e} "
          f"(hyperbolic alone) / {r['eps_median_projected']:.2e} (projected) = {r['eps_ratio']:.1f} "
          f"(after a projection {r['eps_after_median']:.1e}); a projection {r['projection_in_steps']:.2f} steps, "
          f"+{100 * r['extra_wall']:.0f} % wall time; CG iterations first {r['iterations_first']}, median "
          f"{r['iterations_median']:.0f}, max {r['iterations_max']} over {r['projections']} projections", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[32, 64, 128], help="sizes of the one-projection rows (none: no rows)")
    ap.add_argument("--time", type=float, default=0.1, help="time the run reaches before projecting")
    ap.add_argument("--steps", type=int, default=10, help="steps timed (and the run's chunk length)")
    ap.add_argument("--tol", type=float, default=1e-3, help="CG relative tolerance")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls of each (the best is reported)")
    ap.add_argument("--run-sizes", type=int, nargs="*", default=[64, 128], help="sizes of the runs projected "
                    "every --every steps (none: no runs)")
    ap.add_argument("--run-time", type=float, default=0.5, help="end time of those runs")
    ap.add_argument("--every", type=int, default=10, help="steps between projections in those runs")
    ap.add_argument("--run-tol", type=float, default=1e-3, help="CG relative tolerance of those projections")
    ap.add_argument("--run-exact", action="store_true", help="those projections with exact=True")
    ap.add_argument("--quick", action="store_true", help="16² to t = 0.01, 2 steps, 1 repeat, no runs (smoke test)")
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes, args.time, args.steps, args.repeats, args.run_sizes = [16], 0.01, 2, 1, []
    rows = []
    for nx in args.sizes:
        for row in measure(nx, args.time, args.steps, args.tol, args.repeats):
            rows.append(row)
            _print_row(row, header=len(rows) == 1)
    runs = []
    for nx in args.run_sizes:
        runs.append(measure_runs(nx, args.run_time, args.every, args.run_tol, args.run_exact))
        _print_run(runs[-1])
    write_results("projection", dict(rows=rows, runs=runs), argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
