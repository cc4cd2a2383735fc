"""Two-body dynamics against closed forms (docs/model.md §10.2-10.5)."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import make_spheres
from jaxdem.contacts.hill import RUPTURED, WET
from jaxdem.procedures.moisture import make_wet
from jaxdem.contacts import linear_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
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
        state=s.pairs["gg"].history.moisture[0], f=s.bodies.force[1, 0],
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


@pytest.mark.parametrize("mode", ["local", "viscous"])
def test_damping_amplitude_ratio(mode):
    """A ball held against a fixed one by a constant force oscillates about equilibrium on
    a linear contact (k_n, no shear). Per half cycle the amplitude falls by
    sqrt((1-a)/(1+a)) with local damping alpha (0.420 at alpha = 0.7), by
    exp(-pi z / sqrt(1 - z^2)) with viscous damping of ratio z (0.729 at z = 0.1; the
    body's stiffness sum is k_n, so z is the mode's ratio). At 200 steps per period the
    discrete ratio is within 1 % (the damping force uses the half-step velocity: an
    O(dt) error, ~0.3 % here). alpha = z = 0: no decay."""
    z = 0.1
    cases = {"local": ((0.7, np.sqrt(0.3 / 1.7)), (0.0, 1.0)),
             "viscous": ((z, np.exp(-np.pi * z / np.sqrt(1 - z * z))), (0.0, 1.0))}[mode]
    for alpha, want in cases:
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
                   timestep=TimestepPolicy("fixed"), local_damping=mode == "local" and alpha > 0,
                   viscous_damping=mode == "viscous")
        s = make_system(sc, b, params=(linear_params(1e8),), dt=period / 200)
        rec = Simulation(sc, s, record=lambda s: s.bodies.position[1, 0]).run(1000)
        u = rec[:, 0] - (2 * r - d0)
        # extremes: sign changes of the velocity
        ext = [abs(u[k]) for k in range(1, len(u) - 1) if (u[k] - u[k - 1]) * (u[k + 1] - u[k]) <= 0]
        ratios = np.array(ext[1:4]) / np.array(ext[0:3])
        assert np.allclose(ratios, want, rtol=1e-2), (alpha, ratios, want)


def _x_and_ledger(s):
    return dict(x=s.bodies.position[:, 0], t=s.time, ke=s.energy.kinetic)


def _harmonic_start_error(velocity_time, steps_per_period=200):
    """Two equal balls on a linear contact (k_n = pi R^2 E* / 2R, no shear, no damping),
    started mid-contact at t = 0 with overlap d0, closing speed vc and a common drift vcm.
    The overlap is harmonic while in contact, delta(t) = d0 cos(wt) + vc/w sin(wt) with
    w^2 = 2 k_n / m, the centre of mass drifts at vcm. Returns (largest position error of
    either ball over the contact, in units of d0; first kinetic energy the ledger books,
    relative to KE(v(0)) - 1)."""
    r, rho, emod = 5e-3, 2650.0, 1e8
    kn = np.pi * r**2 * emod / (2 * r)
    m = 4 / 3 * np.pi * r**3 * rho
    w = np.sqrt(2 * kn / m)
    d0, vc, vcm = 1e-5, 0.2, 0.05
    dt = 2 * np.pi / w / steps_per_period
    x = np.array([[0.0, 0, 0], [2 * r - d0, 0, 0]])
    v = np.array([[vcm + vc / 2, 0, 0], [vcm - vc / 2, 0, 0]])
    b = make_spheres(x, r, density=rho, velocity=v)
    sc = Scene((PairInteraction("lin", "linear"),), (-0.05,) * 3, (0.05,) * 3, skin=1e-3,
               timestep=TimestepPolicy("fixed"))
    s = make_system(sc, b, params=(linear_params(emod),), dt=dt, velocity_time=velocity_time)
    # 95 % of the time to separation, delta = 0 at wt = atan2(vc/w, d0) + pi/2
    n = int(0.95 * (np.arctan2(vc / w, d0) + np.pi / 2) / (w * dt))
    rec = Simulation(sc, s, record=_x_and_ledger).run(n)
    t = rec["t"][:, 0]
    delta = d0 * np.cos(w * t) + vc / w * np.sin(w * t)
    cm = x[:, 0].mean() + vcm * t
    want = np.stack([cm - (2 * r - delta) / 2, cm + (2 * r - delta) / 2], 1)
    err = np.abs(rec["x"][:, 0] - want).max() / d0
    ke0 = 0.5 * m * np.sum(v[:, 0] ** 2)
    return err, rec["ke"][0, 0] / ke0 - 1


def test_full_step_velocities_start_a_harmonic_contact_at_second_order():
    """Velocities given at t = 0 beside x(0) (the default velocity_time='full') are kicked
    back half a step to the v(-1/2) the leapfrog stores, so the trajectory of a contact
    started mid-oscillation keeps the O(dt^2) error of leapfrog. Taking them as v(-1/2)
    (velocity_time='half', which is what every System did before the option existed) is a
    velocity error a(0) dt/2 at t = 0, a position error of O(dt).
    Measured (position error / d0, 200 and 400 steps per period): full 2.13e-5, 5.33e-6
    (ratio 4.0); half 7.85e-3, 3.93e-3 (ratio 2.0, the same numbers as the code before the
    option). The tolerance 1e-4 at 200 steps per period is 5x the full-step error and 1/78 of
    the half-step one. The ledger's first booked kinetic energy (the mid velocity of step 1)
    is KE(v(0)) to rounding with the full-step start (its opening value), 4 % off without."""
    err_full, ke_full = _harmonic_start_error("full")
    err_half, ke_half = _harmonic_start_error("half")
    assert err_full < 1e-4 < err_half, (err_full, err_half)
    assert abs(ke_full) < 1e-12 and abs(ke_half) > 1e-2
    err_full2, _ = _harmonic_start_error("full", 400)
    err_half2, _ = _harmonic_start_error("half", 400)
    assert 3.5 < err_full / err_full2 < 4.5         # second order
    assert 1.8 < err_half / err_half2 < 2.2         # first order


def test_full_step_start_of_a_fall_from_rest_is_exact_and_fixed_dofs_keep_their_velocity():
    """Under gravity from rest at t = 0 (no velocity given: v(0) = 0) leapfrog started at
    v(-1/2) = +g dt/2 is exact, z(n) = z0 - g (n dt)^2 / 2 (a start at v(-1/2) = 0 gives
    -g dt^2 n(n+1)/2). A fixed ball given its prescribed velocity keeps it: the half kick
    skips fixed dofs. A bad velocity_time names the field and the choices."""
    g, dt = 9.81, 1e-4
    x = np.array([[0.0, 0, 0], [0.02, 0, 0]])
    fixed = np.zeros((2, 6), bool)
    fixed[1] = True
    presc = np.zeros((2, 6))
    presc[1, 2] = -0.3
    b = make_spheres(x, 5e-3, fixed=fixed, prescribed=presc, velocity=presc[:, :3])
    sc = Scene((PairInteraction("lin", "linear"),), (-0.05,) * 3, (0.05,) * 3, skin=1e-3,
               timestep=TimestepPolicy("fixed"))
    s = make_system(sc, b, params=(linear_params(1e8),), dt=dt, gravity=(0, 0, -g))
    sim = Simulation(sc, s)
    v = np.asarray(sim.system.bodies.velocity)
    assert v[0, 2] == pytest.approx(0.5 * g * dt, rel=1e-14) and v[1, 2] == -0.3
    assert not bool(sim.system.full_step)
    sim.run(100)
    z = np.asarray(sim.system.bodies.position)[:, 2]
    assert z[0] == pytest.approx(-0.5 * g * (100 * dt) ** 2, rel=1e-12)
    assert z[1] == pytest.approx(-0.3 * 100 * dt, rel=1e-12)
    from jaxdem.validation import ConfigError
    with pytest.raises(ConfigError, match="velocity_time.*full.*half"):
        make_system(sc, b, params=(linear_params(1e8),), velocity_time="mid")
