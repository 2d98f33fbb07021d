"""Fuzzing (hypothesis): random setup keys and values through ``setups.make_scene``,
random command lines through ``spmhd`` up to the point where a run would start, and
random damage to a snapshot through ``io.load_snapshot``.  Each either works or ends
in a one-line ValueError (the command line: exit status 2 and one line), never in
another exception, a hang or a wrong load.  A few hundred examples each in the default
run; ten times as many under ``-m slow``."""
import math
import tempfile
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from spmhd_jax import cli, config, driver, integrate, io, setups, sizing  # noqa: E402

# scenes are built only up to 5,000 3D MHD particles' worth of memory: a larger one is
# refused before it is built, so every example stays cheap
SMALL_MACHINE = (sizing.memory_bytes(5_000, 3, True), "MemAvailable")
FAST = dict(deadline=None, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _few(n):
    return settings(max_examples=n, **FAST)


def _many(n):
    return settings(max_examples=10 * n, **FAST)


WORDS = ["sod", "brio-wu", "toro-3", "rj-2a", "cubic", "close_packed", "m4", "m6", "wendland_c4", "periodic",
         "fixed", "auto", "B", "B/rho", "euler_potentials", "vector_potential", "none", "price2018",
         "source", "conservative", "true", "false", "nan", "inf", "-inf", "1e400", "", " ", "0x10", "1_000"]
SETUP_KEYS = sorted({k for spec in setups.SETUPS.values() for k in spec.defaults})
OPTION_KEYS = sorted([*config.CONFIG_OPTIONS, *config.PARAM_OPTIONS])

numbers = st.one_of(st.integers(-3, 70), st.integers(-10**15, 10**15),
                    st.floats(allow_nan=True, allow_infinity=True), st.floats(-2.0, 2.0))
values = st.one_of(numbers, st.booleans(), st.none(), st.sampled_from(WORDS), st.text(max_size=6),
                   st.lists(st.integers(0, 20), max_size=2))
setup_names = st.one_of(st.sampled_from(sorted(setups.SETUPS)), st.text(max_size=10))


def _one_line_value_error(call):
    """``call()``'s result, or None where it raised a one-line ValueError; any other
    exception fails."""
    try:
        return call()
    except ValueError as err:
        msg = str(err)
        assert msg and "\n" not in msg, repr(msg)
        return None


def _check_make_scene(name, params):
    with mock.patch.object(sizing, "available_memory", lambda: SMALL_MACHINE), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _one_line_value_error(lambda: setups.make_scene(name, **params))
    if scene is not None:   # it built: the estimate from the keys counted its particles
        size = setups.estimate(name, **params)
        assert (size.ndim, size.mhd) == (scene.config.ndim, scene.config.mhd)
        assert abs(size.n - scene.state.n) <= 0.01 * scene.state.n, (size.n, scene.state.n)


def value_for(default):
    """Mostly a value of the key's type near its meaning, sometimes anything."""
    if isinstance(default, bool):
        typed = st.one_of(st.booleans(), st.sampled_from(["true", "off", "yes", "2"]))
    elif isinstance(default, int):
        typed = st.one_of(st.integers(-2, 70), st.integers(0, 4), st.sampled_from(["16", "16.0", "1e3", "-4"]))
    elif isinstance(default, str):
        typed = st.sampled_from(WORDS)
    else:   # a float, or None: a float chosen by the setup
        typed = st.one_of(st.floats(-3.0, 3.0), st.floats(allow_nan=True, allow_infinity=True), st.none(),
                          st.sampled_from(["0.5", "nan", "-1", "1e-300"]))
    return st.one_of(typed, typed, typed, values)


@st.composite
def scene_requests(draw):
    """(setup, keys): a setup (now and then a name that is none), mostly a small nx, and
    up to four of its keys (now and then one it does not have) with values."""
    name = draw(st.sampled_from(sorted(setups.SETUPS)) if draw(st.integers(0, 19)) else st.text(max_size=10))
    spec = setups.SETUPS.get(name)
    keys = sorted(spec.defaults) if spec else SETUP_KEYS
    params = {}
    if spec is not None and draw(st.integers(0, 9)) > 1:
        params["nx"] = draw(st.integers(8, 40))
    for _ in range(draw(st.integers(0, 4))):
        key = draw(st.sampled_from(keys) if draw(st.integers(0, 19)) else st.text(max_size=5))
        params[key] = draw(value_for(spec.defaults.get(key) if spec else None))
    return name, params


scene_requests = scene_requests()


@_few(300)
@given(scene_requests)
def test_make_scene_builds_or_refuses_in_one_line(request):
    _check_make_scene(*request)


@pytest.mark.slow
@_many(300)
@given(scene_requests)
def test_make_scene_builds_or_refuses_in_one_line_long(request):
    _check_make_scene(*request)


class Reached(Exception):
    """The command line got to the point of running."""


def _text(v) -> str:
    return v if isinstance(v, str) else repr(v) if not isinstance(v, float) or math.isfinite(v) else str(v)


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(["run", "run", "run", "restart", "plot", "list", "nonsense"]))
    argv = [command]
    if command in ("run", "list") or draw(st.booleans()):
        argv.append(draw(setup_names) if command != "restart" else draw(st.sampled_from(["EMPTY", "JUNK", "none"])))
    for _ in range(draw(st.integers(0, 5))):
        flag = draw(st.sampled_from(["--set", "--set", "--set", "--t-end", "--snapshots", "--snapshot-every",
                                     "--diagnostics-every", "--checkpoint-every", "--divb-limit", "--devices",
                                     "--dtype", "--out", "--coordinator", "--progress", "--yes", "--debug-no"]))
        if flag == "--set":
            key = draw(st.one_of(st.sampled_from(SETUP_KEYS + OPTION_KEYS), st.text(max_size=5)))
            argv += [flag, draw(st.sampled_from([f"{key}={_text(draw(values))}", key, f"={key}"]))]
        elif flag == "--out":
            argv += [flag, draw(st.sampled_from(["OUT/a", "OUT/b/c", "FILE", "/proc/x"]))]
        elif flag in ("--progress", "--yes", "--debug-no"):
            argv.append(flag)
        else:
            argv += [flag, _text(draw(st.one_of(numbers, st.sampled_from(WORDS))))]
    return argv


