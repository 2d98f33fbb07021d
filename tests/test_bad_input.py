"""Bad input, one table for the command line and one for the API: every case ends in
one line naming what is wrong, with exit status 2 for bad input and 1 for a run
stopped by a failed check (the command line), or a one-line ValueError (the API)."""
import dataclasses
import stat

import equinox as eqx
import jax.numpy as jnp
import pytest

from spmhd_jax import cli, driver, io, setups, sizing
from spmhd_jax.config import Config, default_params

TUBE = ["run", "shocktube", "--set", "nx=32"]
OT2 = ["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=16"]
# without viscosity and conductivity at C_cour = 1 a strong tube goes negative in u
UNSTABLE = ["--set", "C_cour=1.0", "--set", "viscosity=none", "--set", "alpha_u=0", "--set", "left.P=1000",
            "--set", "right.P=0.001", "--t-end", "0.01"]

# (argv, exit status, words the one line holds); FILE is an existing file, OUT a fresh
# folder (added as --out where a run has none), SNAP a restart snapshot at t = 0.01,
# EMPTY an empty folder, JUNK a file that is not a snapshot
CLI_CASES = {
    "t-end negative": ([*TUBE, "--t-end", "-1"], 2, "--t-end -1.0: need a finite time > 0"),
    "t-end zero": ([*TUBE, "--t-end", "0"], 2, "--t-end 0.0"),
    "t-end nan": ([*TUBE, "--t-end", "nan"], 2, "--t-end nan"),
    "t-end inf": ([*TUBE, "--t-end", "inf"], 2, "--t-end inf"),
    "t-end not a number": ([*TUBE, "--t-end", "abc"], 2, "argument --t-end: invalid float value: 'abc'"),
    "snapshots negative": ([*TUBE, "--snapshots", "-3"], 2, "--snapshots -3: need a count >= 0"),
    "snapshots not an int": ([*TUBE, "--snapshots", "2.5"], 2, "argument --snapshots: invalid int value"),
    "snapshot-every negative": ([*TUBE, "--snapshot-every", "-0.1"], 2, "--snapshot-every -0.1"),
    "snapshot-every inf": ([*TUBE, "--snapshot-every", "inf"], 2, "--snapshot-every inf"),
    "snapshot-every nan": ([*TUBE, "--snapshot-every", "nan"], 2, "--snapshot-every nan"),
    "both snapshot options": ([*TUBE, "--snapshots", "2", "--snapshot-every", "0.1"], 2, "give one of them"),
    "diagnostics-every zero": ([*TUBE, "--diagnostics-every", "0"], 2, "--diagnostics-every 0"),
    "diagnostics-every negative": ([*TUBE, "--diagnostics-every", "-1"], 2, "--diagnostics-every -1"),
    "checkpoint-every zero": ([*TUBE, "--checkpoint-every", "0"], 2, "checkpoint_every=0.0 must be a positive"),
    "checkpoint-every negative": ([*TUBE, "--checkpoint-every", "-1"], 2, "checkpoint_every=-1.0"),
    "checkpoint-every nan": ([*TUBE, "--checkpoint-every", "nan"], 2, "checkpoint_every=nan"),
    "divb-limit negative": ([*OT2, "--divb-limit", "-1"], 2, "divb_limit=-1.0 must be a positive number"),
    "divb-limit zero": ([*OT2, "--divb-limit", "0"], 2, "divb_limit=0.0"),
    "devices zero": ([*TUBE, "--devices", "0"], 2, "--devices 0: must be >= 1"),
    "devices too many": ([*TUBE, "--devices", "1000"], 2, "--devices 1000"),
    "coordinator alone": ([*TUBE, "--coordinator", "localhost:1234"], 2, "go together"),
    "dtype float16": ([*TUBE, "--dtype", "float16"], 2, "argument --dtype: invalid choice: 'float16'"),
    "out is a file": ([*TUBE, "--out", "FILE"], 2, "is a file, not a folder"),
    "out under /proc": ([*TUBE, "--out", "/proc/x"], 2, "--out /proc/x: cannot create the folder"),
    "set without =": ([*TUBE, "--set", "gamma"], 2, "--set expects key=value, got 'gamma'"),
    "gamma not a number": ([*TUBE, "--set", "gamma=abc"], 2, "gamma='abc' is not a valid float"),
    "gamma below 1": ([*TUBE, "--set", "gamma=0.5"], 2, "gamma"),
    "nx not an int": ([*TUBE, "--set", "nx=16.7"], 2, "nx='16.7' is not a valid int"),
    "nx text": ([*TUBE, "--set", "nx=abc"], 2, "nx='abc' is not a valid int"),
    "nx too small": ([*TUBE, "--set", "nx=2"], 2, "nx=2"),
    "ndim 4": ([*TUBE, "--set", "ndim=4"], 2, "ndim=4"),
    "unknown preset": ([*TUBE, "--set", "preset=nonsense"], 2, "preset='nonsense'"),
    "unknown lattice": ([*TUBE, "--set", "lattice=hex"], 2, "lattice='hex'"),
    "unknown kernel": ([*TUBE, "--set", "kernel=m5"], 2, "kernel='m5'"),
    "unknown key": ([*TUBE, "--set", "nxx=3"], 2, "unknown key 'nxx'; close matches: nx"),
    "C_cour above 1": ([*TUBE, "--set", "C_cour=2"], 2, "Config.C_cour=2.0 is outside the allowed range"),
    "C_cour nan": ([*TUBE, "--set", "C_cour=nan"], 2, "Config.C_cour=nan"),
    "viscosity unknown": ([*TUBE, "--set", "viscosity=lots"], 2, "viscosity='lots'"),
    "bool not a bool": ([*TUBE, "--set", "conductivity=maybe"], 2, "conductivity='maybe' is not a valid bool"),
    "alpha negative": ([*TUBE, "--set", "alpha=-1"], 2, "Params.alpha=-1.0 is outside the allowed range"),
    "hfact zero": ([*TUBE, "--set", "hfact=0"], 2, "hfact"),
    "isothermal with conductivity": ([*TUBE, "--set", "eos=isothermal"], 2, "conductivity=True makes no sense"),
    "x_min above x_max": ([*TUBE, "--set", "x_min=1", "--set", "x_max=0"], 2, "x_min=1.0, x_max=0.0"),
    "interface outside": ([*TUBE, "--set", "x_interface=2"], 2, "x_interface=2.0"),
    "negative density": ([*TUBE, "--set", "left.rho=-1"], 2, "rho"),
    "nan pressure": ([*TUBE, "--set", "left.P=nan"], 2, "P"),
    "layers in 1D": ([*TUBE, "--set", "transverse_layers=3"], 2, "transverse_layers=3"),
    "tube window reached": (["run", "shocktube", "--set", "preset=sod", "--t-end", "0.3"], 2, "t_end = 0.3"),
    "far interface at the preset's t_end": (["run", "shocktube", "--set", "preset=rj-1a", "--set", "boundary=periodic"],
                                            2, "far (periodic) interface"),
    "unknown setup": (["run", "nonsense"], 2, "unknown setup 'nonsense'"),
    "setup missing": (["run"], 2, "the following arguments are required: setup"),
    "unknown command": (["fly"], 2, "invalid choice: 'fly'"),
    "list nonsense": (["list", "nonsense"], 2, "nothing called 'nonsense' to list"),
    "tube too big for memory": ([*TUBE, "--set", "nx=100000000000"], 2, "particles (1D hydro) need about"),
    "Orszag-Tang nx=100000": (["run", "orszag-tang", "--set", "nx=100000"], 2,
                              "orszag-tang: 120,000,000,000 particles (3D MHD) need about"),
    "Orszag-Tang nx=1200": (["run", "orszag-tang", "--set", "nx=1200"], 2,
                            "orszag-tang: 17,280,000 particles (3D MHD) need about"),
    "a week without --yes": ([*OT2, "--t-end", "1e5"], 2, "pass --yes to run it"),
    "restart missing file": (["restart", "OUT/none.npz", "--t-end", "1"], 2, "does not exist"),
    "restart junk file": (["restart", "JUNK", "--t-end", "1"], 2, "not a readable .npz file"),
    "restart empty folder": (["restart", "EMPTY", "--t-end", "1"], 2, "no complete restart snapshot"),
    "restart to an earlier time": (["restart", "SNAP", "--t-end", "0.005"], 2, "the snapshot is at t = 0.01"),
    "restart without t-end": (["restart", "SNAP"], 2, "the following arguments are required: --t-end"),
    "plot missing file": (["plot", "OUT/none.npz"], 2, "does not exist"),
    "plot unknown field": (["plot", "SNAP", "nonsense"], 2, "nonsense"),
    "plot into a folder": (["plot", "SNAP", "--out", "EMPTY"], 2, "is a folder; name the PNG file"),
    "unstable run": ([*TUBE, *UNSTABLE], 1, "negative internal energy"),
    "divB guard": ([*OT2, "--t-end", "0.02", "--divb-limit", "1e-12"], 1, "exceeds divb_limit=1e-12"),
}


