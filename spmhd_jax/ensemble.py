"""Batched ensembles: many runs of one scene as one jitted program.

Members differ in their ``Params`` (any leaves) and/or in a seeded perturbation of the
initial velocities.  ``make_ensemble`` stacks their states, Params and neighbour lists
(leading axis = member; every list has the batch's largest capacity, so the shapes
agree); ``run`` advances all members ``n_steps`` steps with ``integrate.run_steps``,
either under ``jax.vmap`` (``batching='vmap'``, the default off CPUs: one batched
program) or under ``lax.map`` (``batching='map'``, the CPU default: one member after
another inside one program, each exactly its own run, with no select in place of the
step's conds and no per-member dispatch).

Shared rebuild schedule (``vmap`` only).  Inside a step the neighbour list is rebuilt by
``lax.cond(needs_rebuild, build, keep)``.  Under ``vmap`` a per-member predicate turns
that cond into a select: both branches run, so every member would rebuild every step.  Here
the predicate is reduced over the batch (``lax.psum`` over the vmap axis, ``integrate.
locate``'s ``batch_axis``): it is then unbatched, the cond stays a cond, and all
members rebuild together when any one needs it.  A rebuild only adds or drops pairs
outside the kernel support, so a member's trajectory equals its sequential run to
round-off (tests/test_ensemble.py).

Devices.  ``run(..., devices=jax.devices())`` splits the members over a 1D mesh of the
devices, each device running the batched program of its own members (``shard_map``), so
each device decides its own members' shared rebuilds and no step waits for another
device.  On one CPU host, expose one device per core with ``devices.use_cpu_devices``
(or ``XLA_FLAGS=--xla_force_host_platform_device_count=K``) before JAX starts.  Several
GPUs: the same call.  Several hosts: call ``jax.distributed.initialize()`` in
every process (one per host, same script), then ``jax.devices()`` lists all hosts'
devices and the same ``run`` spans them; build the ensemble identically in every
process (it is deterministic given the seeds).
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import integrate
from .config import Config, Params, default_params
from .neighbours import NeighbourList
from .scene import Scene
from .state import State

AXIS = "members"
# the device mesh's axis over groups of members (``run(..., devices=)``)
DEVICE_AXIS = "member_groups"


class Ensemble(eqx.Module):
    """Stacked members (leading axis B) of one scene's ``config``."""

    state: State
    params: Params
    nl: NeighbourList
    config: Config = eqx.field(static=True)

    @property
    def size(self) -> int:
        return int(self.state.time.shape[0])


def stack(trees):
    """Stack pytrees of equal structure and shapes along a new leading axis."""
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def member(ensemble: Ensemble, i: int):
    """Member ``i``'s (state, params, nl)."""
    take = lambda t: jax.tree.map(lambda a: a[i], t)
    return take(ensemble.state), take(ensemble.params), take(ensemble.nl)


def perturb_velocities(state: State, seed: int, amplitude: float) -> State:
    """v + amplitude · c · ξ, ξ ~ N(0, 1) per particle and component of the state's
    dimensions (numpy ``default_rng(seed)``, mean removed so momentum is unchanged),
    c = max(rms |v|, rms c_s proxy √u) (a velocity scale of the flow)."""
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise ValueError(f"perturb_velocities: amplitude={amplitude!r} must be finite and >= 0")
    v = np.asarray(state.v)
    d = state.ndim
    xi = np.zeros_like(v)
    xi[:, :d] = np.random.default_rng(int(seed)).standard_normal((v.shape[0], d))
    xi -= xi.mean(axis=0)
    c = max(float(np.sqrt(np.mean(np.sum(v * v, axis=1)))), float(np.sqrt(np.mean(np.asarray(state.u)))))
    return eqx.tree_at(lambda s: s.v, state, jnp.asarray(v + amplitude * c * xi))


