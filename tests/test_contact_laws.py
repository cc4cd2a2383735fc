"""Contact laws against closed forms and the fistPkg two-grain numbers (docs/model.md §10.1)."""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contacts.geometry import PairHistory, ball_ball
from jaxdem.contacts.hill import hertz_coefficients, hill_contact
from jaxdem.contacts.linear import linear_contact
from jaxdem.contacts import hill_params, linear_params
from jaxdem.simulate import Simulation

from helpers import two_spheres

R1, R2, E, NU = 7.5e-3, 5.0e-3, 29e9, 0.15


def _geom(overlaps):
    d = R1 + R2 - np.asarray(overlaps)
    p = len(d)
    x1 = jnp.zeros((p, 3))
    x2 = jnp.stack([jnp.asarray(d), jnp.zeros(p), jnp.zeros(p)], 1)
    z = jnp.zeros((p, 3))
    return ball_ball(x1, x2, jnp.full(p, R1), jnp.full(p, R2), z, z, z, z, jnp.ones(p, bool))


def test_hertz_coefficient_matches_fistpkg():
    hn, ss = hertz_coefficients(R1, R2, E, E, NU, NU)
    # xlsx lists knSquig = 1.0833e9; docs/model.md derives s_s = 1.4932e9 (5 digits given)
    assert float(hn) == pytest.approx(1.083305e9, rel=1e-6)
    assert float(ss) == pytest.approx(1.4932e9, rel=5e-5)


@pytest.mark.parametrize("overlap,force", [(0.05e-3, 383.0), (0.1e-3, 1083.3), (1e-3, 34257.0)])
def test_hertz_force_vs_overlap(overlap, force):
    g = _geom([overlap])
    p = hill_params()
    res = hill_contact(g, PairHistory.zeros(1, jnp.float64), R1, R2, E, E, NU, NU, 1.0, 1.0, p, 0.0)
    # xlsx values are given to 4-5 digits: tolerance is the rounding of the quoted value
    assert float(res.force[0, 0]) == pytest.approx(force, rel=1e-4)
    # energy 2/5 h delta^5/2 is the integral of the force
    hn = 1.083305e9
    assert float(res.strain[0]) == pytest.approx(0.4 * hn * overlap**2.5, rel=1e-6)


def test_hertz_no_tension_and_no_force_in_gap():
    res = hill_contact(_geom([-1e-4]), PairHistory.zeros(1, jnp.float64), R1, R2, E, E, NU, NU,
                       1.0, 1.0, hill_params(), 0.0)
    assert float(jnp.abs(res.force).max()) == 0.0
    assert not bool(res.active[0])


def test_linear_force_matches_deformability_method():
    g = _geom([0.1e-3])
    res = linear_contact(g, PairHistory.zeros(1, jnp.float64), R1, R2, linear_params(29e9), 0.0)
    kn = np.pi * R2**2 * 29e9 / (R1 + R2)
    assert kn == pytest.approx(1.822e8, rel=1e-3)           # xlsx, 4 digits
    assert float(res.force[0, 0]) == pytest.approx(18221.0, rel=1e-4)
    assert float(res.strain[0]) == pytest.approx(0.5 * kn * 1e-8, rel=1e-9)


def test_sliding_contact_reaches_coulomb_limit():
    """Sphere 2 pressed on a fixed sphere 1 by a constant force, then dragged sideways at a
    prescribed speed: the shear force first grows elastically (k_s du), then saturates at
    mu F^h exactly and the slip work grows."""
    sc, s = two_spheres(5e-3, 5e-3, -2e-6, dt=2e-8)
    fixed = np.zeros((2, 6), bool)
    fixed[0] = True
    fixed[1, 1] = True   # y translation prescribed
    fixed[1, 3:] = True  # no spin, so it slides rather than rolls
    presc = np.zeros((2, 6))
    presc[1, 1] = 0.1    # m/s sideways: 40 um of travel, ~10x the elastic slip distance
    b = s.bodies.replace(fixed=jnp.asarray(fixed), prescribed=jnp.asarray(presc),
                         applied_force=jnp.asarray([[0, 0, 0], [-50.0, 0, 0]]))
    b = b.replace(velocity=jnp.where(b.fixed[:, :3], b.prescribed[:, :3], b.velocity),
                  damping=jnp.full(2, 0.7))
    import dataclasses
    sc = dataclasses.replace(sc, local_damping=True)
    s = s.replace(bodies=b)
    rec = Simulation(sc, s, record=lambda s: dict(fs=s.pairs["gg"].history.shear[0],
                                                  x=s.bodies.position, slip=s.energy.slip)).run(20000)
    fs = np.linalg.norm(rec["fs"][:, 0], axis=-1)
    x = rec["x"][:, 0]
    delta = 10e-3 - np.linalg.norm(x[:, 1] - x[:, 0], axis=-1)
    hn, _ = hertz_coefficients(5e-3, 5e-3, E, E, NU, NU)
    # forces are evaluated at the positions of the same step: compare step by step. The
    # 1e-9 tolerance covers re-computing a 1e-5 m overlap from 1e-2 m coordinates here
    # (cancellation leaves ~1e-12 relative), far below any modelling difference.
    limit = 0.4 * float(hn) * np.maximum(delta, 0) ** 1.5
    assert fs[-1] / limit[-1] == pytest.approx(1.0, rel=1e-9)     # on the Coulomb cone
    assert np.all(fs <= limit * (1 + 1e-9))                        # never outside it
    assert rec["slip"][-1, 0] > 0
    stuck = fs < 0.999 * limit
    assert stuck[:100].all() and not stuck[-1000:].any()            # elastic first, then sliding
