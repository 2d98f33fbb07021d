"""The Python driver: a run to ``t_end`` in compiled chunks, with hooks between them.

``run`` advances the scene chunk by chunk (``integrate.advance_in_place``, one program
per neighbour-list capacity), each chunk ending at the next snapshot time or ``t_end``
(reached exactly) or after ``chunk_steps`` steps.  A chunk that stops on a neighbour-list
overflow or a stale list is continued from its last good state with a reallocated list
(``integrate.reallocated``); any other failed check raises ``SimulationError``.

Around the chunks, hooks (``Hook``, modelled on diffrax's progress meters): ``init``
before the first chunk, ``after_chunk`` after every chunk that passed its checks (it
returns the carry the run continues from), ``close`` at the end, ``fail`` before a
``SimulationError``.  ``run`` builds them from its arguments and calls them in this
order: ``History`` (a ``diagnostics.summary`` row), ``Progress`` (a tqdm bar),
``Callback`` (``on_chunk``), the caller's ``hooks``, ``StepLimit`` (``max_steps``),
``Projection`` (``project_every``), ``Snapshots`` (``out_dir``: the snapshots at the
start and at the snapshot times, the final one, the last good state on failure),
``Checkpoints`` (``checkpoint_every``: a restart snapshot every so many wall-clock minutes).

Faults: a failed write raises ``SnapshotWriteError`` (the files already written stay
intact, the carry is on the error); SIGTERM and SIGINT end the run after the current
chunk with a restart snapshot and ``RunInterrupted``; ``divb_limit`` stops a run whose
mean ε_divB = h|∇·B|/|B| exceeds it (``DivergenceError``); ``out_dir`` and
``checkpoint_dir`` are checked to be writable and to have room before the run starts.

Order.  Inside a run the particles may be reordered at each neighbour-list rebuild
(``Config.particle_order``); the hooks and the snapshots see them in the run's order,
each named by its ``State.id``.  What ``run`` returns, and the carries and states on its
errors, hold them in the order of their ids (``Carry.in_id_order``), a Status names a
particle by its id.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import devices as particle_mesh
from . import diagnostics, integrate, io, projection
from .carry import (DIVB_RUNAWAY, H_EXCEEDS_BOX, NEIGHBOUR_OVERFLOW, NEIGHBOUR_STALE, OK, Carry, SimulationError,
                    make_status, ordered)
from .config import check_params
from .rates import Fluid
from .scene import Scene
from .state import State


@dataclass
class RunResult:
    """What ``run`` returns.  ``carry`` holds the particles in the order of their ids
    (``Carry.in_id_order``), whatever order the run kept them in (``Config.particle_order``):
    particle i of ``state`` is particle i of the scene's state at the start."""

    carry: Carry
    history: list = field(default_factory=list)  # per-chunk diagnostics
    wall_time: float = 0.0
    snapshots: list = field(default_factory=list)
    projections: list = field(default_factory=list)  # per projection (``project_every``): ``Projection.rows``

    @property
    def state(self) -> State:
        return self.carry.state

    @property
    def fluid(self) -> Fluid:
        return self.carry.fluid


class SnapshotWriteError(RuntimeError):
    """Writing the snapshot ``path`` failed with ``error`` (an OSError: a full disk, a
    folder without write permission); the files written before are intact and ``carry``
    holds the state that was to be written."""

    def __init__(self, path, carry: Carry, error: OSError):
        why = error.strerror or str(error)
        super().__init__(f"run: writing snapshot {path} failed ({why}); the earlier snapshots are intact and "
                         f"the state is in memory (SnapshotWriteError.carry): free space or choose another "
                         f"folder, then write it with io.write_snapshot or restart from the last snapshot")
        self.path, self.carry, self.error = str(path), carry, error


class RunInterrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT (``signum``) ended a run after its current chunk; the restart
    snapshot is at ``path`` (None where the run had no ``out_dir`` or ``checkpoint_dir``)
    and ``carry`` holds the state it was taken at."""

    def __init__(self, path, signum: int, carry: Carry, t_end: float):
        name = signal.Signals(signum).name
        if path is None:
            msg = (f"run: stopped by {name} at t={float(carry.state.time):.6g}; no snapshot written "
                   f"(no out_dir or checkpoint_dir), the state is on RunInterrupted.carry")
        else:
            msg = f"run: stopped by {name}; restart snapshot {path}; resume with: spmhd restart {path} --t-end {t_end:g}"
        super().__init__(msg)
        self.path, self.signum, self.carry = None if path is None else str(path), signum, carry


# Phantom's stability stop: a mean h|div B|/|B| above 0.1 (Tricco, Price & Bate 2016
# recommend keeping it below 0.01)
DIVB_LIMIT = 0.1

# the projection between chunks (``run(project_every=N)``): the options of
# ``projection.project_carry`` it uses where ``projection_options`` does not give them.
# CG to 1e-3, mean-free: a step regrows more ∇·B than a tighter tolerance would leave
# (2D Orszag-Tang at 64², t = 0.2: mean ε 5.9e-3, 3.8e-4 after the projection to 1e-3 or
# to 1e-10 alike, 7.5e-4 one step later, 4.5e-3 ten steps later)
PROJECTION_OPTIONS = dict(tol=1e-3)
PROJECTION_KEYS = ("tol", "maxiter", "exact", "eps_tol", "reset_psi")


class DivergenceError(SimulationError):
    """A step whose mean ε_divB = h|∇·B|/|B| (weighted by the magnetic energy,
    ``diagnostics.field_weighted_divb_error``) exceeded the
    run's ``divb_limit`` (Status code ``DIVB_RUNAWAY``, its value the mean); ``last_good``
    is the state before that step (written to ``snapshot`` where the run has an
    ``out_dir``)."""

    def __init__(self, status, last_good, snapshot=None, limit: float = DIVB_LIMIT):
        RuntimeError.__init__(self, f"run: mean divB error h|div B|/|B| (weighted by |B|^2) = {float(status.value):.3g} exceeds "
                                    f"divb_limit={limit:g} at step {int(status.step)}, t={float(status.time):.6g}"
                                    + (f"; last good state written to {snapshot}" if snapshot else ""))
        self.status, self.last_good, self.snapshot, self.limit = status, last_good, snapshot, limit
        self.eps_mean = float(status.value)


def write_restart(path, carry: Carry, scene: Scene, dt_min: float, fields: str = "full",
                  compress: bool = False) -> str:
    """``io.write_snapshot`` (a complete restart snapshot unless ``fields="minimal"``,
    zip-deflated if ``compress``) with an OSError turned into ``SnapshotWriteError``.  On
    several processes every process gathers the carry and process 0 writes it."""
    carry = particle_mesh.to_host(carry)
    if not particle_mesh.writes():
        return str(path)
    try:
        return io.write_snapshot(path, carry, scene, dt_min, fields=fields, compress=compress)
    except OSError as err:
        raise SnapshotWriteError(path, ordered(carry), err) from err


class Hook:
    """What a run does between its chunks (outside jit).  ``init(carry, scene)`` before
    the first chunk; ``after_chunk(carry, scene)`` after each chunk that passed its
    checks, returning the carry the run continues from (``carry`` itself, or a new one:
    ``Projection``); ``close(carry, scene)`` after the last chunk; ``fail(carry, scene)``
    when a failed check stops the run (``carry`` holds the last good state and the
    failed Status).  The defaults do nothing.

    ``keeps_carry``: True (default) if the hook may hold on to a carry after its call
    returns; the chunks then do not reuse the carry's buffers.  A hook that reads only
    values out of the carry (scalars, numpy copies) sets it False, and the run keeps
    writing each chunk into the buffers of the one before."""

    keeps_carry = True

    def init(self, carry: Carry, scene: Scene) -> None:
        pass

    def after_chunk(self, carry: Carry, scene: Scene) -> Carry:
        return carry

    def close(self, carry: Carry, scene: Scene) -> None:
        pass

    def fail(self, carry: Carry, scene: Scene) -> None:
        pass


class History(Hook):
    """``rows``: one ``diagnostics.summary`` per chunk."""

    def __init__(self):
        self.rows = []

    def after_chunk(self, carry, scene):
        self.rows.append(diagnostics.summary(carry, scene))
        return carry


class Progress(Hook):
    """A tqdm bar over the simulated time to ``t_end``, with the step, Δt and particle
    steps per wall-clock second since the bar's last update."""

    def __init__(self, t_end: float):
        self.t_end = t_end

    def init(self, carry, scene):
        from tqdm.auto import tqdm

        self.t0 = float(scene.state.time)
        self.bar = tqdm(total=self.t_end - self.t0, unit="t", unit_scale=False)
        self.steps, self.wall = int(carry.n_steps), time.perf_counter()

    def after_chunk(self, carry, scene):
        steps, wall = int(carry.n_steps), time.perf_counter()
        rate = (steps - self.steps) * scene.state.n / max(wall - self.wall, 1e-9)
        self.bar.n = float(carry.state.time) - self.t0
        self.bar.set_postfix(step=steps, dt=f"{float(carry.dt):.3g}", particles_per_s=f"{rate:.3g}")
        self.bar.refresh()
        self.steps, self.wall = steps, time.perf_counter()
        return carry

    def close(self, carry, scene):
        self.bar.close()

    def fail(self, carry, scene):
        self.bar.close()


