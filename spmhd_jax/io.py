"""Snapshots: one ``.npz`` format with a JSON ``meta`` entry, written atomically.

Arrays (format 4): ``x`` (N×d), ``v`` (N×3), ``rho``, ``u``, ``P``, ``h``, ``m``, ``alpha``,
``id`` (int32, the particles' identities ``State.id``), ``time``, ``version``, and where the
Config carries them ``B`` (N×3), ``psi``, ``alpha_B``, ``potential`` (N×3)
(``state.carried_fields``; format 2, which wrote them always, zeros where absent, and
format 3 still load; formats 2 and 3 have no ``id``: their particles are numbered
0..N-1 in the file's order); ``meta`` is a
JSON string with the Config, the Params, the setup's metadata, the step count and the
run's ``dt_min``.  Restart data (everything the next leapfrog step reads that is not in
the State): ``fluid.*`` (the derived quantities, ρ, Ω, P, c_s, … at the state, those the Carry
holds), ``rates.*`` (likewise; the accelerations and rates of the last force evaluation, made at the
*predicted* velocities, so they cannot be recomputed from the State), ``dt`` (the next
time step), ``n_steps``, ``n_builds`` and the neighbour list's build positions and
smoothing lengths ``nl.x_build``, ``nl.h_build`` with its capacity ``nl.capacity``
(the native backend rebuilds the same rows from them).  ``restart`` turns these back
into a Carry, so a run continued from a snapshot is bit-for-bit the run that wrote it.

Order.  The particles are stored in the order the run held them (``Config.particle_order``
reorders them at neighbour-list rebuilds), each named by ``id``, so that a restart
continues in that order.  ``snapshot_arrays`` (what the plots and the sarracen export
read) returns them in the order of their ids: particle i is the same particle in every
snapshot of a run.

Minimal snapshots (``fields="minimal"``, ``spmhd run --snapshot-fields minimal``): only
``MINIMAL_ARRAYS`` (``x``, ``v``, ``rho``, ``u``, ``h``, ``m``, ``id``, ``time``,
``version``, and ``B``, ``psi`` where the Config carries them) and ``meta`` with
``"fields": "minimal"``: enough to plot (``snapshot_arrays`` derives ``P`` from the
equation of state and the stored u; a full snapshot's ``P`` is that of the last force
evaluation, at the predicted u, which differs by O(Δt)), not to restart (``restart``
refuses them).  ``compress=True`` writes
any snapshot with zip deflate (``np.savez_compressed``); ``load_snapshot`` reads both.

Files are written to a temporary file in the same folder, fsynced, then renamed over
the target (``os.replace``) and the folder fsynced, so a crash never leaves a
half-written snapshot under the final name and never damages the previous one.
``load_snapshot`` checks the archive (the CRC-32 of every member, so a damaged byte or a
truncation is never loaded as data), the format version, that every field is present
and no unknown one, its type, its shape and that it is finite, and raises a one-line
``ValueError`` naming the field.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .box import Box
from .carry import OK, Carry, make_status
from .config import Config, default_params
from . import integrate
from .density import Density
from .rates import Fluid, Rates
from .scene import Scene
from .state import State, carried_fields

FORMAT_VERSION = 4
# format 2 wrote every optional field (zeros where the Config has none); formats 2 and 3
# have no ``id`` (their particles are numbered in the file's order); they still load
READABLE_VERSIONS = (2, 3, 4)
ARRAYS = ("x", "v", "rho", "u", "P", "h", "m", "alpha")
# present where the Config carries them (``state.carried_fields``)
OPTIONAL_ARRAYS = ("B", "psi", "alpha_B", "potential")
# the arrays of a minimal snapshot (with ``id``, ``time``, ``version``, ``meta``), and its
# optional ones where the Config carries them
MINIMAL_ARRAYS = ("x", "v", "rho", "u", "h", "m")
MINIMAL_OPTIONAL = ("B", "psi")
SNAPSHOT_FIELDS = ("full", "minimal")
_FLUID = tuple(Fluid.__dataclass_fields__)   # the restart data follows the Carry's classes
_RATES = tuple(Rates.__dataclass_fields__)
_VECTORS = ("v", "B", "potential", "fluid.B", "rates.dvdt", "rates.dwdt")
RESTART_ARRAYS = ("dt", "n_steps", "n_builds", "nl.x_build", "nl.h_build", "nl.capacity")
# the fluid.* and rates.* fields are written where the Carry holds them (not None)
RESTART_FIELDS = tuple(f"fluid.{k}" for k in _FLUID) + tuple(f"rates.{k}" for k in _RATES)
_SCALARS = ("time", "version", "dt", "n_steps", "n_builds", "nl.capacity")


def snapshot_path(out_dir, index) -> Path:
    name = f"snap_{index:05d}.npz" if isinstance(index, int) else f"snap_{index}.npz"
    return Path(out_dir) / name


def config_to_dict(config: Config) -> dict:
    d = dataclasses.asdict(config)
    d["box"] = dict(lo=list(config.box.lo), hi=list(config.box.hi), periodic=list(config.box.periodic))
    return d


def config_from_dict(d: dict) -> Config:
    d = dict(d)
    d["box"] = Box(tuple(d["box"]["lo"]), tuple(d["box"]["hi"]), tuple(d["box"]["periodic"]))
    return Config(**d)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if dataclasses.is_dataclass(obj):
        return _jsonable(dataclasses.asdict(obj))
    if hasattr(obj, "shape") and getattr(obj, "shape", None) == ():
        return float(obj)
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def _write_npz(fh, arrays: dict) -> None:
    np.savez(fh, **arrays)


def _write_npz_compressed(fh, arrays: dict) -> None:
    np.savez_compressed(fh, **arrays)


def check_snapshot_options(fields, compress) -> None:
    """``fields`` one of ``SNAPSHOT_FIELDS`` and ``compress`` a bool, else a one-line ValueError."""
    if not isinstance(fields, str) or fields not in SNAPSHOT_FIELDS:
        raise ValueError(f"snapshot fields={fields!r}; choose one of {', '.join(SNAPSHOT_FIELDS)}")
    if not isinstance(compress, (bool, np.bool_)):
        raise ValueError(f"snapshot compress={compress!r}; need True or False")


def write_snapshot(path, carry, scene, dt_min: float = 0.0, fields: str = "full", compress: bool = False) -> str:
    """Write the carry atomically to ``path``; returns the path.  ``fields="full"``: the
    state, ρ, P and the restart data (``dt_min``, the run's collapse threshold, kept for
    ``restart``); ``"minimal"``: ``MINIMAL_ARRAYS`` (and ``MINIMAL_OPTIONAL`` where
    carried), for plots only.  ``compress``: zip deflate."""
    check_snapshot_options(fields, compress)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    s, f = carry.state, carry.fluid
    ids = jnp.arange(s.n, dtype=jnp.int32) if s.id is None else s.id
    if fields == "minimal":
        arrays = dict(x=s.x, v=s.v, rho=f.rho, u=s.u, h=s.h, m=s.m, id=ids, time=s.time, version=FORMAT_VERSION)
        arrays |= {k: getattr(s, k) for k in MINIMAL_OPTIONAL if getattr(s, k) is not None}
    else:
        arrays = dict(x=s.x, v=s.v, rho=f.rho, u=s.u, P=f.P, h=s.h, m=s.m, alpha=s.alpha, id=ids, time=s.time,
                      version=FORMAT_VERSION)
        arrays |= {k: getattr(s, k) for k in OPTIONAL_ARRAYS if getattr(s, k) is not None}
        arrays |= {f"fluid.{k}": getattr(carry.fluid, k) for k in _FLUID if getattr(carry.fluid, k) is not None}
        arrays |= {f"rates.{k}": getattr(carry.rates, k) for k in _RATES if getattr(carry.rates, k) is not None}
        arrays |= {"dt": carry.dt, "n_steps": carry.n_steps, "n_builds": carry.n_builds,
                   "nl.x_build": carry.nl.x_build, "nl.h_build": carry.nl.h_build,
                   "nl.capacity": carry.nl.capacity}
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    params = {k: float(getattr(scene.params, k)) for k in scene.params.__dataclass_fields__}
    meta = dict(config=config_to_dict(scene.config), params=params, setup=_jsonable(scene.meta),
                step=int(carry.n_steps), dt_min=float(dt_min))
    if fields == "minimal":
        meta["fields"] = "minimal"
    arrays["meta"] = np.asarray(json.dumps(meta))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as fh:
            (_write_npz_compressed if compress else _write_npz)(fh, arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    fsync_folder(path.parent)
    return str(path)


def fsync_folder(folder) -> None:
    """fsync a folder, so that the renames in it survive a crash of the machine; best
    effort: nothing is done where the system cannot open or sync a folder (Windows, some
    network file systems)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _expected_shape(key, n, d):
    if key in _SCALARS:
        return ()
    if key in ("x", "nl.x_build"):
        return (n, d)
    if key in _VECTORS:
        return (n, 3)
    if key in ARRAYS or key in ("id", "nl.h_build"):
        return (n,)
    return None  # another per-particle field of Fluid or Rates: (N,) or (N, k)


