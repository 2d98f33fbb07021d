"""The evolved variables as one pytree: a scene carries only the fields its Config
evolves (a hydrodynamics carry holds no magnetic array), the rates have the structure
of the variables, and the leapfrog's kicks are tree maps over them."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import periodic_box_scene

from spmhd_jax import integrate, setups
from spmhd_jax.scene import Scene
from spmhd_jax.state import Evolved, carried_fields


def _field_names(obj):
    return {f.name for f in dataclasses.fields(obj) if getattr(obj, f.name) is not None}


def test_hydro_carry_holds_no_magnetic_array():
    scene = periodic_box_scene(ndim=2, n_per_axis=12)
    carry = integrate.advance(integrate.prepare(scene), scene.params, jnp.inf, 0.0, scene.config, 2)
    assert int(carry.status.code) == 0
    assert _field_names(carry.state) == {"x", "v", "m", "u", "h", "alpha", "time", "id"}
    assert _field_names(carry.fluid) == {"h", "rho", "omega", "P", "cs", "vfast"}
    assert _field_names(carry.rates) == {"dvdt", "dudt", "dalphadt", "divv", "vsig"}
    # the only 3-vectors per particle are v and its rate
    n = scene.state.n
    vectors = [a for a in jax.tree.leaves(carry) if a.shape == (n, 3)]
    assert len(vectors) == 2


def test_mhd_carry_holds_what_its_config_evolves():
    scene = setups.make_scene("orszag-tang", ndim=2, nx=16)   # B/ρ, cleaning, price2018 resistivity
    carry = integrate.prepare(scene)
    assert _field_names(carry.state) == {"x", "v", "m", "u", "h", "alpha", "B", "psi", "time", "id"}
    assert carry.rates.dalphaBdt is None and carry.rates.alphaB is not None
    hydro = periodic_box_scene(ndim=2, n_per_axis=16)
    assert len(jax.tree.leaves(integrate.prepare(hydro))) < len(jax.tree.leaves(carry))


@pytest.mark.parametrize("config", [dict(), dict(eos="isothermal", conductivity=False), dict(viscosity="constant"),
                                    dict(mhd=True), dict(mhd=True, cleaning=False),
                                    dict(mhd=True, resistivity="price_monaghan2005")])
def test_rates_have_the_structure_of_the_evolved_variables(config):
    scene = periodic_box_scene(ndim=2, n_per_axis=10, **config)
    carry = integrate.prepare(scene)
    q = integrate.evolved_variables(carry.state, scene.config, carry.fluid.rho)
    assert isinstance(q, Evolved)
    assert jax.tree.structure(q) == jax.tree.structure(carry.rates.evolved)
    kicked = integrate.kick(q, carry.rates.evolved, 0.5)
    np.testing.assert_array_equal(kicked.v, q.v + 0.5 * carry.rates.dvdt)
    assert (kicked.u is None) == (scene.config.eos == "isothermal")
    assert (kicked.alpha is None) == (scene.config.viscosity != "morris_monaghan")
    assert (kicked.psi is None) == (not (scene.config.mhd and scene.config.cleaning))


def test_scene_refuses_a_field_its_config_would_ignore():
    base = periodic_box_scene(ndim=2, n_per_axis=8)
    B = jnp.ones((base.state.n, 3))
    with pytest.raises(ValueError, match="B is set but Config.mhd is False"):
        Scene(dataclasses.replace(base.state, B=B), base.config, base.params)
    mhd = periodic_box_scene(ndim=2, n_per_axis=8, mhd=True, cleaning=False)
    with pytest.raises(ValueError, match="psi is set but Config.cleaning is off"):
        Scene(dataclasses.replace(mhd.state, psi=jnp.ones(mhd.state.n)), mhd.config, mhd.params)
    with pytest.raises(ValueError, match="Config needs B"):
        Scene(dataclasses.replace(mhd.state, B=None), mhd.config, mhd.params)
    # zeros of a field the Config does not carry are dropped
    kept = Scene(dataclasses.replace(base.state, B=jnp.zeros_like(B)), base.config, base.params)
    assert kept.state.B is None


def test_carried_fields():
    box = periodic_box_scene(ndim=2, n_per_axis=8).config.box
    from spmhd_jax.config import Config

    assert carried_fields(Config(box=box)) == dict(B=False, psi=False, alpha_B=False, potential=False)
    assert carried_fields(Config(box=box, mhd=True, resistivity="price_monaghan2005")) == dict(
        B=True, psi=True, alpha_B=True, potential=False)


@pytest.mark.parametrize("name", ["sod", "orszag_tang"])
def test_format2_snapshot_restarts(name):
    """A snapshot of format 2 (every optional field written, zeros where absent, no
    particle ids) still loads, its particles numbered in the file's order, and restarts:
    three more steps, in the order of the ids, equal those the code that wrote it took
    (``tests/data/format2_continued.npz``), to 1e-13 relative."""
    from pathlib import Path

    from spmhd_jax import io

    data = Path(__file__).parent / "data"
    scene, carry, _ = io.restart(data / f"format2_{name}.npz")
    assert (scene.state.B is None) == (name == "sod")
    np.testing.assert_array_equal(np.asarray(scene.state.id), np.arange(scene.state.n))  # numbered in file order
    carry = integrate.advance(carry, scene.params, jnp.inf, 0.0, scene.config, 3).in_id_order()
    with np.load(data / "format2_continued.npz") as ref:
        for f in ("x", "v", "u", "h", "B"):
            expected = ref[f"{name}/{f}"]
            got = getattr(carry.state, f)
            if got is None:
                assert not np.any(expected), f
                continue
            np.testing.assert_allclose(np.asarray(got), expected, rtol=0, atol=1e-13 * np.max(np.abs(expected)))


def test_restart_names_a_missing_rate(tmp_path):
    """A snapshot whose Config's carry holds a rate the file lacks is refused by name."""
    from pathlib import Path

    from spmhd_jax import io

    src = Path(__file__).parent / "data" / "format2_orszag_tang.npz"
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files if k != "rates.divB"}
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ValueError, match=r"missing field\(s\) \['rates.divB'\]"):
        io.restart(bad)