class Callback(Hook):
    """``fn(carry)`` after each chunk (its return value is not used)."""

    def __init__(self, fn):
        self.fn = fn

    def after_chunk(self, carry, scene):
        self.fn(carry)
        return carry


class StepLimit(Hook):
    """Raises RuntimeError once more than ``max_steps`` steps are taken."""

    def __init__(self, max_steps: int, t_end: float):
        self.max_steps, self.t_end = max_steps, t_end

    def after_chunk(self, carry, scene):
        if int(carry.n_steps) > self.max_steps:
            raise RuntimeError(f"run: more than max_steps={self.max_steps} steps before t_end={self.t_end}")
        return carry


class Projection(Hook):
    """The field projected after each chunk (``projection.project_carry`` with
    ``options``, ``PROJECTION_OPTIONS`` where not given), CG started from the last
    projection's φ (``phi0``), carried over by particle id (a step that rebuilds the
    neighbour list may reorder the particles, ``Config.particle_order``).  The guess
    saves little when the projections converge: the last φ is the potential of a
    divergence removed already (2D Orszag-Tang at 64², projections 10 steps apart: 103
    iterations against 109 from ψ = 0, 91 against 92).  ``rows``: per projection, the
    step, time, CG iterations, ‖∇·B‖ (``ProjectionInfo.divB_before``, ``divB_after``),
    the mean ε before and after, and E_mag before and after."""

    def __init__(self, options=None):
        self.options = {**PROJECTION_OPTIONS, **(options or {})}
        self.phi_by_id = None
        self.rows = []

    def after_chunk(self, carry, scene):
        ids = carry.state.id
        phi0 = None if self.phi_by_id is None else self.phi_by_id[ids]
        new, info = projection.project_carry(carry, scene.params, scene.config, phi0=phi0, **self.options)
        self.phi_by_id = jnp.zeros_like(info.phi).at[ids].set(info.phi)
        self.rows.append(dict(step=int(carry.n_steps), time=float(carry.state.time), iterations=int(info.iterations),
                              divB_before=float(info.divB_before), divB_after=float(info.divB_after),
                              eps_mean_before=float(info.eps_mean_before), eps_mean_after=float(info.eps_mean_after),
                              E_mag_before=float(info.E_mag_before), E_mag_after=float(info.E_mag_after)))
        return new


class Snapshots(Hook):
    """Snapshots in ``out_dir`` (``io.write_snapshot``, with the run's ``dt_min``):
    ``snap_00000.npz`` at the start if ``at_start``; one numbered from ``first`` on
    (counting the one at the start) after the chunk that reaches each of ``times``;
    ``snap_final.npz`` at the end; ``snap_last_good.npz`` on failure (its path:
    ``last_good``).  The numbered ones hold ``fields`` ("full" or "minimal"); the final
    and last-good ones are always complete restart snapshots; ``compress``: all of them
    zip-deflated.  ``paths``: the snapshots written, in order."""

    def __init__(self, out_dir, times, first: int, dt_min: float, at_start: bool, fields: str = "full",
                 compress: bool = False):
        self.out_dir, self.times, self.first, self.dt_min, self.at_start = out_dir, list(times), first, dt_min, at_start
        self.fields, self.compress = fields, compress
        self.paths, self.last_good, self.reached = [], None, 0

    def _write(self, name, carry, scene, fields="full"):
        return write_restart(io.snapshot_path(self.out_dir, name), carry, scene, self.dt_min, fields, self.compress)

    def _at_times(self, carry, scene):
        while self.reached < len(self.times) and float(carry.state.time) >= self.times[self.reached]:
            self.paths.append(self._write(self.first + len(self.paths), carry, scene, self.fields))
            self.reached += 1

    def init(self, carry, scene):
        if self.at_start:
            self.paths.append(self._write(0, carry, scene, self.fields))
        self._at_times(carry, scene)

    def after_chunk(self, carry, scene):
        self._at_times(carry, scene)
        return carry

    def close(self, carry, scene):
        self.paths.append(self._write("final", carry, scene))

    def fail(self, carry, scene):
        self.last_good = self._write("last_good", carry, scene)