@pytest.fixture(scope="module")
def restart_snapshot(tmp_path_factory):
    d = tmp_path_factory.mktemp("snap")
    scene = setups.make_scene("shocktube", preset="sod", ndim=1, nx=30)
    return driver.run(scene, 0.01, out_dir=d).snapshots[-1]


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_command_line_failures_are_one_line(case, tmp_path, capsys, monkeypatch, restart_snapshot):
    argv, code, words = CLI_CASES[case]
    # the same limit on every machine: 16 GB available
    monkeypatch.setattr(sizing, "available_memory", lambda: (16e9, "MemAvailable"))
    (tmp_path / "FILE").write_text("")
    (tmp_path / "JUNK").write_text("not a snapshot")
    (tmp_path / "EMPTY").mkdir()
    names = dict(FILE=tmp_path / "FILE", JUNK=tmp_path / "JUNK", EMPTY=tmp_path / "EMPTY", SNAP=restart_snapshot)
    args = [str(names[a]) if a in names else a.replace("OUT", str(tmp_path)) for a in argv]
    if args[:1] == ["run"] and "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    assert cli.main(args) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("spmhd: ") and words in err, err
    if code == 1 and case == "unstable run":
        last_good = tmp_path / "out" / "snap_last_good.npz"
        assert str(last_good) in err and "step" in err and "particle" in err
        assert stat.S_IMODE(last_good.stat().st_mode) == 0o644