def make_ensemble(scene: Scene, params=None, seeds=None, v_noise: float = 0.01, margin: float = 1.6) -> Ensemble:
    """Members from ``params`` (a list of Params or of dicts of overrides of the scene's
    Params) and/or ``seeds`` (one velocity perturbation of relative size ``v_noise`` per
    seed, ``perturb_velocities``); given both, member i has params[i] and seeds[i].
    Each member's h is converged (``integrate.prepare``); the neighbour lists share the
    largest capacity any member needs with ``margin``."""
    if params is None and seeds is None:
        raise ValueError("make_ensemble: give params and/or seeds (lists, one entry per member)")
    if not (np.isfinite(v_noise) and v_noise >= 0):
        raise ValueError(f"make_ensemble: v_noise={v_noise!r} must be finite and >= 0")
    size = len(params) if params is not None else len(seeds)
    if params is not None and seeds is not None and len(seeds) != size:
        raise ValueError(f"make_ensemble: {len(params)} params but {len(seeds)} seeds")
    if size < 1:
        raise ValueError("make_ensemble: an empty ensemble")
    plist = []
    for p in (params if params is not None else [scene.params] * size):
        if isinstance(p, dict):
            base = {k: float(getattr(scene.params, k)) for k in Params.__dataclass_fields__}
            p = default_params(scene.config, **(base | p))
        elif not isinstance(p, Params):
            raise ValueError(f"make_ensemble: a member's params must be Params or a dict, got {type(p).__name__}")
        plist.append(p)
    states = []
    for i, p in enumerate(plist):
        s = scene.state if seeds is None else perturb_velocities(scene.state, seeds[i], v_noise)
        states.append(integrate.prepare(Scene(s, scene.config, p, scene.meta)).state)
    search = integrate.neighbour_search(scene.config)
    nls = [integrate.allocate_neighbours(s, scene.config, margin=margin) for s in states]
    k = max(nl.capacity for nl in nls)
    nls = [nl if nl.capacity == k else search.allocate(s.x, s.h, capacity=k) for nl, s in zip(nls, states)]
    return Ensemble(state=stack(states), params=stack(plist), nl=stack(nls), config=scene.config)


BATCHINGS = ("vmap", "map")


@functools.lru_cache(maxsize=32)
def _batched_run(config, n_steps, checkpoint, shared_rebuild, mesh=None, batching="vmap"):
    """The jitted run of the members for these static options, built once per combination
    (a new ``jax.jit`` wrapper per call would recompile the whole run on every call):
    ``vmap`` (one batched program) or ``map`` (``lax.map``: one member after another,
    each with its own rebuild decisions); on ``mesh`` every device runs that program on
    its own members (``shard_map``)."""
    if batching == "map":
        batched = lambda s, p, nl: jax.lax.map(
            lambda a: integrate.run_steps(a[0], a[1], config, a[2], n_steps, checkpoint=checkpoint), (s, p, nl))
    else:
        axis = AXIS if shared_rebuild else None
        batched = jax.vmap(lambda s, p, nl: integrate.run_steps(s, p, config, nl, n_steps, checkpoint=checkpoint,
                                                                batch_axis=axis), axis_name=AXIS)
    if mesh is None:
        return jax.jit(batched)
    from jax.sharding import PartitionSpec

    spec = PartitionSpec(DEVICE_AXIS)
    return jax.jit(jax.shard_map(batched, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))


def run(ensemble: Ensemble, n_steps: int, *, checkpoint=False, shared_rebuild: bool = True, devices=None,
        batching: str | None = None):
    """All members ``n_steps`` steps: the stacked final ``carry.Carry`` (check
    ``carry.status.code``, one per member).  ``shared_rebuild=False`` gives each member
    its own rebuild decision (the select: every member rebuilds every step; for
    comparison).  ``devices``: a list of devices to shard the member axis over (the
    ensemble size must be a multiple of their number).  ``batching``: ``'vmap'`` (one
    batched program) or ``'map'`` (each device runs its members one after another: no
    cond of the step turns into a select, each member keeps its own rebuild schedule,
    and ``shared_rebuild`` does not apply); None: ``'map'`` on CPU devices, where it is
    the faster (8 members of the 32² vortex: 0.7-0.8× the vmapped program's wall time on
    one device, ``docs/performance.md``), ``'vmap'`` on others.  Traceable without
    ``devices`` (``jax.grad`` of a function of the result works)."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"ensemble.run: n_steps={n_steps!r} must be an int >= 1")
    if batching is None:
        platform = (list(devices)[0] if devices else jax.devices()[0]).platform
        batching = "map" if platform == "cpu" else "vmap"
    if batching not in BATCHINGS:
        raise ValueError(f"ensemble.run: batching={batching!r}; choose one of {BATCHINGS}")
    if batching == "map" and not shared_rebuild:
        raise ValueError("ensemble.run: shared_rebuild=False applies to batching='vmap' only")
    args = (ensemble.state, ensemble.params, ensemble.nl)
    if devices is None:
        return _batched_run(ensemble.config, n_steps, checkpoint, shared_rebuild, None, batching)(*args)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = list(devices)
    if not devices or ensemble.size % len(devices):
        raise ValueError(f"ensemble.run: {ensemble.size} members do not divide over {len(devices)} devices")
    mesh = Mesh(np.array(devices), (DEVICE_AXIS,))
    fn = _batched_run(ensemble.config, n_steps, checkpoint, shared_rebuild, mesh, batching)
    out = fn(*jax.device_put(args, NamedSharding(mesh, PartitionSpec(DEVICE_AXIS))))
    jax.block_until_ready(out)
    jax.effects_barrier()  # the host neighbour callbacks must finish before the devices are torn down
    return out
