"""Neighbour-search benchmark: build cost and memory per backend, and the pair layout.

Run from the repository root::

    python -m benchmarks.neighbours            # all cases, prints a table
    python -m benchmarks.neighbours --quick    # 32³ cases only
    python -m benchmarks.neighbours --slab     # the Orszag-Tang slabs, native and cells only

Each (backend, case) runs in its own subprocess, so that its peak resident memory
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``, minus the value after imports and set
up) is its own.  Build times are of the jitted ``NeighbourSearch.build`` after a
warm-up call, the median of a few repeats, as wall time and as process CPU time (all
threads).  The native search appears as ``native/cells`` (its numba cell list, used
where h is nearly uniform) or ``native/tree`` (its k-d tree, used for the contrast
cases); on the lattices the tree is also timed on its own.  ``cells`` is the cell list
in JAX (``neighbours.device_cells``), timed on the same cases and on the 3D Orszag-Tang
slabs (``setups.make_scene("orszag-tang", nx=32 or 64, nz=24, lattice="close_packed")``,
the scene's own box and h).  jax-md cases whose candidate matrix (N × 3^d × cell capacity entries) is
predicted to need more than ``JAXMD_LIMIT_GB`` are skipped, with the prediction
printed.

The pair-layout measurement times one SPH density sum ρ_a = Σ_b m_b W(|r_ab|, h_a)
(M4 kernel written inline, self term included) in two layouts, both jitted:
dense rows (N, K) gathered with ``jnp.take(..., mode='fill')`` and a masked row sum,
versus padded sparse pairs (P,) reduced with ``jax.ops.segment_sum``.

Results go to ``benchmarks/results/neighbours.json`` (``--slab``: ``neighbours_slab.json``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

JAXMD_LIMIT_GB = 12.0
R_KERNEL = 2.0
SKIN = 0.15
RESULTS = Path(__file__).resolve().parent / "results" / "neighbours.json"


# ----------------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------------

def lattice(n, lo=0.0, hi=1.0):
    dx = (hi - lo) / n
    g = lo + (np.arange(n) + 0.5) * dx
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3), dx


def scene(case):
    """(x, h, description, box) for a named case: the lattices and contrasts in the 3D
    periodic unit box, h = 1.2 dx; ``slab<nx>`` the Orszag-Tang close-packed slab."""
    from spmhd_jax.box import Box

    if case.startswith("slab"):
        from spmhd_jax import setups

        nx = int(case[len("slab"):])
        sc = setups.make_scene("orszag-tang", nx=nx, nz=24, lattice="close_packed")
        return (np.asarray(sc.state.x), np.asarray(sc.state.h),
                f"Orszag-Tang slab nx={nx}, nz=24, close packed", sc.config.box)
    x, h, desc = _unit_box_scene(case)
    return x, h, desc, Box((0.0,) * 3, (1.0,) * 3, (True,) * 3)


def _unit_box_scene(case):
    if case.startswith("lattice"):
        n = int(case[len("lattice"):])
        x, dx = lattice(n)
        return x, np.full(len(x), 1.2 * dx), f"cubic lattice {n}^3"
    if case.startswith("contrast"):
        # a background lattice n^3 whose central cube of side 1/4 is replaced by a
        # lattice 3x finer: a 27:1 density contrast (equal masses, h = 1.2 (m/rho)^(1/3))
        n = int(case[len("contrast"):])
        xb, dx = lattice(n)
        inner = np.all(np.abs(xb - 0.5) < 0.125, axis=1)
        xc, dxc = lattice(3 * n // 4, 0.375, 0.625)
        x = np.concatenate([xb[~inner], xc])
        h = np.concatenate([np.full(int((~inner).sum()), 1.2 * dx), np.full(len(xc), 1.2 * dxc)])
        return x, h, f"27:1 contrast ({n}^3 background, central cube 3x finer)"
    raise ValueError(f"unknown case {case!r}")


def jaxmd_candidate_bytes(x, h):
    """Predicted size of jax-md's dense candidate arrays: N × 27 × cell capacity
    entries, each holding a position (3 f64), a squared distance (f64) and indices."""
    cutoff = (1 + SKIN) * R_KERNEL * h.max() * (1 + 1e-6)
    cells = np.floor(1.0 / cutoff).astype(int)
    ids = np.floor(np.mod(x, 1.0) / (1.0 / cells)).astype(int) % cells
    occ = np.bincount((ids[:, 0] * cells + ids[:, 1]) * cells + ids[:, 2], minlength=cells**3).max()
    cap = int(occ * 1.3)
    return len(x) * 27 * cap * (3 * 8 + 8 + 4 + 4 + 1)


# ----------------------------------------------------------------------------------
# child processes
# ----------------------------------------------------------------------------------

def _maxrss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child_build(backend, case, repeats):
    import jax

    import spmhd_jax  # noqa: F401
    from spmhd_jax.neighbours import NeighbourSearch, cell_list

    if backend == "jaxmd":
        import jax_md  # noqa: F401  (import cost and memory not charged to the build)
    x, h, desc, box = scene(case)
    xj, hj = jax.numpy.asarray(x), jax.numpy.asarray(h)
    search = NeighbourSearch(box, R_KERNEL, SKIN, backend if backend in ("jaxmd", "cells") else "native")
    if backend == "tree":   # the native search's k-d tree, also where the cell list applies
        cell_list.applies = lambda *args: False
    path = None
    if backend in ("native", "tree"):
        path = "cells" if cell_list.applies(x, h, box, search.search_factor) else "tree"
    rss0 = _maxrss_bytes()
    t0 = time.perf_counter()
    nl = search.allocate(x, h)
    jax.block_until_ready(nl.idx)
    t_alloc = time.perf_counter() - t0
    build = jax.jit(search.build)
    out = build(xj, hj, nl)           # warm-up (compile)
    jax.block_until_ready(out.idx)
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = build(xj, hj, nl)
        jax.block_until_ready(out.idx)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    rss1 = _maxrss_bytes()
    n = len(x)
    count = np.asarray(out.count)
    assert not bool(out.overflow)
    return dict(
        backend=backend, native_path=path, case=case, description=desc, n=n, capacity=nl.capacity,
        mean_neighbours=float(count.mean()), max_neighbours=int(count.max()),
        build_wall_us_per_particle=float(np.median(walls)) / n * 1e6,
        build_cpu_us_per_particle=float(np.median(cpus)) / n * 1e6,
        build_wall_s_all=walls, build_cpu_s_all=cpus,
        allocate_s_incl_compile=t_alloc,
        peak_rss_delta_mb=(rss1 - rss0) / 2**20, peak_rss_mb=rss1 / 2**20,
        bytes_per_particle=(rss1 - rss0) / n,
        jaxmd_cells_capacity=(int(nl.aux.nbrs.cell_list_capacity) if backend == "jaxmd" else None),
        jaxmd_candidates_per_particle=(int(nl.aux.nbrs.idx.shape[1]) if backend == "jaxmd" else None),
    )


def child_layout(case, repeats):
    import jax
    import jax.numpy as jnp

    import spmhd_jax  # noqa: F401
    from spmhd_jax.neighbours import NeighbourSearch

    x, h, desc, box = scene(case)
    n = len(x)
    nl = NeighbourSearch(box, R_KERNEL, SKIN).allocate(x, h)
    idx = np.asarray(nl.idx)
    K = idx.shape[1]
    valid = idx < n
    total = int(valid.sum())
    P = int(np.ceil(1.3 * total))          # same 1.3 margin as the dense capacity
    pi = np.full(P, n, np.int32)
    pj = np.full(P, n, np.int32)
    pi[:total] = np.repeat(np.arange(n, dtype=np.int32), K)[valid.ravel()]
    pj[:total] = idx.ravel()[valid.ravel()]
    m = np.full(n, 1.0 / n)

    def w_m4(r, hh):
        q = r / hh
        w = jnp.where(q < 1.0, 1.0 - 1.5 * q**2 + 0.75 * q**3,
                      jnp.where(q < 2.0, 0.25 * (2.0 - q) ** 3, 0.0))
        return w / (jnp.pi * hh**3)

    @jax.jit
    def dense(x, h, m, idx):
        xb = jnp.take(x, idx, axis=0, mode="fill", fill_value=0.0)
        dx = box.minimum_image(xb - x[:, None, :])
        r = jnp.sqrt(jnp.sum(dx * dx, axis=-1))
        mb = jnp.take(m, idx, axis=0, mode="fill", fill_value=0.0)
        terms = jnp.where(idx < x.shape[0], mb * w_m4(r, h[:, None]), 0.0)
        return m * w_m4(0.0, h) + jnp.sum(terms, axis=1)

    @jax.jit
    def sparse(x, h, m, pi, pj):
        xa = jnp.take(x, pi, axis=0, mode="fill", fill_value=0.0)
        xb = jnp.take(x, pj, axis=0, mode="fill", fill_value=0.0)
        dx = box.minimum_image(xb - xa)
        r = jnp.sqrt(jnp.sum(dx * dx, axis=-1))
        ha = jnp.take(h, pi, axis=0, mode="fill", fill_value=1.0)
        mb = jnp.take(m, pj, axis=0, mode="fill", fill_value=0.0)
        terms = mb * w_m4(r, ha)
        return m * w_m4(0.0, h) + jax.ops.segment_sum(terms, pi, num_segments=x.shape[0])

    args_d = tuple(map(jnp.asarray, (x, h, m, idx)))
    args_s = tuple(map(jnp.asarray, (x, h, m, pi, pj)))
    rd = np.asarray(dense(*args_d))
    rs = np.asarray(sparse(*args_s))
    np.testing.assert_allclose(rd, rs, rtol=1e-12)
    # on a lattice ρ ≈ 1: the sum is a real density estimate
    assert abs(np.median(rd) - 1.0) < 0.05, np.median(rd)

    def timeit(f, args):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)) / n * 1e9

    timeit(dense, args_d)
    timeit(sparse, args_s)
    t_d = timeit(dense, args_d)
    t_s = timeit(sparse, args_s)
    return dict(case=case, description=desc, n=n, capacity=K, dense_slots=n * K, sparse_slots=P,
                pairs=total, dense_ns_per_particle=t_d, sparse_ns_per_particle=t_s,
                sparse_over_dense=t_s / t_d, median_rho=float(np.median(rd)))


# ----------------------------------------------------------------------------------
# driver
# ----------------------------------------------------------------------------------

def run_child(args, timeout=1800):
    cmd = [sys.executable, "-m", "benchmarks.neighbours", "--child"] + args
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                       cwd=Path(__file__).resolve().parents[1])
    if p.returncode != 0:
        return dict(error=(p.stderr or p.stdout)[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="32^3 cases only")
    ap.add_argument("--slab", action="store_true", help="the Orszag-Tang slabs (nx = 32, 64), native and cells only")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        kind = a.child[0]
        if kind == "build":
            res = child_build(a.child[1], a.child[2], int(a.child[3]))
        else:
            res = child_layout(a.child[1], int(a.child[2]))
        print(json.dumps(res))
        return

    load_start = os.getloadavg()
    cases = [("lattice32", 5), ("contrast12", 5), ("contrast32", 5)]
    if not a.quick:
        cases.insert(1, ("lattice64", 3))
    slabs = [("slab32", 5), ("slab64", 5)]
    backends = ("native", "tree", "jaxmd", "cells")
    if a.slab:
        cases, backends = slabs, ("native", "cells")
    elif not a.quick:
        cases += slabs
    results, skipped = [], []
    bpp_jaxmd = None   # measured jax-md bytes per candidate entry, from the first case
    for backend in backends:
        for case, reps in cases:
            if backend == "tree" and not case.startswith("lattice"):
                continue   # the contrast cases' native search is the tree already
            if backend == "jaxmd" and case.startswith("slab"):
                continue   # a slab thinner than 3 search radii: jax-md refuses it
            print(f"  running {backend:6s} {case} ...", file=sys.stderr, flush=True)
            if backend == "jaxmd":
                x, h, _, _ = scene(case)
                pred = jaxmd_candidate_bytes(x, h)
                if bpp_jaxmd is not None:
                    pred = pred * bpp_jaxmd
                if pred > JAXMD_LIMIT_GB * 1e9:
                    why = (f"skipped: predicted jax-md memory {pred / 1e9:.1f} GB > {JAXMD_LIMIT_GB:g} GB "
                           f"(N={len(x)} x 27 cells x cell capacity candidates)")
                    skipped.append(dict(backend=backend, case=case, n=len(x), reason=why))
                    print(f"  {why}", file=sys.stderr)
                    continue
            r = run_child(["build", backend, case, str(reps)])
            if "error" in r:
                print(f"  {backend} {case} failed:\n{r['error']}", file=sys.stderr)
                skipped.append(dict(backend=backend, case=case, reason="failed: " + r["error"][-300:]))
                continue
            if backend == "jaxmd" and bpp_jaxmd is None:
                x, h, _, _ = scene(case)
                bpp_jaxmd = max(1.0, r["peak_rss_delta_mb"] * 2**20 / jaxmd_candidate_bytes(x, h))
            results.append(r)
    layout = None
    if not a.slab:
        print("  running layout lattice32 ...", file=sys.stderr, flush=True)
        layout = run_child(["layout", "lattice32", "20"])

    # ---- table
    hdr = (f"{'backend':14s} {'case':11s} {'N':>7s} {'K':>5s} {'<nb>':>6s} {'wall us/p':>10s} "
           f"{'CPU us/p':>9s} {'dRSS MB':>8s} {'kB/p':>6s}")
    lines = ["Neighbour build (jitted NeighbourSearch.build, 3D periodic, R=2, s=0.15, h=1.2dx; "
             "median of repeats after warm-up)", hdr, "-" * len(hdr)]
    for r in results:
        label = r["backend"] if r["backend"] in ("jaxmd", "cells") else f"native/{r['native_path']}"
        lines.append(f"{label:14s} {r['case']:11s} {r['n']:7d} {r['capacity']:5d} "
                     f"{r['mean_neighbours']:6.1f} {r['build_wall_us_per_particle']:10.2f} "
                     f"{r['build_cpu_us_per_particle']:9.2f} {r['peak_rss_delta_mb']:8.0f} "
                     f"{r['bytes_per_particle'] / 1e3:6.1f}")
    for s in skipped:
        lines.append(f"{s['backend']:14s} {s['case']:11s} {s.get('n', 0):7d}  {s['reason']}")
    lines.append("")
    if layout is None:
        pass
    elif "error" in layout:
        lines.append("pair layout: failed\n" + layout["error"])
    else:
        lines.append(f"Pair layout, SPH density sum (M4), {layout['description']}, N={layout['n']}, "
                     f"{layout['pairs']} directed pairs:")
        lines.append(f"  dense rows (N,K={layout['capacity']}) take(mode='fill') + masked sum: "
                     f"{layout['dense_ns_per_particle']:8.1f} ns/particle")
        lines.append(f"  sparse pairs (P={layout['sparse_slots']}) + segment_sum:          "
                     f"{layout['sparse_ns_per_particle']:8.1f} ns/particle  "
                     f"(sparse/dense = {layout['sparse_over_dense']:.2f})")
    table = "\n".join(lines)
    print(table)

    import jax
    import scipy
    results_path = RESULTS.with_name("neighbours_slab.json") if a.slab else RESULTS
    results_path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(python=platform.python_version(), jax=jax.__version__, scipy=scipy.__version__,
                cpus=os.cpu_count(), load_average_at_start=load_start,
                load_average_at_end=os.getloadavg(), machine=platform.machine(),
                date=time.strftime("%Y-%m-%d %H:%M:%S"))
    results_path.write_text(json.dumps(dict(meta=meta, builds=results, skipped=skipped, layout=layout,
                                       table=table), indent=2))
    shown = results_path.relative_to(Path.cwd()) if results_path.is_relative_to(Path.cwd()) else results_path
    print(f"\nwrote {shown}")


if __name__ == "__main__":
    main()
