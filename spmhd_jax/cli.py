"""Command line: ``spmhd list [SETUP | options]``,
``spmhd run SETUP --set key=value ... --t-end T --out DIR``,
``spmhd restart SNAPSHOT --t-end T [--out DIR]`` and ``spmhd plot SNAPSHOT [FIELD] [--out PNG]``.

``--set`` takes a setup key, or any Config option or Params parameter by its name
(``spmhd list options``), the string converted by the option's declared kind.  A name
that is both a setup key and an option is the setup key (the setup then sets the
Config itself).  The scene is built from the setup keys, then the Config options are
applied (``Config.replace``, with Config's own checks) and the Params rebuilt for the new
Config with the parameters given (``apply_options``).

Before anything is allocated, a run is estimated (``spmhd_jax.sizing``): one whose
particles would not fit in the machine's available memory is refused in one line (the
particle count, the estimate, the limit); one estimated to take more than an hour is
confirmed first: the question is asked on a terminal, ``--yes`` skips it, and without a
terminal (a batch job, a pipe) the run is refused in one line unless ``--yes`` is given.

A failure prints one line ``spmhd: ...`` and exits with 2 (bad input, checked before
compiling where it can be) or 1 (a run stopped by a failed check: the Status and the
last good snapshot); ``--debug`` shows the exception instead.  The files written are
made readable by all (mode 0644).
"""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from .carry import SimulationError
from .devices import MIN_PARTICLES_PER_DEVICE, choose, cores, initialize, to_host, use_cpu_devices, writes
from .driver import DIVB_LIMIT, Hook, RunInterrupted, SnapshotWriteError


def _parse_sets(pairs):
    out = {}
    for item in pairs or ():
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def split_sets(setup: str, sets: dict):
    """``sets`` (key -> string) as (setup keys, Config changes, Params changes), the
    option values converted by their declared kind; an unknown key raises a one-line
    ValueError with the close matches."""
    from . import setups
    from .config import CONFIG_OPTIONS, PARAM_OPTIONS
    from .options import parse

    if setup not in setups.SETUPS:
        near = difflib.get_close_matches(setup, setups.SETUPS)
        raise ValueError(f"unknown setup {setup!r}" + (f"; close matches: {', '.join(near)}" if near else "")
                         + f"; available: {', '.join(setups.SETUPS)}")
    keys = setups.SETUPS[setup].defaults
    setup_sets, config, params = {}, {}, {}
    for k, v in sets.items():
        if k in keys:
            setup_sets[k] = v
        elif k in CONFIG_OPTIONS:
            config[k] = parse(CONFIG_OPTIONS[k], v)
        elif k in PARAM_OPTIONS:
            params[k] = parse(PARAM_OPTIONS[k], v)
        else:
            near = difflib.get_close_matches(k, [*keys, *CONFIG_OPTIONS, *PARAM_OPTIONS])
            raise ValueError(f"{setup}: unknown key {k!r}; "
                             + (f"close matches: {', '.join(near)}" if near else "no close match")
                             + f" (spmhd list {setup}; spmhd list options)")
    return setup_sets, config, params


def apply_options(scene, config: dict, params: dict):
    """``scene`` with the Config options ``config`` and the Params ``params`` applied.

    The Params are rebuilt for the new Config from the scene's values; a parameter whose
    default depends on the Config (hfact on the kernel, alpha_min on the viscosity) and
    that the scene has at the old Config's default takes the new Config's default;
    ``params`` win over both."""
    from .config import PARAM_OPTIONS, default_params
    from .options import Derived

    if not config and not params:
        return scene
    old, new = scene.config, scene.config.replace(**config)
    values = {}
    for name, opt in PARAM_OPTIONS.items():
        v = getattr(scene.params, name)
        if isinstance(opt.default, Derived) and np.array_equal(v, opt.default_for(old)):
            v = opt.default_for(new)
        values[name] = v
    return dataclasses.replace(scene, config=new, params=default_params(new, **(values | params)))


def scene_from_sets(setup: str, pairs, t_end=None):
    """The scene ``spmhd run SETUP --set ...`` runs, from the ``key=value`` strings ``pairs``;
    ``t_end`` (``--t-end``) is passed to setups that check the time they are built for
    (the shock tube: signals from its far interface)."""
    from . import setups

    setup_sets, config, params = split_sets(setup, _parse_sets(pairs))
    if t_end is not None and "t_end" in getattr(setups.SETUPS.get(setup), "defaults", {}):
        setup_sets["t_end"] = t_end
    return apply_options(setups.make_scene(setup, **setup_sets), config, params)


