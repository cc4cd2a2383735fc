"""Bonded chains against closed forms (docs/model.md §10.7 parallel bond, §10.8 beam)."""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import BeamParams, ParallelBondParams, rectangle_torsion_constant
from jaxdem.dynamics.step import average_ratio
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system
from jaxdem.simulate import Simulation

R = 1e-3           # ball radius (m)
N = 6              # bonds in the chain
EMOD, KRAT, RB = 0.7e9, 2.0, 0.8e-3


def chain(law, load_force=(0, 0, 0), load_moment=(0, 0, 0), spacing=2 * R):
    x = np.zeros((N + 1, 3))
    x[:, 0] = np.arange(N + 1) * spacing
    fixed = np.zeros((N + 1, 6), bool)
    fixed[0] = True
    af = np.zeros((N + 1, 3))
    am = np.zeros((N + 1, 3))
    af[-1], am[-1] = load_force, load_moment
    b = make_spheres(x, R, density=950.0, group=GRID, damping=0.7, fixed=fixed,
                     applied_force=af, applied_moment=am)
    lo, hi = (-0.02, -0.02, -0.02), (0.04, 0.02, 0.02)
    sc = Scene((), lo, hi, skin=1e-3, timestep=TimestepPolicy("auto", dt_max=1e-5),
               local_damping=True, bonds=(BondInteraction("rib", law),))
    idx = np.stack([np.arange(N), np.arange(1, N + 1)])
    if law == "pbond":
        p = ParallelBondParams(jnp.asarray(EMOD), jnp.asarray(KRAT), jnp.asarray(RB))
    else:
        p = BeamParams(jnp.asarray(1.2e9), jnp.asarray(0.42), jnp.asarray(2e-3), jnp.asarray(1.5e-3),
                       jnp.full(N, spacing))
    s = make_system(sc, b, bonds=(idx,), bond_params=(p,))
    sim = Simulation(sc, s)
    sim.run_until(lambda s: average_ratio(s) < 1e-5, 400000, every=2000, name="equilibrium")
    return sim.system


def _tip(s):
    return np.asarray(s.bodies.position[-1]) - np.array([N * 2 * R, 0, 0])


def _tip_rotation(s):
    q = np.asarray(s.bodies.orientation[-1])
    return 2 * q[1:] / q[0]     # small-angle rotation vector


# 1 %: local damping settles to an average ratio of 1e-5, and the loads are chosen so the chain stays
# in the small-rotation range where the closed forms hold (tip rotation < 1 degree).
TOL = 1e-2


def test_parallel_bond_chain_axial_and_torsion():
    a = np.pi * RB**2
    j = 0.5 * np.pi * RB**4
    kn, ks = EMOD / (2 * R), EMOD / (2 * R) / KRAT
    f = 1.0
    s = chain("pbond", load_force=(f, 0, 0))
    assert _tip(s)[0] == pytest.approx(f * N / (kn * a), rel=TOL)
    t = 1e-4
    s = chain("pbond", load_moment=(t, 0, 0))
    assert _tip_rotation(s)[0] == pytest.approx(t * N / (ks * j), rel=TOL)


def test_parallel_bond_chain_bending_and_energy():
    a = np.pi * RB**2
    i = 0.25 * np.pi * RB**4
    kn, ks = EMOD / (2 * R), EMOD / (2 * R) / KRAT
    ell = N * 2 * R
    f = 0.02
    s = chain("pbond", load_force=(0, f, 0))
    want = f * ell**3 * (1 - 1 / (4 * N**2)) / (3 * EMOD * i) + N * f / (ks * a)
    assert _tip(s)[1] == pytest.approx(want, rel=TOL)
    # energy stored in the bonds equals the work of the (slowly applied) tip force, F d / 2
    assert float(s.strain) == pytest.approx(0.5 * f * _tip(s)[1], rel=TOL)
    m = 1e-5
    s = chain("pbond", load_moment=(0, 0, m))
    assert _tip_rotation(s)[2] == pytest.approx(m * N / (kn * i), rel=TOL)


@pytest.mark.parametrize("axis", ["axial", "twist", "in-plane", "out-of-plane"])
def test_beam_chain_matches_timoshenko(axis):
    e, nu, b, h = 1.2e9, 0.42, 2e-3, 1.5e-3
    g = e / (2 * (1 + nu))
    area = b * h
    kappa = 10 * (1 + nu) / (12 + 11 * nu)
    ell = N * 2 * R
    if axis == "axial":
        s = chain("beam", load_force=(1.0, 0, 0))
        assert _tip(s)[0] == pytest.approx(1.0 * ell / (e * area), rel=TOL)
    elif axis == "twist":
        t = 1e-4
        s = chain("beam", load_moment=(t, 0, 0))
        jt = float(rectangle_torsion_constant(b, h))
        assert _tip_rotation(s)[0] == pytest.approx(t * ell / (g * jt), rel=TOL)
    else:
        f = 0.01
        # in-plane: deflection along y bends about z (I = h b^3/12); out-of-plane: along z
        load, comp, i = ((0, f, 0), 1, h * b**3 / 12) if axis == "in-plane" else ((0, 0, f), 2, b * h**3 / 12)
        s = chain("beam", load_force=load)
        want = f * ell**3 / (3 * e * i) + f * ell / (kappa * g * area)
        assert _tip(s)[comp] == pytest.approx(want, rel=TOL)
        assert float(s.strain) == pytest.approx(0.5 * f * _tip(s)[comp], rel=TOL)


def test_breakable_bond_breaks_at_its_tensile_strength():
    """Two bonded balls pulled apart at a prescribed speed: with a finite tensile strength
    the bond carries F_n = K_n u until F_n / A reaches sigma_c, then nothing; with the
    default (infinite) strength it never breaks."""
    for sigma_c, should_break in ((1e5, True), (float("inf"), False)):
        x = np.array([[0.0, 0, 0], [2 * R, 0, 0]])
        fixed = np.ones((2, 6), bool)
        presc = np.zeros((2, 6))
        presc[1, 0] = 0.01
        b = make_spheres(x, R, density=950.0, group=GRID, fixed=fixed, prescribed=presc,
                         velocity=presc[:, :3])
        sc = Scene((), (-0.01,) * 3, (0.02, 0.01, 0.01), skin=1e-3,
                   timestep=TimestepPolicy("fixed"),
                   bonds=(BondInteraction("b", "pbond", breakable=np.isfinite(sigma_c)),))
        p = ParallelBondParams(jnp.asarray(EMOD), jnp.asarray(KRAT), jnp.asarray(RB),
                               jnp.asarray(sigma_c), jnp.asarray(float("inf")), jnp.asarray(1.0))
        s = make_system(sc, b, bonds=(np.array([[0], [1]]),), bond_params=(p,), dt=1e-7)
        rec = Simulation(sc, s, record=lambda s: (s.bonds["b"].state.fn[0],
                                                  s.bonds["b"].state.broken[0])).run(3000)
        fn, broken = rec[0][:, 0], rec[1][:, 0]
        assert bool(broken[-1]) == should_break
        if should_break:
            k = np.argmax(broken)
            assert fn[k - 1] / (np.pi * RB**2) < sigma_c <= fn[k] / (np.pi * RB**2)
