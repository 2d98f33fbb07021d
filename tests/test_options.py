"""The option declarations: every declared choice and range is enforced, the defaults are
the documented ones, docs/options.md is generated from them, and the command line's
``--set`` reaches the scene."""
import dataclasses
import math
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from spmhd_jax import cli, io, kernels, neighbours, options
from spmhd_jax.box import Box
from spmhd_jax.config import CONFIG_OPTIONS, PARAM_OPTIONS, Config, Params, check_params, default_params, \
    markdown_tables
from spmhd_jax.physics import eos, nonideal, potentials

BOX = Box((0.0,), (1.0,), (True,))
DOCS = Path(__file__).resolve().parent.parent / "docs" / "options.md"

CONFIG_DEFAULTS = dict(
    kernel="m4", eos="adiabatic", viscosity="morris_monaghan", conductivity=True, C_cour=0.3, C_force=0.25,
    h_tol=1e-4, h_max_iter=30, neighbour_backend="native", neighbour_skin=0.15, h_margin=0.02,
    particle_order="none", adjoint="autodiff", mhd=False, induction="B/rho", euler_background=None, divb_form="source",
    tensile_correction=True,
    tensile_switch="beta_ramp", mhd_force="conservative", gradient_form="standard", resistivity="price2018",
    cleaning=True, cleaning_speed="global", nonideal=(), eta_function=None, C_eta=1.0 / (2.0 * math.pi),
    C_hall=1.0 / (4.0 * math.pi), sts_substeps=0, sts_nu=0.01, boundary_x=None,
)
PARAM_DEFAULTS = dict(
    gamma=5.0 / 3.0, cs_iso=1.0, alpha=1.0, beta_av=2.0, alpha_u=1.0, av_decay=0.1, mu0=1.0, beta_hat=0.5,
    switch_beta_full=2.0, switch_beta_zero=10.0, alpha_B=1.0, alpha_B_min=0.0, sigma_clean=1.0, overclean=1.0,
    eta_ohm=0.0, eta_ambi=0.0, eta_hall=0.0,
)
HFACT = dict(m4=1.2, m6=1.0, wendland_c4=1.5)
ALPHA_MIN = dict(none=0.0, constant=0.0, morris_monaghan=0.1)


def test_docs_options_md_is_generated_from_the_declarations():
    assert DOCS.exists() and DOCS.read_text() == markdown_tables(), (
        "docs/options.md differs from the declarations in spmhd_jax/config.py; regenerate it with "
        "`python -m spmhd_jax.config > docs/options.md`")


def test_every_field_is_declared_once_with_a_doc():
    assert list(CONFIG_OPTIONS) == [f.name for f in dataclasses.fields(Config)]
    assert list(PARAM_OPTIONS) == [f.name for f in dataclasses.fields(Params)]
    for opt in (*CONFIG_OPTIONS.values(), *PARAM_OPTIONS.values()):
        assert opt.doc and "\n" not in opt.doc, opt.name


def test_choice_lists_are_the_owning_modules():
    assert CONFIG_OPTIONS["kernel"].allowed is kernels.KERNEL_NAMES
    assert CONFIG_OPTIONS["neighbour_backend"].allowed is neighbours.BACKENDS
    assert CONFIG_OPTIONS["nonideal"].allowed is nonideal.TERMS
    assert CONFIG_OPTIONS["eos"].allowed is eos.EOS_NAMES
    assert CONFIG_OPTIONS["induction"].allowed[2:] == potentials.POTENTIAL_INDUCTIONS


def test_defaults_are_the_documented_ones():
    c = Config(box=BOX)
    assert {k: getattr(c, k) for k in CONFIG_DEFAULTS} == CONFIG_DEFAULTS
    assert set(CONFIG_DEFAULTS) | {"box"} == set(CONFIG_OPTIONS)
    assert set(PARAM_DEFAULTS) | {"hfact", "alpha_min"} == set(PARAM_OPTIONS)
    for kernel, viscosity in zip(HFACT, ALPHA_MIN):
        p = default_params(Config(box=BOX, kernel=kernel, viscosity=viscosity))
        assert float(p.hfact) == HFACT[kernel] and float(p.alpha_min) == ALPHA_MIN[viscosity]
        assert {k: float(getattr(p, k)) for k in PARAM_DEFAULTS} == PARAM_DEFAULTS
        assert all(getattr(p, k).dtype == jnp.float64 and getattr(p, k).shape == () for k in PARAM_OPTIONS)