def _type_name(default) -> str:
    return "float" if default is None else type(default).__name__   # None: a float chosen by the setup


def _list(what) -> int:
    from . import setups
    from .config import CONFIG_OPTIONS, PARAM_OPTIONS
    from .options import describe

    if what == "options":
        for title, opts in (("Config options (static)", CONFIG_OPTIONS), ("Params parameters", PARAM_OPTIONS)):
            print(f"{title}:")
            for opt in opts.values():
                print(f"    {describe(opt)}")
        return 0
    if what is not None and what not in setups.SETUPS:
        near = difflib.get_close_matches(what, [*setups.SETUPS, "options"])
        print(f"spmhd: nothing called {what!r} to list" + (f"; close matches: {', '.join(near)}" if near else "")
              + f"; choose a setup ({', '.join(setups.SETUPS)}) or 'options'", file=sys.stderr)
        return 2
    for name, spec in setups.SETUPS.items():
        if what in (None, name):
            print(f"{name}: {spec.description}")
            print(f"    t_end = {spec.t_end}")
            for k, v in spec.defaults.items():
                print(f"    {k}: {_type_name(v)} = {v!r}")
    print("Any Config option or Params parameter may also be set (spmhd list options).")
    return 0


class CLIError(ValueError):
    """Bad command-line input: printed as one line ``spmhd: ...``, exit status 2."""


class StartRow(Hook):
    """``row``: the ``diagnostics.summary`` of the carry the run starts from, so that the
    history's time series begin at the start time."""

    keeps_carry = False

    def init(self, carry, scene):
        from . import diagnostics

        self.row = diagnostics.summary(carry, scene)


class ChunkTimer(Hook):
    """Wall-clock times at ``init`` and after each chunk: ``first`` is the first chunk's
    time (it includes compiling the chunk), ``rest`` and ``rest_steps`` the time and
    steps of the chunks after it."""

    keeps_carry = False

    def init(self, carry, scene):
        self.t0, self.steps0 = time.perf_counter(), int(carry.n_steps)
        self.first = self.t1 = None
        self.steps1 = self.steps = self.steps0

    def after_chunk(self, carry, scene):
        now, self.steps = time.perf_counter(), int(carry.n_steps)
        if self.first is None:
            self.first, self.t1, self.steps1 = now - self.t0, now, self.steps
        self.rest, self.rest_steps = now - self.t1, self.steps - self.steps1
        return carry


def _or_off(kind, auto: bool = False):
    """An argparse type: ``kind(text)``, or None for 'off' (and 'auto' for 'auto' if ``auto``)."""
    def parse(text):
        if text == "off" or (auto and text == "auto"):
            return None if text == "off" else text
        return kind(text)

    parse.__name__ = kind.__name__   # argparse names the type in its error message
    return parse


def _positive_time(name, value) -> float:
    if not np.isfinite(value) or value <= 0:
        raise CLIError(f"{name} {value!r}: need a finite time > 0")
    return float(value)


def snapshot_times(t0, t_end, snapshots, every):
    """The intermediate snapshot times of ``--snapshots N`` (N times evenly spaced in
    (t0, t_end)) or ``--snapshot-every DT`` (t0 + DT, t0 + 2 DT, ... before t_end)."""
    if snapshots and every is not None:
        raise CLIError("--snapshots and --snapshot-every: give one of them")
    if every is not None:
        every = _positive_time("--snapshot-every", every)
        return [t0 + k * every for k in range(1, int(np.ceil((t_end - t0) / every))) if t0 + k * every < t_end]
    if snapshots < 0:
        raise CLIError(f"--snapshots {snapshots}: need a count >= 0")
    return [t0 + (t_end - t0) * (i + 1) / (snapshots + 1) for i in range(snapshots)]


