"""Measurement spheres (docs/model.md §6.3): lens volume, porosity, stress, coordination."""
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import GRAIN, GRID, make_spheres
from jaxdem.contacts.bonds import ParallelBondParams
from jaxdem.contacts.geometry import PairHistory
from jaxdem.dynamics.forces import contact_forces
from jaxdem.measure import (Regions, average, axial_radial, lens_volume, mean_stress,
                            measure_regions, vessel_regions)
from jaxdem.neighbors.pairs import PairList
from jaxdem.contacts import hill_params, linear_params
from jaxdem.scene import BondInteraction, PairInteraction, Scene, make_system
from jaxdem.simulate import Simulation
from jaxdem.validation import ConfigError

from helpers import E, NU, RHO, packing, two_spheres

measure = jax.jit(measure_regions, static_argnums=(0, 3))


def region(center, radius):
    return Regions(jnp.asarray(np.atleast_2d(center), jnp.float64),
                   jnp.asarray(np.atleast_1d(radius), jnp.float64))


def ball_volume(r):
    return 4.0 / 3.0 * np.pi * r**3


def cap_sum_lens(r1, r2, d):
    """docs/model.md §6.3 form: (pi/3)[2R1^2(R1-d1) - h^2 d1 + 2R2^2(R2-d2) - h^2 d2]."""
    d1 = (d**2 + r1**2 - r2**2) / (2 * d)
    d2 = (d**2 + r2**2 - r1**2) / (2 * d)
    h2 = r1**2 - d1**2
    return np.pi / 3 * (2 * r1**2 * (r1 - d1) - h2 * d1 + 2 * r2**2 * (r2 - d2) - h2 * d2)


def grain_scene(x, r, group=GRAIN, interactions=None, params=None, **kw):
    b = make_spheres(np.asarray(x, float), r, density=RHO, young=E, poisson=NU, group=group)
    inter = interactions or (PairInteraction("gg", "hill"),)
    sc = Scene(inter, (-1.0,) * 3, (1.0,) * 3, skin=1e-3, bonds=kw.pop("bond_inters", ()))
    s = make_system(sc, b, params=params or (hill_params(),), **kw)
    return sc, s


# ---------------------------------------------------------------------------------------
# 1. lens volume

@pytest.mark.parametrize("r1, r2, d", [(1.0, 1.0, 1.0), (1.0, 0.5, 1.2), (1.0, 0.3, 0.8),
                                       (0.4, 1.0, 0.9)])
