"""The spring-dashpot law (contacts/dashpot.py), a law added as a plug-in: restitution
coefficient of a head-on impact against the closed form, and its parameter checks."""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import make_spheres
from jaxdem.contacts.dashpot import DashpotParams, dashpot_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system, with_params
from jaxdem.simulate import Simulation
from jaxdem.validation import ConfigError

R, RHO, KN, V0 = 5e-3, 2650.0, 1e5, 0.1


def impact(zeta, steps_per_contact=4000):
    """Two equal spheres closing head-on at V0: (separation speed / V0, contact time)."""
    m = 4.0 / 3.0 * np.pi * R**3 * RHO
    w0 = np.sqrt(KN / (0.5 * m))
    t_c = np.pi / (w0 * np.sqrt(1.0 - zeta**2))
    dt = t_c / steps_per_contact
    gap = 0.5 * V0 * dt                      # contact starts within the first step
    x = np.array([[0.0, 0, 0], [2 * R + gap, 0, 0]])
    v = np.array([[0.5 * V0, 0, 0], [-0.5 * V0, 0, 0]])
    b = make_spheres(x, R, density=RHO, young=1e9, poisson=0.2, velocity=v)
    sc = Scene((PairInteraction("gg", "spring-dashpot"),), (-0.05,) * 3, (0.05,) * 3,
               skin=1e-3, timestep=TimestepPolicy("fixed"))
    s = make_system(sc, b, params={"gg": dashpot_params(KN, zeta)}, dt=dt, velocity_time="half")
    sim = Simulation(sc, s, record=lambda s: dict(f=s.bodies.force[1, 0]))
    rec = sim.run(int(1.3 * steps_per_contact))
    vel = np.asarray(sim.system.bodies.velocity)
    return (vel[1, 0] - vel[0, 0]) / V0, np.count_nonzero(rec["f"][:, 0] != 0.0) * dt, t_c


@pytest.mark.parametrize("zeta", [0.0, 0.2, 0.5])
def test_restitution_coefficient_is_the_closed_form(zeta):
    """e = exp(-pi zeta / sqrt(1 - zeta^2)) and t_c = pi / (w0 sqrt(1 - zeta^2)) for a linear
    spring-dashpot, w0^2 = k_n / m* (the contact ends when the overlap does). 4000 steps a
    contact: the step quantises t_c to 1/4000 and e to a few 1e-4."""
    e, t_contact, t_c = impact(zeta)
    assert e == pytest.approx(np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-3)
    assert t_contact == pytest.approx(t_c, rel=1e-3)


def test_parameters_are_checked_by_the_law_naming_the_field_and_range():
    with pytest.raises(ConfigError, match=r"spring-dashpot\.zeta must lie in \[0\.0, 1\.0\)"):
        dashpot_params(KN, zeta=1.0)
    b = make_spheres(np.zeros((1, 3)), R)
    sc = Scene((PairInteraction("gg", "spring-dashpot"),), (-0.05,) * 3, (0.05,) * 3, skin=1e-3)
    bad = DashpotParams(*(jnp.asarray(v) for v in (-1.0, 0.1, 0.0, 0.0)))
    with pytest.raises(ConfigError, match=r"params\['gg'\]\.kn must lie in \(0"):
        make_system(sc, b, params={"gg": bad})
    s = make_system(sc, b, params={"gg": dashpot_params(KN)})
    with pytest.raises(ConfigError, match=r"gg\.fric must lie in \[0"):
        with_params(s, "gg", fric=-0.1)
    with pytest.raises(ConfigError, match="no wet switch"):
        PairInteraction("gg", "spring-dashpot", wet=True)