def _outside(opt, record):
    """Values just outside each end of a declared range (an open end itself is outside)."""
    lo, hi = (getattr(record, e) if isinstance(e, str) else e for e in opt.allowed)
    closed = (True, True) if opt.kind == "int" else opt.closed
    step = 1 if opt.kind == "int" else None
    out = [math.nan] if opt.kind == "float" else [2.0, True]
    if lo is not None:
        out.append(lo - step if step else (lo if not closed[0] else lo - max(abs(lo), 1e-300) * 1e-6))
    if hi is not None:
        out.append(hi + step if step else (hi if not closed[1] else hi + abs(hi) * 1e-6))
    if lo is None and hi is None:
        out.append(math.inf)
    return out


BAD_CONFIG_VALUES = {"choice": ["bogus", 3], "bool": ["yes", 1], "tuple": [("bogus",)], "callable": [1.0],
                     "instance": ["box"]}


@pytest.mark.parametrize("name", [n for n, o in CONFIG_OPTIONS.items() if o.kind != "tuple" or o.allowed])
def test_every_declared_config_choice_and_range_is_enforced(name):
    opt, base = CONFIG_OPTIONS[name], Config(box=BOX)
    bad = _outside(opt, base) if opt.kind in ("int", "float") else BAD_CONFIG_VALUES[opt.kind]
    for value in bad:
        with pytest.raises(ValueError, match=rf"^Config\.{name}[= ]") as err:
            base.replace(**{name: value})
        assert "\n" not in str(err.value)


def test_closed_ends_are_inside():
    base = Config(box=BOX, mhd=True, nonideal=("ohmic",))
    for name, opt in CONFIG_OPTIONS.items():
        if opt.kind in ("int", "float"):
            for end, closed in zip(opt.allowed, (True, True) if opt.kind == "int" else opt.closed):
                if closed and end is not None and not isinstance(end, str):
                    assert getattr(base.replace(**{name: end}), name) == end
    for name, opt in PARAM_OPTIONS.items():
        for end, closed in zip(opt.allowed, opt.closed):
            if end is not None:
                if closed:
                    options.check_values(opt, np.asarray(end, dtype=np.float64))
                else:
                    with pytest.raises(ValueError, match=rf"Params\.{name}="):
                        options.check_values(opt, np.asarray(end, dtype=np.float64))


@pytest.mark.parametrize("name", list(PARAM_OPTIONS))
def test_every_declared_param_range_is_enforced(name):
    opt, config = PARAM_OPTIONS[name], Config(box=BOX)
    for value in _outside(opt, None)[1:] if opt.allowed != (None, None) else [math.inf, -math.inf]:
        with pytest.raises(ValueError, match=rf"^Params\.{name}={float(value)!r} is outside the allowed range"):
            default_params(config, **{name: value})


def test_check_params_names_the_parameter_also_in_a_batch():
    p = default_params(Config(box=BOX))
    assert check_params(p) is p
    with pytest.raises(ValueError, match=r"^Params\.overclean=0\.5 is outside the allowed range \[1\.0, 100\.0\]$"):
        check_params(dataclasses.replace(p, overclean=jnp.asarray(0.5)))
    with pytest.raises(ValueError, match=r"^Params\.sigma_clean=-1\.0 is outside"):
        check_params(dataclasses.replace(p, sigma_clean=jnp.asarray([0.5, -1.0, 2.0])))
    with pytest.raises(ValueError, match=r"Params\.alpha_min=0\.3 exceeds Params\.alpha=0\.2"):
        check_params(dataclasses.replace(p, alpha=jnp.asarray([1.0, 0.2]), alpha_min=jnp.asarray(0.3)))
    with pytest.raises(ValueError, match=r"must be a number"):
        default_params(Config(box=BOX), gamma="1.4x")


