"""A small 1D problem against ndspmhd: the whole process and the step loop, alternated.

    python -m benchmarks.small_n --ndspmhd /path/to/1DSPMHD [--preset brio-wu] [--nx 400] [--rounds 8]
    python -m benchmarks.small_n --profile [--rounds 5]

What it measures, round by round (``--rounds``, at least 8 for the table in
docs/performance.md), in one process so that both codes see the machine in the same
minutes:

(a) the whole ``spmhd run shocktube --set preset=<preset> --set nx=<nx> --out TMP``
    process (``python -m spmhd_jax.cli`` from the repository root) with a warm JAX
    compilation cache: ``JAX_COMPILATION_CACHE_DIR`` set to a folder that one untimed run
    filled before the first round;
(b) the same with a cold cache: ``JAX_COMPILATION_CACHE_DIR`` set to a fresh empty folder;
(c) the whole ndspmhd process on its matched input, which this script writes.

For each: the wall time of the process (and its CPU time, all threads, from
``getrusage`` of the children), and the cost of its step loop per particle-step.
spmhd's is parsed from the line the CLI prints, ``then K steps in S s, X ns per
particle-step`` (the chunks after the first, which compiles; wall time, ``N`` the
particles of the run). ndspmhd's is taken two ways, each over its steps and its particles
(``npart`` of the last status line, ghosts not counted): its wall time less that of a
run of the same input with ``nmax = 0`` (its set-up and first dump) in the same round,
the figure in the same units as spmhd's; and its own timer of the time-stepping loop
(``Total cpu time``: CPU time from the loop's start to its end, including its per-step
log lines and the output at t_end), which a loaded machine does not inflate. ndspmhd is
serial: one core. spmhd runs as it is:
the CLI exposes one CPU device per core and XLA and the numba neighbour search use all
cores; a run of this size stays on one device. Also the L1(ρ) (and v_x, v_y, B_y) of both
final states against the shipped Athena++ reference (``spmhd_jax/data``; the mean |q -
q_ref(x)| over the particles with -0.4 < x < 0.4, ``diagnostics.l1_error``): spmhd's from
the table the CLI writes, ndspmhd's from its last dump (Fortran unformatted sequential
records, read here).  The load average (``os.getloadavg``) is recorded before and after.

Prints the rounds and a table (median and minimum of each figure, and the ratios
spmhd/ndspmhd) and writes ``benchmarks/results/small_n.json``.

``--profile`` (no ndspmhd needed): where the warm-cache process's time goes.  The same
run in ``--rounds`` child processes, each with wall and CPU timers around its phases
(:data:`PROFILER`: the imports of jax, of spmhd_jax and the CLI, and of matplotlib, which
the figure imports; make_scene; ``integrate.prepare``; building the chunk program; the
first chunk and the others; the driver's work between chunks; the figure; the rest of the
CLI) and JAX's compile events attributed to them (tracing, lowering to MLIR, the XLA
compile or the persistent-cache load, with the programs named), plus the process's
start-up and exit (the wall time outside the child's own clock).  Prints the medians and
writes ``benchmarks/results/small_n_profile.json``.

Getting and building ndspmhd (Daniel Price's 1D/2D/3D SPMHD code in Fortran, GPL; built
outside this repository): clone https://github.com/danieljprice/ndspmhd and
https://github.com/danieljprice/splash (its Makefile takes ``prompting.f90``,
``geometry.f90`` and ``exact_densityprofiles.f90`` from splash's ``src/``), then in
ndspmhd's top folder

    make 1D SYSTEM=gfortran SETUP1D=setup_shockND.f90 SPLASH_DIR=/path/to/splash/src

which writes the binary ``1DSPMHD`` there (double precision, ``-O3``; about 40 s).

The matched input: ndspmhd writes its own default input file (answering its prompt),
and this script sets the keys of :data:`ND_KEYS` from the spmhd scene
(``setups.make_scene("shocktube", preset=..., nx=...)``): the left state's particle
spacing ``psep = (x_interface - x_min)/nx``, t_end, γ, h_fact, the M4 kernel (ikernel 0),
C_cour and C_force, the h tolerance, the thermal energy equation, B/ρ induction with the
tensor force, α_min, β_AV and the decay constant of the viscosity switch, a constant
α_u and α_B, and hyperbolic/parabolic cleaning with σ; the states go into the ``.shk``
file that ``setup_shockND`` reads.  What cannot be matched (:data:`UNMATCHED`) is written
into the JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import write_results

ROOT = Path(__file__).resolve().parent.parent

#: spmhd's timing line: the whole run, its first (compiling) chunk, and the rest
RUN_LINE = re.compile(r"spmhd: (\d+) steps in ([0-9.]+) s: first chunk \((\d+) steps, incl\. compiling\) "
                      r"([0-9.]+) s(?:; then (\d+) steps in ([0-9.]+) s, (\d+) ns per particle-step)?")
HEAD_LINE = re.compile(r"spmhd: \S+ with (\d+) particles in (\d)D")
#: ndspmhd's timer of its step loop and its last status line
ND_TIMER = re.compile(r"Total cpu time\s*:\s*([0-9.Ee+-]+)\s*s")
ND_STATUS = re.compile(r"\|\s*t\s*=\s*([0-9.Ee+-]+)\s*\|\s*step\s*=\s*(\d+)\s*\|\s*npart\s*=\s*(\d+)")

#: ndspmhd input keys set here (the rest keep ndspmhd's defaults), with what they match
ND_KEYS = {
    "psep": "the left state's spacing (x_interface - x_min)/nx: the same particles per length",
    "tmax": "t_end", "tout": "t_end: one dump at the end",
    "C_cour": "Config.C_cour", "C_force": "Config.C_force",
    "idumpghost": "0: the dump holds the particles only",
    "hfact": "Params.hfact", "tolh": "Config.h_tol", "ikernel": "0: the M4 cubic spline",
    "iener": "2: the thermal energy equation (u evolved)", "gamma": "Params.gamma",
    "iav": "2: viscosity, conductivity and resistivity in one pair term",
    "alphamin": "Params.alpha_min", "beta": "Params.beta_av", "avdecayconst": "Params.av_decay",
    "iavlim": "2: the Morris & Monaghan switch with the (alpha_max - alpha) limiter",
    "alphaumin": "Params.alpha_u", "iavlimu": "0: constant alpha_u",
    "alphaBmin": "Params.alpha_B", "iavlimB": "0: constant alpha_B",
    "imhd": "1: B/rho evolved", "imagforce": "2: the tensor (conservative) Lorentz force",
    "idivbzero": "2: hyperbolic/parabolic cleaning", "psidecayfact": "Params.sigma_clean",
}

#: settings of the spmhd run that ndspmhd's input cannot reproduce
UNMATCHED = [
    "domain: spmhd runs the periodic double tube on [x_interface - L, x_interface + L) (L = x_max - x_min; "
    "2.25 nx particles for Brio-Wu), ndspmhd one tube on [x_min, x_max] widened by 3 kernel radii of the "
    "left spacing on either side, with reflecting ghost boundaries (about 1.14 nx particles); the L1 "
    "window -0.4 < x < 0.4 sees neither far end by t_end, and the costs are per particle-step",
    "time step: spmhd's Courant signal speed includes the global cleaning speed c_h (the largest fast speed, "
    "that of the right state), so it takes about twice ndspmhd's steps; the figures are per particle-step",
    "viscosity: ndspmhd's iav=2 uses the mean alpha of the pair times the pair speed "
    "(v_f,a + v_f,b - beta v.r)/2, so beta is scaled by alpha; spmhd's q_a uses alpha_a v_f,a + beta |v.r| "
    "per particle (Phantom's form)",
    "viscosity switch: ndspmhd's limiter is (2 - alpha), i.e. alpha_max = 2 against spmhd's Params.alpha = 1; "
    "ndspmhd starts from alpha = alpha_min, spmhd from alpha = 1; ndspmhd's decay time is h/(C v_fast), "
    "spmhd's h/(C c_s)",
    "resistivity: ndspmhd's signal speed |v_ab| against spmhd's |v_ab x r_ab| (Price et al. 2018); "
    "in 1D they differ by the v_x difference",
    "tensile correction: ndspmhd subtracts the largest stress (a constant) from the tensor force, spmhd uses "
    "the Borve correction, which vanishes in 1D (B_x constant, div B = 0 exactly)",
    "cleaning is on in both and does nothing in 1D (div B = 0 exactly) besides spmhd's time step",
    "density: ndspmhd iterates rho and h to tolh, spmhd's Newton solve stops when its last step is below "
    "h_tol^(2/3)",
]


#: the warm-cache ``spmhd run`` in a child process with timers around its phases and JAX's
#: compile events (tracing, lowering to MLIR, the XLA compile or cache load) attributed to
#: them: argv[1] is the CLI's argument list as JSON; prints one JSON line
PROFILER = r"""
import time
T0, C0, E0 = time.perf_counter(), time.process_time(), time.time()
import dataclasses, json, sys
phases, stack, events = [], [], {}

