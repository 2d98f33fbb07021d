"""The command line's options: version, precision, snapshot times, diagnostics, timings,
restart, output names and permissions, plot (its one-line failures are in
test_bad_input.py)."""
import stat

import numpy as np
import pytest

import spmhd_jax
from spmhd_jax import cli, driver, integrate

TUBE = ["run", "shocktube", "--set", "nx=32"]


def _run(tmp_path, *extra, out="out"):
    return cli.main([*TUBE, "--out", str(tmp_path / out), *extra])


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"spmhd {spmhd_jax.__version__}"


def test_dtype_float32_snapshots_in_float32(tmp_path):
    assert _run(tmp_path, "--t-end", "0.05", "--dtype", "float32") == 0
    snap = np.load(tmp_path / "out" / "snap_final.npz")
    assert snap["x"].dtype == np.float32 and snap["rho"].dtype == np.float32
    assert float(snap["time"]) == np.float32(0.05)


def test_snapshot_every_writes_one_per_interval(tmp_path):
    assert _run(tmp_path, "--t-end", "0.1", "--snapshot-every", "0.03") == 0
    out = tmp_path / "out"
    times = [float(np.load(out / f"snap_{i:05d}.npz")["time"]) for i in range(4)]
    assert np.allclose(times, [0.0, 0.03, 0.06, 0.09], rtol=0, atol=1e-15)
    assert not (out / "snap_00004.npz").exists() and (out / "snap_final.npz").exists()


def test_history_starts_at_zero_with_about_ten_rows(tmp_path, monkeypatch):
    seen = {}
    real = driver.run

    def spy(*a, **kw):
        result = real(*a, **kw)
        seen["result"] = result
        return result

    monkeypatch.setattr(driver, "run", spy)
    assert _run(tmp_path, "--t-end", "0.05") == 0
    hist = seen["result"].history
    assert hist[0]["time"] == 0.0 and hist[0]["step"] == 0
    assert len(hist) >= 10 and hist[-1]["time"] == 0.05
    assert _run(tmp_path, "--t-end", "0.05", "--diagnostics-every", "7", out="b") == 0
    gaps = [b["step"] - a["step"] for a, b in zip(seen["result"].history, seen["result"].history[1:])]
    assert gaps[0] == 7 and all(g <= 7 for g in gaps)   # chunks of 7 steps, the last one cut at t_end


def test_compile_and_run_times_reported_apart(tmp_path, capsys):
    assert _run(tmp_path, "--t-end", "0.05") == 0
    out = capsys.readouterr().out
    assert "first chunk" in out and "incl. compiling" in out and "ns per particle-step" in out


