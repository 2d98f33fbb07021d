"""Runs on two CPU devices against one, in a process of its own (JAX must be told the
CPU device count before it starts): prints one JSON line of the measured differences.
Used by tests/test_devices.py."""
import json
import sys
import tempfile

from spmhd_jax import devices

devices.use_cpu_devices(2)

import numpy as np  # noqa: E402

from spmhd_jax import driver, integrate, setups  # noqa: E402

FIELDS = ("x", "v", "u", "h", "B", "psi", "alpha")


def relative(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))


def rates_difference(scene, n_dev):
    """The largest relative difference of the rates at the initial state, D devices against one."""
    one = integrate.prepare(scene)
    with devices.on(n_dev) as mesh:
        placed = type(scene)(devices.place(scene.state, scene.state.n, mesh), scene.config, scene.params, scene.meta)
        many = integrate.prepare(placed)
    diffs = {k: relative(getattr(one.rates, k), getattr(many.rates, k))
             for k in ("dvdt", "dudt", "dwdt") if getattr(one.rates, k) is not None}
    # the divergences (and dψ/dt = -c_h ∇·B) are round-off where the fields are
    # divergence-free: relative to max|v| / min h, max|B| / min h, max c_h max|B| / min h
    a, b = one, many
    h_min = np.asarray(a.fluid.h).min()
    floors = {"divv": np.abs(np.asarray(a.state.v)).max() / h_min,
              "divB": np.abs(np.asarray(a.fluid.B)).max() / h_min,
              "dpsidt": np.asarray(a.fluid.c_h).max() * np.abs(np.asarray(a.fluid.B)).max() / h_min}
    for k, scale in floors.items():
        diffs[k] = float(np.abs(np.asarray(getattr(a.rates, k)) - np.asarray(getattr(b.rates, k))).max() / scale)
    diffs["rho"] = relative(one.fluid.rho, many.fluid.rho)
    return max(diffs.values())


def gather_refused(scene, n_dev):
    """Whether a gradient with Config.adjoint = 'gather' on ``n_dev`` devices stops with
    the one-line error (the gather adjoint runs on one device)."""
    import jax

    from spmhd_jax import diagnostics

    config = scene.config.replace(adjoint="gather")
    state0 = integrate.prepare(scene).state
    nl = integrate.allocate_neighbours(state0, config, margin=1.6)
    f = lambda p: diagnostics.kinetic_energy(integrate.run_steps(state0, p, config, nl, 3).state)
    with devices.on(n_dev):
        try:
            jax.jit(jax.grad(f))(scene.params)
        except ValueError as e:
            return "adjoint='gather' runs on one device" in str(e)
    return False


def steps(scene, n_dev, n_steps):
    """The carry after ``n_steps`` steps on ``n_dev`` devices."""
    with devices.on(n_dev) as mesh:
        carry = devices.place(integrate.prepare(scene), scene.state.n, mesh)
        return integrate.advance(carry, scene.params, np.inf, 0.0, scene.config, n_steps)


def state_difference(a, b):
    return max(relative(getattr(a, k), getattr(b, k)) for k in FIELDS if getattr(a, k) is not None)


def main():
    slab = setups.make_scene("orszag-tang", nx=16, nz=12, lattice="close_packed")
    # an odd count: the last device's range is padded
    tube = setups.make_scene("shocktube", preset="brio-wu", ndim=1, nx=101)
    out = {"rates_slab": rates_difference(slab, 2), "rates_odd": rates_difference(tube, 2),
           "odd_n": tube.state.n}
    one, two, again = (steps(slab, n, 20) for n in (1, 2, 2))
    out["steps"] = [int(c.n_steps) for c in (one, two, again)]
    out["sharded"] = len(two.state.x.sharding.device_set)
    out["run_20_steps"] = state_difference(one.state, two.state)
    out["run_to_run"] = state_difference(two.state, again.state)
    out["gather_refused"] = gather_refused(tube, 2)
    with tempfile.TemporaryDirectory() as d:
        t_mid = float(one.state.time) / 2   # the restart: half the 20 steps, then the rest
        t_end = float(one.state.time)
        first = driver.run(slab, t_end, snapshot_times=(t_mid,), out_dir=d, chunk_steps=10, devices=2)
        snap = sorted(p for p in __import__("pathlib").Path(d).glob("snap_0*.npz"))[-1]
        cont = driver.restart(snap, t_end, chunk_steps=10, devices=2)
        out["restart"] = state_difference(first.state, cont.state)
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
