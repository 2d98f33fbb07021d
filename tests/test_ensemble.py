"""ensemble.py: a vmapped ensemble with a shared rebuild schedule, sharded over 2 host
devices, against sequential runs of its members."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spmhd_jax import ensemble, setups

ROOT = Path(__file__).resolve().parents[1]

_SCRIPT = r"""
import json
import jax
import numpy as np
from spmhd_jax import ensemble, integrate, setups

assert len(jax.devices()) == 2, jax.devices()
scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=40)
ens = ensemble.make_ensemble(scene, params=[{"alpha": 1.0}, {"alpha": 0.5}], seeds=[0, 1], v_noise=0.05)
seq = jax.jit(integrate.run_steps, static_argnames=("config", "n_steps"))
result = {}
for batching in ("vmap", "map"):
    c = ensemble.run(ens, 30, devices=jax.devices(), batching=batching)
    out = dict(devices=len({d for d in c.state.x.sharding.device_set}), codes=np.asarray(c.status.code).tolist(),
               builds=np.asarray(c.n_builds).tolist(), seq_builds=[], dx=[], dv=[], du=[])
    for i in range(ens.size):
        s, p, nl = ensemble.member(ens, i)
        ci = seq(s, p, ens.config, nl, 30)
        assert int(ci.status.code) == 0
        out["seq_builds"].append(int(ci.n_builds))
        for k, a, b in (("dx", ci.state.x, c.state.x[i]), ("dv", ci.state.v, c.state.v[i]),
                        ("du", ci.state.u, c.state.u[i])):
            out[k].append(float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(a)))))
    result[batching] = out
print("RESULT " + json.dumps(result))
"""


def test_two_member_ensemble_on_two_host_devices_matches_sequential_runs():
    """A 2-member ensemble (1D Sod, nx = 40, members with α = 1 | 0.5 and seeded 5 %
    velocity perturbations) run for 30 steps, sharded over 2 forced host devices
    (XLA_FLAGS set before jax is imported, in a subprocess), against each member's
    sequential run: max |Δ| relative to max |q| of x, v, u measured 0 (bit-identical
    here; asserted 1e-12, since a shared rebuild may change the summation order).
    Each device shares the rebuilds of its own members only: with one member per device,
    each member rebuilds as in its sequential run (measured 29 | 28, as sequentially)."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    for out in json.loads(line[len("RESULT "):]).values():
        assert out["devices"] == 2 and out["codes"] == [0, 0]
        assert max(out["dx"] + out["dv"] + out["du"]) <= 1e-12, out
        assert out["builds"] == out["seq_builds"], out


def test_bad_ensemble_input_raises():
    """Input errors name the argument before anything is compiled."""
    scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=20)
    with pytest.raises(ValueError, match="params and/or seeds"):
        ensemble.make_ensemble(scene)
    with pytest.raises(ValueError, match="2 params but 3 seeds"):
        ensemble.make_ensemble(scene, params=[{}, {}], seeds=[0, 1, 2])
    with pytest.raises(ValueError, match="v_noise"):
        ensemble.make_ensemble(scene, seeds=[0], v_noise=-1.0)
    ens = ensemble.make_ensemble(scene, seeds=[0, 1], v_noise=0.01)
    with pytest.raises(ValueError, match="batching='scan'"):
        ensemble.run(ens, 3, batching="scan")
    with pytest.raises(ValueError, match="shared_rebuild=False applies to batching='vmap' only"):
        ensemble.run(ens, 3, batching="map", shared_rebuild=False)


def test_repeated_runs_reuse_one_compiled_program():
    """``ensemble.run`` compiles once per (config, n_steps, checkpoint, schedule): a second
    call with new member data runs the cached executable (a fresh ``jax.jit`` per call
    recompiled the whole run every time: that was the "11x the CPU of sequential runs" of
    the first ensemble benchmark; now 1.3x at 16², 1.1x at 32²)."""
    scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=20)
    ens = ensemble.make_ensemble(scene, seeds=[0, 1], v_noise=0.01)
    for batching in ensemble.BATCHINGS:
        ensemble.run(ens, 3, batching=batching)
        fn = ensemble._batched_run(ens.config, 3, False, True, None, batching)
        assert fn._cache_size() == 1
        ens2 = ensemble.make_ensemble(scene, seeds=[2, 3], v_noise=0.01)
        c = ensemble.run(ens2, 3, batching=batching)
        assert fn._cache_size() == 1 and ensemble._batched_run(ens.config, 3, False, True, None, batching) is fn
    assert [int(k) for k in c.status.code] == [0, 0]