KNOWN_FIELDS = ARRAYS + ("time", "version", "meta", "id") + OPTIONAL_ARRAYS + RESTART_ARRAYS + RESTART_FIELDS


def _one_line(err) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _check_archive(path) -> None:
    """The .npz file's zip structure and the CRC-32 of every member (``zipfile.testzip``
    reads them all): a damaged byte anywhere in the data, a truncation or a damaged
    directory raises a one-line ValueError naming the member where it is known."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except Exception as err:   # BadZipFile, EOFError, an unsupported method or flag, ...
        raise ValueError(f"snapshot {path}: not a readable .npz file ({_one_line(err)})") from None
    if bad is not None:
        raise ValueError(f"snapshot {path}: field {bad.removesuffix('.npy')!r} is damaged (its CRC-32 does not "
                         "match the data)")


def _stored_fields(data) -> str:
    """``meta["fields"]`` of an open .npz (``"full"`` where absent or unreadable: the
    checks of ``load_snapshot`` then name what is wrong)."""
    try:
        meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
    except Exception:   # damaged or not JSON: reported by load_snapshot's check of meta
        return "full"
    return meta.get("fields", "full") if isinstance(meta, dict) else "full"


def load_snapshot(path) -> dict:
    """Read and validate a snapshot: the archive's CRC-32s, no field outside
    ``KNOWN_FIELDS``, the format version, every field of ``ARRAYS`` (of ``MINIMAL_ARRAYS``
    for a minimal snapshot; and of ``RESTART_ARRAYS`` where any is present) with numbers
    of its shape (N from ``m``, d
    from ``x``), finite, ``id`` a permutation of 0..N-1, and ``meta`` a JSON object; a
    failure raises a one-line ``ValueError`` naming the field (``FileNotFoundError``
    where there is no file).

    Returns a dict of numpy arrays in the file's order (``id`` = 0..N-1 for a file of
    format 2 or 3, which has none) plus ``time`` (float) and ``meta`` (dict).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"snapshot {path} does not exist")
    if path.is_dir():
        raise ValueError(f"snapshot {path}: is a folder, not a snapshot file")
    _check_archive(path)
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:  # truncated or not an npz file at all
        raise ValueError(f"snapshot {path}: not a readable .npz file ({_one_line(err)})") from None
    with data:
        unknown = sorted(set(data.files) - set(KNOWN_FIELDS))
        if unknown:
            raise ValueError(f"snapshot {path}: unexpected field(s) {unknown} (a damaged file, or not a "
                             "spmhd-jax snapshot)")
        if "version" not in data.files:
            raise ValueError(f"snapshot {path}: missing field version (written before format "
                             f"{FORMAT_VERSION}, or not a spmhd-jax snapshot)")
        minimal = _stored_fields(data) == "minimal"
        restart = any(k in data.files for k in RESTART_ARRAYS)
        if minimal and restart:
            raise ValueError(f"snapshot {path}: field meta says a minimal snapshot but it holds restart field(s) "
                             f"{[k for k in RESTART_ARRAYS if k in data.files]}")
        want = (MINIMAL_ARRAYS if minimal else ARRAYS) + ("time", "meta") + (RESTART_ARRAYS if restart else ())
        missing = [k for k in want if k not in data.files]
        extra = ("id",) + OPTIONAL_ARRAYS + (tuple(k for k in ARRAYS if k not in MINIMAL_ARRAYS) if minimal else ())
        want = want + tuple(k for k in extra + (RESTART_FIELDS if restart else ()) if k in data.files)
        out = {}
        for k in ("version",) + tuple(k for k in want if k in data.files):
            try:
                out[k] = np.array(data[k])
            except Exception as err:   # a damaged .npy header or data
                raise ValueError(f"snapshot {path}: field {k} cannot be read ({_one_line(err)})") from None
    version = out.pop("version")
    if version.shape != () or not np.issubdtype(version.dtype, np.integer) or int(version) not in READABLE_VERSIONS:
        raise ValueError(f"snapshot {path}: field version is {version.tolist()!r}; this code reads "
                         f"formats {READABLE_VERSIONS}")
    if missing:
        raise ValueError(f"snapshot {path}: missing field(s) {missing}")
    meta = out["meta"]
    try:
        if meta.shape != () or meta.dtype.kind != "U":
            raise ValueError(f"a {meta.dtype} array of shape {meta.shape}, not a string")
        out["meta"] = json.loads(str(meta))
        if not isinstance(out["meta"], dict):
            raise ValueError(f"a JSON {type(out['meta']).__name__}, not an object")
    except ValueError as err:   # json.JSONDecodeError is a ValueError
        raise ValueError(f"snapshot {path}: field meta is not valid JSON ({_one_line(err)})") from None
    for k in want:
        if k != "meta" and out[k].dtype.kind not in "fiu":
            raise ValueError(f"snapshot {path}: field {k} holds {out[k].dtype} values, not numbers")
    if out["x"].ndim != 2 or not 1 <= out["x"].shape[1] <= 3:
        raise ValueError(f"snapshot {path}: field x has shape {out['x'].shape}, expected (N, d) with d in 1..3")
    if out["m"].ndim != 1:
        raise ValueError(f"snapshot {path}: field m has shape {out['m'].shape}, expected (N,)")
    n, d = out["m"].shape[0], out["x"].shape[1]
    for k in want:
        if k == "meta":
            continue
        shape, expect = out[k].shape, _expected_shape(k, n, d)
        if expect is None and len(shape) in (1, 2) and shape[0] == n:
            expect = shape
        if shape != expect:
            raise ValueError(f"snapshot {path}: field {k} has shape {shape}, expected {expect or '(N,) or (N, k)'} (N={n}, d={d})")
        if not np.all(np.isfinite(out[k])):
            bad = int(np.argmax(~np.isfinite(out[k]).reshape(n, -1).all(axis=1))) if shape else -1
            where = f" (first at particle {bad})" if shape else ""
            raise ValueError(f"snapshot {path}: field {k} has non-finite values{where}")
    if "id" not in out:
        out["id"] = np.arange(n, dtype=np.int32)
    elif not np.issubdtype(out["id"].dtype, np.integer) or not np.array_equal(np.sort(out["id"]), np.arange(n)):
        raise ValueError(f"snapshot {path}: field id is not a permutation of 0..{n - 1} (dtype {out['id'].dtype})")
    out["id"] = out["id"].astype(np.int32)
    out["time"] = float(out["time"])
    return out