def test_parse_converts_by_the_declared_kind():
    c, p = CONFIG_OPTIONS, PARAM_OPTIONS
    assert options.parse(c["cleaning"], "off") is False and options.parse(c["mhd"], "True") is True
    assert options.parse(c["h_max_iter"], "12") == 12 and options.parse(c["h_tol"], "1e-5") == 1e-5
    assert options.parse(c["kernel"], "m6") == "m6" and options.parse(p["sigma_clean"], "0.5") == 0.5
    assert options.parse(c["nonideal"], "hall,ohmic") == ("hall", "ohmic") and options.parse(c["nonideal"], "") == ()
    assert options.parse(c["euler_background"], "((0, 0, 0), (0, 0, 1))") == ((0, 0, 0), (0, 0, 1))
    assert options.parse(c["euler_background"], "None") is None
    for opt, text in ((c["h_max_iter"], "1.5"), (c["cleaning"], "maybe"), (p["alpha"], "x"), (c["eta_function"], "f")):
        with pytest.raises(ValueError, match=rf"^{opt.qualname}"):
            options.parse(opt, text)


def test_cli_set_reaches_the_scene():
    scene = cli.scene_from_sets("shocktube", ["nx=16", "h_tol=1e-5", "sigma_clean=0.5", "kernel=m6",
                                              "gamma=1.4", "sts_nu=0.1"])
    assert scene.config.h_tol == 1e-5 and scene.config.sts_nu == 0.1 and scene.config.kernel == "m6"
    assert float(scene.params.sigma_clean) == 0.5 and float(scene.params.hfact) == 1.0
    assert float(scene.params.gamma) == 1.4 and scene.meta["values"]["gamma"] == 1.4   # the setup key won
    plain = cli.scene_from_sets("shocktube", ["nx=16"])
    assert all(np.array_equal(getattr(plain.params, k), getattr(scene.params, k))
               for k in PARAM_OPTIONS if k not in ("sigma_clean", "hfact"))


def test_config_change_moves_config_dependent_defaults_unless_given():
    scene = cli.scene_from_sets("shocktube", ["nx=16"])
    assert float(scene.params.hfact) == 1.2 and float(scene.params.alpha_min) == 0.1
    moved = cli.apply_options(scene, dict(kernel="wendland_c4", viscosity="constant"), {})
    assert float(moved.params.hfact) == 1.5 and float(moved.params.alpha_min) == 0.0
    given = cli.apply_options(scene, dict(kernel="wendland_c4"), dict(hfact=1.3))
    assert float(given.params.hfact) == 1.3 and given.config.kernel == "wendland_c4"
    assert cli.apply_options(scene, {}, {}) is scene


@pytest.mark.parametrize("sets, message", [
    (["eos=isothermal"], r"Config\.conductivity=True makes no sense with eos='isothermal'"),
    (["mhd_force=morris1996"], r"set tensile_correction=False"),
    (["h_tl=1e-5"], r"unknown key 'h_tl'; close matches: h_tol"),
    (["C_cour=2"], r"Config\.C_cour=2\.0 is outside the allowed range \(0\.0, 1\.0\]"),
    (["alpha_B_min=2"], r"Params\.alpha_B_min=2\.0 exceeds Params\.alpha_B=1\.0"),
])
def test_cli_refuses_a_conflict_with_one_line(tmp_path, capsys, sets, message):
    argv = ["run", "shocktube", "--set", "nx=16", "--out", str(tmp_path)]
    assert cli.main(argv + [a for s in sets for a in ("--set", s)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("spmhd: ") and re.search(message, err)


def test_cli_list_options_and_one_setup(capsys):
    assert cli.main(["list", "options"]) == 0
    out = capsys.readouterr().out
    for opt in (*CONFIG_OPTIONS.values(), *PARAM_OPTIONS.values()):
        assert f"{opt.qualname}: " in out and opt.doc in out
    assert "'m4', 'm6', 'wendland_c4'" in out and "(0.5, 3.0]" in out
    assert cli.main(["list", "orszag-tang"]) == 0
    out = capsys.readouterr().out
    assert "nx: int = 512" in out and "shocktube" not in out
    assert cli.main(["list", "orszag"]) == 2 and "orszag-tang" in capsys.readouterr().err


def test_cli_run_with_options(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["run", "shocktube", "--set", "nx=16", "--set", "C_cour=0.2", "--set", "beta_av=1.5",
                   "--t-end", "0.01", "--out", str(out)])
    assert rc == 0
    meta = io.load_snapshot(out / "snap_final.npz")["meta"]
    assert meta["config"]["C_cour"] == 0.2 and meta["params"]["beta_av"] == 1.5