def record(name, wall, cpu):
    phases.append(dict(name=name, wall_s=wall, cpu_s=cpu))

def timed_import(name, what):
    t, c = time.perf_counter(), time.process_time()
    stack.append(name)
    __import__(what)
    stack.pop()
    record(name, time.perf_counter() - t, time.process_time() - c)

timed_import("import jax", "jax")
import jax.monitoring
def on_duration(event, secs, **kw):
    tally = events.setdefault(stack[-1] if stack else "(outside the phases)", {})
    key = event.rsplit("/", 1)[-1]
    tally[key] = tally.get(key, 0.0) + secs
    tally[key + "_count"] = tally.get(key + "_count", 0) + 1
    if key == "backend_compile_duration":
        tally.setdefault("programs", []).append([kw.get("fun_name", "?"), round(secs, 4)])
jax.monitoring.register_event_duration_secs_listener(on_duration)
timed_import("import spmhd_jax and the CLI", "spmhd_jax.cli")
for mod in ("spmhd_jax.driver", "spmhd_jax.setups", "spmhd_jax.integrate"):
    timed_import("import spmhd_jax and the CLI", mod)
timed_import("import matplotlib (spmhd_jax.plot, imported by the figure)", "spmhd_jax.plot")
from spmhd_jax import cli, driver, integrate, plot, setups
from spmhd_jax.setups import shocktube_scene

