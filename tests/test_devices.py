"""Runs decomposed over a particle mesh (``spmhd_jax.devices``) give the bits of one device."""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from spmhd_jax import cli, devices, setups
from spmhd_jax.neighbours import cell_list

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def two_devices():
    """tests/devices_check.py in a process of its own with two CPU devices."""
    env = dict(os.environ, PYTHONPATH=str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, str(HERE / "devices_check.py")], capture_output=True, text=True,
                          timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_rates_on_two_devices_equal_one(two_devices):
    # 3D Orszag-Tang slab (6,912 particles) and a 1D tube with an odd count (padded range)
    assert two_devices["odd_n"] % 2 == 1
    assert two_devices["rates_slab"] <= 1e-12
    assert two_devices["rates_odd"] <= 1e-12


def test_twenty_steps_on_two_devices(two_devices):
    assert two_devices["steps"] == [20, 20, 20]
    assert two_devices["sharded"] == 2            # the state did live on both devices
    assert two_devices["run_20_steps"] <= 1e-8    # every field, relative to its largest value
    assert two_devices["run_to_run"] == 0.0       # bit-identical at a fixed device count


def test_gather_adjoint_on_two_devices_is_refused(two_devices):
    # a gradient through 3 steps of the 1D tube with Config.adjoint = 'gather' stops with the one-line error
    assert two_devices["gather_refused"]


def test_restart_on_two_devices(two_devices):
    assert two_devices["restart"] <= 1e-12


def test_query_range_rows_are_the_rows_of_the_whole_search():
    scene = setups.make_scene("orszag-tang", nx=16, nz=12, lattice="close_packed")
    x, h = np.asarray(scene.state.x, np.float64), np.asarray(scene.state.h, np.float64)
    box = scene.config.box
    whole = cell_list.rows(x, h, box, 2.3, 120, 2, 2.1)
    first, last = 1000, 2345
    part = cell_list.rows(x, h, box, 2.3, 120, 1, 2.1, queries=(first, last))
    for w, p in zip(whole, part):
        np.testing.assert_array_equal(w[first:last], p)


def test_too_many_devices_is_one_line():
    have = len(jax.devices())
    with pytest.raises(ValueError, match=f"devices: {have + 1} requested, {have} available"):
        devices.mesh(have + 1)
    with pytest.raises(ValueError, match="must be an int >= 1"):
        devices.mesh(0)
    assert devices.choose(10, None) == 1                  # a small problem stays on one device
    assert cli.main(["run", "orszag-tang", "--devices", "0"]) == 2
    assert cli.main(["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=16", "--devices", str(have + 1)]) == 2


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_on_loopback_write_the_single_process_snapshot(tmp_path):
    """``spmhd run`` as two processes (jax.distributed on 127.0.0.1, one CPU device each)
    writes the snapshot of the single-process run (measured: equal bit for bit)."""
    args = ["run", "orszag-tang", "--set", "nx=32", "--set", "nz=24", "--set", "lattice=close_packed",
            "--t-end", "0.05"]
    spmhd = [sys.executable, "-m", "spmhd_jax.cli"]
    env = dict(os.environ, PYTHONPATH=str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    port = _free_port()
    procs = [subprocess.Popen(spmhd + args + ["--out", str(tmp_path / "two"), "--coordinator", f"127.0.0.1:{port}",
                                              "--num-processes", "2", "--process-id", str(i)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
             for i in (0, 1)]
    try:
        outs = [p.communicate(timeout=120)[0] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], outs[0][-2000:] + outs[1][-2000:]
    assert "on 2 devices" in outs[0]
    one = subprocess.run(spmhd + args + ["--out", str(tmp_path / "one"), "--devices", "1"], capture_output=True,
                         text=True, timeout=300, env=env)
    assert one.returncode == 0, one.stderr[-2000:]
    a, b = np.load(tmp_path / "two" / "snap_final.npz"), np.load(tmp_path / "one" / "snap_final.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in b.files:
        if b[k].dtype.kind == "f":
            scale = max(float(np.abs(b[k]).max()), 1e-300)
            assert float(np.abs(a[k] - b[k]).max()) <= 1e-8 * scale, k
        else:
            np.testing.assert_array_equal(a[k], b[k])