def _sod():
    return setups.make_scene("shocktube", preset="sod", ndim=1, nx=30)


def _file(folder, name, text):
    (folder / name).write_text(text)
    return folder / name


def _with_params(scene, **values):
    """``scene`` with Params values changed after it was built (past default_params' checks)."""
    params = scene.params
    for name, v in values.items():
        params = eqx.tree_at(lambda p: getattr(p, name), params, jnp.asarray(v, dtype=jnp.float64))
    return dataclasses.replace(scene, params=params)


def _run(t_end=0.05, **kw):
    """driver.run of the Sod tube with ``kw``, a value "TMP/name" meaning that folder of
    the test's temporary one."""
    def call(tmp):
        folder = lambda v: tmp / v[4:] if isinstance(v, str) and v.startswith("TMP/") else v
        return driver.run(_sod(), t_end, **{k: folder(v) for k, v in kw.items()})
    return call


# (call of a temporary folder, words of the one-line ValueError)
API_CASES = {
    "unknown setup": (lambda tmp: setups.make_scene("nonsense"), "unknown setup 'nonsense'"),
    "setup not a string": (lambda tmp: setups.make_scene(3), "unknown setup 3"),
    "unknown key": (lambda tmp: setups.make_scene("shocktube", nxx=3), "unknown parameter(s) ['nxx']"),
    "nx=16.7": (lambda tmp: setups.make_scene("shocktube", nx=16.7), "nx=16.7 is not a valid int"),
    "nx=None": (lambda tmp: setups.make_scene("shocktube", nx=None), "nx=None is not a valid int"),
    "nx=True": (lambda tmp: setups.make_scene("shocktube", nx=True), "nx=True is not a valid int"),
    "nx=inf": (lambda tmp: setups.make_scene("orszag-tang", ndim=2, nx=float("inf")), "nx=inf is not a valid int"),
    "nx a list": (lambda tmp: setups.make_scene("orszag-tang", nx=[16]), "nx=[16] is not a valid int"),
    "bool as text": (lambda tmp: setups.make_scene("shocktube", conductivity="maybe"),
                     "conductivity='maybe' is not a valid bool"),
    "kernel a number": (lambda tmp: setups.make_scene("shocktube", kernel=3), "kernel=3 is not a valid str"),
    "gamma a string": (lambda tmp: setups.make_scene("shocktube", gamma="abc"), "gamma='abc' is not a valid float"),
    "t_end negative": (lambda tmp: setups.make_scene("shocktube", t_end=-1.0), "t_end=-1.0"),
    "tube mass rule": (lambda tmp: setups.make_scene("shocktube", mass="lattice"), "mass='lattice'"),
    "too big for memory": (lambda tmp: setups.make_scene("orszag-tang", nx=100000), "need about"),
    "estimate of a bad key": (lambda tmp: setups.estimate("orszag-tang", ndim=5), "ndim=5"),
    "run to a negative time": (_run(t_end=-1.0), "t_end=-1.0 must be a finite number after the start time"),
    "run to nan": (_run(t_end=float("nan")), "t_end=nan"),
    "run to a string": (_run(t_end="abc"), "t_end='abc'"),
    "snapshot past t_end": (_run(snapshot_times=(0.1,), out_dir="TMP/s"), "snapshot_times holds 0.1, after t_end"),
    "snapshot negative": (_run(snapshot_times=(-0.1,), out_dir="TMP/s"), "before the start time"),
    "snapshot nan": (_run(snapshot_times=(float("nan"),), out_dir="TMP/s"), "snapshot_times holds nan"),
    "snapshot not a sequence": (_run(snapshot_times=0.01, out_dir="TMP/s"), "must be a sequence of times"),
    "snapshots without out_dir": (_run(snapshot_times=(0.01,)), "snapshot_times needs an out_dir"),
    "chunk_steps zero": (_run(chunk_steps=0), "chunk_steps=0 must be a positive int"),
    "chunk_steps a float": (_run(chunk_steps=2.5), "chunk_steps=2.5"),
    "max_steps zero": (_run(max_steps=0), "max_steps=0 must be a positive int"),
    "dt_min negative": (_run(dt_min=-1.0), "dt_min=-1.0"),
    "project_every negative": (_run(project_every=-1), "project_every=-1"),
    "hook not a Hook": (_run(hooks=[object()]), "hooks must be driver.Hook instances"),
    "on_chunk not callable": (_run(on_chunk=3), "on_chunk=3 must be a function"),
    "first_snapshot negative": (_run(first_snapshot=-1), "first_snapshot=-1"),
    "checkpoint_every zero": (_run(checkpoint_every=0.0, checkpoint_dir="TMP/c"), "checkpoint_every=0.0"),
    "checkpoint without a folder": (_run(checkpoint_every=1.0), "needs a checkpoint_dir or an out_dir"),
    "checkpoint folder alone": (_run(checkpoint_dir="TMP/c"), "checkpoint_every is None"),
    "divb_limit negative": (_run(divb_limit=-1.0), "divb_limit=-1.0"),
    "devices zero": (_run(devices=0), "devices: 0 must be an int >= 1"),
    "out_dir under a file": (lambda tmp: driver.run(_sod(), 0.05, out_dir=_file(tmp, "f", "") / "s"),
                             "is not writable"),
    "gamma 0.5 set after the build": (lambda tmp: driver.run(_with_params(_sod(), gamma=0.5), 0.05),
                                      "run: Params.gamma=0.5 is outside the allowed range (1.0, 10.0]"),
    "alpha_min above alpha": (lambda tmp: driver.run(_with_params(_sod(), alpha_min=2.0), 0.05),
                              "Params.alpha_min=2.0 exceeds Params.alpha=1.0"),
    "restart of an empty folder": (lambda tmp: driver.restart(tmp, 0.05), "no complete restart snapshot"),
    "restart of a missing folder": (lambda tmp: driver.newest_restart(tmp / "none"), "is not a folder"),
    "load a folder": (lambda tmp: io.load_snapshot(tmp), "is a folder, not a snapshot file"),
    "load junk": (lambda tmp: io.load_snapshot(_file(tmp, "j.npz", "junk")), "not a readable .npz file"),
    "Params not a number": (lambda tmp: default_params(_sod().config, gamma="abc"), "Params.gamma='abc' must be a number"),
    "Params unknown": (lambda tmp: default_params(_sod().config, gama=1.4), "unknown parameter(s) ['gama']"),
    "Config out of range": (lambda tmp: Config(box=_sod().config.box, C_cour=2.0), "Config.C_cour=2.0"),
    "Config unknown choice": (lambda tmp: Config(box=_sod().config.box, kernel="m5"), "Config.kernel='m5'"),
}


@pytest.mark.parametrize("case", list(API_CASES))
def test_api_failures_are_one_line_value_errors(case, tmp_path):
    call, words = API_CASES[case]
    with pytest.raises(ValueError) as info:
        call(tmp_path)
    msg = str(info.value)
    assert "\n" not in msg and words in msg, msg