def wrap(name, f, sync=False):
    def timed_call(*a, **k):
        t, c = time.perf_counter(), time.process_time()
        stack.append(name)
        try:
            out = f(*a, **k)
            if sync:
                jax.block_until_ready(out)
            return out
        finally:
            stack.pop()
            record(name, time.perf_counter() - t, time.process_time() - c)
    return timed_call

cli.scene_from_sets = wrap("make_scene (the setup, the Config)", cli.scene_from_sets)
cli.confirm_long_run = wrap("size and time estimate (sizing)", cli.confirm_long_run)
integrate.prepare = wrap("integrate.prepare: neighbour list, density, first rates (trace, compile/load, run)",
                         integrate.prepare, sync=True)
calls = [0]
def program_wrapper(program):
    def run_chunk(*a, **k):
        calls[0] += 1
        name = "first chunk, run" if calls[0] == 1 else "the other chunks, run"
        return wrap(name, program, sync=True)(*a, **k)
    return run_chunk
compiled_chunk = integrate.compiled_chunk
def chunk_program(*a, **k):
    return program_wrapper(compiled_chunk(*a, **k))
integrate.compiled_chunk = wrap("the chunk program (trace, lower, compile/load)", chunk_program)
driver.ordered = wrap("carry put in id order", driver.ordered)
cli.to_host = wrap("to_host", cli.to_host)
shocktube_scene.l1_errors = wrap("figure: L1 errors", shocktube_scene.l1_errors)
plot.shock_tube_figure = wrap("figure: draw and save the picture", plot.shock_tube_figure)
spec = setups.SETUPS["shocktube"]
setups.SETUPS["shocktube"] = dataclasses.replace(spec, figure=wrap("figure (all)", spec.figure))
driver_run = driver.run
driver.run = wrap("driver.run (all)", driver_run)
code = wrap("cli.main (all)", cli.main)(json.loads(sys.argv[1]))
print(json.dumps(dict(code=code, inside_wall_s=time.perf_counter() - T0, inside_cpu_s=time.process_time() - C0,
                      start_epoch=E0, end_epoch=time.time(), phases=phases, events=events)), flush=True)
