"""Snapshots: bit-identical restart, atomic writes, validation on load.

Problem: the 2D Orszag-Tang vortex at 16² (256 particles) with MHD, cleaning, the
Morris & Monaghan viscosity switch and the Price & Monaghan (2005) α_B switch (so α,
α_B and ψ all evolve), to t = 0.1 (16 steps) with a snapshot at t = 0.05.
"""
import json
import os

import jax
import numpy as np
import pytest

from spmhd_jax import driver, io, setups

T_SNAP, T_END = 0.05, 0.1


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("restart")
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16, resistivity="price_monaghan2005")
    full = driver.run(scene, T_END, snapshot_times=[T_SNAP], out_dir=d / "full", chunk_steps=20)
    cont = driver.restart(d / "full" / "snap_00001.npz", T_END, out_dir=d / "cont", chunk_steps=20)
    return scene, full, cont, d


def _differing_leaves(a, b):
    la = jax.tree_util.tree_leaves_with_path(a)
    lb = jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    return [jax.tree_util.keystr(p) for (p, x), y in zip(la, lb) if not np.array_equal(np.asarray(x), np.asarray(y))]


def test_restart_continues_bit_for_bit(runs):
    """run(0 → 0.1, snapshot at 0.05) and restart(snapshot at 0.05 → 0.1) end with every
    leaf of the Carry (State incl. α, α_B, ψ, time; derived quantities; rates; Δt;
    neighbour list; step counts) equal under np.array_equal (norm: exact bits)."""
    scene, full, cont, d = runs
    assert float(full.state.time) == T_END and int(cont.carry.n_steps) == int(full.carry.n_steps) == 16
    assert float(np.ptp(np.asarray(full.state.alpha_B))) > 0.1 and float(np.max(np.abs(full.state.psi))) > 0
    assert _differing_leaves(full.carry.state, cont.carry.state) == []
    assert _differing_leaves(full.carry, cont.carry) == []
    # the continued run numbers its snapshots after the one it started from
    assert [os.path.basename(p) for p in cont.snapshots] == ["snap_final.npz"]
    assert io.load_snapshot(d / "cont" / "snap_final.npz")["meta"]["step"] == 16


def test_restart_from_the_first_snapshot(runs, tmp_path):
    """The t = 0 snapshot restarts to the same bits too, and a restarted run that
    writes snapshots names them after its starting snapshot (snap_00001 from snap_00000)."""
    scene, full, _, d = runs
    cont = driver.restart(d / "full" / "snap_00000.npz", T_END, snapshot_times=[T_SNAP],
                             out_dir=tmp_path, chunk_steps=20)
    assert _differing_leaves(full.carry, cont.carry) == []
    assert [os.path.basename(p) for p in cont.snapshots] == ["snap_00001.npz", "snap_final.npz"]
    loaded, _, _ = io.restart(d / "full" / "snap_00001.npz")
    assert loaded.config == scene.config
    assert all(float(getattr(loaded.params, k)) == float(getattr(scene.params, k))
               for k in scene.params.__dataclass_fields__)


def test_failed_write_keeps_the_previous_snapshot(runs, tmp_path, monkeypatch):
    """A writer that fails half-way (some bytes out, then OSError) leaves the previous
    file at the target byte for byte, no file under a new target's name and no
    temporary file behind."""
    _, full, _, _ = runs
    scene = runs[0]
    target = tmp_path / "snap.npz"
    io.write_snapshot(target, full.carry, scene)
    before = target.read_bytes()

    def failing_writer(fh, arrays):
        fh.write(b"PK\x03\x04 half a zip file")
        raise OSError("disk full")

    monkeypatch.setattr(io, "_write_npz", failing_writer)
    with pytest.raises(OSError, match="disk full"):
        io.write_snapshot(target, full.carry, scene)
    with pytest.raises(OSError, match="disk full"):
        io.write_snapshot(tmp_path / "new.npz", full.carry, scene)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap.npz"]
    assert io.load_snapshot(target)["time"] == T_END


def _rewrite(src, dst, change):
    with np.load(src) as data:
        arrays = {k: np.array(data[k]) for k in data.files}
    change(arrays)
    np.savez(dst, **arrays)


def _drop(*keys):
    return lambda a: [a.pop(k) for k in keys]


def _set(key, value):
    return lambda a: a.__setitem__(key, value(a[key]) if callable(value) else value)


def _nan_at(key, i):
    def change(a):
        a[key] = a[key].astype(float)
        a[key].reshape(a[key].shape[0], -1)[i] = np.nan
    return change


