"""Cost and memory of reverse-mode gradients through a run, and their agreement with
finite differences versus run length.

    python -m benchmarks.gradients [--nx 32] [--steps 25 100 400] [--modes none step nested]
                                   [--max-none 100] [--fd-nx 16] [--fd-steps 10 40 160 640]
                                   [--sigma-nx 24] [--sigma-steps 60] [--sigma 0.25 0.5 1 2 4]
                                   [--margin 3] [--parts cost memory fd sigma] [--memory-only]
                                   [--cost-nx 48] [--cost-steps 100 1000] [--cost-checkpoint nested]
                                   [--rounds 3] [--old TREE]

Cost (``rows``): the 2D Orszag-Tang vortex at ``--cost-nx``², the same objective, for
each step count in ``--cost-steps`` in a fresh subprocess: the forward run, the
reverse-mode gradient (``study.value_and_jacobian(..., 'reverse')`` with
``--cost-checkpoint``) and one forward-mode tangent (a jvp along σ), each compiled
first, then timed ``--rounds`` times alternately (the fastest kept); ``peak_mb``: the
resident memory the reverse pass adds above the footprint after compilation
(``ru_maxrss``; the reverse pass runs first).  Rows {"steps", "forward_s", "reverse_s",
"jvp_s", "peak_mb"}.  ``--old TREE`` times another source tree the same way, its
subprocess alternated with this tree's for each step count (rows ``old``, from a tree
that may lack ``Config.adjoint``: its reverse mode is JAX's own).

Memory/time: the 2D Orszag-Tang vortex (nx² particles, MHD with cleaning and
resistivity), objective = mean ε_divB after n steps, gradient w.r.t. σ, α_B, the
over-cleaning factor and h_fact (reverse mode, ``study.value_and_jacobian``).  Each
(steps, checkpoint) case runs in a fresh subprocess and reports:

- forward time (the jitted objective) and gradient time (value and gradient), after
  compilation, and their ratio,
- XLA's planned temporary buffer size of the compiled gradient (``memory_analysis``),
- peak resident memory above the footprint after set-up and compilation
  (``ru_maxrss`` − current RSS before the first gradient call);
with ``--memory-only`` only the compile time and XLA's memory plan (no run: for step
counts whose gradient takes too long to run).  ``--margin`` sizes the neighbour list.

``none`` (no checkpointing) stores every step's residuals and is skipped above
``--max-none`` steps (it grows linearly and runs out of memory).

FD table: on a smaller vortex (``--fd-nx``) the forward-mode derivative of the same
objective w.r.t. σ and α_B against central differences with ε = 1e-5 and 1e-3
(relative), for each run length in ``--fd-steps``.

σ sweep: the time average of mean ε_divB over ``--sigma-steps`` steps of the vortex at
``--sigma-nx`` for each σ, with its derivative (``study.sweep``, forward mode): where
dF/dσ changes sign is the optimum of this objective at this size and run length.

Writes ``benchmarks/results/gradients.json`` (the parts run).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

NAMES = ("sigma_clean", "alpha_B", "overclean", "hfact")


def _cost_case(nx: int, steps: int, checkpoint: str, margin: float, rounds: int) -> dict:
    """One row of the cost table (module docstring), in this process."""
    import inspect

    import jax
    import jax.numpy as jnp

    from spmhd_jax import setups, study

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    ck = {"none": False, "step": "step", "nested": "nested"}[checkpoint]
    has_mode = "mode" in inspect.signature(study.objective).parameters
    modes = dict(mode="reverse") if has_mode else {}
    f, theta = study.objective(scene, "mean_divb", NAMES, steps, checkpoint=ck, margin=margin, **modes)
    f_fwd = study.objective(scene, "mean_divb", NAMES, steps, margin=margin, mode="forward")[0] if has_mode else f
    tangent = jnp.zeros_like(theta).at[0].set(1.0)
    programs = dict(forward=f, reverse=study.value_and_jacobian(f, "reverse"),
                    jvp=jax.jit(lambda t: jax.jvp(f_fwd, (t,), (tangent,), has_aux=True)))
    compiled = {k: p.lower(theta).compile() for k, p in programs.items()}
    base = _rss_kb()
    times = {k: [] for k in compiled}
    peak = None
    for _ in range(rounds):
        for k in ("reverse", "forward", "jvp"):
            t = time.perf_counter()
            out = jax.block_until_ready(compiled[k](theta))
            times[k].append(time.perf_counter() - t)
            if k == "reverse" and peak is None:
                peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base, 0) / 1024
                (_, code), _ = out
                assert int(code) == 0, f"the run failed its checks (status {int(code)}): raise --margin"
    return dict(steps=steps, forward_s=min(times["forward"]), reverse_s=min(times["reverse"]),
                jvp_s=min(times["jvp"]), peak_mb=peak, nx=nx, checkpoint=checkpoint,
                reverse_ratio=min(times["reverse"]) / min(times["forward"]),
                jvp_ratio=min(times["jvp"]) / min(times["forward"]))


_COST_WORKER = """import importlib.util, json, sys
spec = importlib.util.spec_from_file_location("gradients_worker", sys.argv[1])
worker = importlib.util.module_from_spec(spec)
spec.loader.exec_module(worker)
nx, steps, checkpoint, margin, rounds = sys.argv[2:]
print("RESULT " + json.dumps(worker._cost_case(int(nx), int(steps), checkpoint, float(margin), int(rounds))))
"""


def _cost_rows(args) -> tuple[list, list]:
    """The cost rows of this tree (and of ``--old``), one subprocess per step count and tree."""
    trees = [("new", os.path.dirname(os.path.dirname(os.path.abspath(__file__))))]
    if args.old:
        trees.append(("old", os.path.abspath(args.old)))
    rows = {name: [] for name, _ in trees}
    for steps in args.cost_steps:
        for name, tree in trees:
            # this file's _cost_case against the tree's own package
            proc = subprocess.run([sys.executable, "-c", _COST_WORKER, os.path.abspath(__file__), str(args.cost_nx),
                                   str(steps), args.cost_checkpoint, str(args.margin), str(args.rounds)],
                                  capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=tree), cwd=tree)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
            row = (json.loads(lines[-1][len("RESULT "):]) if proc.returncode == 0 and lines
                   else dict(steps=steps, error=proc.stderr[-500:]))
            row["tree"] = tree
            rows[name].append(row)
            print(name, json.dumps(row), flush=True)
    return rows["new"], rows.get("old", [])


def _rss_kb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def _case(nx: int, steps: int, mode: str, margin: float, run: bool) -> dict:
    import jax

    from spmhd_jax import setups, study

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    checkpoint = {"none": False, "step": "step", "nested": "nested"}[mode]
    f, theta = study.objective(scene, "mean_divb", NAMES, steps, checkpoint=checkpoint, margin=margin)
    vg = study.value_and_jacobian(f, "reverse")
    t = time.perf_counter()
    vg_c = vg.lower(theta).compile()
    compile_s = time.perf_counter() - t
    mem = vg_c.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    if not run:   # the compiled program's memory plan only (it does not depend on running it)
        return dict(nx=nx, particles=nx * nx, steps=steps, checkpoint=mode, compile_s=compile_s,
                    xla_temp_MB=None if temp is None else temp / 2**20)
    f_c = f.lower(theta).compile()
    base = _rss_kb()
    t = time.perf_counter()
    (value, code), grad = jax.block_until_ready(vg_c(theta))
    t_grad = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    jax.block_until_ready(f_c(theta))
    t_fwd = time.perf_counter() - t
    return dict(nx=nx, particles=nx * nx, steps=steps, checkpoint=mode, compile_s=compile_s, status=int(code), value=float(value),
                grad=[float(g) for g in grad], forward_s=t_fwd, gradient_s=t_grad, ratio=t_grad / t_fwd,
                xla_temp_MB=None if temp is None else temp / 2**20, peak_rss_above_setup_MB=max(peak - base, 0) / 1024)


def _fd_table(nx: int, steps_list, margin: float) -> list[dict]:
    import jax.numpy as jnp

    from spmhd_jax import setups, study

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    rows = []
    for n in steps_list:
        f, theta = study.objective(scene, "mean_divb", NAMES[:2], n, margin=margin, mode="forward")
        vj = study.value_and_jacobian(f, "forward")
        (y, code), jac = vj(theta)
        row = dict(nx=nx, steps=n, status=int(code), value=float(y))
        for j, name in enumerate(NAMES[:2]):
            row[f"ad_{name}"] = float(jac[j])
            for rel in (1e-5, 1e-3):
                eps = rel * max(abs(float(theta[j])), 1.0)
                e = jnp.zeros_like(theta).at[j].set(eps)
                (yp, cp), _ = vj(theta + e)
                (ym, cm), _ = vj(theta - e)
                fd = (float(yp) - float(ym)) / (2 * eps)
                row[f"fd{rel:.0e}_{name}"] = fd
                row[f"rel_diff{rel:.0e}_{name}"] = abs(float(jac[j]) - fd) / max(abs(fd), 1e-300)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _sigma_sweep(nx: int, steps: int, values, margin: float) -> list[dict]:
    from spmhd_jax import setups, study

    scene = setups.make_scene("orszag-tang", ndim=2, nx=nx)
    rows = study.sweep(scene, "mean_divb", "sigma_clean", values, n_steps=steps, time_average=True, mode="forward",
                       margin=margin)
    for r in rows:
        r.update(nx=nx, steps=steps)
        print(json.dumps(r), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=32)
    ap.add_argument("--steps", type=int, nargs="+", default=[25, 100, 400])
    ap.add_argument("--modes", nargs="+", default=["none", "step", "nested"], choices=["none", "step", "nested"])
    ap.add_argument("--max-none", type=int, default=100)
    ap.add_argument("--fd-nx", type=int, default=16)
    ap.add_argument("--fd-steps", type=int, nargs="+", default=[10, 40, 160, 640])
    ap.add_argument("--sigma-nx", type=int, default=24)
    ap.add_argument("--sigma-steps", type=int, default=60)
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0, 4.0])
    ap.add_argument("--margin", type=float, default=3.0,
                    help="neighbour-list capacity over the initial largest count for the fd and sigma parts "
                         "(the list's shape is fixed through a differentiated run; the vortex's compression "
                         "overflows 1.6 after ~30 steps at 16^2)")
    ap.add_argument("--parts", nargs="+", default=["cost", "memory", "fd", "sigma"],
                    choices=["cost", "memory", "fd", "sigma"])
    ap.add_argument("--cost-nx", type=int, default=48)
    ap.add_argument("--cost-steps", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--cost-checkpoint", choices=["none", "step", "nested"], default="nested")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--old", help="another source tree to time alongside (the cost part)")

    ap.add_argument("--memory-only", action="store_true",
                    help="memory part: compile each gradient and report XLA's memory plan without running it "
                         "(for step counts too long to run)")
    ap.add_argument("--case", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    rows, old_rows = _cost_rows(args) if "cost" in args.parts else ([], [])
    if args.case:
        nx, steps, mode, margin, run = args.case
        print("RESULT " + json.dumps(_case(int(nx), int(steps), mode, float(margin), run == "run")))
        return
    cases = []
    for steps in (args.steps if "memory" in args.parts else []):
        for mode in args.modes:
            if mode == "none" and steps > args.max_none:
                continue
            proc = subprocess.run([sys.executable, "-m", "benchmarks.gradients", "--case", str(args.nx), str(steps), mode,
                                   str(args.margin), "plan" if args.memory_only else "run"],
                                  capture_output=True, text=True)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
            if proc.returncode != 0 or not lines:
                row = dict(nx=args.nx, steps=steps, checkpoint=mode, error=proc.stderr[-500:])
            else:
                row = json.loads(lines[-1][len("RESULT "):])
            cases.append(row)
            print(json.dumps(row), flush=True)
    print(f"\n{'steps':>6} {'checkpoint':>10} {'fwd s':>8} {'grad s':>8} {'grad/fwd':>8} {'XLA temp MB':>11} {'peak RSS MB':>11}")
    for r in cases:
        if "error" in r:
            print(f"{r['steps']:>6} {r['checkpoint']:>10}  failed: {r['error'][-120:]!r}")
            continue
        temp = "n/a" if r["xla_temp_MB"] is None else f"{r['xla_temp_MB']:.1f}"
        if "forward_s" not in r:
            print(f"{r['steps']:>6} {r['checkpoint']:>10} {'-':>8} {'-':>8} {'-':>8} {temp:>11} {'-':>11}")
            continue
        print(f"{r['steps']:>6} {r['checkpoint']:>10} {r['forward_s']:>8.2f} {r['gradient_s']:>8.2f} "
              f"{r['ratio']:>8.2f} {temp:>11} {r['peak_rss_above_setup_MB']:>11.1f}")
    fd = _fd_table(args.fd_nx, args.fd_steps, args.margin) if "fd" in args.parts else []
    sigma = _sigma_sweep(args.sigma_nx, args.sigma_steps, args.sigma, args.margin) if "sigma" in args.parts else []
    if fd:
        print(f"\nforward mode vs central FD, mean eps_divB after n steps ({args.fd_nx}^2 vortex); "
              "status != 0: the run stopped (5: neighbour overflow, raise --margin)")
        print(f"{'steps':>6} {'status':>6} " + " ".join(f"{'|AD-FD|/|FD| ' + n + ' eps=' + e:>34}"
                                                     for n in NAMES[:2] for e in ("1e-05", "1e-03")))
        for r in fd:
            print(f"{r['steps']:>6} {r['status']:>6} " + " ".join(f"{r[f'rel_diff{e}_{n}']:>34.2e}"
                                                               for n in NAMES[:2] for e in ("1e-05", "1e-03")))
    if sigma:
        print(f"\nsigma sweep: time-averaged mean eps_divB over {args.sigma_steps} steps ({args.sigma_nx}^2)")
        for r in sigma:
            print(f"  sigma = {r['sigma_clean']:6.3g}  F = {r['value']:.5e}  dF/dsigma = {r['grad']:+.3e}  status {r['status']}")
    from . import write_results

    if rows:
        print(f"\ncost, {args.cost_nx}^2 vortex, checkpoint={args.cost_checkpoint}, fastest of {args.rounds}")
        print(f"{'tree':>4} {'steps':>6} {'fwd s':>8} {'rev s':>8} {'rev/fwd':>8} {'jvp s':>8} {'jvp/fwd':>8} "
              f"{'peak MB':>8}")
        for name, table in (("new", rows), ("old", old_rows)):
            for r in table:
                if "error" in r:
                    print(f"{name:>4} {r['steps']:>6}  failed: {r['error'][-120:]!r}")
                    continue
                print(f"{name:>4} {r['steps']:>6} {r['forward_s']:>8.2f} {r['reverse_s']:>8.2f} "
                      f"{r['reverse_ratio']:>8.2f} {r['jvp_s']:>8.2f} {r['jvp_ratio']:>8.2f} {r['peak_mb']:>8.1f}")
    write_results("gradients", dict(rows=rows, old_rows=old_rows, cases=cases, fd_table=fd, sigma_sweep=sigma),
                  argv)


if __name__ == "__main__":
    main()