"""


def parse_spmhd_output(text: str) -> dict:
    """The figures of ``spmhd run``'s timing lines: the particles, the steps and wall time
    of the run, of its first (compiling) chunk and of the chunks after it with their ns
    per particle-step (None where the run had one chunk only); ValueError naming the line
    that is missing."""
    head, run = HEAD_LINE.search(text), RUN_LINE.search(text)
    if head is None:
        raise ValueError("spmhd output: no 'spmhd: <setup> with N particles in dD' line")
    if run is None:
        raise ValueError("spmhd output: no 'spmhd: K steps in S s: first chunk ...' line")
    rest = run.group(5) is not None
    return dict(particles=int(head.group(1)), ndim=int(head.group(2)), steps=int(run.group(1)),
                run_s=float(run.group(2)), first_chunk_steps=int(run.group(3)), first_chunk_s=float(run.group(4)),
                rest_steps=int(run.group(5)) if rest else None, rest_s=float(run.group(6)) if rest else None,
                ns_per_particle_step=float(run.group(7)) if rest else None)


def parse_ndspmhd_output(text: str) -> dict:
    """ndspmhd's step-loop timer and its last status line: the loop's CPU seconds, the
    steps, the particles (ghosts not counted), the final time, and the loop's ns per
    particle-step; ValueError naming what is missing."""
    timer, status = ND_TIMER.search(text), ND_STATUS.findall(text)
    if timer is None:
        raise ValueError("ndspmhd output: no 'Total cpu time : ...s' line")
    if not status:
        raise ValueError("ndspmhd output: no '| t = ... | step = ... | npart = ...' status line")
    t, steps, npart = status[-1]
    loop_s, steps, npart = float(timer.group(1)), int(steps), int(npart)
    return dict(loop_cpu_s=loop_s, steps=steps, particles=npart, time=float(t),
                ns_per_particle_step=1e9 * loop_s / (steps * npart))


def fortran_records(data: bytes) -> list:
    """The records of a Fortran unformatted sequential file (gfortran: a 4-byte
    little-endian length before and after each record); ValueError where the markers
    disagree."""
    out, i = [], 0
    while i < len(data):
        n = int(np.frombuffer(data, "<i4", 1, i)[0])
        end = int(np.frombuffer(data, "<i4", 1, i + 4 + n)[0]) if i + 8 + n <= len(data) else -1
        if end != n:
            raise ValueError(f"not a Fortran unformatted file: record at byte {i} of length {n} ends with {end}")
        out.append(data[i + 4:i + 4 + n])
        i += n + 8
    return out


def read_ndspmhd_dump(path) -> dict:
    """Time, x, v (3), h, ρ, u, m and, for MHD, B (3) of an ndspmhd dump (double
    precision): the header record (t as float64, then npart and nprint as int32, then
    γ, h_fact, ndim, ndimV), then one record per column in the order x (ndim), v (ndimV),
    h, ρ, u, m, and for MHD α (3) and B (ndimV)."""
    recs = fortran_records(Path(path).read_bytes())
    head = recs[0]
    t = float(np.frombuffer(head, "<f8", 1, 0)[0])
    npart, nprint = (int(v) for v in np.frombuffer(head, "<i4", 2, 8))
    ndim, ndimv, _, iformat = (int(v) for v in np.frombuffer(head, "<i4", 4, 32))
    k = ndim + ndimv
    used = k + 4 + (3 + ndimv if iformat == 2 else 0)
    if len(recs) < 1 + used or any(len(r) != 8 * nprint for r in recs[1:1 + used]):
        raise ValueError(f"{path}: the first {used} columns do not each hold {nprint} float64 values")
    cols = [np.frombuffer(r, "<f8") for r in recs[1:1 + used]]
    out = dict(time=t, npart=npart, x=cols[0], v=np.stack(cols[ndim:k]), h=cols[k], rho=cols[k + 1],
               u=cols[k + 2], m=cols[k + 3])
    if iformat == 2:   # MHD: alpha (3), then B (ndimV)
        out["B"] = np.stack(cols[k + 7:k + 7 + ndimv])
    return out


def ndspmhd_settings(scene) -> dict:
    """The values of :data:`ND_KEYS` for the spmhd shock-tube ``scene``; ValueError for a
    scene that ndspmhd's 1D shock setup cannot take."""
    c, p, m = scene.config, scene.params, scene.meta
    v = m["values"]
    if c.ndim != 1 or c.kernel != "m4" or c.induction != "B/rho" or c.viscosity != "morris_monaghan":
        raise ValueError("small_n: the ndspmhd input is written for 1D tubes with the M4 kernel, B/rho induction "
                         "and the viscosity switch only")
    if (float(v["x_min"]), float(v["x_max"]), float(v["x_interface"])) != (-0.5, 0.5, 0.0):
        raise ValueError("small_n: ndspmhd's setup_shockND fixes the tube to [-0.5, 0.5] with the interface at 0")
    if not (c.mhd and c.resistivity == "price2018" and c.conductivity):
        raise ValueError("small_n: the matched input needs an MHD tube with price2018 resistivity and conductivity")
    f = lambda q: float(np.asarray(q))
    return dict(psep=(m["x_interface"] - m["x_min"]) / int(v["nx"]), tmax=m["t_end"], tout=m["t_end"],
                C_cour=c.C_cour, C_force=c.C_force, idumpghost=0, hfact=f(p.hfact), tolh=c.h_tol, ikernel=0,
                iener=2, gamma=f(p.gamma), iav=2, alphamin=f(p.alpha_min), beta=f(p.beta_av),
                avdecayconst=f(p.av_decay), iavlim=2, alphaumin=f(p.alpha_u), iavlimu=0,
                alphaBmin=f(p.alpha_B), iavlimB=0, imhd=1, imagforce=2, idivbzero=2 if c.cleaning else 0,
                psidecayfact=f(p.sigma_clean))