def chunk_steps(carry, t_end, every):
    """``--diagnostics-every N``: N; by default 50 steps, fewer where the run would take
    fewer than 500 steps at its initial Δt, so that its history has about ten rows."""
    if every is not None:
        if every < 1:
            raise CLIError(f"--diagnostics-every {every}: need a step count >= 1")
        return every
    estimate = (t_end - float(carry.state.time)) / max(float(carry.dt), 1e-300)
    return int(max(1, min(50, estimate // 10)))


def _check_advancing(args) -> None:
    """The snapshot, diagnostics and device options checked before anything is compiled;
    the CPU devices exposed (one per core, or ``--devices``) while JAX has not started."""
    if args.devices is not None and args.devices < 1:
        raise CLIError(f"--devices {args.devices}: must be >= 1")
    processes = 1
    given = [v is not None for v in (args.coordinator, args.num_processes, args.process_id)]
    if any(given):
        if not all(given):
            raise CLIError("--coordinator, --num-processes and --process-id go together")
        try:
            initialize(args.coordinator, args.num_processes, args.process_id)
        except ValueError as err:
            raise CLIError(f"--{str(err).replace('_', '-')}") from None
        processes = args.num_processes
    try:
        # the local devices: --devices counts them over all processes
        use_cpu_devices(max(1, (args.devices or cores()) // processes))
    except RuntimeError:   # JAX already started (spmhd called in-process): its devices are used
        if args.devices is not None and args.devices > len(jax.devices()):
            raise CLIError(f"--devices {args.devices}: JAX has already started with {len(jax.devices())} "
                           "device(s)") from None
    snapshot_times(0.0, 1.0, args.snapshots, args.snapshot_every)
    if args.diagnostics_every is not None:
        chunk_steps(None, 1.0, args.diagnostics_every)


def confirm_long_run(scene, t_end, yes: bool, dt=None) -> float:
    """The run of ``scene`` to ``t_end`` checked against the available memory and, where
    its estimated time (``sizing.estimate_run``; ``dt``: the carry's next Δt where known)
    exceeds ``sizing.LONG_RUN_S``, confirmed: asked on a terminal unless ``yes``, refused
    in one line (CLIError) without a terminal or on several processes unless ``yes``.
    Returns the estimated seconds."""
    from . import sizing

    size = sizing.scene_size(scene)
    try:
        sizing.check_memory(size, "run")
    except ValueError as err:
        raise CLIError(str(err)) from None
    est = sizing.estimate_run(scene, t_end, dt)
    if est["seconds"] <= sizing.LONG_RUN_S or yes:
        return est["seconds"]
    line = (f"{sizing.count(size.n)} particles ({size.kind}) for about {est['steps']:.3g} steps to t = {t_end:g} would take "
            f"about {sizing.duration(est['seconds'])} (a rough estimate: "
            f"{sizing.NS_PER_PARTICLE_STEP[size.ndim, size.mhd]:.0f} ns per particle-step)")
    try:
        terminal = sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):   # replaced or closed
        terminal = False
    if not terminal or jax.process_count() > 1:
        raise CLIError(f"{line}; pass --yes to run it")
    try:
        answer = input(f"spmhd: {line}; run it? [y/N] ")
    except EOFError:
        answer = ""
    if answer.strip().lower() not in ("y", "yes"):
        raise CLIError("not run: the long run was not confirmed (--yes runs it without asking)")
    return est["seconds"]


# without --checkpoint-every, a run estimated to take longer than CHECKPOINTS_AFTER_S
# writes a restart snapshot every CHECKPOINT_EVERY_MIN minutes
CHECKPOINTS_AFTER_S = 300.0
CHECKPOINT_EVERY_MIN = 10.0


def default_checkpoints(args, seconds: float) -> None:
    """``args.checkpoint_every`` set to ``CHECKPOINT_EVERY_MIN`` where it was not given and
    the run is estimated at more than ``CHECKPOINTS_AFTER_S``; 'off' (None) turns them off."""
    if args.checkpoint_every == "auto":
        args.checkpoint_every = CHECKPOINT_EVERY_MIN if seconds > CHECKPOINTS_AFTER_S else None


def _out_dir(path, warn: bool = True) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CLIError(f"--out {out}: cannot create the folder ({err.strerror or err})") from None
    old = sorted(out.glob("snap_*.npz"))
    if old and warn:
        print(f"spmhd: warning: {out} already holds {len(old)} snapshot(s) (snap_*.npz) from an earlier run; "
              "those this run writes are replaced, the others stay", file=sys.stderr)
    return out


def _readable(paths) -> None:
    for p in paths:
        if p is not None and os.path.exists(p):
            os.chmod(p, 0o644)


def output_name(scene, setup: str) -> str:
    """The stem of the picture and table: the setup, and its preset where it has one
    (``shocktube_sod``)."""
    preset = scene.meta.get("values", {}).get("preset") if isinstance(scene.meta, dict) else None
    return setup if preset is None else f"{setup}_{preset}"


def _advance(go, scene, t_end, out, args, name, label):
    """``go(**run_kwargs)``: ``driver.run`` of ``scene`` or ``driver.restart`` to
    ``t_end``, with the snapshot, diagnostics and timing options in ``args``;
    prints the timings, writes the picture and table named ``name``; returns 0."""
    from . import setups

    t0 = float(scene.state.time)
    times = snapshot_times(t0, t_end, args.snapshots, args.snapshot_every)
    steps = lambda carry: chunk_steps(carry, t_end, args.diagnostics_every)
    start, timer = StartRow(), ChunkTimer()
    try:
        n_devices = choose(scene.state.n, args.devices)
    except ValueError as err:
        raise CLIError(f"--devices {args.devices}: {str(err).removeprefix('devices: ')}") from None
    on = f" on {n_devices} devices" if n_devices > 1 else ""
    print(f"spmhd: {label} with {scene.state.n} particles in {scene.config.ndim}D to t = {t_end}{on}")
    try:
        result = go(progress=args.progress, snapshot_times=times, out_dir=out, chunk_steps=steps,
                    hooks=[timer, start], checkpoint_every=args.checkpoint_every, divb_limit=args.divb_limit,
                    devices=n_devices, snapshot_fields=args.snapshot_fields, compress_snapshots=args.compress)
    except SimulationError as err:
        _readable([err.snapshot])
        raise
    result.history.insert(0, start.row)
    result = dataclasses.replace(result, carry=to_host(result.carry))   # every process: a collective
    if not writes():   # on several processes, process 0 reports and writes the picture
        return 0
    _readable(result.snapshots)
    n = scene.state.n
    rest = (f"; then {timer.rest_steps} steps in {timer.rest:.2f} s, "
            f"{1e9 * timer.rest / (timer.rest_steps * n):.0f} ns per particle-step" if timer.rest_steps else "")
    print(f"spmhd: {timer.steps - timer.steps0} steps in {result.wall_time:.1f} s: first chunk "
          f"({timer.steps1 - timer.steps0} steps, incl. compiling) {timer.first:.2f} s{rest}")
    spec = setups.SETUPS.get(scene.meta.get("setup")) if isinstance(scene.meta, dict) else None
    written = list(result.snapshots)
    png = out / f"{name}.png"
    if spec is not None:
        table = spec.figure(result, scene, png)
        written.append(png)
        if table:
            print(json.dumps(table, indent=2))
            (out / f"{name}.json").write_text(json.dumps(table, indent=2))
            written.append(out / f"{name}.json")
        _readable(written)
        print(f"spmhd: snapshots in {out}/, picture: {png}")
    else:
        print(f"spmhd: snapshots in {out}/")
    return 0


def _run(args) -> int:
    from . import driver, setups

    _check_advancing(args)
    t_end = None if args.t_end is None else _positive_time("--t-end", args.t_end)
    try:
        scene = scene_from_sets(args.setup, args.set, t_end)
    except ValueError as err:
        raise CLIError(str(err)) from None
    if args.dtype == "float32":
        import jax.numpy as jnp
        scene = scene.astype(jnp.float32)
    spec = setups.SETUPS[args.setup]
    if t_end is None:
        t_end = _positive_time("t_end", scene.meta.get("t_end", spec.t_end))
    default_checkpoints(args, confirm_long_run(scene, t_end, args.yes))
    out = _out_dir(args.out)
    return _advance(lambda **kw: driver.run(scene, t_end, **kw), scene, t_end, out,
                    args, output_name(scene, args.setup), args.setup)


def _restart(args) -> int:
    from . import driver, io

    _check_advancing(args)
    t_end = _positive_time("--t-end", args.t_end)
    snapshot = Path(args.snapshot)
    try:
        if snapshot.is_dir():   # a run's folder: its newest complete restart snapshot
            snapshot = driver.newest_restart(snapshot)
        scene, carry, _ = io.restart(snapshot)
    except (ValueError, FileNotFoundError) as err:
        raise CLIError(str(err)) from None
    if t_end <= float(scene.state.time):
        raise CLIError(f"--t-end {t_end}: the snapshot is at t = {float(scene.state.time)}; need a later time")
    default_checkpoints(args, confirm_long_run(scene, t_end, args.yes, dt=float(carry.dt)))
    del carry
    # continued in the snapshot's own folder, its run's snapshots are expected there
    out = _out_dir(snapshot.parent if args.out is None else args.out, warn=args.out is not None)
    setup = scene.meta.get("setup", "restart") if isinstance(scene.meta, dict) else "restart"
    return _advance(lambda **kw: driver.restart(snapshot, t_end, **kw), scene, t_end, out, args,
                    output_name(scene, setup), f"{setup} from {snapshot}")


def _plot(args) -> int:
    from . import io, plot

    try:
        snap = io.load_snapshot(args.snapshot)
    except (ValueError, FileNotFoundError) as err:
        raise CLIError(str(err)) from None
    stem = f"abs{args.field[1:-1]}" if args.field in ("|v|", "|B|") else args.field
    path = Path(args.out) if args.out else Path(args.snapshot).with_name(f"{Path(args.snapshot).stem}_{stem}.png")
    if path.is_dir():
        raise CLIError(f"--out {path}: is a folder; name the PNG file")
    if not path.parent.is_dir():
        raise CLIError(f"--out {path}: folder {path.parent} does not exist")
    try:
        if snap["x"].shape[1] == 1:
            a = io.snapshot_arrays(snap)
            q = plot.field_values(a, args.field)
            fig, ax = plot.plt.subplots(figsize=(6, 4))
            ax.plot(a["x"][:, 0], q, ".", ms=3)
            ax.set_xlabel("x")
            ax.set_ylabel(plot.field_label(args.field))
            ax.set_title(f"t = {a['time']:.3g}")
            ax.grid(True, alpha=0.3)
            fig.tight_layout()
            fig.savefig(path, dpi=120)
            plot.plt.close(fig)
        else:
            plot.cross_section(snap, args.field, path=path)
    except ValueError as err:
        raise CLIError(str(err)) from None
    except OSError as err:
        raise CLIError(f"--out {path}: cannot write ({err.strerror or err})") from None
    _readable([path])
    print(f"spmhd: {args.field} of {args.snapshot}: {path}")
    return 0


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line ``spmhd: ...`` (exit 2), like every other failure."""

    def error(self, message):
        print(f"spmhd: {message}", file=sys.stderr)
        raise SystemExit(2)


def argument_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="spmhd", description="Differentiable SPMHD in JAX")
    parser.add_argument("--version", action="version", version=f"spmhd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of a failure")
    sub = parser.add_subparsers(dest="command", required=True)
    debug = dict(action="store_true", default=argparse.SUPPRESS, help="show the traceback of a failure")
    p_list = sub.add_parser("list", help="show the setups and their keys, or the options")
    p_list.add_argument("what", nargs="?", default=None, help="a setup, or 'options' (Config and Params)")

    def advancing(p):
        p.add_argument("--snapshots", type=int, default=0, help="number of intermediate snapshots, evenly spaced")
        p.add_argument("--snapshot-every", type=float, default=None, metavar="DT",
                       help="an intermediate snapshot every DT of simulated time (instead of --snapshots)")
        p.add_argument("--snapshot-fields", choices=("full", "minimal"), default="full",
                       help="what the snapshots at the start and at the snapshot times hold: 'full' (default: "
                            "restart data included) or 'minimal' (x, v, B, rho, u, h, m, psi: enough to plot, "
                            "not to restart); snap_final.npz and the checkpoints are always complete")
        p.add_argument("--compress", action="store_true",
                       help="write every snapshot zip-compressed (smaller, slower to write)")
        p.add_argument("--diagnostics-every", type=int, default=None, metavar="N",
                       help="steps per chunk, after each of which a history row is taken "
                            "(default: 50, fewer for a short run so that it has about ten rows)")
        p.add_argument("--checkpoint-every", type=_or_off(float, auto=True), default="auto", metavar="MIN",
                       help="write a complete restart snapshot (checkpoint.npz, the one before kept as "
                            "checkpoint_prev.npz) every MIN minutes of wall-clock time and at the end; 'off': "
                            f"none (default: every {CHECKPOINT_EVERY_MIN:g} for a run estimated at more than "
                            f"{CHECKPOINTS_AFTER_S / 60:g} minutes)")
        p.add_argument("--divb-limit", type=_or_off(float), default=DIVB_LIMIT, metavar="X",
                       help="stop when the mean h|div B|/|B| exceeds X; 'off': never (default: "
                            f"{DIVB_LIMIT:g}, as Phantom; no check for hydro or the potential forms of B)")
        p.add_argument("--devices", type=int, default=None, metavar="N",
                       help="devices to decompose the run over (default: one CPU device per core, or every "
                            f"GPU, down to {MIN_PARTICLES_PER_DEVICE} particles per device)")
        p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help="run as one of --num-processes processes (jax.distributed), process 0 at HOST:PORT")
        p.add_argument("--num-processes", type=int, default=None, metavar="N")
        p.add_argument("--process-id", type=int, default=None, metavar="I",
                       help="this process's index, 0 … N-1 (process 0 writes the snapshots and pictures)")
        p.add_argument("--progress", action="store_true", help="show a progress bar")
        p.add_argument("--yes", action="store_true",
                       help="run a run estimated to take more than an hour without asking")
        p.add_argument("--debug", **debug)

    p_run = sub.add_parser("run", help="run a setup, write snapshots and a PNG")
    p_run.add_argument("setup")
    p_run.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="setup key, Config option or Params parameter (repeatable)")
    p_run.add_argument("--t-end", type=float, default=None, help="end time (default: the setup's or preset's)")
    p_run.add_argument("--out", default="out", help="output folder (default: ./out)")
    p_run.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                       help="floating-point precision of the state and parameters (default: float64)")
    advancing(p_run)
    p_restart = sub.add_parser("restart", help="continue the run that wrote a snapshot")
    p_restart.add_argument("snapshot", help="a snapshot, or a run's folder: its newest complete restart "
                                            "snapshot (checkpoint, snapshot)")
    p_restart.add_argument("--t-end", type=float, required=True, help="end time")
    p_restart.add_argument("--out", default=None, help="output folder (default: the snapshot's)")
    advancing(p_restart)
    p_plot = sub.add_parser("plot", help="a map (2D, 3D: the mid-plane slice) or a profile (1D) of a snapshot")
    p_plot.add_argument("snapshot")
    p_plot.add_argument("field", nargs="?", default="rho", help="rho, P, u, h, vx, By, |B|, ... (default: rho)")
    p_plot.add_argument("--out", default=None, help="PNG path (default: beside the snapshot, SNAP_FIELD.png)")
    p_plot.add_argument("--debug", **debug)
    return parser


def main(argv=None):
    """``spmhd`` with the arguments ``argv``; returns the exit status: 0, 2 for bad
    input (one line ``spmhd: ...``), 1 for a run stopped by a failed check (one line
    with the status and the last good snapshot) or a snapshot that could not be written,
    128 + the signal for a run ended by SIGTERM (143) or SIGINT (130) after writing its
    restart snapshot.  ``--debug`` re-raises instead."""
    parser = argument_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:   # --version, --help, or a usage error (one line, exit 2)
        return exit_.code
    commands = {"list": lambda a: _list(a.what), "run": _run, "restart": _restart, "plot": _plot}
    try:
        return commands[args.command](args)
    except CLIError as err:
        if args.debug:
            raise
        print(f"spmhd: {err}", file=sys.stderr)
        return 2
    except SimulationError as err:
        if args.debug:
            raise
        print(f"spmhd: run stopped: {err}" + ("" if err.snapshot else "; no snapshot written"), file=sys.stderr)
        return 1
    except RunInterrupted as err:   # SIGTERM or SIGINT: the restart snapshot is written
        print(f"spmhd: {err}", file=sys.stderr)
        return 128 + int(err.signum)
    except SnapshotWriteError as err:   # the process ends: the state in memory is lost
        if args.debug:
            raise
        why = err.error.strerror or str(err.error)
        print(f"spmhd: run stopped: writing snapshot {err.path} failed ({why}); the earlier snapshots are intact: "
              f"free space (or choose another --out), then resume with: spmhd restart {Path(err.path).parent} "
              "--t-end T", file=sys.stderr)
        return 1
    except (ValueError, OSError) as err:
        if args.debug:
            raise
        print(f"spmhd: {str(err).splitlines()[0] if str(err) else type(err).__name__}", file=sys.stderr)
        return 2


def entry():
    """The ``spmhd`` command: ``main`` of the process's arguments.  A single process
    then ends at once (``os._exit``, after flushing its output), skipping the
    interpreter's teardown of JAX, numba and matplotlib (about 0.6 s); a process of a
    ``jax.distributed`` run exits normally, so that its exit handlers leave the run."""
    code = main()
    if "--coordinator" not in sys.argv[1:]:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0 if code is None else code if isinstance(code, int) else 1)
    return code


if __name__ == "__main__":
    raise SystemExit(entry())