def snapshot_arrays(snap, scene=None) -> dict:
    """Per-particle numpy arrays (x, v, rho, u, h, m, id and where present B, P, psi,
    alpha, alpha_B, divB; P of a minimal snapshot from the equation of state in its
    meta) in the order of the particles' ids (particle i has id i), with
    ``time``, ``kernel``, ``hfact``, ``gamma`` and ``box`` (None where unknown), from a
    snapshot dict (``load_snapshot``), a snapshot path, or a RunResult (the plots and the
    sarracen export take any of these).  A RunResult does not carry its Config: pass its
    ``scene`` for the kernel, h_fact, γ and box.  What this function returns is returned
    unchanged."""
    if isinstance(snap, (str, Path)):
        snap = load_snapshot(snap)
    if isinstance(snap, dict) and "box" in snap and "meta" not in snap:   # already these arrays
        return snap
    if hasattr(snap, "carry"):
        c = snap.carry
        s, f = c.state, c.fluid
        out = dict(x=s.x, v=s.v, B=s.B, rho=f.rho, P=f.P, u=s.u, h=s.h, m=s.m, psi=s.psi, alpha=s.alpha,
                   alpha_B=s.alpha_B, divB=c.rates.divB, id=s.id)
        out = _in_id_order({k: np.asarray(v) for k, v in out.items() if v is not None})
        out["time"] = float(s.time)
        out["kernel"] = None if scene is None else scene.config.kernel
        out["hfact"] = None if scene is None else float(scene.params.hfact)
        out["gamma"] = None if scene is None else float(scene.params.gamma)
        out["box"] = None if scene is None else scene.config.box
        return out
    if not isinstance(snap, dict):
        raise ValueError(f"snapshot_arrays: expected a snapshot dict, path or RunResult, got {type(snap).__name__}")
    missing = [k for k in ("x", "v", "rho", "u", "h", "m") if k not in snap]
    if missing:
        raise ValueError(f"snapshot_arrays: the snapshot has no field(s) {missing}")
    out = {k: np.asarray(snap[k]) for k in ("x", "v", "rho", "u", "h", "m")}
    for k in ("B", "P", "psi", "alpha", "alpha_B", "id"):
        if k in snap:
            out[k] = np.asarray(snap[k])
    if "rates.divB" in snap:
        out["divB"] = np.asarray(snap["rates.divB"])
    out = _in_id_order(out)
    meta = snap.get("meta", {})
    if "P" not in out:   # a minimal snapshot: P from the equation of state
        config, params = meta.get("config", {}), meta.get("params", {})
        if config.get("eos", "adiabatic") == "adiabatic" and "gamma" in params:
            out["P"] = (float(params["gamma"]) - 1.0) * out["rho"] * out["u"]
        elif config.get("eos") == "isothermal" and "cs_iso" in params:
            out["P"] = float(params["cs_iso"]) ** 2 * out["rho"]
    out["time"] = float(snap.get("time", 0.0))
    out["kernel"] = meta.get("config", {}).get("kernel")
    out["hfact"] = meta.get("params", {}).get("hfact")
    out["gamma"] = meta.get("params", {}).get("gamma")
    box = meta.get("config", {}).get("box")
    out["box"] = None if box is None else Box(tuple(box["lo"]), tuple(box["hi"]), tuple(box["periodic"]))
    return out


