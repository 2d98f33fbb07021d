"""Faults during a run: wall-clock checkpoints and restart from a folder, SIGTERM/SIGINT,
full or unwritable disks, the ∇·B divergence guard."""
import errno
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from spmhd_jax import diagnostics, driver, io, setups


def _small_sod():
    return setups.make_scene("shocktube", preset="sod", ndim=1, nx=30)


def _assert_same_bits(a, b):
    for x, y in zip(jax.tree.leaves(a.state), jax.tree.leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a.carry.n_steps) == int(b.carry.n_steps)


def test_checkpoints_keep_the_one_before_and_a_folder_restarts_bit_for_bit(tmp_path):
    scene = _small_sod()
    reference = driver.run(scene, 0.05, chunk_steps=3)
    run = driver.run(scene, 0.05, chunk_steps=3, checkpoint_every=1e-6, checkpoint_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz", "checkpoint_prev.npz"]
    assert io.load_snapshot(tmp_path / "checkpoint.npz")["time"] == pytest.approx(0.05, abs=1e-14)
    prev = io.load_snapshot(tmp_path / "checkpoint_prev.npz")
    assert 0.0 < prev["time"] < 0.05
    _assert_same_bits(run, reference)
    # the newest lost (a crash while it was renamed): the folder restarts from the one before
    (tmp_path / "checkpoint.npz").unlink()
    (tmp_path / "checkpoint.npz.tmp").write_bytes(b"half a file")
    assert driver.newest_restart(tmp_path) == tmp_path / "checkpoint_prev.npz"
    resumed = driver.restart(tmp_path, 0.05, chunk_steps=3)
    _assert_same_bits(resumed, reference)


def test_checkpoint_arguments_are_checked(tmp_path):
    scene = _small_sod()
    with pytest.raises(ValueError, match="checkpoint_every"):
        driver.run(scene, 0.05, checkpoint_every=0.0, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="needs a checkpoint_dir"):
        driver.run(scene, 0.05, checkpoint_every=1.0)
    with pytest.raises(ValueError, match="checkpoint_every is None"):
        driver.run(scene, 0.05, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="no complete restart snapshot"):
        driver.restart(tmp_path, 0.05)


_CHILD = """
import sys, time
from spmhd_jax import driver, setups
scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=30)
try:
    driver.run(scene, 0.05, chunk_steps=1, checkpoint_every=1e-6, checkpoint_dir=sys.argv[1],
               on_chunk=lambda carry: time.sleep(0.3))
except driver.RunInterrupted as err:
    print(err)
    print("PATH", err.path, err.signum)
    sys.exit(3)
"""


def test_sigterm_ends_the_chunk_with_a_restart_snapshot(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(driver.__file__).parents[1]))
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(_CHILD), str(tmp_path)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "checkpoint.npz").exists():
            assert child.poll() is None and time.monotonic() < deadline, child.stderr.read()
            time.sleep(0.02)
        child.send_signal(signal.SIGTERM)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 3, err
    assert "stopped by SIGTERM" in out and "spmhd restart" in out and "--t-end 0.05" in out
    path = out.split("PATH ")[1].split()[0]
    assert Path(path) == tmp_path / "checkpoint.npz" and int(out.split()[-1]) == signal.SIGTERM
    assert io.load_snapshot(path)["time"] < 0.05
    scene = _small_sod()
    reference = driver.run(scene, 0.05, chunk_steps=1)
    _assert_same_bits(driver.restart(tmp_path, 0.05, chunk_steps=1), reference)


def test_signal_handlers_are_restored_after_the_run():
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    driver.run(_small_sod(), 0.01, chunk_steps=5)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_unwritable_or_full_folders_are_refused_before_compiling(tmp_path, monkeypatch):
    scene = _small_sod()
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="out_dir=.* is not writable"):
        driver.run(scene, 0.05, out_dir=tmp_path / "file" / "snaps")
    free = type("usage", (), {"free": 1000})
    monkeypatch.setattr(driver.shutil, "disk_usage", lambda path: free)
    with pytest.raises(ValueError, match="MiB free, the planned snapshots need"):
        driver.run(scene, 0.05, out_dir=tmp_path / "snaps")
    with pytest.raises(ValueError, match="checkpoint_dir=.* MiB free"):
        driver.run(scene, 0.05, checkpoint_every=1.0, checkpoint_dir=tmp_path / "checkpoints")


def _failing_after(monkeypatch, n_ok):
    """io's npz writer: the first ``n_ok`` calls write, the next ones write half and fail
    with ENOSPC."""
    real, calls = io._write_npz, []

    def write(fh, arrays):
        calls.append(1)
        if len(calls) <= n_ok:
            return real(fh, arrays)
        fh.write(b"PK\x03\x04 half a snapshot")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(io, "_write_npz", write)


