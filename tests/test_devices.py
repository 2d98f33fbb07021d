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
