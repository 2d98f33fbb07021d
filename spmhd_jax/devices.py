"""Runs over several devices: a 1-D mesh along the particle axis.

A run on D devices (``on(D)``, ``driver.run(..., devices=D)``, ``spmhd run --devices D``)
traces and executes its step inside ``jax.set_mesh`` of a mesh whose one axis, ``AXIS``,
runs along the particles.  Device d owns the contiguous range of particles
[d n, (d + 1) n), n = ⌈N / D⌉:

* every pair pass (``operators.blocked_neighbour_loop``: the density solve, the rates,
  the field's potentials, the projection) visits only the blocks of the particles each
  device owns, inside ``jax.shard_map``; the b-side values its rows reach come from the
  whole arrays, which XLA gathers to every device once per pass (the halo is the whole
  list: simple, and exact);
* the neighbour search (``neighbours.native``) runs on every device for its own range
  of query particles, over all the particles;
* every per-particle operation outside the pair passes (kicks, drift, equation of
  state, the checks) is partitioned by XLA along the same axis (the carry's
  per-particle arrays are placed so by ``place``), and every global reduction (Δt, the
  density solve's and the rebuild's tests, the conserved sums) becomes a collective.

Results.  A particle's pair sums visit the same slots in the same order with the same
operations on any number of devices, and min, max and any are exact, so a run on D
devices gives the same bits as on one (``tests/test_devices.py``); sums over particles
(the conserved totals of ``diagnostics``) may differ in the last bits.

Devices of one CPU.  JAX's CPU backend exposes one device unless told otherwise before
it starts (``use_cpu_devices``; the CLI exposes one per core).
"""
from __future__ import annotations

import contextlib
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "particles"
# the fewest particles per device for which ``choose`` splits a run by default
MIN_PARTICLES_PER_DEVICE = 10_000


def cores() -> int:
    """The CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


def use_cpu_devices(n: int) -> None:
    """Expose ``n`` CPU devices (``jax_num_cpu_devices``).  Must come before JAX's backend
    starts (before the first array is made); raises ``RuntimeError`` in one line if it has
    started with another number."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"devices: {n!r} must be an int >= 1")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        have = len(jax.devices("cpu"))
        if have != n:
            raise RuntimeError(f"devices: JAX's CPU backend has already started with {have} device(s); "
                               f"set {n} before the first JAX array is made") from None


def mesh(n: int) -> Mesh:
    """The 1-D particle mesh over the first ``n`` of ``jax.devices()`` (all processes'
    devices under ``jax.distributed``); ``ValueError`` in one line if there are fewer."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"devices: {n!r} must be an int >= 1")
    have = jax.devices()
    if n > len(have):
        hint = (" (on a CPU, devices.use_cpu_devices or the CLI's --devices exposes one per core)"
                if have[0].platform == "cpu" else "")
        raise ValueError(f"devices: {n} requested, {len(have)} available{hint}")
    return Mesh(np.array(have[:n]), (AXIS,))


@contextlib.contextmanager
def on(n: int):
    """Trace and run what is inside on a particle mesh of ``n`` devices (``mesh``); with
    ``n = 1`` nothing changes."""
    if n == 1 and axis_size() == 1:
        yield None
        return
    m = mesh(n)
    with jax.set_mesh(m):
        yield m


def axis_size() -> int:
    """The number of devices along ``AXIS`` of the mesh being traced under (1 outside
    ``on``)."""
    m = jax.sharding.get_abstract_mesh()
    return dict(zip(m.axis_names, m.axis_sizes)).get(AXIS, 1)


def place(tree, n_particles: int, m: Mesh | None):
    """``tree`` on the devices of ``m``: leaves whose leading axis is the particles split
    along ``AXIS`` (when ``n_particles`` divides over the devices; else replicated, and
    only the pair passes split), the others replicated.  ``m = None``: unchanged.  On
    several processes every process passes the same values (a deterministic set-up, or
    a snapshot every process reads) and keeps the parts of its own devices."""
    if m is None:
        return tree
    D = m.devices.size
    split = NamedSharding(m, PartitionSpec(AXIS))
    whole = NamedSharding(m, PartitionSpec())

    def put(a):
        if not hasattr(a, "shape"):
            return a
        per_particle = a.ndim >= 1 and a.shape[0] == n_particles and n_particles % D == 0
        sharding = split if per_particle else whole
        if jax.process_count() == 1:
            return jax.device_put(a, sharding)
        value = to_host(a)
        return jax.make_array_from_callback(value.shape, sharding, lambda index: np.asarray(value[index]))

    return jax.tree.map(put, tree)


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a run of ``num_processes`` processes (``jax.distributed.initialize``; on CPUs
    with the gloo collectives), before JAX's backend starts; ``jax.devices()`` then lists
    every process's devices and ``mesh`` spans them."""
    if isinstance(num_processes, bool) or not isinstance(num_processes, int) or num_processes < 1:
        raise ValueError(f"num_processes: {num_processes!r} must be an int >= 1")
    if isinstance(process_id, bool) or not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id: {process_id!r} must be an int in [0, {num_processes})")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"coordinator: {coordinator!r} must be HOST:PORT")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)


def writes() -> bool:
    """True in the process that writes a run's files (process 0; the only one without
    ``jax.distributed``)."""
    return jax.process_index() == 0


def to_host(tree):
    """``tree`` with every array this process does not hold whole gathered from all
    processes as NumPy (a collective: every process must call it, in the same order);
    the other leaves unchanged."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    def get(a):
        if not isinstance(a, jax.Array) or a.is_fully_addressable:
            return a
        if a.is_fully_replicated:
            return np.asarray(a.addressable_data(0))
        return np.asarray(multihost_utils.process_allgather(a, tiled=True))

    return jax.tree.map(get, tree)


def choose(n_particles: int, requested: int | None = None) -> int:
    """The devices a run of ``n_particles`` uses: ``requested`` (checked by ``mesh``),
    or by default every device of ``jax.devices()`` down to ``MIN_PARTICLES_PER_DEVICE``
    particles each (a smaller problem spends more in the collectives than it saves)."""
    if requested is not None:
        mesh(requested)
        return requested
    return max(1, min(len(jax.devices()), n_particles // MIN_PARTICLES_PER_DEVICE))