CHECKPOINT, CHECKPOINT_PREV = "checkpoint.npz", "checkpoint_prev.npz"


class Checkpoints(Hook):
    """A restart snapshot ``checkpoint.npz`` in ``directory`` after each chunk that ends
    ``every`` wall-clock minutes or more after the last one (or the run's start), and one
    at the end.  Each is written complete to ``checkpoint.npz.tmp`` first; then the one
    before becomes ``checkpoint_prev.npz`` and the new one ``checkpoint.npz`` (renames),
    so a complete checkpoint exists at every moment.  The one at the end is not written
    again where the last chunk's is already at the end.  ``compress``: zip-deflated.
    ``paths``: those written."""

    def __init__(self, directory, every: float, dt_min: float, compress: bool = False):
        self.directory, self.every, self.dt_min, self.compress = Path(directory), every, dt_min, compress
        self.paths = []

    def write(self, carry, scene) -> str:
        final, tmp = self.directory / CHECKPOINT, self.directory / (CHECKPOINT + ".tmp")
        write_restart(tmp, carry, scene, self.dt_min, compress=self.compress)
        if particle_mesh.writes():
            try:
                if final.exists():
                    os.replace(final, self.directory / CHECKPOINT_PREV)
                os.replace(tmp, final)
                io.fsync_folder(self.directory)
            except OSError as err:
                raise SnapshotWriteError(final, carry, err) from err
        self.last, self.at = time.monotonic(), int(carry.n_steps)
        self.paths.append(str(final))
        return str(final)

    def init(self, carry, scene):
        self.last, self.at = time.monotonic(), None

    def after_chunk(self, carry, scene):
        if time.monotonic() - self.last >= 60.0 * self.every:
            self.write(carry, scene)
        return carry

    def close(self, carry, scene):
        if self.at != int(carry.n_steps):
            self.write(carry, scene)


def _file_scalar(path, key):
    """One scalar entry of an .npz file (None where it cannot be read)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return float(data[key])
    except Exception:   # unreadable, truncated, or without the entry
        return None


def newest_restart(directory) -> Path:
    """The restart snapshot in ``directory`` (``checkpoint.npz``, ``checkpoint_prev.npz``,
    ``snap_*.npz``) with the most steps that loads completely (``io.restart``); a
    ValueError where there is none."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"restart: {directory} is not a folder")
    names = [directory / CHECKPOINT, directory / CHECKPOINT_PREV, *directory.glob("snap_*.npz")]
    steps = {p: _file_scalar(p, "n_steps") for p in names if p.is_file()}
    ranked = sorted((p for p, n in steps.items() if n is not None), key=lambda p: (steps[p], p.stat().st_mtime),
                    reverse=True)
    for path in ranked:
        try:
            io.restart(path)
        except ValueError:
            continue
        return path
    raise ValueError(f"restart: no complete restart snapshot (checkpoint.npz, snap_*.npz) in {directory}")


def snapshot_nbytes(scene: Scene) -> int:
    """An estimate of one restart snapshot's size: the State's arrays and as much again
    for each of the derived quantities, the rates and the neighbour list's build data."""
    return 4 * sum(a.nbytes for a in jax.tree.leaves(scene.state))


def check_writable(directory, need: int, what: str) -> None:
    """A ValueError unless ``directory`` (made if missing) takes a probe file and has
    ``need`` bytes free."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".probe_")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ValueError(f"run: {what}={str(directory)!r} is not writable ({err.strerror or err})") from None
    free = shutil.disk_usage(directory).free
    if free < need:
        raise ValueError(f"run: {what}={str(directory)!r} has {free / 2**20:.1f} MiB free, the planned snapshots "
                         f"need about {need / 2**20:.1f} MiB")


class _Signals:
    """SIGTERM and SIGINT recorded (``signum``) instead of acted on, in the main thread;
    the first restores the default handlers, so that a second ends the process at once.
    ``restore()`` puts back the handlers found."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.signum = None
        self.saved = {}
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self.saved[sig] = signal.signal(sig, self.handle)

    def handle(self, signum, frame):
        self.signum = signum
        for sig in self.saved:
            signal.signal(sig, signal.SIG_DFL)

    def restore(self):
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        self.saved = {}