def test_restart_continues_bit_for_bit(tmp_path, capsys):
    assert _run(tmp_path, "--t-end", "0.1", "--snapshot-every", "0.05", out="full") == 0
    half = tmp_path / "full" / "snap_00001.npz"
    assert float(np.load(half)["time"]) == 0.05
    assert cli.main(["restart", str(half), "--t-end", "0.1", "--out", str(tmp_path / "cont")]) == 0
    a, b = np.load(tmp_path / "full" / "snap_final.npz"), np.load(tmp_path / "cont" / "snap_final.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        if k != "meta":
            assert np.array_equal(a[k], b[k]), k
    # into the snapshot's own folder by default, where its run's snapshots are expected
    capsys.readouterr()
    assert cli.main(["restart", str(half), "--t-end", "0.1"]) == 0
    assert "warning" not in capsys.readouterr().err
    c = np.load(tmp_path / "full" / "snap_final.npz")
    assert all(np.array_equal(a[k], c[k]) for k in a.files if k != "meta")


@pytest.mark.filterwarnings("ignore:shocktube. no reference solution")
def test_outputs_named_by_preset_readable_and_old_snapshots_warned(tmp_path, capsys):
    assert _run(tmp_path, "--t-end", "0.05", "--set", "preset=brio-wu") == 0
    out = tmp_path / "out"
    assert (out / "shocktube_brio-wu.png").exists() and (out / "shocktube_brio-wu.json").exists()
    for p in out.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o644, p
    assert "warning" not in capsys.readouterr().err
    assert _run(tmp_path, "--t-end", "0.05") == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning" in err and "snap_" in err
    assert (out / "shocktube_sod.png").exists()


def test_plot_profile_1d_and_map_2d(tmp_path, capsys):
    assert _run(tmp_path, "--t-end", "0.05") == 0
    snap = tmp_path / "out" / "snap_final.npz"
    assert cli.main(["plot", str(snap)]) == 0
    png = tmp_path / "out" / "snap_final_rho.png"
    assert png.stat().st_size > 5_000 and stat.S_IMODE(png.stat().st_mode) == 0o644
    assert cli.main(["plot", str(snap), "vx", "--out", str(tmp_path / "vx.png")]) == 0
    assert (tmp_path / "vx.png").exists()
    assert cli.main(["plot", str(snap), "|v|"]) == 0
    assert (tmp_path / "out" / "snap_final_absv.png").exists()
    assert cli.main(["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=16", "--t-end", "0.01",
                     "--out", str(tmp_path / "ot")]) == 0
    assert cli.main(["plot", str(tmp_path / "ot" / "snap_final.npz"), "By", "--out", str(tmp_path / "by.png")]) == 0
    assert (tmp_path / "by.png").stat().st_size > 5_000
    capsys.readouterr()
    assert cli.main(["plot", str(snap), "nonsense"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nonsense" in err


def test_snapshot_options_refused_before_compiling(tmp_path, monkeypatch):
    def no_compile(scene):
        raise AssertionError("compiled before the options were checked")

    monkeypatch.setattr(integrate, "prepare", no_compile)
    assert _run(tmp_path, "--snapshot-every", "nan") == 2
    assert _run(tmp_path, "--diagnostics-every", "-1") == 2


def test_debug_shows_the_exception(tmp_path):
    with pytest.raises(ValueError):
        cli.main([*TUBE, "--set", "gamma=abc", "--out", str(tmp_path), "--debug"])


def test_checkpoint_every_writes_a_restart_checkpoint(tmp_path):
    """--checkpoint-every: a complete restart snapshot (here after every chunk and at the end)."""
    from spmhd_jax import io

    rc = cli.main(["run", "shocktube", "--set", "nx=32", "--t-end", "0.02", "--checkpoint-every", "1e-9",
                   "--out", str(tmp_path)])
    assert rc == 0
    snap = io.load_snapshot(tmp_path / "checkpoint.npz")
    assert snap["time"] == pytest.approx(0.02) and "dt" in snap


def test_minimal_snapshots_on_request_and_complete_restart_snapshots(tmp_path, capsys):
    """--snapshot-fields minimal: the intermediate snapshots are minimal (no P, no
    restart data), snap_final.npz and the checkpoint complete; a minimal one plots,
    refuses ``spmhd restart`` in one line (exit 2), and the run's folder restarts from
    its newest complete snapshot.  --compress deflates every snapshot.  Bad values are
    one-line usage errors (exit 2)."""
    import zipfile

    from spmhd_jax import io

    assert _run(tmp_path, "--t-end", "0.05", "--snapshots", "1", "--snapshot-fields", "minimal", "--compress",
                "--checkpoint-every", "1e-9") == 0
    out = tmp_path / "out"
    for name in ("snap_00000.npz", "snap_00001.npz"):
        snap = io.load_snapshot(out / name)
        assert snap["meta"]["fields"] == "minimal" and "P" not in snap and "dt" not in snap, name
    for name in ("snap_final.npz", "checkpoint.npz"):
        assert "dt" in io.load_snapshot(out / name) and io.restart(out / name), name
    for path in out.glob("*.npz"):
        with zipfile.ZipFile(path) as archive:
            assert {i.compress_type for i in archive.infolist()} == {zipfile.ZIP_DEFLATED}, path.name
    assert cli.main(["plot", str(out / "snap_00001.npz"), "P", "--out", str(tmp_path / "p.png")]) == 0
    capsys.readouterr()
    assert cli.main(["restart", str(out / "snap_00001.npz"), "--t-end", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "minimal snapshot" in err and "no restart data" in err
    assert cli.main(["restart", str(out), "--t-end", "0.06"]) == 0
    assert float(np.load(out / "snap_final.npz")["time"]) == 0.06
    capsys.readouterr()
    for bad in (["--snapshot-fields", "small"], ["--snapshot-fields"], ["--compress", "yes"]):
        assert _run(tmp_path, *bad) == 2, bad
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("spmhd: "), (bad, err)


def test_2d_figure_is_an_interpolated_map(tmp_path, monkeypatch):
    """``spmhd run orszag-tang`` in 2D draws the kernel-interpolated density
    (``plot.interpolate_grids`` over the whole box, at least 200² pixels, every one
    positive) and its PNG's map area holds no background: under 1 % of its pixels
    white (a particle scatter of the 32² vortex left about 73 % of its map white)."""
    import matplotlib.image

    from spmhd_jax import plot

    seen = {}
    real_grids, real_save = plot.interpolate_grids, plot.save

    def grids(*a, **kw):
        images, extent = real_grids(*a, **kw)
        seen.setdefault("images", []).extend(images)
        seen["extent"] = extent
        return images, extent

    def save(fig, path, title=None):
        real_save(fig, path, title)
        seen["box"] = fig.axes[0].get_window_extent().transformed(fig.dpi_scale_trans.inverted())
        seen["size"] = fig.get_size_inches()

    monkeypatch.setattr(plot, "interpolate_grids", grids)
    monkeypatch.setattr(plot, "save", save)
    assert cli.main(["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=16", "--t-end", "0.01",
                     "--out", str(tmp_path)]) == 0
    (rho,) = seen["images"]
    assert seen["extent"] == (0.0, 1.0, 0.0, 1.0) and min(rho.shape) >= 200 and rho.min() > 0
    img = matplotlib.image.imread(tmp_path / "orszag-tang.png")[..., :3]
    scale = img.shape[1] / seen["size"][0]   # pixels per inch of the PNG
    b = seen["box"]
    rows = slice(int(img.shape[0] - b.y1 * scale) + 2, int(img.shape[0] - b.y0 * scale) - 2)
    cols = slice(int(b.x0 * scale) + 2, int(b.x1 * scale) - 2)
    area = img[rows, cols]
    assert area.shape[0] > 200 and area.shape[1] > 200
    assert np.mean(np.all(area > 0.98, axis=-1)) < 0.01
