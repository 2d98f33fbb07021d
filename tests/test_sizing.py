"""Requests too big for the machine: the particle count from the setup keys (no
lattice built), the memory estimate and its refusal, the run-time estimate and the
command line's confirmation of a long run."""
import io as stdio

import pytest

from spmhd_jax import cli, driver, setups, sizing

# (setup, keys): every setup, both lattices, tubes with boundary particles and uneven counts
LAYOUTS = [
    ("shocktube", dict(nx=40)), ("shocktube", dict(nx=40, ndim=2)), ("shocktube", dict(nx=16, ndim=3)),
    ("shocktube", dict(nx=24, ndim=2, lattice="close_packed")),
    ("shocktube", dict(nx=16, ndim=3, lattice="close_packed")), ("shocktube", dict(nx=40, preset="toro-2")),
    ("shocktube", dict(nx=40, preset="rj-2a")), ("shocktube", dict(nx=30, preset="brio-wu", ndim=2,
                                                                   transverse_layers=4)),
    ("shocktube", dict(nx=41, preset="sod", x_interface=0.1)), ("shocktube", dict(nx=24, ndim=2, lattice="cubic")),
    ("shocktube", dict(nx=40, preset="rj-2a", ndim=2)), ("shocktube", dict(nx=20, preset="rj-2a", ndim=3)),
    ("orszag-tang", dict(nx=16, ndim=2)), ("orszag-tang", dict(nx=17, ndim=3, nz=7)),
    ("orszag-tang", dict(nx=16, ndim=3, lattice="close_packed", nz=8)),
    ("alfven-wave", dict(nx=16)), ("alfven-wave", dict(nx=16, ndim=1)), ("current-loop", dict(nx=32)),
    ("divergence-advection", dict(nx=18)), ("isolated-wave", dict(nx=32)), ("isolated-wave", dict(nx=33, ndim=1)),
    ("mhd-blast", dict(nx=32)), ("mhd-rotor", dict(nx=40)), ("mhd-rotor", dict(nx=100)),
]


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("setup, keys", LAYOUTS)
def test_the_estimate_counts_the_particles_the_setup_builds(setup, keys):
    """Exact for the lattices; the rotor's disc is counted by its area (within 1 %)."""
    size = setups.estimate(setup, **keys)
    scene = setups.make_scene(setup, **keys)
    assert (size.ndim, size.mhd) == (scene.config.ndim, scene.config.mhd)
    if setup == "mhd-rotor":
        assert size.n == pytest.approx(scene.state.n, rel=0.01)
    else:
        assert size.n == scene.state.n


def test_the_estimate_builds_nothing(monkeypatch):
    from spmhd_jax.setups import lattice

    def no_points(*args, **kwargs):
        raise AssertionError("a lattice was built")

    monkeypatch.setattr(lattice, "lattice_points", no_points)
    size = setups.estimate("orszag-tang", nx=100000)
    assert size.n == 100000 ** 2 * 12 and size.memory > 1e14


def test_make_scene_refuses_what_does_not_fit(monkeypatch):
    monkeypatch.setattr(sizing, "available_memory", lambda: (2e9, "MemAvailable"))
    with pytest.raises(ValueError) as info:
        setups.make_scene("orszag-tang", ndim=2, nx=1200)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("orszag-tang: 1,440,000 particles (2D MHD) need about 2.52 GB of memory")
    assert "more than the 2 GB available (MemAvailable)" in msg
    scene = setups.make_scene("orszag-tang", ndim=2, nx=1200, check_memory=False)
    assert scene.state.n == 1_440_000


def test_available_memory_is_the_smallest_known_limit(monkeypatch):
    monkeypatch.setattr(sizing, "_meminfo_available", lambda: 8 * 2**30)
    monkeypatch.setattr(sizing, "_cgroup_room", lambda: 2 * 2**30)
    assert sizing.available_memory() == (2.0 * 2**30, "the cgroup's memory.max")
    monkeypatch.setattr(sizing, "_cgroup_room", lambda: None)
    assert sizing.available_memory() == (8.0 * 2**30, "MemAvailable")
    monkeypatch.setattr(sizing, "_meminfo_available", lambda: None)
    have, source = sizing.available_memory()
    assert have > 0 and source == "free pages"


@pytest.mark.parametrize("setup, keys, t_end", [
    ("shocktube", dict(nx=50), 0.1),
    ("orszag-tang", dict(ndim=2, nx=16), 0.1),
])
def test_the_step_estimate_is_within_a_factor_of_three(setup, keys, t_end):
    """The Courant estimate from the initial state against the steps a run takes."""
    scene = setups.make_scene(setup, **keys)
    est = sizing.estimate_run(scene, t_end)
    steps = int(driver.run(scene, t_end).carry.n_steps)
    assert steps / 3 <= est["steps"] <= 3 * steps, (est["steps"], steps)
    assert est["seconds"] == pytest.approx(
        1e-9 * sizing.NS_PER_PARTICLE_STEP[scene.config.ndim, scene.config.mhd] * scene.state.n * est["steps"])


LONG = ["run", "orszag-tang", "--set", "ndim=2", "--set", "nx=16", "--t-end", "1e5"]


def test_a_long_run_is_refused_without_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", stdio.StringIO(""))
    assert cli.main([*LONG, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "256 particles (2D MHD)" in err and "would take about" in err
    assert "pass --yes to run it" in err


class _Terminal(stdio.StringIO):
    def isatty(self):
        return True


def test_a_long_run_is_asked_about_on_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", _Terminal("n\n"))
    asked = []
    monkeypatch.setattr("builtins.input", lambda prompt: asked.append(prompt) or "n")
    assert cli.main([*LONG, "--out", str(tmp_path)]) == 2
    assert len(asked) == 1 and asked[0].endswith("run it? [y/N] ") and "would take about" in asked[0]
    assert "not run: the long run was not confirmed" in capsys.readouterr().err


def test_yes_runs_a_long_run_without_asking(tmp_path, monkeypatch):
    """With the limit at a nanosecond, a short run counts as long: --yes runs it."""
    monkeypatch.setattr(sizing, "LONG_RUN_S", 1e-9)
    monkeypatch.setattr("builtins.input", lambda prompt: pytest.fail("asked"))
    args = ["run", "shocktube", "--set", "nx=32", "--t-end", "0.02", "--out", str(tmp_path)]
    assert cli.main(args) == 2
    assert cli.main([*args, "--yes"]) == 0
    assert (tmp_path / "snap_final.npz").exists()


def test_restart_is_estimated_from_its_stored_step(tmp_path, capsys, monkeypatch):
    scene = setups.make_scene("shocktube", preset="sod", nx=32)
    driver.run(scene, 0.01, out_dir=tmp_path)
    monkeypatch.setattr(sizing, "LONG_RUN_S", 1e-9)
    assert cli.main(["restart", str(tmp_path), "--t-end", "0.02"]) == 2
    assert "pass --yes" in capsys.readouterr().err
