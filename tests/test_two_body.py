"""Two-body dynamics against closed forms (physics.md §10.2-10.5)."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import make_spheres
from jaxdem.contacts.hill import RUPTURED, WET
from jaxdem.procedures.moisture import make_wet
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, linear_params, make_system
from jaxdem.simulate import Simulation

from helpers import hertz_closed_form, two_spheres


def test_wet_equilibrium_overlap():
    """psi = 200 kPa, R 7.5 / 5 mm, E 29 GPa: net force zero at delta = (F_m/h_n)^(2/3)
    = 5.9463 um (fistPkg Test-hillMoisture: -5.9463e-6 m)."""
    sc, s = two_spheres(7.5e-3, 5e-3, 1e-4, wet=True, damping=0.7)
    sim = Simulation(sc, s)
    make_wet(sim, 2e5, 3e-3)
    sim.run(30000)
    x = np.asarray(sim.system.bodies.position)
    overlap = 12.5e-3 - (x[1, 0] - x[0, 0])
    # 5 digits quoted; the damped run has settled to < 1e-9 relative (KE ~ 1e-30 J)
    assert overlap == pytest.approx(5.9463e-6, rel=2e-5)
    assert float(sim.system.energy.kinetic) < 1e-20


def test_wet_bridge_ruptures_at_twice_the_smaller_radius():
    """Pull the small ball away at 3.13 m/s: attraction until the gap passes g_r = 2 min(R)
    = 10 mm, then the bridge is ruptured for good (fistPkg CASE 1: between 9.9975 and 10.0006 mm)."""
    sc, s = two_spheres(7.5e-3, 5e-3, 0.0, wet=True, dt=1e-6)
    fixed = np.zeros((2, 6), bool)
    fixed[:, :] = True
    presc = np.zeros((2, 6))
    presc[1, 0] = 3.13
    b = s.bodies.replace(fixed=jnp.asarray(fixed), prescribed=jnp.asarray(presc),
                         velocity=jnp.asarray([[0, 0, 0], [3.13, 0, 0.0]]))
    sim = Simulation(sc, s.replace(bodies=b), record=lambda s: dict(
        state=s.pairs[0].history.moisture[0], f=s.bodies.force[1, 0],
        gap=s.bodies.position[1, 0] - s.bodies.position[0, 0] - 12.5e-3))
    make_wet(sim, 2e5, 3e-3)
    rec = sim.run(3300)
    gap, state, f = rec["gap"][:, 0], rec["state"][:, 0], rec["f"][:, 0]
    wet = state == WET
    k = int(np.argmin(wet))                       # wet until step k, never again after
    assert wet[0] and wet[:k].all() and not wet[k:].any()
    assert state[k] == RUPTURED                   # the list still holds it when it ruptures
    assert sim.rebuilds > 0 and gap[k] > 5 * sc.skin   # rebuilt past the contact search range
    last_wet = gap[wet].max()
    first_dry = gap[~wet].min()
    assert last_wet <= 10e-3 < first_dry
    assert first_dry - last_wet < 3.2e-6          # one step of travel
    assert np.allclose(f[wet & (gap > 0)], -2e5 * np.pi * 5e-3**2, rtol=1e-12)
    assert np.all(f[~wet] == 0.0)


def _impact(dt, r=5e-3, v0=1.0, dtype=jnp.float64, steps=None):
    sc, s = two_spheres(r, r, 1e-7, v_closing=v0, dt=dt, dtype=dtype)
    n = steps or int(1.4 * hertz_closed_form(r, v0)[2] / dt)
    rec = Simulation(sc, s, record=lambda s: dict(f=s.bodies.force[1, 0], ke=s.energy.kinetic,
                                                  strain=s.energy.strain),
                     chunk=4096).run(n)
    return rec


def test_hertz_impact_peak_force_and_duration():
    """Johnson: F_max = 4/3 E* sqrt(R*) delta_max^1.5, t_c = 2.9432 delta_max / v0.
    At dt = t_c / 4400 both agree within 0.1 % (duration quantised to one step, 2.3e-4)."""
    dt = 1e-8
    d, fmax, tc = hertz_closed_form(5e-3, 1.0)
    rec = _impact(dt)
    f = rec["f"][:, 0]          # force on ball 2 (the right one) pushes it along +x
    assert f.max() == pytest.approx(fmax, rel=1e-3)
    t_contact = np.count_nonzero(f > 0) * dt
    assert t_contact == pytest.approx(tc, rel=1e-3)


def test_energy_error_shrinks_as_dt_squared():
    """No damping, no slip: the largest deviation of kinetic + strain energy from its start
    value during an impact falls as dt^2 (velocity Verlet); halving dt must divide it by
    4 within 20 % (the contact onset, where Hertz stiffness is not smooth, perturbs it)."""
    errs = []
    for dt in (4e-8, 2e-8, 1e-8):
        rec = _impact(dt, steps=int(1.4 * hertz_closed_form(5e-3, 1.0)[2] / dt))
        e = rec["ke"][:, 0] + rec["strain"][:, 0]
        errs.append(np.max(np.abs(e[1:] - e[1])) / e[1])
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 3.2 < r1 < 4.8 and 3.2 < r2 < 4.8, errs


def test_local_damping_amplitude_ratio():
    """A ball held against a fixed one by a constant force oscillates about equilibrium on
    a linear contact; with local damping alpha the amplitude falls by sqrt((1-a)/(1+a)) per
    half cycle (0.420 at alpha = 0.7). At 200 steps per period the discrete ratio is within
    1 %. alpha = 0: no decay."""
    for alpha, want in ((0.7, np.sqrt(0.3 / 1.7)), (0.0, 1.0)):
        r = 5e-3
        kn = np.pi * r**2 * 1e8 / (2 * r)
        m = 4 / 3 * np.pi * r**3 * 2650
        period = 2 * np.pi * np.sqrt(m / kn)
        f0 = 10.0
        d0 = f0 / kn
        x = np.array([[0.0, 0, 0], [2 * r - 2 * d0, 0, 0]])   # overlap 2 d0: amplitude d0
        fixed = np.zeros((2, 6), bool)
        fixed[0] = True
        fixed[1, 1:] = True
        b = make_spheres(x, r, density=2650, damping=alpha, fixed=fixed,
                         applied_force=[[0, 0, 0], [-f0, 0, 0]])
        sc = Scene((PairInteraction("lin", "linear"),), (-0.05,) * 3, (0.05,) * 3, skin=1e-3,
                   timestep=TimestepPolicy("fixed"), local_damping=alpha > 0)
        s = make_system(sc, b, params=(linear_params(1e8),), dt=period / 200)
        rec = Simulation(sc, s, record=lambda s: s.bodies.position[1, 0]).run(1000)
        u = rec[:, 0] - (2 * r - d0)
        # extremes: sign changes of the velocity
        ext = [abs(u[k]) for k in range(1, len(u) - 1) if (u[k] - u[k - 1]) * (u[k + 1] - u[k]) <= 0]
        ratios = np.array(ext[1:4]) / np.array(ext[0:3])
        assert np.allclose(ratios, want, rtol=1e-2), (alpha, ratios, want)