def _real(value) -> bool:
    """A real number: a Python, NumPy or JAX scalar of an integer or floating type (not a bool)."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or np.ndim(value) != 0:
        return False
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        return isinstance(value, (int, float))
    return np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)


def _checked_times(times, t0: float, t_end: float, out_dir, restarted: bool) -> tuple:
    """``run``'s ``snapshot_times`` as floats, each a finite number in [t0, t_end] ((t0,
    t_end] for a restart, which writes no snapshot at its start); a one-line ValueError
    otherwise, or where there are times but no ``out_dir``."""
    try:
        times = tuple(times)
    except TypeError:
        raise ValueError(f"run: snapshot_times={times!r} must be a sequence of times") from None
    for t in times:
        if not _real(t) or not np.isfinite(float(t)):
            raise ValueError(f"run: snapshot_times holds {t!r}, not a finite number")
        t = float(t)
        if t > t_end:
            raise ValueError(f"run: snapshot_times holds {t!r}, after t_end={t_end!r}")
        if t < t0 or (restarted and t == t0):
            raise ValueError(f"run: snapshot_times holds {t!r}, " + ("not after" if restarted else "before")
                             + f" the start time {t0!r}")
    if times and out_dir is None:
        raise ValueError("run: snapshot_times needs an out_dir to write the snapshots to")
    return tuple(float(t) for t in times)


def run(scene: Scene, t_end: float, *, chunk_steps=50, max_steps: int = 1_000_000,
        dt_min: float | None = None, progress: bool = False, snapshot_times=(), out_dir=None,
        on_chunk=None, initial: Carry | None = None, first_snapshot: int = 0, project_every: int = 0,
        hooks=(), checkpoint_every: float | None = None, checkpoint_dir=None,
        divb_limit: float | None = DIVB_LIMIT, devices: int | None = None, snapshot_fields: str = "full",
        compress_snapshots: bool = False, projection_options: dict | None = None) -> RunResult:
    """Run ``scene`` to ``t_end`` in jitted chunks of ``chunk_steps`` steps (an int, or a
    function of the prepared Carry giving it, e.g. from its first Δt).

    Between chunks: neighbour-list overflow is fixed by reallocating and continuing
    from the last good state; any other failed check raises ``SimulationError``
    (the last good state is written to ``out_dir`` if given); snapshots are written
    at ``snapshot_times`` (reached exactly; each in [start, t_end], a restart's after its
    start, and only with an ``out_dir``); ``on_chunk(carry)`` is called; a tqdm
    progress bar shows time, step, Δt and particles per second if ``progress``.
    ``initial``: a Carry at ``scene.state`` to continue from instead of ``prepare(scene)``
    (see ``restart``); then no snapshot is written at the start, and the intermediate ones
    are numbered from ``first_snapshot``.
    ``project_every`` = N > 0: chunks are N steps long and after each one (after its
    history row and ``on_chunk``) the field is projected (``Projection``:
    ``projection.project_carry`` with ``projection_options``, a dict of its keyword
    arguments ``tol``, ``maxiter``, ``exact``, ``eps_tol``, ``reset_psi``, over
    ``PROJECTION_OPTIONS``; CG starts from the last projection's φ); a chunk cut short by
    a snapshot time or ``t_end`` is projected too; ``RunResult.projections`` has a row per
    projection.
    ``hooks``: more ``Hook`` objects, called after ``on_chunk`` (module docstring).  With
    ``on_chunk`` or a hook that keeps carries (``Hook.keeps_carry``) the chunks do not
    reuse the carry's buffers, so the carry
    they see stays valid.
    ``checkpoint_every`` = M minutes: a restart snapshot ``checkpoint.npz`` in
    ``checkpoint_dir`` (default ``out_dir``) after each chunk ending M wall-clock minutes
    or more after the last one, and at the end (``Checkpoints``; ``restart`` of the folder
    continues from the newest).
    SIGTERM or SIGINT (handled in the main thread only, the handlers restored on return)
    ends the run after the current chunk: a restart snapshot is written (the checkpoint,
    else ``snap_interrupted.npz`` in ``out_dir``) and ``RunInterrupted`` raised; a second
    signal ends the process at once.  A signal during the last chunk lets the run end as
    usual.
    ``divb_limit`` (default ``DIVB_LIMIT`` = 0.1, Phantom's): a step after which the mean
    ε_divB = h|∇·B|/|B| (weighted by the magnetic energy,
    ``diagnostics.field_weighted_divb_error``) exceeds it is not taken and the run stops with ``DivergenceError``
    (the state before it written as ``snap_last_good.npz``); None: no check; no check
    either without a field or where B comes from potentials (``Config.potential_field``).
    ``out_dir`` and ``checkpoint_dir`` must be writable and have room for the planned
    snapshots (``snapshot_nbytes`` each), else a ValueError before anything is compiled;
    a write that fails during the run raises ``SnapshotWriteError``.
    ``scene.params`` are checked against their declared ranges first
    (``config.check_params``: a one-line ValueError naming the parameter).
    ``snapshot_fields`` = "minimal": the snapshots at the start and at ``snapshot_times``
    hold only ``io.MINIMAL_ARRAYS`` (for plots; they cannot be restarted from), the final,
    last-good, interrupted and checkpoint ones stay complete; ``compress_snapshots``:
    every snapshot zip-deflated (``io.write_snapshot``).
    ``devices`` = D: the run is decomposed over a particle mesh of the first D of
    ``jax.devices()`` (``spmhd_jax.devices``; the same bits as on one device; the returned
    carry's arrays then live on those devices); None: ``devices.choose`` (every device
    down to ``devices.MIN_PARTICLES_PER_DEVICE`` particles each).
    """
    try:
        check_params(scene.params)
    except ValueError as err:   # a Params changed after it was built (eqx.tree_at, a hand-made one)
        raise ValueError(f"run: {err}") from None
    t0 = float(scene.state.time)
    if not _real(t_end) or not np.isfinite(float(t_end)) or float(t_end) <= t0:
        raise ValueError(f"run: t_end={t_end!r} must be a finite number after the start time {t0}")
    t_end = float(t_end)
    snapshot_times = _checked_times(snapshot_times, t0, t_end, out_dir, restarted=initial is not None)
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"run: max_steps={max_steps!r} must be a positive int")
    if dt_min is not None and (not _real(dt_min) or not np.isfinite(float(dt_min)) or float(dt_min) < 0):
        raise ValueError(f"run: dt_min={dt_min!r} must be a finite number >= 0 or None")
    if not callable(chunk_steps) and (isinstance(chunk_steps, bool) or not isinstance(chunk_steps, int)
                                      or chunk_steps < 1):
        raise ValueError(f"run: chunk_steps={chunk_steps!r} must be a positive int")
    if isinstance(project_every, bool) or not isinstance(project_every, int) or project_every < 0:
        raise ValueError(f"run: project_every={project_every!r} must be an int >= 0 (0: no projection)")
    if projection_options is not None:
        if not project_every:
            raise ValueError("run: projection_options is given but project_every is 0 (no projection)")
        if not isinstance(projection_options, dict):
            raise ValueError(f"run: projection_options={projection_options!r} must be a dict of "
                             "projection.project_carry's keyword arguments")
        unknown = sorted(set(projection_options) - set(PROJECTION_KEYS))
        if unknown:
            raise ValueError(f"run: projection_options has unknown keys {unknown}; allowed: {list(PROJECTION_KEYS)}")
        try:
            projection.check_options(scene.config, **{**PROJECTION_OPTIONS, **projection_options})
        except ValueError as err:
            raise ValueError(f"run: projection_options: {err}") from None
    if on_chunk is not None and not callable(on_chunk):
        raise ValueError(f"run: on_chunk={on_chunk!r} must be a function of the carry or None")
    if isinstance(first_snapshot, bool) or not isinstance(first_snapshot, (int, np.integer)) or first_snapshot < 0:
        raise ValueError(f"run: first_snapshot={first_snapshot!r} must be an int >= 0")
    hooks = tuple(hooks)
    for hook in hooks:
        if not isinstance(hook, Hook):
            raise ValueError(f"run: hooks must be driver.Hook instances (got {type(hook).__name__})")
    if checkpoint_every is not None:
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, float)) \
                or not checkpoint_every > 0 or not np.isfinite(checkpoint_every):
            raise ValueError(f"run: checkpoint_every={checkpoint_every!r} must be a positive number of minutes")
        checkpoint_dir = out_dir if checkpoint_dir is None else checkpoint_dir
        if checkpoint_dir is None:
            raise ValueError("run: checkpoint_every needs a checkpoint_dir or an out_dir")
    elif checkpoint_dir is not None:
        raise ValueError("run: checkpoint_dir is given but checkpoint_every is None")
    if divb_limit is not None and (isinstance(divb_limit, bool) or not isinstance(divb_limit, (int, float))
                                   or not divb_limit > 0):
        raise ValueError(f"run: divb_limit={divb_limit!r} must be a positive number or None")
    if not scene.config.mhd or scene.config.potential_field:
        divb_limit = None
    try:
        io.check_snapshot_options(snapshot_fields, compress_snapshots)
    except ValueError as err:
        raise ValueError(f"run: {err}") from None
    size = snapshot_nbytes(scene)
    n_snaps = sum(1 for t in snapshot_times if float(scene.state.time) < float(t) < t_end) + 3
    if out_dir is not None:
        check_writable(out_dir, (n_snaps if checkpoint_dir is None or Path(checkpoint_dir) != Path(out_dir)
                                 else n_snaps + 3) * size, "out_dir")
    if checkpoint_dir is not None and (out_dir is None or Path(checkpoint_dir) != Path(out_dir)):
        check_writable(checkpoint_dir, 3 * size, "checkpoint_dir")
    if project_every:
        chunk_steps = project_every
    mesh_context = particle_mesh.on(particle_mesh.choose(scene.state.n, devices))   # fails here on a bad count
    with mesh_context as mesh:
        return _run_on(scene, initial, mesh, t_end, chunk_steps, max_steps, dt_min, progress, snapshot_times,
                       out_dir, on_chunk, first_snapshot, project_every, hooks, checkpoint_every, checkpoint_dir,
                       divb_limit, snapshot_fields, compress_snapshots, projection_options)


# every leaf copied, in one program
_copied = jax.jit(lambda carry: jax.tree.map(jnp.copy, carry))


def _run_on(scene, initial, mesh, t_end, chunk_steps, max_steps, dt_min, progress, snapshot_times, out_dir,
            on_chunk, first_snapshot, project_every, hooks, checkpoint_every, checkpoint_dir, divb_limit,
            snapshot_fields="full", compress_snapshots=False, projection_options=None):
    """``run`` after its checks, on the particle mesh ``mesh`` (None: one device)."""
    t0 = time.perf_counter()
    n = scene.state.n
    if mesh is not None:   # on several processes: the same host values in every process, for prepare
        state = (jax.tree.map(np.asarray, scene.state) if jax.process_count() > 1
                 else particle_mesh.place(scene.state, n, mesh))
        scene = dataclasses.replace(scene, state=state)
    carry = integrate.prepare(scene) if initial is None else initial
    carry = particle_mesh.place(carry, n, mesh)
    if callable(chunk_steps):
        chunk_steps = chunk_steps(carry)
        if isinstance(chunk_steps, bool) or not isinstance(chunk_steps, int) or chunk_steps < 1:
            raise ValueError(f"run: chunk_steps gave {chunk_steps!r}; it must give a positive int")
    # the chunks reuse the carry's buffers (advance_in_place) unless a hook may keep
    # references to it; they start from a copy, so that nothing the caller holds (the
    # scene's arrays, which prepare's carry may share, or ``initial``) is overwritten
    donate = on_chunk is None and not any(h.keeps_carry for h in hooks)
    chunk = integrate.advance_in_place if donate else integrate.advance
    if donate:
        carry = _copied(carry)
    if dt_min is None:
        dt_min = 1e-10 * float(carry.dt)
    # targets in the state's precision: a float32 run must be able to reach them exactly
    as_state = lambda t: float(np.asarray(t, dtype=np.dtype(scene.state.time.dtype)))
    targets = sorted(as_state(t) for t in snapshot_times if float(scene.state.time) < float(t) < t_end) + [as_state(t_end)]

    history = History()
    chain = [history]
    if progress:
        chain.append(Progress(t_end))
    if on_chunk is not None:
        chain.append(Callback(on_chunk))
    chain += [*hooks, StepLimit(max_steps, t_end)]
    projector = None
    if project_every:
        projector = Projection(projection_options)
        chain.append(projector)
    snapshots = None
    if out_dir is not None:
        snapshots = Snapshots(out_dir, [t for t in targets if t < t_end], first_snapshot, dt_min,
                              at_start=bool(snapshot_times) and initial is None, fields=snapshot_fields,
                              compress=compress_snapshots)
        chain.append(snapshots)
    checkpoints = None
    if checkpoint_every is not None:
        checkpoints = Checkpoints(checkpoint_dir, checkpoint_every, dt_min, compress=compress_snapshots)
        chain.append(checkpoints)
    signals = _Signals()
    try:
        result = _chunks(scene, carry, targets, chain, history, snapshots, checkpoints, signals, chunk, donate,
                         dt_min, chunk_steps, divb_limit, out_dir, t_end, t0)
        if projector is not None:
            result.projections = projector.rows
        return result
    finally:
        signals.restore()


def _chunks(scene, carry, targets, chain, history, snapshots, checkpoints, signals, chunk, donate, dt_min,
            chunk_steps, divb_limit, out_dir, t_end, t0) -> RunResult:
    """``run``'s loop over the chunks (its arguments checked, its hooks built)."""
    divb_max = np.inf if divb_limit is None else float(divb_limit)
    for hook in chain:
        hook.init(carry, scene)

    # per neighbour-list structure: a reallocation may change the row capacity K and the
    # static parts of the backend's state (jax-md's cutoff)
    programs = {}
    retries = 0
    for target in targets:
        while float(carry.state.time) < target:
            if donate:
                carry = integrate.distinct_buffers(carry)
            K = (carry.nl.capacity, jax.tree.structure(carry.nl))
            if K not in programs:
                programs[K] = integrate.compiled_chunk(chunk, carry, scene.params, target, dt_min, scene.config,
                                                       chunk_steps, divb_max)
            carry = programs[K](carry, scene.params, target, dt_min, divb_max)
            code = int(carry.status.code)
            if code in (NEIGHBOUR_OVERFLOW, NEIGHBOUR_STALE) and retries < 3:
                retries += 1
                try:
                    carry = integrate.reallocated(carry, scene.config)
                except ValueError:   # the last good state's h outgrew the box: stop below
                    i = int(jnp.argmax(carry.state.h))
                    carry = eqx.tree_at(lambda c: c.status, carry, make_status(
                        H_EXCEEDS_BOX, carry.n_steps, carry.state.time, carry.state.id[i], carry.state.h[i]))
                else:
                    continue
                code = H_EXCEEDS_BOX
            if code != OK:
                for hook in chain:
                    hook.fail(carry, scene)
                snapshot = None if snapshots is None else snapshots.last_good
                if code == DIVB_RUNAWAY:
                    raise DivergenceError(carry.status, ordered(carry.state), snapshot, divb_limit)
                raise SimulationError(carry.status, ordered(carry.state), snapshot)
            retries = 0
            for hook in chain:
                carry = hook.after_chunk(carry, scene)
            if signals.signum is not None and float(carry.state.time) < targets[-1]:
                if checkpoints is not None:
                    path = checkpoints.paths[-1] if checkpoints.at == int(carry.n_steps) else checkpoints.write(carry, scene)
                elif out_dir is not None:
                    path = write_restart(io.snapshot_path(out_dir, "interrupted"), carry, scene, dt_min,
                                         compress=snapshots.compress)
                else:
                    path = None
                raise RunInterrupted(path, signals.signum, ordered(carry), t_end)
    for hook in chain:
        hook.close(carry, scene)
    return RunResult(carry=ordered(carry), history=history.rows, wall_time=time.perf_counter() - t0,
                     snapshots=[] if snapshots is None else snapshots.paths)


def restart(path, t_end: float, **run_kwargs) -> RunResult:
    """Continue the run that wrote snapshot ``path`` to ``t_end``.

    The snapshot holds the Carry (state, derived quantities, the last rates, the next
    Δt, the neighbour list's build data) and the run's ``dt_min`` (``io.restart``), so
    ``run(scene, T, snapshot_times=[t_s], out_dir=d)`` and ``restart(snap at t_s, T)``
    end in the same bits.  ``run_kwargs`` go to ``run`` (``snapshot_times``, ``out_dir``,
    ``progress``, ...); snapshots written by the continued run are numbered after the
    one restarted from when its name is ``snap_NNNNN.npz``.
    ``path`` a folder: the run continues from its newest complete restart snapshot
    (``newest_restart``: a checkpoint, a snapshot), its snapshots numbered after the
    highest-numbered ``snap_NNNNN.npz`` there at or before that time.
    """
    numbered = lambda p: re.fullmatch(r"snap_(\d+)\.npz", Path(p).name)
    if Path(path).is_dir():
        path = newest_restart(path)
    scene, carry, dt_min = io.restart(path)
    if numbered(path):
        first = int(numbered(path).group(1)) + 1
    else:
        t = float(carry.state.time)
        times = {p: _file_scalar(p, "time") for p in Path(path).parent.glob("snap_*.npz") if numbered(p)}
        earlier = [int(numbered(p).group(1)) for p, tp in times.items() if tp is not None and tp <= t]
        first = max(earlier) + 1 if earlier else 0
    run_kwargs.setdefault("dt_min", dt_min)
    run_kwargs.setdefault("first_snapshot", first)
    return run(scene, t_end, initial=carry, **run_kwargs)