def shk_file(left, right) -> str:
    """setup_shockND's ``.shk`` file: ρ, P, v_x, v_y, v_z (left, right), B_x, B_y, B_z."""
    rows = [(left.rho, right.rho), (left.P, right.P), (left.vx, right.vx), (left.vy, right.vy),
            (left.vz, right.vz), (left.Bx,), (left.By, right.By), (left.Bz, right.Bz)]
    return "".join(" ".join(repr(float(a)) for a in r) + "\n" for r in rows)


def set_input_values(text: str, values: dict) -> str:
    """ndspmhd's input file ``text`` (``name = value ! comment`` lines) with the values of
    ``values``; ValueError naming a key the file does not hold."""
    for key, value in values.items():
        pat = re.compile(rf"^(\s*{re.escape(key)}\s*=\s*)\S+", re.M)
        if not pat.search(text):
            raise ValueError(f"ndspmhd input: no key {key!r} in the default input file")
        value = repr(float(value)) if isinstance(value, float) else str(value)
        text = pat.sub(lambda mt: mt.group(1) + value, text, count=1)
    return text


def write_ndspmhd_input(binary, folder: Path, name: str, scene) -> dict:
    """``<name>.in`` (ndspmhd's own default file, written by the binary, with the matched
    values) and ``<name>.shk`` in ``folder``, and the same as ``<name>setup.in`` with
    ``nmax = 0`` (the set-up and the first dump without a step); returns the values set."""
    folder.mkdir(parents=True, exist_ok=True)
    infile = folder / f"{name}.in"
    infile.unlink(missing_ok=True)
    subprocess.run([str(binary), infile.name], input="y\n", cwd=folder, capture_output=True, text=True)
    if not infile.exists():
        raise SystemExit(f"small_n: {binary} did not write its default input file {infile}")
    values = ndspmhd_settings(scene)
    text = set_input_values(infile.read_text(), values)
    infile.write_text(text)
    (folder / f"{name}setup.in").write_text(set_input_values(text, dict(nmax=0)))
    for stem in (name, f"{name}setup"):
        (folder / f"{stem}.shk").write_text(shk_file(scene.meta["left"], scene.meta["right"]))
    return values