def _check_command_line(argv, where):
    names = dict(EMPTY=str(where / "EMPTY"), JUNK=str(where / "JUNK"), FILE=str(where / "FILE"))
    argv = [names.get(a, a.replace("OUT", str(where / "out"))) for a in argv]
    if argv[0] == "run" and "--out" not in argv:
        argv += ["--out", str(where / "out" / "default")]

    def reached(*args, **kwargs):
        raise Reached

    with mock.patch.object(sizing, "available_memory", lambda: SMALL_MACHINE), \
            mock.patch.object(driver, "run", reached), mock.patch.object(driver, "restart", reached), \
            mock.patch.object(integrate, "prepare", reached), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            code = cli.main(argv)
        except Reached:
            return
    assert code in (0, 2), (argv, code)


@pytest.fixture(scope="module")
def cli_folder():
    with tempfile.TemporaryDirectory() as d:
        where = Path(d)
        (where / "EMPTY").mkdir()
        (where / "JUNK").write_text("junk")
        (where / "FILE").write_text("")
        yield where


def _stderr_lines(capsys):
    return capsys.readouterr().err.count("\n")


@_few(200)
@given(argv=command_lines())
def test_command_lines_run_or_refuse_in_one_line(argv, cli_folder, capsys):
    capsys.readouterr()
    _check_command_line(argv, cli_folder)
    assert _stderr_lines(capsys) <= 1


@pytest.mark.slow
@_many(200)
@given(argv=command_lines())
def test_command_lines_run_or_refuse_in_one_line_long(argv, cli_folder, capsys):
    capsys.readouterr()
    _check_command_line(argv, cli_folder)
    assert _stderr_lines(capsys) <= 1


class Snapshot(tuple):
    """(bytes, load, path for the damaged copy), shown short in hypothesis' reports."""

    def __repr__(self):
        return f"<snapshot of {len(self[0])} bytes>"


@pytest.fixture(scope="module")
def snapshot_bytes():
    """A restart snapshot of a small MHD scene (every optional field present), its bytes
    and its load."""
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16)
    carry = integrate.prepare(scene)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "snap.npz"
        io.write_snapshot(path, carry, scene)
        data = path.read_bytes()
        loaded = io.load_snapshot(path)
        with tempfile.TemporaryDirectory() as work:
            yield Snapshot((data, loaded, Path(work) / "damaged.npz"))


@st.composite
def damage(draw, size):
    """A truncation, a few bytes overwritten (anywhere, or in the zip directory at the
    end), bytes inserted or removed."""
    where = st.one_of(st.integers(0, size - 1), st.integers(max(0, size - 3000), size - 1))
    kind = draw(st.sampled_from(["truncate", "overwrite", "overwrite", "insert", "remove"]))
    if kind == "truncate":
        return kind, draw(st.integers(0, size - 1)), b""
    if kind == "overwrite":
        return kind, draw(where), draw(st.binary(min_size=1, max_size=4))
    if kind == "insert":
        return kind, draw(where), draw(st.binary(min_size=1, max_size=8))
    return kind, draw(where), draw(st.integers(1, 8))


def _damaged(data: bytes, change) -> bytes:
    kind, at, what = change
    if kind == "truncate":
        return data[:at]
    if kind == "overwrite":
        return data[:at] + what + data[at + len(what):]
    if kind == "insert":
        return data[:at] + what + data[at:]
    return data[:at] + data[at + what:]


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(
        a[k] == b[k] if k in ("meta", "time") else (a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]))
        for k in a)


def _check_damage(snapshot_bytes, change):
    data, original, path = snapshot_bytes
    path.write_bytes(_damaged(data, change))
    loaded = _one_line_value_error(lambda: io.load_snapshot(path))
    if loaded is not None:   # a byte the load does not depend on (a time stamp, an attribute)
        assert _same(loaded, original), change


@_few(400)
@given(st.data())
def test_damaged_snapshots_are_refused_never_loaded_wrong(snapshot_bytes, data):
    _check_damage(snapshot_bytes, data.draw(damage(len(snapshot_bytes[0]))))


@pytest.mark.slow
@_many(400)
@given(st.data())
def test_damaged_snapshots_are_refused_never_loaded_wrong_long(snapshot_bytes, data):
    _check_damage(snapshot_bytes, data.draw(damage(len(snapshot_bytes[0]))))