def _in_id_order(arrays: dict) -> dict:
    """The per-particle numpy ``arrays`` ordered by their ``id`` entry (numbered 0..N-1 in
    the order given where there is none)."""
    n = arrays["x"].shape[0]
    ids = arrays.get("id")
    if ids is None:
        return arrays | {"id": np.arange(n, dtype=np.int32)}
    order = np.argsort(ids, kind="stable")
    return {k: v[order] for k, v in arrays.items()}


def restart(path):
    """The Scene and the Carry stored in a snapshot, to continue its run bit for bit.

    Returns ``(scene, carry, dt_min)``; ``driver.restart`` runs on from them.  The
    neighbour list is rebuilt from the stored build positions, smoothing lengths and
    capacity (with the native backend these give the same rows, so the next steps are
    identical; the jax-md backend's rows may come out in another order, which changes
    the last bits of the sums).
    """
    snap = load_snapshot(path)
    if snap["meta"].get("fields") == "minimal":
        raise ValueError(f"snapshot {path}: a minimal snapshot (--snapshot-fields minimal) holds no restart data; "
                         "restart from checkpoint.npz, snap_final.npz or a full snapshot")
    if "dt" not in snap:
        raise ValueError(f"snapshot {path}: no restart data (missing field(s) {list(RESTART_ARRAYS)})")
    meta = snap["meta"]
    for key in ("config", "params", "dt_min"):
        if key not in meta:
            raise ValueError(f"snapshot {path}: field meta has no '{key}'")
    config = config_from_dict(meta["config"])
    if config.ndim != snap["x"].shape[1]:
        raise ValueError(f"snapshot {path}: field x has {snap['x'].shape[1]} components but the "
                         f"stored config's box has ndim={config.ndim}")
    params = default_params(config, **meta["params"])
    j = jnp.asarray
    optional = {k: j(snap[k]) if k in snap else None for k in OPTIONAL_ARRAYS}
    state = State(x=j(snap["x"]), v=j(snap["v"]), m=j(snap["m"]), u=j(snap["u"]), h=j(snap["h"]),
                  alpha=j(snap["alpha"]), time=j(np.asarray(snap["time"], snap["x"].dtype)), id=j(snap["id"]),
                  **optional)
    try:
        scene = Scene(state=state, config=config, params=params, meta=meta.get("setup", {}))
    except ValueError as err:
        raise ValueError(f"snapshot {path}: {err}") from None
    state = scene.state
    # the Fluid and Rates fields this Config's carry holds (a format-2 file has them all)
    template = _carry_fields(config)

    def restored(prefix, cls):
        missing = [k for k in template[prefix] if f"{prefix}.{k}" not in snap]
        if missing:
            raise ValueError(f"snapshot {path}: missing field(s) {[f'{prefix}.{k}' for k in missing]}")
        return cls(**{k: j(snap[f"{prefix}.{k}"]) if k in template[prefix] else None
                      for k in cls.__dataclass_fields__})

    fluid, rates = restored("fluid", Fluid), restored("rates", Rates)
    search = integrate.neighbour_search(config)
    x_build, h_build, capacity = snap["nl.x_build"], snap["nl.h_build"], int(snap["nl.capacity"])
    nl = search.allocate(x_build, h_build, capacity=capacity)
    n_steps = j(snap["n_steps"])
    carry = Carry(state=state, fluid=fluid, rates=rates, dt=j(snap["dt"]), nl=nl,
                  status=make_status(OK, n_steps, state.time), n_steps=n_steps, n_builds=j(snap["n_builds"]))
    return scene, carry, float(meta["dt_min"])