def test_lens_volume_against_monte_carlo(r1, r2, d):
    """Partial overlaps against Monte Carlo in the smaller sphere's bounding cube (4e6
    points, seeded): tolerance 5 standard errors of the estimate. The closed form must also
    equal the cap-sum form of docs/model.md to round-off (1e-12 relative)."""
    rng = np.random.default_rng(1)
    rs = min(r1, r2)
    cs = np.array([d, 0, 0]) if r2 <= r1 else np.zeros(3)
    n, hits = 4_000_000, 0
    for _ in range(4):
        q = cs + rng.uniform(-rs, rs, (n // 4, 3))
        hits += np.sum((np.sum(q**2, 1) < r1**2) & (np.sum((q - [d, 0, 0]) ** 2, 1) < r2**2))
    p = hits / n
    box = (2 * rs) ** 3
    mc, err = p * box, box * np.sqrt(p * (1 - p) / n)
    v = float(lens_volume(jnp.float64(r1), jnp.float64(r2), jnp.float64(d)))
    assert abs(v - mc) < 5 * err
    assert v == pytest.approx(cap_sum_lens(r1, r2, d), rel=1e-12)
    assert float(lens_volume(jnp.float64(r2), jnp.float64(r1), jnp.float64(d))) == v


def test_lens_volume_limits():
    """Contained (incl. d = 0) gives the smaller ball (to round-off of 4/3 pi r^3, 1e-15),
    disjoint and tangent give exactly 0; at the two transitions the closed form is
    continuous (1e-9 relative: d is 1e-12 off; 1e-6 near tangency against the cap form)."""
    f = lambda r1, r2, d: float(lens_volume(jnp.float64(r1), jnp.float64(r2), jnp.float64(d)))
    assert f(1.0, 0.3, 0.5) == pytest.approx(ball_volume(0.3), rel=1e-15)
    assert f(1.0, 1.0, 0.0) == pytest.approx(ball_volume(1.0), rel=1e-15)
    assert f(0.3, 1.0, 0.0) == pytest.approx(ball_volume(0.3), rel=1e-15)
    assert f(1.0, 0.5, 1.6) == 0.0
    assert f(1.0, 0.5, 1.5) == 0.0
    assert f(1.0, 0.3, 0.7 + 1e-12) == pytest.approx(ball_volume(0.3), rel=1e-9)
    assert f(1.0, 0.5, 1.5 - 1e-6) == pytest.approx(cap_sum_lens(1.0, 0.5, 1.5 - 1e-6), rel=1e-6)
    g = jax.grad(lambda d: lens_volume(1.0, 1.0, d))(0.0)     # d -> 0 guard: no NaN
    assert np.isfinite(float(g))


# ---------------------------------------------------------------------------------------
# 2. porosity

def test_porosity_single_ball_cut_inside_outside():
    """One ball per case, no contacts: V_mat = (1 - n) V_reg equals the analytic volume of
    ball ∩ region (docs/model.md's cap-sum form, independent of the code's) to 1e-12."""
    rm, r = 0.048, 0.01
    vreg = ball_volume(rm)
    for dist, want in [(0.045, cap_sum_lens(r, rm, 0.045)), (0.02, ball_volume(r)), (0.07, 0.0)]:
        sc, s = grain_scene([[dist, 0.0, 0.0]], r)
        m = measure(sc, s, region([0.0, 0.0, 0.0], rm))
        assert (1 - float(m.porosity[0])) * vreg == pytest.approx(want, rel=1e-12, abs=1e-18)
        assert int(m.n_contacts[0]) == 0 and float(m.coordination[0]) == 0.0


def test_porosity_simple_cubic_lattice():
    """Touching simple cubic lattice (r = a/2, zero overlap, no contacts) in a region of
    radius 6a off every symmetry point. (a) The cut balls make the result the exact solid
    fraction of the region: Monte Carlo of the union of balls inside the region (4e6 points)
    agrees within 5 standard errors. (b) It is 1 - pi/6 up to the lattice/sphere boundary
    mismatch, ~7e-4 at R = 6a for this centre: tolerance 2e-3."""
    a = 0.01
    k = np.arange(-8, 9)
    x = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3) * a
    c = np.array([0.3, 0.17, 0.11]) * a
    rm = 6 * a
    sc, s = grain_scene(x, 0.5 * a)
    n_meas = float(measure(sc, s, region(c, rm)).porosity[0])
    rng = np.random.default_rng(2)
    solid = total = 0
    for _ in range(8):
        q = rng.uniform(-rm, rm, (1_000_000, 3))
        q = q[np.sum(q**2, 1) < rm**2] + c
        near = np.round(q / a) * a       # r = a/2: only the nearest lattice ball can hold q
        solid += np.sum(np.sum((q - near) ** 2, 1) < (0.5 * a) ** 2)
        total += len(q)
    p = 1 - solid / total
    assert abs(n_meas - p) < 5 * np.sqrt(p * (1 - p) / total)
    assert abs(n_meas - (1 - np.pi / 6)) < 2e-3


@pytest.fixture(scope="module")
def pressed_pair():
    """Two Hertz balls 7.5 / 5 mm pressed 0.1 mm together, pair list built by Simulation."""
    r1, r2, gap = 7.5e-3, 5e-3, -1e-4
    sc, s = two_spheres(r1, r2, gap)
    return sc, Simulation(sc, s).system, (r1, r2, -gap)


def test_porosity_two_overlapping_balls(pressed_pair):
    """Both balls inside: V_mat = V1 + V2 - lens(R1, R2, d), to round-off (1e-12)."""
    sc, s, (r1, r2, delta) = pressed_pair
    rm = 0.03
    m = measure(sc, s, region([0.006, 0.0, 0.0], rm))
    want = ball_volume(r1) + ball_volume(r2) - cap_sum_lens(r1, r2, r1 + r2 - delta)
    assert (1 - float(m.porosity[0])) * ball_volume(rm) == pytest.approx(want, rel=1e-12)
    assert int(m.n_contacts[0]) == 1


# ---------------------------------------------------------------------------------------
# 3. stress

def test_stress_two_pressed_balls(pressed_pair):
    """sigma = -(1/V) F (x) L with the Hertz force F = 4/3 E* sqrt(R*) delta^1.5 along the
    line of centres: 1e-10 relative (only round-off differs); uniaxial, compressive
    (negative). Rotating the pair rotates the tensor: sigma = sigma_nn n n (1e-10)."""
    sc, s, (r1, r2, delta) = pressed_pair
    e_star = E / (2 * (1 - NU**2))
    r_star = r1 * r2 / (r1 + r2)
    f = 4 / 3 * e_star * np.sqrt(r_star) * delta**1.5
    length = r1 + r2 - delta
    rm = 0.03
    want = -f * length / ball_volume(rm)
    m = measure(sc, s, region([0.006, 0.0, 0.0], rm))
    sig = np.asarray(m.stress[0])
    assert sig[0, 0] < 0
    assert sig[0, 0] == pytest.approx(want, rel=1e-10)
    off = sig.copy()
    off[0, 0] = 0.0
    assert np.all(off == 0.0)
    assert float(mean_stress(m)[0]) == pytest.approx(want / 3, rel=1e-10)
    sa, sr = axial_radial(m, axis=0)
    assert float(sa[0]) == pytest.approx(want, rel=1e-10) and float(sr[0]) == 0.0

    # contact_forces itself: the one active slot carries the force the step put on body 1
    # (no walls, no gravity: it is the whole resultant), 1e-12; overlap = delta
    (c,) = jax.jit(partial(contact_forces, sc))(s).values()
    k = int(np.argmax(np.asarray(c.valid)))
    assert int(np.sum(np.asarray(c.valid))) == 1 and (int(c.i[k]), int(c.j[k])) == (0, 1)
    np.testing.assert_allclose(np.asarray(c.force[k]), np.asarray(s.bodies.force[1]), rtol=1e-12)
    assert float(c.overlap[k]) == pytest.approx(delta, rel=1e-9)

    # the same pair turned onto a diagonal (the pair list (0, 1) still holds)
    n = np.array([1.0, 2.0, -2.0]) / 3.0
    x = np.stack([np.zeros(3), length * n])
    s2 = s.replace(bodies=s.bodies.replace(position=jnp.asarray(x)))
    m2 = measure(sc, s2, region(0.5 * length * n, rm))
    np.testing.assert_allclose(np.asarray(m2.stress[0]), want * np.outer(n, n), rtol=0,
                               atol=1e-10 * abs(want))


def test_stress_counts_contact_point_not_centres(pressed_pair):
    """A small region around the contact point only: the contact counts (its stress scales
    with 1/V), no body centre is inside so the coordination is 0."""
    sc, s, (r1, r2, delta) = pressed_pair
    point = np.array([r1 - 0.5 * delta, 0.0, 0.0])        # centre of the overlap
    big = measure(sc, s, region([0.006, 0.0, 0.0], 0.03))
    small = measure(sc, s, region(point, 1e-3))
    assert int(small.n_contacts[0]) == 1 and int(small.n_bodies[0]) == 0
    assert float(small.coordination[0]) == 0.0
    assert float(small.stress[0, 0, 0]) == pytest.approx(
        float(big.stress[0, 0, 0]) * (0.03 / 1e-3) ** 3, rel=1e-12)


def test_bond_contacts_count_in_stress():
    """A parallel bond carrying a stored axial tension T between two grid balls: the force
    on piece 2 is -T n, so sigma_xx = +T d / V > 0 (tension positive), 1e-12; once broken
    it is no contact. Bond forces are evaluated at dt = 0, so the stored state is used."""
    r, d, t = 5e-3, 0.0101, 250.0
    pb = ParallelBondParams(emod=1e9, krat=2.0, radius=2e-3)
    sc, s = grain_scene([[0.0, 0, 0], [d, 0, 0]], r, group=GRID,
                        interactions=(PairInteraction("ss", "linear", groups=(GRID, GRID)),),
                        params=(linear_params(5e8, 2.0, 0.5),),
                        bond_inters=(BondInteraction("grid", "pbond"),),
                        bonds=(np.array([[0], [1]]),), bond_params=(pb,))
    bl = s.bonds["grid"]
    s = s.replace(bonds={"grid": bl.replace(state=bl.state.replace(fn=jnp.array([t])))})
    rm = 0.02
    m = measure(sc, s, region([0.005, 0, 0], rm))
    assert float(m.stress[0, 0, 0]) == pytest.approx(t * d / ball_volume(rm), rel=1e-12)
    assert int(m.n_contacts[0]) == 1 and float(m.coordination[0]) == 1.0
    broken = s.bonds["grid"].state.replace(broken=jnp.array([True]))
    m = measure(sc, s.replace(bonds={"grid": s.bonds["grid"].replace(state=broken)}),
                region([0.005, 0, 0], rm))
    assert float(m.stress[0, 0, 0]) == 0.0 and int(m.n_contacts[0]) == 0


# ---------------------------------------------------------------------------------------
# 4. coordination

@pytest.fixture(scope="module")
def chain():
    """Three touching balls in a row (overlap 10 um), the last a grid ball: one grain-grain
    hill contact (0, 1) and one grain-grid linear contact (1, 2); the lists also hold a
    non-touching slot (0, 2) and an empty slot, which must not count."""
    r, dl = 5e-3, 1e-5
    x = np.array([[0.0, 0, 0], [2 * r - dl, 0, 0], [4 * r - 2 * dl, 0, 0]])
    inters = (PairInteraction("gg", "hill"), PairInteraction("gs", "linear", groups=(GRAIN, GRID)))
    sc, s = grain_scene(x, r, group=[GRAIN, GRAIN, GRID], interactions=inters,
                        params=(hill_params(), linear_params(5e8, 2.0, 0.5)))
    gg = jnp.array([[0, 3], [1, 3]], jnp.int32)
    gs = jnp.array([[1, 0], [2, 2]], jnp.int32)
    pairs = {name: PairList(idx, PairHistory.zeros(2, jnp.float64))
             for name, idx in (("gg", gg), ("gs", gs))}
    return sc, s.replace(pairs=pairs), r


def test_coordination_chain(chain):
    """Exact counts: all three (C = 4/3), the middle ball alone (C = 2), an end alone
    (C = 1); restricted to grains the grid ball and its contact drop out (C = 2/2)."""
    sc, s, r = chain
    x1 = 2 * r
    m = measure(sc, s, region([[x1, 0, 0], [x1, 0, 0], [0, 0, 0]], [4 * r, 1.5 * r, 1.2 * r]))
    np.testing.assert_array_equal(np.asarray(m.n_bodies), [3, 1, 1])
    np.testing.assert_array_equal(np.asarray(m.n_contacts), [2, 2, 1])
    np.testing.assert_allclose(np.asarray(m.coordination), [4 / 3, 2.0, 1.0], rtol=1e-15)
    g = measure(sc, s, region([x1, 0, 0], 4 * r), (GRAIN,))
    assert int(g.n_bodies[0]) == 2 and int(g.n_contacts[0]) == 1
    assert float(g.coordination[0]) == 1.0
    # the grains' solid volume: two balls minus their one lens (the grid ball is not counted)
    want = 2 * ball_volume(r) - cap_sum_lens(r, r, 2 * r - 1e-5)
    assert (1 - float(g.porosity[0])) * ball_volume(4 * r) == pytest.approx(want, rel=1e-12)


# ---------------------------------------------------------------------------------------
# 5. a loaded packing

@pytest.mark.validation
def test_packing_compressive_and_vmap():
    """120 grains grown 15 % in a walled box, 300 damped steps: the mean stress in the
    vessel spheres is finite and compressive, the porosity in (0, 1); a vmapped batch of
    two copies returns the single result bit for bit."""
    sc, s = packing(n=120, porosity=0.68, shrink=1.15, seed=5)
    sim = Simulation(sc, s)
    sim.run(300)
    s = sim.system
    reg = vessel_regions(np.asarray(sc.domain_lo) / 2, np.asarray(sc.domain_hi) / 2)
    m = measure(sc, s, reg)
    sm = np.asarray(mean_stress(m))
    assert np.all(np.isfinite(sm)) and np.all(sm < 0)
    assert np.all((np.asarray(m.porosity) > 0) & (np.asarray(m.porosity) < 1))
    assert np.all(np.asarray(m.n_contacts) > 0)
    assert float(mean_stress(average(m))) == pytest.approx(float(np.mean(sm)), rel=1e-12)
    two = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), s)
    mv = jax.jit(jax.vmap(partial(measure_regions, sc), in_axes=(0, None)))(two, reg)
    for a, b in zip(jax.tree_util.tree_leaves(m), jax.tree_util.tree_leaves(mv)):
        np.testing.assert_array_equal(np.asarray(b[0]), np.asarray(a))
        np.testing.assert_array_equal(np.asarray(b[1]), np.asarray(a))