def test_a_full_disk_mid_run_keeps_the_snapshots_written_and_the_state(tmp_path, monkeypatch):
    scene = _small_sod()
    _failing_after(monkeypatch, 1)
    with pytest.raises(driver.SnapshotWriteError, match="snap_00001.npz failed .*No space left") as info:
        driver.run(scene, 0.05, chunk_steps=7, snapshot_times=(0.01, 0.03), out_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap_00000.npz"]   # no half file, no temporary
    assert io.load_snapshot(tmp_path / "snap_00000.npz")["time"] == 0.0
    assert float(info.value.carry.state.time) == pytest.approx(0.01, abs=1e-14)
    assert info.value.error.errno == errno.ENOSPC


def test_a_full_disk_keeps_the_checkpoints_before(tmp_path, monkeypatch):
    scene = _small_sod()
    _failing_after(monkeypatch, 2)
    with pytest.raises(driver.SnapshotWriteError, match="checkpoint.npz.tmp failed"):
        driver.run(scene, 0.05, chunk_steps=3, checkpoint_every=1e-6, checkpoint_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz", "checkpoint_prev.npz"]
    t_prev, t_last = (io.load_snapshot(tmp_path / n)["time"] for n in ("checkpoint_prev.npz", "checkpoint.npz"))
    assert 0.0 < t_prev < t_last < 0.05


def test_divergence_guard_stops_with_the_last_good_state(tmp_path):
    scene = setups.make_scene("divergence-advection", nx=16)
    with pytest.raises(driver.DivergenceError, match=r"mean divB error .* exceeds divb_limit=1e-12") as info:
        driver.run(scene, 0.1, chunk_steps=2, divb_limit=1e-12, out_dir=tmp_path)
    err = info.value
    assert err.snapshot == str(tmp_path / "snap_last_good.npz")
    assert io.load_snapshot(err.snapshot)["time"] == float(err.last_good.time) == 0.0
    with pytest.raises(ValueError, match="divb_limit"):
        driver.run(scene, 0.1, divb_limit=-1.0)
    # off without a field
    driver.run(_small_sod(), 0.01, chunk_steps=5, divb_limit=1e-12)


def test_divergence_guard_stops_at_the_step_that_crosses_the_limit(tmp_path):
    """Without cleaning the 2D Orszag-Tang vortex's mean h|div B|/|B| grows from 2e-3
    to 1e-2 in about ten steps: the step that takes it above the limit is not taken."""
    scene = setups.make_scene("orszag-tang", nx=16, ndim=2, cleaning=False)
    with pytest.raises(driver.DivergenceError, match=r"exceeds divb_limit=0.01 at step") as info:
        driver.run(scene, 0.1, chunk_steps=4, divb_limit=0.01, out_dir=tmp_path)
    err = info.value
    assert err.eps_mean > 0.01
    _, good, _ = io.restart(err.snapshot)
    assert int(good.n_steps) == int(err.status.step) - 1 > 2
    assert float(good.state.time) == float(err.last_good.time) == float(err.status.time)
    assert 0.005 < float(diagnostics.field_weighted_divb_error(good.state, good.fluid, good.rates)) <= 0.01


def test_divergence_guard_is_on_by_default_at_phantoms_limit():
    import inspect

    from spmhd_jax import cli

    assert inspect.signature(driver.run).parameters["divb_limit"].default == driver.DIVB_LIMIT == 0.1
    parse = lambda *a: cli.argument_parser().parse_args(["run", "orszag-tang", *a])
    assert parse().divb_limit == 0.1 and parse("--divb-limit", "off").divb_limit is None


def test_checkpoints_are_on_by_default_for_a_run_of_more_than_five_minutes():
    from spmhd_jax import cli

    parse = lambda *a: cli.argument_parser().parse_args(["run", "orszag-tang", *a])
    for given, seconds, every in ((), 299.0, None), ((), 301.0, 10.0), (("--checkpoint-every", "off"), 1e5, None), \
                                 (("--checkpoint-every", "2"), 10.0, 2.0):
        args = parse(*given)
        cli.default_checkpoints(args, seconds)
        assert args.checkpoint_every == every, (given, seconds)


def test_sigint_writes_an_interrupted_snapshot_and_a_second_signal_is_left_to_the_default(tmp_path):
    seen = []

    def interrupt(carry):
        if not seen:
            os.kill(os.getpid(), signal.SIGINT)
        seen.append(signal.getsignal(signal.SIGINT))

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(driver.RunInterrupted, match="stopped by SIGINT; restart snapshot .*snap_interrupted.npz") as info:
        driver.run(_small_sod(), 0.05, chunk_steps=3, out_dir=tmp_path, on_chunk=interrupt)
    assert len(seen) == 1 and seen[0] == signal.SIG_DFL and signal.getsignal(signal.SIGINT) == before
    err = info.value
    assert err.signum == signal.SIGINT and err.path == str(tmp_path / "snap_interrupted.npz")
    assert io.load_snapshot(err.path)["time"] == float(err.carry.state.time) < 0.05


def _cli_env(**extra):
    """The environment of a CLI subprocess: this checkout on the path, and the test
    run's persistent compilation cache (the same XLA flags: its programs load)."""
    env = dict(os.environ, PYTHONPATH=str(Path(driver.__file__).parents[1]), **extra)
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.2",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return env


# the 2D Orszag-Tang vortex at 32² to t = 1: about 300 steps, a few seconds of run
KILLED_RUN = ["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=32", "--t-end", "1.0", "--devices", "1"]


def _arrays(path):
    with np.load(path) as data:
        return {k: np.array(data[k]) for k in data.files if k != "meta"}


def _killed_and_restarted(tmp_path, reference, rng):
    """One trial: the run in a subprocess with a checkpoint every 1.2 s, SIGKILLed at a
    random moment up to 1 s after its first checkpoint exists, then ``spmhd restart
    DIR``; its final snapshot must be the uninterrupted run's, bit for bit."""
    from spmhd_jax import cli

    out = tmp_path / f"killed_{rng.random():.6f}"
    child = subprocess.Popen([sys.executable, "-m", "spmhd_jax.cli", *KILLED_RUN, "--checkpoint-every", "0.02",
                              "--out", str(out)], env=_cli_env(), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while not (out / "checkpoint.npz").exists():
            assert child.poll() is None, child.stderr.read()
            assert time.monotonic() < deadline, "no checkpoint within 180 s"
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 1.0))
        assert child.poll() is None, "the run ended before it was killed"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    start = io.load_snapshot(driver.newest_restart(out))
    assert 0.0 < start["time"] < 1.0 and not (out / "snap_final.npz").exists()
    assert cli.main(["restart", str(out), "--t-end", "1.0"]) == 0
    final = _arrays(out / "snap_final.npz")
    assert final.keys() == reference.keys()
    assert [k for k in final if not np.array_equal(final[k], reference[k])] == []
    return start["time"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    from spmhd_jax import cli

    out = tmp_path_factory.mktemp("uninterrupted")
    assert cli.main([*KILLED_RUN, "--out", str(out)]) == 0
    return _arrays(out / "snap_final.npz")


def test_sigkill_after_a_checkpoint_restarts_from_the_folder_bit_for_bit(tmp_path, uninterrupted):
    import random

    _killed_and_restarted(tmp_path, uninterrupted, random.Random())


@pytest.mark.slow
def test_sigkill_at_three_random_moments(tmp_path, uninterrupted):
    import random

    rng = random.Random()
    times = [_killed_and_restarted(tmp_path, uninterrupted, rng) for _ in range(3)]
    assert all(0.0 < t < 1.0 for t in times)


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs mounted at a folder of ``tmp_path`` where this process may mount one
    (as root), else None."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = False
    if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount"):
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)],
                                 capture_output=True).returncode == 0
    yield disk if mounted else None
    if mounted:
        subprocess.run(["umount", str(disk)], check=True)


