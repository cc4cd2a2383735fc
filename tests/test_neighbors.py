"""Pair lists: equal to brute force before/after many steps and through overflow; history
follows pairs across rebuilds (physics-neutral rebuilds)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contacts.geometry import PairHistory
from jaxdem.neighbors.pairs import PairList, brute_force_pairs, remap_history
from jaxdem.simulate import Simulation

from helpers import packing


def _contacts(sim):
    s = sim.system
    x = np.asarray(s.bodies.position)
    r = np.asarray(s.bodies.radius)
    idx = np.asarray(s.pairs[0].idx)
    n = len(r)
    got = set()
    for i, j in idx.T:
        if i < n and j < n and np.linalg.norm(x[i] - x[j]) < r[i] + r[j]:
            got.add((int(min(i, j)), int(max(i, j))))
    return got, set(brute_force_pairs(x, r))


def test_pairs_match_brute_force_through_motion_and_overflow():
    # dense, loaded packing: radii grown 20 % over a random cloud -> many overlaps
    sc, s = packing(n=300, porosity=0.68, shrink=1.2, velocity=0.5, seed=3)
    # allocate on a spread-out copy (capacity exactly its pair count), then put the dense
    # positions back: the next rebuild must overflow and be reallocated, not truncated
    x = s.bodies.position
    loose = s.replace(bodies=s.bodies.replace(position=x * 1.3), x_ref=x * 1.3)
    sim = Simulation(sc, loose, capacity_multiplier=1.0)
    small = sim.nbrs[0].idx.shape[-1], sim.finders[0].capacity
    sim.systems = sim.systems.replace(bodies=sim.systems.bodies.replace(position=x[None]))
    sim.rebuild()
    # both the jax-md candidate buffer and our pair list overflowed and were regrown
    assert sim.reallocations == 2
    assert sim.nbrs[0].idx.shape[-1] > small[0] and sim.finders[0].capacity > small[1]
    sim.apply(lambda s: s)
    got, ref = _contacts(sim)
    assert len(ref) > 300 and got == ref
    w = sim.systems.walls
    sim.systems = sim.systems.replace(walls=w.replace(velocity=w.normal * 0.5))
    for _ in range(5):
        sim.run(400)
        got, ref = _contacts(sim)
        assert got == ref
    assert sim.rebuilds > 1


def test_remap_history_follows_pair_identity():
    n = 10
    old_idx = jnp.array([[0, 2, 1, n], [5, 3, 4, n]], jnp.int32)
    shear = jnp.arange(12.0).reshape(4, 3)
    old = PairList(old_idx, PairHistory(shear, jnp.array([2, 0, 1, 0], jnp.int32)))
    new_idx = jnp.array([[1, 7, 0, n, n], [4, 8, 5, n, n]], jnp.int32)
    new = remap_history(old, new_idx, n)
    np.testing.assert_array_equal(np.asarray(new.history.shear[0]), shear[2])
    np.testing.assert_array_equal(np.asarray(new.history.shear[2]), shear[0])
    assert float(jnp.abs(new.history.shear[1]).sum()) == 0.0     # new pair starts at zero
    assert float(jnp.abs(new.history.shear[3:]).sum()) == 0.0    # empty slots
    np.testing.assert_array_equal(np.asarray(new.history.moisture), [1, 0, 2, 0, 0])


def test_rebuild_every_step_gives_the_same_trajectory():
    """Frictional packing with shear history: a rebuild forced before every step must not
    change anything beyond round-off (summation order of the pair list changes)."""
    sc, s = packing(n=120, porosity=0.68, shrink=1.15, velocity=0.3, seed=5, dt=2e-6)
    a = Simulation(sc, s)
    a.run(300)
    b = Simulation(sc, s, chunk=1)
    for _ in range(300):
        b.run(1)
        b.rebuild()
    xa, xb = np.asarray(a.system.bodies.position), np.asarray(b.system.bodies.position)
    fa = np.asarray(a.system.pairs[0].history.shear)
    assert np.abs(fa).max() > 0                       # shear history is in play
    # 300 chaotic steps amplify round-off; 1e-9 m is 1e-7 of a grain diameter
    assert np.abs(xa - xb).max() < 1e-9
    assert b.rebuilds >= 300