BAD_SNAPSHOTS = {
    "missing u": (_drop("u"), r"missing field\(s\) \['u'\]"),
    "missing version": (_drop("version"), "missing field version"),
    "wrong version": (_set("version", np.asarray(1)), "field version is 1"),
    "v with 2 components": (_set("v", lambda v: v[:, :2]), r"field v has shape \(256, 2\), expected \(256, 3\)"),
    "rho too short": (_set("rho", lambda r: r[:-1]), r"field rho has shape \(255,\)"),
    "x with 4 components": (_set("x", lambda x: np.hstack([x, x])), r"field x has shape \(256, 4\)"),
    "NaN in B": (_nan_at("B", 7), r"field B has non-finite values \(first at particle 7\)"),
    "inf in time": (_set("time", np.asarray(np.inf)), "field time has non-finite values"),
    "NaN in a rate": (_nan_at("rates.dvdt", 3), "field rates.dvdt has non-finite"),
    "partial restart data": (_drop("nl.h_build"), r"missing field\(s\) \['nl.h_build'\]"),
    "bad meta": (_set("meta", np.asarray("{not json")), "field meta is not valid JSON"),
}


@pytest.mark.parametrize("case", list(BAD_SNAPSHOTS), ids=list(BAD_SNAPSHOTS))
def test_load_rejects_bad_snapshots(runs, tmp_path, case):
    """Each damaged snapshot raises ValueError naming the field (table above)."""
    change, message = BAD_SNAPSHOTS[case]
    bad = tmp_path / "bad.npz"
    _rewrite(runs[3] / "full" / "snap_00001.npz", bad, change)
    with pytest.raises(ValueError, match=message):
        io.load_snapshot(bad)


def test_restart_needs_restart_data_and_a_valid_file(runs, tmp_path):
    """A snapshot without the restart fields loads but cannot restart; a truncated
    file and a meta without dt_min are rejected with the field named."""
    src = runs[3] / "full" / "snap_00001.npz"
    plain = tmp_path / "plain.npz"
    _rewrite(src, plain, _drop(*io.RESTART_ARRAYS))
    assert io.load_snapshot(plain)["x"].shape == (256, 2)
    with pytest.raises(ValueError, match="no restart data"):
        io.restart(plain)
    no_dt_min = tmp_path / "meta.npz"

    def drop_dt_min(a):
        meta = json.loads(str(a["meta"]))
        del meta["dt_min"]
        a["meta"] = np.asarray(json.dumps(meta))

    _rewrite(src, no_dt_min, drop_dt_min)
    with pytest.raises(ValueError, match="field meta has no 'dt_min'"):
        io.restart(no_dt_min)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(src.read_bytes()[:1000])
    with pytest.raises(ValueError, match="not a readable .npz file"):
        io.load_snapshot(truncated)


def test_minimal_and_compressed_snapshots(runs, tmp_path):
    """A minimal snapshot holds exactly x, v, rho, u, h, m, id, B, psi (this Config's
    optional fields), time, version and meta (with fields='minimal'); it loads, gives
    the plots P from the EOS, P = (γ-1)ρu of the stored u (the full snapshot's P is
    that of the last force evaluation, at the predicted u: measured within 1.3e-3
    relative, tolerance 3e-3), and refuses to restart in one line.  A compressed full snapshot is
    zip-deflated, smaller, and restarts to the same Carry as the plain one."""
    import zipfile

    scene, carry = io.restart(runs[3] / "full" / "snap_00001.npz")[:2]
    minimal = io.write_snapshot(tmp_path / "minimal.npz", carry, scene, fields="minimal")
    with np.load(minimal) as data:
        assert set(data.files) == {"x", "v", "rho", "u", "h", "m", "id", "B", "psi", "time", "version", "meta"}
    snap = io.load_snapshot(minimal)
    assert snap["meta"]["fields"] == "minimal" and "P" not in snap and "dt" not in snap
    a, full = io.snapshot_arrays(snap), io.snapshot_arrays(runs[3] / "full" / "snap_00001.npz")
    np.testing.assert_allclose(a["P"], (5 / 3 - 1) * a["rho"] * a["u"], rtol=1e-14)
    np.testing.assert_allclose(a["P"], full["P"], rtol=3e-3)
    assert np.array_equal(a["x"], full["x"])
    with pytest.raises(ValueError, match=r"a minimal snapshot \(--snapshot-fields minimal\) holds no restart data"):
        io.restart(minimal)
    plain = io.write_snapshot(tmp_path / "plain.npz", carry, scene)
    packed = io.write_snapshot(tmp_path / "packed.npz", carry, scene, compress=True)
    with zipfile.ZipFile(packed) as archive:
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_DEFLATED}
    assert os.path.getsize(packed) < os.path.getsize(plain)
    assert not _differing_leaves(io.restart(plain)[1], io.restart(packed)[1])
    for bad, message in ((dict(fields="small"), "snapshot fields='small'; choose one of full, minimal"),
                         (dict(compress="yes"), "snapshot compress='yes'; need True or False")):
        with pytest.raises(ValueError, match=message):
            io.write_snapshot(tmp_path / "bad.npz", carry, scene, **bad)