# ---------------------------------------------------------------------------------------
# 6. vessel regions

def test_vessel_regions_ag():
    """AG vessel 120 x 120 x 240 mm: R_m = 48 mm, centres z = -48, 0, +48 mm (docs/model.md
    §6.3); exact up to round-off (1e-15 m). lo >= hi is a ConfigError naming the field."""
    reg = vessel_regions(np.array([-0.06, -0.06, -0.12]), np.array([0.06, 0.06, 0.12]))
    np.testing.assert_allclose(np.asarray(reg.radius), 0.048, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(reg.center),
                               [[0, 0, -0.048], [0, 0, 0], [0, 0, 0.048]], atol=1e-15)
    # an off-centre box along x: the axis follows the largest dimension
    reg = vessel_regions(np.array([0.0, 0, 0]), np.array([0.24, 0.12, 0.12]))
    np.testing.assert_allclose(np.asarray(reg.center)[:, 0], [0.072, 0.12, 0.168], atol=1e-15)
    np.testing.assert_allclose(np.asarray(reg.center)[:, 1:], 0.06, atol=1e-15)
    with pytest.raises(ConfigError, match="vessel_regions.hi"):
        vessel_regions(np.array([0.0, 0, 0]), np.array([0.1, 0.0, 0.1]))
    with pytest.raises(ConfigError, match="vessel_regions.lo"):
        vessel_regions(np.array([0.0, np.nan, 0]), np.array([0.1, 0.1, 0.1]))