def _carry_fields(config: Config) -> dict:
    """{"fluid": names, "rates": names}: the Fluid and Rates fields a carry under
    ``config`` holds (not None), from the structure ``integrate.rates_at`` traces."""
    n, d = 4, config.ndim
    sds = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float64)
    vec = sds(n, 3)
    state = State(x=sds(n, d), v=vec, m=sds(n), u=sds(n), h=sds(n), alpha=sds(n), time=sds(),
                  **{k: (vec if k in ("B", "potential") else sds(n)) if carried else None
                     for k, carried in carried_fields(config).items()})
    dens = Density(h=sds(n), rho=sds(n), omega=sds(n), n_iter=jax.ShapeDtypeStruct((), jnp.int32),
                   converged=jax.ShapeDtypeStruct((), bool))

    def fields(state, dens, idx):
        q = integrate.evolved_variables(state, config, dens.rho)
        return integrate.rates_at(state.x, q, state, dens, idx, None, config, default_params(config))

    fluid, rates = jax.eval_shape(fields, state, dens, jax.ShapeDtypeStruct((n, 2), jnp.int32))
    keep = lambda obj: tuple(k for k in obj.__dataclass_fields__ if getattr(obj, k) is not None)
    return dict(fluid=keep(fluid), rates=keep(rates))
