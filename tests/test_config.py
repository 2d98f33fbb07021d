"""Bad input raises ValueError naming the field, before any compilation."""
import numpy as np
import pytest

from spmhd_jax import setups
from spmhd_jax.box import Box
from spmhd_jax.config import Config, default_params
from spmhd_jax.state import make_state

BOX = Box((0.0,), (1.0,), (True,))

BAD_CONFIG = [
    (dict(kernel="gaussian"), r"Config.kernel='gaussian' is not allowed"),
    (dict(eos="polytropic"), r"Config.eos='polytropic'"),
    (dict(viscosity="cullen"), r"Config.viscosity='cullen'"),
    (dict(neighbour_backend="octree"), r"Config.neighbour_backend='octree'"),
    (dict(C_cour=0.0), r"Config.C_cour=0.0 is outside the allowed range \(0.0, 1.0\]"),
    (dict(C_force=1.5), r"Config.C_force=1.5 is outside"),
    (dict(h_tol=0.5), r"Config.h_tol=0.5"),
    (dict(h_max_iter=0), r"Config.h_max_iter=0"),
    (dict(neighbour_skin=-0.1), r"Config.neighbour_skin=-0.1"),
    (dict(h_margin=0.5), r"Config.h_margin=0.5"),
    (dict(conductivity="yes"), r"Config.conductivity='yes' must be True or False"),
    (dict(eos="isothermal", conductivity=True), r"conductivity=True makes no sense with eos='isothermal'"),
    (dict(mhd="yes"), r"Config.mhd='yes' must be True or False"),
    (dict(divb_form="powell"), r"Config.divb_form='powell'"),
    (dict(resistivity="tricco"), r"Config.resistivity='tricco'"),
    (dict(tensile_switch="borve"), r"Config.tensile_switch='borve'"),
    (dict(mhd_force="lorentz"), r"Config.mhd_force='lorentz'"),
    (dict(mhd_force="morris1996"), r"set tensile_correction=False"),
    (dict(gradient_form="arithmetic"), r"Config.gradient_form='arithmetic'"),
    (dict(cleaning_speed="fast"), r"Config.cleaning_speed='fast'"),
]


@pytest.mark.parametrize("kwargs,message", BAD_CONFIG)
def test_bad_config(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Config(box=BOX, **kwargs)


@pytest.mark.parametrize("kwargs,message", [
    (dict(gamma=1.0), r"Params.gamma=1.0 is outside"),
    (dict(hfact=-1.0), r"Params.hfact=-1.0"),
    (dict(alpha=-0.5), r"Params.alpha=-0.5"),
    (dict(alpha=0.05, alpha_min=0.1), r"Params.alpha_min=0.1 exceeds Params.alpha=0.05"),
    (dict(sigma=1.0), r"unknown parameter\(s\) \['sigma'\]"),
    (dict(mu0=0.0), r"Params.mu0=0.0"),
    (dict(overclean=0.5), r"Params.overclean=0.5"),
    (dict(switch_beta_full=12.0), r"Params.switch_beta_zero=10.0 must exceed Params.switch_beta_full=12.0"),
    (dict(switch_beta_zero=-1.0), r"Params.switch_beta_zero=-1.0"),
    (dict(alpha_B=0.5, alpha_B_min=0.6), r"Params.alpha_B_min=0.6 exceeds Params.alpha_B=0.5"),
])
def test_bad_params(kwargs, message):
    with pytest.raises(ValueError, match=message):
        default_params(Config(box=BOX), **kwargs)


@pytest.mark.parametrize("args,message", [
    (dict(lo=(0.0,), hi=(0.0,), periodic=(True,)), r"axis 0 has lo=0.0, hi=0.0"),
    (dict(lo=(0.0, 0.0), hi=(1.0,), periodic=(True,)), r"same number of components"),
    (dict(lo=(0.0,) * 4, hi=(1.0,) * 4, periodic=(True,)), r"lo has 4 components"),
])
def test_bad_box(args, message):
    with pytest.raises(ValueError, match=message):
        Box(**args)


@pytest.mark.parametrize("kwargs,message", [
    (dict(m=-1.0), r"m must be > 0; particle 0 has m=-1.0"),
    (dict(u=-1.0), r"u must be >= 0"),
    (dict(h=0.0), r"h must be > 0"),
    (dict(x=np.full((4, 1), np.nan)), r"x has non-finite values"),
    (dict(v=np.zeros((3, 3))), r"v must have shape \(N, k<=3\) with N=4"),
    (dict(alpha_B=-0.1), r"alpha_B must be >= 0; particle 0 has alpha_B=-0.1"),
])
def test_bad_state(kwargs, message):
    base = dict(x=np.linspace(0, 1, 4)[:, None], v=None, m=1.0, u=1.0, h=0.3)
    base.update(kwargs)
    with pytest.raises(ValueError, match=message):
        make_state(**base)


@pytest.mark.parametrize("kwargs,message", [
    (dict(preset="orszag"), r"preset='orszag'"),
    (dict(nx="many"), r"nx='many' is not a valid int"),
    (dict(**{"left.rho": -1.0}), r"PrimitiveState.rho=-1.0"),
    (dict(ndim=4), r"ndim"),
    (dict(colour="red"), r"unknown parameter\(s\) \['colour'\]"),
    (dict(induction="A"), r"Config.induction='A'"),
])
def test_bad_setup(kwargs, message):
    with pytest.raises(ValueError, match=message):
        setups.make_scene("shocktube", **kwargs)


def test_unknown_setup():
    with pytest.raises(ValueError, match=r"unknown setup 'nope'"):
        setups.make_scene("nope")


def test_config_is_hashable_and_static():
    a, b = Config(box=BOX), Config(box=BOX)
    assert a == b and hash(a) == hash(b)
    assert a.replace(kernel="m6") != a


@pytest.mark.parametrize("name,kwargs,message", [
    ("isolated-wave", dict(ndim=3), r"isolated-wave: ndim=3"),
    ("isolated-wave", dict(beta=0.0), r"isolated-wave: beta=0.0"),
    ("isolated-wave", dict(nx=33), r"isolated-wave: nx=33"),
    ("orszag-tang", dict(nz=3), r"orszag-tang: nz=3"),
    ("orszag-tang", dict(ndim=1), r"orszag-tang: ndim=1"),
    ("orszag-tang", dict(lattice="hexagonal"), r"orszag-tang: lattice='hexagonal'"),
])
def test_bad_mhd_setup(name, kwargs, message):
    with pytest.raises(ValueError, match=message):
        setups.make_scene(name, **kwargs)