def timed(cmd, cwd, env=None) -> tuple:
    """(completed process, wall seconds, CPU seconds of the child, all threads)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if res.returncode != 0:
        print(res.stdout[-2000:], res.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"small_n: {' '.join(map(str, cmd[:4]))} ... failed (exit {res.returncode})")
    return res, wall, cpu


def l1_of(x, fields: dict, reference: dict) -> dict:
    from spmhd_jax.diagnostics import l1_error

    return {k: l1_error(x, q, reference["x"], reference[k], (-0.4, 0.4)) for k, q in fields.items()}


def spmhd_round(args, cache: Path, out: Path) -> dict:
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache))
    env.pop("SPMHD_JAX_CACHE", None)
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "spmhd_jax.cli", "run", "shocktube", "--set", f"preset={args.preset}",
           "--set", f"nx={args.nx}", "--out", str(out)]
    res, wall, cpu = timed(cmd, ROOT, env)
    row = parse_spmhd_output(res.stdout)
    tables = list(out.glob("shocktube_*.json"))
    if len(tables) != 1:
        raise SystemExit(f"small_n: spmhd wrote {len(tables)} tables in {out}, expected one")
    row.update(wall_s=wall, cpu_s=cpu, L1=json.loads(tables[0].read_text())["L1"])
    return row


def ndspmhd_round(binary, folder: Path, name: str, reference: dict) -> dict:
    for old in folder.glob(f"{name}_*.dat"):
        old.unlink()
    _, setup_wall, _ = timed([str(binary), f"{name}setup.in"], folder)
    res, wall, cpu = timed([str(binary), f"{name}.in"], folder)
    row = parse_ndspmhd_output(res.stdout + res.stderr)
    # the step loop in wall time: the whole run less the set-up-only run of the same round
    row["setup_only_wall_s"] = setup_wall
    row["wall_ns_per_particle_step"] = 1e9 * (wall - setup_wall) / (row["steps"] * row["particles"])
    dump = read_ndspmhd_dump(sorted(folder.glob(f"{name}_*.dat"))[-1])
    if abs(dump["time"] - row["time"]) > 1e-6 * max(1.0, row["time"]):
        raise SystemExit(f"small_n: ndspmhd's last dump is at t = {dump['time']}, its run ended at {row['time']}")
    fields = dict(rho=dump["rho"], vx=dump["v"][0], vy=dump["v"][1], By=dump["B"][1])
    row.update(wall_s=wall, cpu_s=cpu, L1=l1_of(dump["x"], fields, reference))
    return row


def profile_run(args, cache: Path, out: Path) -> dict:
    """One warm-cache ``spmhd run`` under :data:`PROFILER`: its phases (wall and CPU
    seconds, nested ones made exclusive), JAX's compile events per phase, and the
    process's start-up and exit (the wall time outside the child's own clock)."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache))
    env.pop("SPMHD_JAX_CACHE", None)
    shutil.rmtree(out, ignore_errors=True)
    argv = ["run", "shocktube", "--set", f"preset={args.preset}", "--set", f"nx={args.nx}", "--out", str(out)]
    launched = time.time()
    res, wall, cpu = timed([sys.executable, "-c", PROFILER, json.dumps(argv)], ROOT, env)
    ended = time.time()
    rep = json.loads(res.stdout.strip().splitlines()[-1])
    if rep["code"] != 0:
        raise SystemExit(f"small_n: the profiled run exited with {rep['code']}")
    total = {}
    for ph in rep["phases"]:
        t = total.setdefault(ph["name"], [0.0, 0.0])
        t[0] += ph["wall_s"]
        t[1] += ph["cpu_s"]
    get = lambda k: total.get(k, [0.0, 0.0])
    minus = lambda a, *bs: [a[i] - sum(b[i] for b in bs) for i in (0, 1)]
    run_parts = ["integrate.prepare: neighbour list, density, first rates (trace, compile/load, run)",
                 "the chunk program (trace, lower, compile/load)", "first chunk, run", "the other chunks, run",
                 "carry put in id order"]
    fig_parts = ["figure: L1 errors", "figure: draw and save the picture"]
    top = ["make_scene (the setup, the Config)", "size and time estimate (sizing)", "driver.run (all)", "to_host",
           "figure (all)"]
    # the wall time before the child's first line and after its last; the CPU time outside
    # its own clock is not split between the two
    outside_cpu = cpu - rep["inside_cpu_s"]
    rows = {"python start-up (to the first line)": [rep["start_epoch"] - launched, None],
            "process exit (after the last line)": [ended - rep["end_epoch"], outside_cpu]}
    for k in ("import jax", "import spmhd_jax and the CLI",
              "import matplotlib (spmhd_jax.plot, imported by the figure)", top[0], top[1]):
        rows[k] = get(k)
    for k in run_parts:
        rows[k] = get(k)
    rows["driver.run: checks, hooks, snapshots between chunks"] = minus(get(top[2]), *map(get, run_parts))
    rows["to_host"] = get("to_host")
    for k in fig_parts:
        rows[k] = get(k)
    rows["figure: the rest (reference, layout)"] = minus(get(top[4]), *map(get, fig_parts))
    rows["CLI: the rest (timing lines, JSON table, file modes)"] = minus(get("cli.main (all)"), *map(get, top))
    return dict(process_wall_s=wall, process_cpu_s=cpu,
                phases={k: dict(wall_s=v[0], cpu_s=v[1]) for k, v in rows.items()}, events=rep["events"])


