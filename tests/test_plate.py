"""The force-controlled plate (jaxdem/dynamics/controllers/plate.py): a plugged-in
controller that drives one wall so that its force tracks a target."""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import validation as V
from jaxdem.bodies import box_walls, make_spheres
from jaxdem.bodies.vessel import direction_lengths
from jaxdem.contacts import hill_params
from jaxdem.dynamics.controllers import init_controls
from jaxdem.dynamics.controllers.plate import push
from jaxdem.scene import PairInteraction, Scene, make_system
from jaxdem.simulate import Simulation

R, N, G = 0.005, 3, 9.81
TOP, BOTTOM = 5, 4                      # box_walls: planes 2k, 2k+1 bound direction k


def _stack(target, v_lim=0.05):
    """Three spheres stacked on the floor of a box under gravity, free along z only, the
    lid 1 mm above the stack and force-controlled at `target` (N)."""
    x = np.zeros((N, 3))
    x[:, 2] = R * (2 * np.arange(N) + 1)
    fixed = np.zeros((N, 6), bool)
    fixed[:, [0, 1, 3, 4, 5]] = True
    b = make_spheres(x, R, damping=0.7, fixed=fixed)
    walls = box_walls((-0.01, -0.01, 0.0), (0.01, 0.01, 2 * N * R + 1e-3), emod=5e8)
    sc = Scene((PairInteraction("gg", "hill"),), (-0.02,) * 3, (0.02, 0.02, 0.05), skin=1e-3,
               local_damping=True, controls=("plate",))
    c = init_controls(walls, sc.controls, plate=dict(plane=TOP, target=target, v_lim=v_lim))
    s = make_system(sc, b, walls, (hill_params(),), gravity=(0.0, 0.0, -G), control=c,
                    velocity_time="half")
    return Simulation(sc, s)


def _floor(walls):
    return -float(jnp.dot(walls.plane_force[BOTTOM], walls.normal[BOTTOM]))


def test_plate_reaches_and_holds_its_target_force_on_a_stack():
    """The lid closes at v_lim until it touches, then its force settles on the target
    (1e-9 relative) and holds; the floor carries target + weight of the stack (statics,
    1e-9 relative: the settled state is static to round-off). A new target, a traced
    value, is reached by the same compiled step."""
    sim = _stack(5.0)
    sim.run(500)
    st = sim.system
    assert push(st.control["plate"], st.walls) == 0.0
    np.testing.assert_allclose(float(st.walls.velocity[TOP, 2]), -0.05, rtol=1e-12)
    weight = float(jnp.sum(st.bodies.mass)) * G
    sim.run(3500)
    forces = []
    for _ in range(4):
        sim.run(500)
        st = sim.system
        forces.append((float(push(st.control["plate"], st.walls)), _floor(st.walls)))
    forces = np.asarray(forces)
    np.testing.assert_allclose(forces[:, 0], 5.0, rtol=1e-9)
    np.testing.assert_allclose(forces[:, 1], 5.0 + weight, rtol=1e-9)
    assert abs(float(st.walls.velocity[TOP, 2])) < 1e-9
    height = float(direction_lengths(st.walls)[2])
    sim.apply(lambda s: s.replace(control={**s.control, "plate": s.control["plate"].replace(
        target=jnp.asarray(8.0, s.dt.dtype))}))
    sim.run(4000)
    st = sim.system
    np.testing.assert_allclose(float(push(st.control["plate"], st.walls)), 8.0, rtol=1e-9)
    np.testing.assert_allclose(_floor(st.walls), 8.0 + weight, rtol=1e-9)
    assert float(direction_lengths(st.walls)[2]) < height      # more force, more overlap


def test_plate_config_errors_name_the_field():
    walls = box_walls((-0.01,) * 3, (0.01,) * 3, emod=5e8)
    for cfg, field in ((dict(plane=6), "plate.plane"), (dict(plane=-1), "plate.plane"),
                       (dict(target=0.0), "plate.target"), (dict(v_lim=-1.0), "plate.v_lim"),
                       (dict(alpha=1.5), "plate.alpha"), (dict(alpha=0.0), "plate.alpha")):
        with pytest.raises(V.ConfigError, match=field):
            init_controls(walls, ("plate",), plate=cfg)
