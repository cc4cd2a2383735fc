"""Scenes compile only what they use; bad input fails before compilation; instability is
reported with the step and the body; states round-trip through HDF5."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import box_walls, make_spheres, make_walls
from jaxdem.dynamics.step import make_step
from jaxdem.io.hdf5 import load_tree, save_tree
from jaxdem.contacts import hill_params, linear_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system, with_params
from jaxdem.simulate import InstabilityError, Simulation, prepare
from jaxdem.validation import ConfigError

from helpers import packing, two_spheres


def _hlo(sc, s):
    return jax.jit(make_step(sc)).lower(prepare(sc, s)).as_text(debug_info=True)


@pytest.mark.validation
def test_scene_traces_only_its_kernels():
    sc, s = two_spheres(5e-3, 5e-3, 1e-4)
    dry = _hlo(sc, s)
    assert "pair_hill" in dry
    for absent in ("hill_suction", "hill_dashpot", "plane_walls", "cylinder_walls",
                   "local_damping", "pair_linear"):
        assert absent not in dry
    wet_sc, wet_s = two_spheres(5e-3, 5e-3, 1e-4, wet=True, damping=0.7)
    wet = _hlo(wet_sc, wet_s)
    assert "hill_suction" in wet and "local_damping" in wet
    sc_w, s_w = packing(n=20, porosity=0.8)
    walls = _hlo(sc_w, s_w)
    assert "plane_walls" in walls and "cylinder_walls" not in walls


@pytest.mark.parametrize("kw,field", [
    (dict(radius=-1e-3), "radius"), (dict(density=0.0), "density"), (dict(young=-1.0), "young"),
    (dict(poisson=0.6), "poisson"), (dict(poisson=-1.0), "poisson"),
    (dict(position=[[0, 0, np.nan]]), "position")])
def test_bad_body_input_names_the_field(kw, field):
    args = dict(position=[[0.0, 0, 0]], radius=1e-3)
    args.update(kw)
    with pytest.raises(ConfigError, match=field):
        make_spheres(**args)


def test_bad_contact_and_wall_input():
    with pytest.raises(ConfigError, match="hill.fric"):
        hill_params(fric=-0.1)
    with pytest.raises(ConfigError, match="linear.emod"):
        linear_params(-5e8)
    with pytest.raises(ConfigError, match=r"\[0.0, 1.0\]"):
        hill_params(damp=1.5)
    plane = dict(normal=[0, 0, 1.0], half_u=0.1, half_v=0.1, emod=5e8)
    with pytest.raises(ConfigError, match="walls overlap"):
        # floor above the ceiling: the planes face each other with no room between them
        make_walls([dict(plane, point=[0, 0, 0.2]), dict(plane, point=[0, 0, 0.1], normal=[0, 0, -1.0])])
    with pytest.raises(ConfigError, match="walls overlap"):
        make_walls([dict(plane, point=[0, 0, 0]), dict(plane, point=[0.05, 0, 0])])
    with pytest.raises(ConfigError, match="box"):
        box_walls([0, 0, 0], [0.1, -0.1, 0.1], emod=5e8)
    with pytest.raises(ConfigError, match="scene.skin"):
        Scene((PairInteraction("g"),), (0, 0, 0), (1, 1, 1), skin=-1.0)
    with pytest.raises(ConfigError, match="law"):
        PairInteraction("g", law="jkr")


def test_body_outside_domain_is_rejected_before_compiling():
    sc, s = two_spheres(5e-3, 5e-3, 1e-4)
    b = make_spheres([[0, 0, 0], [0.2, 0, 0]], 5e-3)
    with pytest.raises(ConfigError, match="outside the scene domain"):
        make_system(sc, b, params=(hill_params(),))


def test_instability_is_reported_with_step_and_body():
    # a fixed timestep ~5000x above the contact's stability limit blows up (energy check, at
    # step 2). At 1000x (2e-5 s) a correctly started leapfrog throws the pair apart in one
    # step without gaining energy: that is not an instability
    sc, s = two_spheres(5e-3, 5e-3, -1e-5, dt=1e-4)
    with pytest.raises(InstabilityError) as err:
        Simulation(sc, s).run(2000)
    e = err.value
    assert e.step > 0 and e.body in (0, 1)
    assert "step" in str(e) and "body" in str(e)


def test_body_escaping_every_wall_is_reported():
    sc, s = two_spheres(5e-3, 5e-3, 5e-3, v_closing=-200.0, dt=1e-6)   # flying apart
    with pytest.raises(InstabilityError, match="left the scene domain") as err:
        Simulation(sc, s).run(2000)
    assert err.value.body in (0, 1)


@pytest.mark.validation
def test_hdf5_roundtrip_is_bit_exact_and_resume_continues(tmp_path):
    sc, s = packing(n=40, porosity=0.72, shrink=1.02, seed=4, dt=1e-6)
    sim = Simulation(sc, s)
    sim.run(200)
    path = tmp_path / "state.h5"
    sim.save(path)
    back = load_tree(path, sim.systems, "system")
    for a, b in zip(jax.tree_util.tree_leaves(sim.systems), jax.tree_util.tree_leaves(back)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # resume from the file and continue: equal (to round-off of the rebuilt list) to going on
    sim.run(200)
    resumed = Simulation(sc, jax.tree_util.tree_map(lambda a: a[0], back))
    assert int(resumed.system.step) == 200
    resumed.run(200)
    d = np.abs(np.asarray(sim.system.bodies.position) - np.asarray(resumed.system.bodies.position))
    assert d.max() < 1e-12


def test_walls_carry_the_linear_ball_facet_law_and_report_stress():
    """A ball pushed by a constant force onto a plane, and one onto the inside of a cylinder,
    settles at delta = F / k_n with k_n = pi R E* (ball-facet deformability, docs/model.md §2);
    the wall reports the force and its stress = force / wall area (tension positive)."""
    from jaxdem.bodies import cylinder_vessel
    r, f, emod = 5e-3, 20.0, 5e8
    kn = np.pi * r * emod
    walls = cylinder_vessel([0, 0, 0], 0.03, 0.04, emod=emod)
    # ball 0 pressed onto the bottom platen (-z), ball 1 onto the cylinder (+x)
    x = [[0.0, 0, -0.02 + r], [0.03 - r, 0, 0]]
    b = make_spheres(x, r, damping=0.7, applied_force=[[0, 0, -f], [f, 0, 0]])
    sc = Scene((), (-0.05,) * 3, (0.05,) * 3, skin=1e-3, local_damping=True)
    s = make_system(sc, b, walls)
    sim = Simulation(sc, s)
    sim.run(20000)
    out = sim.system
    pos = np.asarray(out.bodies.position)
    assert (-0.02 + r) - pos[0, 2] == pytest.approx(f / kn, rel=1e-6)
    assert pos[1, 0] - (0.03 - r) == pytest.approx(f / kn, rel=1e-6)
    w = out.walls
    assert float(w.plane_force[0, 2]) == pytest.approx(-f, rel=1e-6)       # pushed down
    assert float(w.plane_stress()[0]) == pytest.approx(-f / float(4 * w.half_u[0] * w.half_v[0]), rel=1e-6)
    assert float(w.cyl_radial[0]) == pytest.approx(f, rel=1e-6)
    area = 2 * np.pi * 0.03 * 2 * float(w.half_height[0])
    assert float(w.cylinder_stress()[0]) == pytest.approx(-f / area, rel=1e-6)
    assert float(w.plane_kn[0]) == pytest.approx(kn, rel=1e-12)


def test_params_are_keyed_by_interaction_name_and_set_by_name():
    """System.params is {interaction name: params}; with_params sets fields by name on one
    System or a batch (a scalar reaches every member), checks concrete values with the
    law's own rules and takes traced ones as they are."""
    sc, s = two_spheres(5e-3, 5e-3, 1e-4)
    assert set(s.params) == {"gg"}
    s2 = with_params(s, "gg", fric=0.6)
    assert float(s2.params["gg"].fric) == 0.6 and float(s.params["gg"].fric) == 0.4
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 3), s)
    fric = with_params(batch, "gg", fric=0.6).params["gg"].fric
    assert fric.shape == (3,) and np.all(np.asarray(fric) == 0.6)
    per = with_params(batch, "gg", fric=jnp.array([0.1, 0.2, 0.3])).params["gg"].fric
    assert np.array_equal(np.asarray(per), [0.1, 0.2, 0.3])
    assert float(jax.jit(lambda mu: with_params(s, "gg", fric=mu).params["gg"].fric)(0.7)) == 0.7
    with pytest.raises(ConfigError, match=r"gg\.fric must lie in \[0"):
        with_params(s, "gg", fric=-1.0)
    with pytest.raises(ConfigError, match="no interaction 'xx'"):
        with_params(s, "xx", fric=0.1)
    with pytest.raises(ConfigError, match="has no field"):
        with_params(s, "gg", mu=0.1)
    with pytest.raises(ConfigError, match="one entry per interaction"):
        make_system(sc, s.bodies, params={"other": hill_params()})
    with pytest.raises(ConfigError, match=r"params\['gg'\] must be HillParams"):
        make_system(sc, s.bodies, params={"gg": linear_params(1e8)})


def test_the_engine_names_no_contact_law():
    """Laws are found through the registry only: scene.py and dynamics/forces.py name none."""
    import inspect

    from jaxdem import scene
    from jaxdem.contacts.registry import BOND_LAWS, PAIR_LAWS
    from jaxdem.dynamics import forces
    for mod in (scene, forces):
        src = inspect.getsource(mod)
        for name in (*PAIR_LAWS, *BOND_LAWS):
            assert f'"{name}"' not in src and f"'{name}'" not in src, (mod.__name__, name)
