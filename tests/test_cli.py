"""The command line tool."""
import json

from spmhd_jax import cli


def test_list_shows_setups_and_parameters(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for key in ("shocktube", "ndim", "nx", "gamma", "left.rho", "right.Bz", "x_interface", "x_min", "x_max"):
        assert key in out


def test_run_writes_snapshots_picture_and_table(tmp_path, capsys):
    out = tmp_path / "sod"
    rc = cli.main(["run", "shocktube", "--set", "nx=40", "--set", "left.P=2.0", "--t-end", "0.05",
                   "--out", str(out), "--snapshots", "1"])
    assert rc == 0
    printed = capsys.readouterr().out
    png = out / "shocktube_sod.png"
    assert png.exists() and png.stat().st_size > 10_000 and str(png) in printed
    assert (out / "snap_final.npz").exists() and (out / "snap_00001.npz").exists()
    table = json.loads((out / "shocktube_sod.json").read_text())
    assert table["time"] == 0.05 and table["L1"]["rho"] < 0.05