def profile(args) -> int:
    """``--profile``: where the warm-cache process's time goes (:func:`profile_run`,
    ``--rounds`` times, the median of each phase)."""
    work = Path(args.work or tempfile.mkdtemp(prefix="small_n_profile_"))
    warm = work / "cache_warm"
    load_before = os.getloadavg()
    spmhd_round(args, warm, work / "out")        # fills the warm cache (untimed)
    runs = [profile_run(args, warm, work / "out") for _ in range(args.rounds)]
    load_after = os.getloadavg()
    med = lambda xs: None if None in xs else statistics.median(xs)
    names = list(runs[0]["phases"])
    table = {k: dict(wall_s=med([r["phases"][k]["wall_s"] for r in runs]),
                     cpu_s=med([r["phases"][k]["cpu_s"] for r in runs])) for k in names}
    walls = [r["process_wall_s"] for r in runs]
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}; {args.rounds} profiled runs, "
          f"whole process {med(walls):.2f} s median ({min(walls):.2f} min)")
    print(f"{'phase (medians; the CPU time outside the child clock is on the exit row)':84} {'wall s':>7} "
          f"{'CPU s':>7}")
    for k in names:
        cpu = table[k]["cpu_s"]
        print(f"{k:84} {table[k]['wall_s']:>7.3f} {'' if cpu is None else f'{cpu:.3f}':>7}")
    print(f"{'sum of the phases':84} {sum(v['wall_s'] for v in table.values()):>7.3f}")
    print("\nJAX compile events per phase (last run): trace, lower to MLIR, XLA compile or cache load (count); "
          "cache hits: retrieval s (count)")
    for k, ev in runs[-1]["events"].items():
        print(f"  {k}: trace {ev.get('jaxpr_trace_duration', 0):.3f} ({ev.get('jaxpr_trace_duration_count', 0)}), "
              f"lower {ev.get('jaxpr_to_mlir_module_duration', 0):.3f}, "
              f"compile/load {ev.get('backend_compile_duration', 0):.3f} "
              f"({ev.get('backend_compile_duration_count', 0)}); cache hits "
              f"{ev.get('cache_retrieval_time_sec', 0):.3f} ({ev.get('cache_retrieval_time_sec_count', 0)})")
    write_results("small_n_profile", dict(preset=args.preset, nx=args.nx, rounds=args.rounds,
                                          load_average=dict(before=load_before, after=load_after),
                                          median=table, runs=runs))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def summary(values) -> dict:
    return dict(median=statistics.median(values), min=min(values))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ndspmhd", help="the 1D ndspmhd binary (1DSPMHD built with setup_shockND)")
    ap.add_argument("--profile", action="store_true",
                    help="instead: where the warm-cache spmhd process's time goes, --rounds profiled runs")
    ap.add_argument("--preset", default="brio-wu", help="an MHD shock-tube preset with a shipped reference")
    ap.add_argument("--nx", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--work", help="folder for the runs (default: a temporary one, removed at the end)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.nx < 4:
        ap.error("--rounds must be >= 1 and --nx >= 4")
    if args.profile:
        return profile(args)
    if args.ndspmhd is None:
        ap.error("--ndspmhd PATH is needed (or --profile)")
    binary = Path(args.ndspmhd).resolve()
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        ap.error(f"--ndspmhd {args.ndspmhd}: not an executable file")

    from spmhd_jax import setups
    from spmhd_jax.setups import shocktube_scene

    scene = setups.make_scene("shocktube", preset=args.preset, nx=args.nx)
    ref_name, reason = shocktube_scene.find_reference(scene, scene.meta["t_end"])
    if ref_name is None:
        ap.error(f"--preset {args.preset}: {reason}")
    reference = shocktube_scene.load_reference(ref_name)

    work = Path(args.work or tempfile.mkdtemp(prefix="small_n_"))
    nd_dir, name = work / "ndspmhd", args.preset.replace("-", "")
    nd_values = write_ndspmhd_input(binary, nd_dir, name, scene)
    warm = work / "cache_warm"
    load_before = os.getloadavg()
    print(f"load average before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}", flush=True)
    spmhd_round(args, warm, work / "out")        # fills the warm cache (untimed)
    ndspmhd_round(binary, nd_dir, name, reference)
    rows = dict(warm=[], cold=[], ndspmhd=[])
    for r in range(args.rounds):
        rows["warm"].append(spmhd_round(args, warm, work / "out"))
        cold = Path(tempfile.mkdtemp(prefix="cache_cold_", dir=work))
        rows["cold"].append(spmhd_round(args, cold, work / "out"))
        shutil.rmtree(cold)
        rows["ndspmhd"].append(ndspmhd_round(binary, nd_dir, name, reference))
        w, c, n = (rows[k][-1] for k in ("warm", "cold", "ndspmhd"))
        print(f"round {r + 1}: whole process warm {w['wall_s']:.2f} s, cold {c['wall_s']:.2f} s, ndspmhd "
              f"{n['wall_s']:.3f} s; step loop spmhd {w['ns_per_particle_step']:.0f} / {c['ns_per_particle_step']:.0f} "
              f"ns, ndspmhd {n['ns_per_particle_step']:.0f} ns per particle-step", flush=True)
    load_after = os.getloadavg()
    print(f"load average after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")

    stats = {}
    for k, rs in rows.items():
        stats[k] = dict(wall_s=summary([x["wall_s"] for x in rs]), cpu_s=summary([x["cpu_s"] for x in rs]),
                        ns_per_particle_step=summary([x["ns_per_particle_step"] for x in rs]),
                        steps=rs[-1]["steps"], particles=rs[-1]["particles"], L1=rs[-1]["L1"])
    nd = stats["ndspmhd"]
    nd["wall_ns_per_particle_step"] = summary([x["wall_ns_per_particle_step"] for x in rows["ndspmhd"]])
    nd["setup_only_wall_s"] = summary([x["setup_only_wall_s"] for x in rows["ndspmhd"]])
    loop = summary([x["ns_per_particle_step"] for x in rows["warm"] + rows["cold"]])
    stats["spmhd_step_loop"] = dict(ns_per_particle_step=loop)
    ratio = lambda a, b: dict(median=a["median"] / b["median"], min=a["min"] / b["min"])
    ratios = dict(step_loop_over_ndspmhd_cpu_timer=ratio(loop, nd["ns_per_particle_step"]),
                  step_loop_over_ndspmhd_wall=ratio(loop, nd["wall_ns_per_particle_step"]),
                  whole_process_warm=ratio(stats["warm"]["wall_s"], nd["wall_s"]),
                  whole_process_cold=ratio(stats["cold"]["wall_s"], nd["wall_s"]),
                  L1_rho=stats["warm"]["L1"]["rho"] / nd["L1"]["rho"])

    fmt = lambda s, p: f"{s['median']:.{p}f} / {s['min']:.{p}f}"
    w, c = stats["warm"], stats["cold"]
    print(f"\n{args.preset}, nx = {args.nx}, {args.rounds} rounds: median / min")
    print(f"{'':34} {'spmhd warm':>16} {'spmhd cold':>16} {'ndspmhd':>16}")
    print(f"{'whole process, wall s':34} {fmt(w['wall_s'], 2):>16} {fmt(c['wall_s'], 2):>16} "
          f"{fmt(nd['wall_s'], 3):>16}")
    print(f"{'whole process, CPU s':34} {fmt(w['cpu_s'], 2):>16} {fmt(c['cpu_s'], 2):>16} {fmt(nd['cpu_s'], 3):>16}")
    print(f"{'step loop, ns/particle-step':34} {fmt(w['ns_per_particle_step'], 0):>16} "
          f"{fmt(c['ns_per_particle_step'], 0):>16} {fmt(nd['ns_per_particle_step'], 0):>16} (ndspmhd: its CPU timer)")
    print(f"{'':34} {'':>16} {'':>16} {fmt(nd['wall_ns_per_particle_step'], 0):>16} (ndspmhd: wall less set-up)")
    print(f"{'steps x particles':34} {w['steps']:>9} x {w['particles']:<4} {c['steps']:>9} x {c['particles']:<4} "
          f"{nd['steps']:>9} x {nd['particles']:<4}")
    print(f"{'L1(rho)':34} {w['L1']['rho']:>16.5f} {c['L1']['rho']:>16.5f} {nd['L1']['rho']:>16.5f}")
    print("spmhd / ndspmhd: step loop " + fmt(ratios["step_loop_over_ndspmhd_cpu_timer"], 2)
          + " (its CPU timer), " + fmt(ratios["step_loop_over_ndspmhd_wall"], 2) + " (its wall less set-up); "
          + "whole process warm " + fmt(ratios["whole_process_warm"], 1) + ", cold "
          + fmt(ratios["whole_process_cold"], 1) + f"; L1(rho) {ratios['L1_rho']:.2f}")
    write_results("small_n", dict(
        preset=args.preset, nx=args.nx, rounds=args.rounds, reference=ref_name,
        command=f"spmhd run shocktube --set preset={args.preset} --set nx={args.nx} --out TMP",
        ndspmhd=dict(binary=str(binary), input=nd_values, keys=ND_KEYS), unmatched=UNMATCHED,
        load_average=dict(before=load_before, after=load_after), stats=stats, ratios=ratios, rounds_rows=rows),
        argv)
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