def _fill(disk):
    """Write a file into ``disk`` until its file system has no room left."""
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for block in (2**20, 2**12, 2**9):
            try:
                while os.write(fd, b"\0" * block):
                    pass
            except OSError as err:
                assert err.errno == errno.ENOSPC
    finally:
        os.close(fd)
    assert shutil.disk_usage(disk).free < 2**12


def test_a_full_disk_ends_the_cli_run_in_one_line_with_the_snapshot_before(tmp_path, small_disk, monkeypatch,
                                                                           capsys):
    """On a 4 MiB tmpfs that fills up after the first snapshot (a real ENOSPC; where no
    tmpfs can be mounted, io's writer fails the second snapshot with ENOSPC after
    writing half of it): exit 1, one line naming the snapshot and the cause; the first
    snapshot loads; nothing half-written has a final name, no temporary file is left."""
    from spmhd_jax import cli

    if small_disk is not None:
        out = small_disk / "run"
        real = io.write_snapshot

        def write_then_fill(path, *args, **kwargs):
            written = real(path, *args, **kwargs)
            _fill(small_disk)
            return written

        monkeypatch.setattr(io, "write_snapshot", write_then_fill)
    else:
        out = tmp_path / "run"
        _failing_after(monkeypatch, 1)
    rc = cli.main(["run", "shocktube", "--set", "nx=32", "--t-end", "0.05", "--snapshots", "2", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and err.startswith("spmhd: "), err
    assert "snap_00001.npz failed (No space left on device)" in err
    assert f"resume with: spmhd restart {out} --t-end T" in err and "SnapshotWriteError" not in err
    assert sorted(p.name for p in out.iterdir()) == ["snap_00000.npz"]
    assert io.load_snapshot(out / "snap_00000.npz")["time"] == 0.0
