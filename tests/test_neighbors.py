"""Pair lists: equal to brute force before/after many steps and through overflow; history
follows pairs across rebuilds (physics-neutral rebuilds)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contacts.geometry import PairHistory
from jaxdem.neighbors.pairs import PairList, brute_force_pairs, remap_history
from jaxdem.simulate import Simulation

from helpers import packing


def _contacts(sim):
    s = sim.system
    x = np.asarray(s.bodies.position)
    r = np.asarray(s.bodies.radius)
    idx = np.asarray(s.pairs["gg"].idx)
    n = len(r)
    got = set()
    for i, j in idx.T:
        if i < n and j < n and np.linalg.norm(x[i] - x[j]) < r[i] + r[j]:
            got.add((int(min(i, j)), int(max(i, j))))
    return got, set(brute_force_pairs(x, r))


@pytest.mark.validation
def test_pairs_match_brute_force_through_motion_and_overflow():
    # dense, loaded packing: radii grown 20 % over a random cloud -> many overlaps
    sc, s = packing(n=300, porosity=0.68, shrink=1.2, velocity=0.5, seed=3)
    # allocate on a spread-out copy (capacity exactly its pair count), then put the dense
    # positions back: the next rebuild must overflow and be reallocated, not truncated
    x = s.bodies.position
    loose = s.replace(bodies=s.bodies.replace(position=x * 1.3), x_ref=x * 1.3)
    sim = Simulation(sc, loose, capacity_multiplier=1.0)
    small = sim.nbrs["gg"].idx.shape[-1], sim.finders["gg"].capacity
    sim.systems = sim.systems.replace(bodies=sim.systems.bodies.replace(position=x[None]))
    sim.rebuild()
    # both the jax-md candidate buffer and our pair list overflowed and were regrown
    assert sim.reallocations == 2
    assert sim.nbrs["gg"].idx.shape[-1] > small[0] and sim.finders["gg"].capacity > small[1]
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


@pytest.mark.validation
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
    fa = np.asarray(a.system.pairs["gg"].history.shear)
    assert np.abs(fa).max() > 0                       # shear history is in play
    # 300 chaotic steps amplify round-off; 1e-9 m is 1e-7 of a grain diameter
    assert np.abs(xa - xb).max() < 1e-9
    assert b.rebuilds >= 300


@pytest.mark.validation
def test_wet_bridges_stay_in_the_contact_range_list_until_they_rupture():
    """A wet list is searched at contact range only; the bridges made by make_wet are merged
    in by identity. Spread the packing so that > 100 bridges lie beyond contact range + skin:
    after a rebuild the list is exactly (pairs within R_i + R_j + skin) ∪ (held bridges),
    every bridge is still wet, and the next step keeps them (all gaps < g_r)."""
    from jaxdem.contacts.hill import WET
    from jaxdem.procedures.moisture import make_wet
    sc, s = packing(n=150, porosity=0.68, seed=3, velocity=0.0, walls=False, shrink=1.12)
    sc = dataclasses.replace(sc, interactions=(dataclasses.replace(sc.interactions[0], wet=True),))
    sim = Simulation(sc, s)
    gap = 2e-3
    make_wet(sim, 1e4, gap)

    def state(sim):
        s = sim.system
        x, r = np.asarray(s.bodies.position), np.asarray(s.bodies.radius)
        idx, m = np.asarray(s.pairs["gg"].idx), np.asarray(s.pairs["gg"].history.moisture)
        n = len(r)
        real = idx[0] < n
        pairs = {(int(i), int(j)) for i, j in idx[:, real].T}
        wet = {(int(i), int(j)) for i, j in idx[:, real & (m == WET)].T}
        d = np.linalg.norm(x[:, None] - x[None], axis=-1) - r[:, None] - r[None]
        return pairs, wet, d, n

    pairs, wet0, d, n = state(sim)
    expect = {(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] <= gap}
    assert wet0 == expect and len(wet0) > 50
    xs = sim.systems.bodies.position * 1.08          # spread: gaps grow by up to ~2 mm
    sim.systems = sim.systems.replace(bodies=sim.systems.bodies.replace(position=xs))
    sim.rebuild()
    pairs, wet, d, n = state(sim)
    near = {(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] < sc.skin}
    far = {p for p in wet0 if d[p] >= sc.skin}
    assert len(far) > 100                             # bridges beyond the search range
    assert pairs == near | wet0 and wet == wet0
    sim.run(1)
    assert state(sim)[1] == wet0


@pytest.mark.validation
def test_near_wall_list_gives_the_trajectory_of_every_body_against_every_wall():
    """Walls are evaluated only against the bodies within reach of them (Simulation's near-wall
    list). Frictional walls (shear history in play) start 3 skins away from a resting cloud
    and close in by 5 skins: the first list is empty and nothing moves until a wall arrives,
    so only the wall-travel guard can renew the list in time. The run must match the one
    that evaluates every body against every wall, up to round-off amplified by the packing
    (the wall forces are summed over fewer rows)."""
    from jaxdem.bodies import box_walls
    skin = 6e-4
    sc, s = packing(n=150, porosity=0.68, velocity=0.0, seed=3, dt=2e-6, skin=skin)
    lo = np.asarray(s.walls.point).min(0) - 3 * skin
    hi = np.asarray(s.walls.point).max(0) + 3 * skin
    w = box_walls(lo, hi, emod=5e8, krat=1.0, fric=0.3)
    v = 1.0 * np.asarray(w.normal)                      # inward normals: every wall closes in at 1 m/s
    s = s.replace(walls=w.replace(velocity=jnp.asarray(v)))
    a = Simulation(sc, s, chunk=50)
    b = Simulation(sc, s, chunk=50, near_walls=False)
    assert a.system.wall_near.shape[-1] > 0 and b.system.wall_near.shape[-1] == 0
    assert (np.asarray(a.system.wall_near) == s.bodies.n).all()    # nobody within reach yet
    a.run(1500)
    b.run(1500)
    xa, xb = np.asarray(a.system.bodies.position), np.asarray(b.system.bodies.position)
    moved = np.abs(xb - np.asarray(s.bodies.position)).max(1) > 1e-6
    assert moved.sum() > 10                             # the walls reached the cloud
    assert float(b.system.energy.slip) > 0              # wall friction did work
    assert np.abs(xa - xb).max() < 1e-9                 # 1e-7 of a grain diameter
    fa, fb = np.asarray(a.system.walls.plane_force), np.asarray(b.system.walls.plane_force)
    np.testing.assert_allclose(fa, fb, rtol=1e-6, atol=1e-6 * np.abs(fb).max() + 1e-12)


def test_all_pairs_search_where_cells_are_full_gives_the_cell_lists_numbers(monkeypatch):
    """A dense overlapping cloud in a box a few grain sizes wide (radii grown 1.3x): jax-md's
    cells would test each body against more candidates than there are bodies, so the finder
    tests all pairs instead. Its pair lists and the 300-step trajectory through rebuilds
    equal those of the cell-list search to the bit (the compacted list is in canonical
    order); a sparse packing keeps the cell list."""
    import jaxdem.neighbors.pairs as P

    def run():
        scene, system = packing(n=120, porosity=0.7, shrink=1.3, velocity=0.5, dt=2e-7)
        sim = Simulation(scene, system, chunk=50)
        first = np.asarray(sim.system.pairs["gg"].idx)
        sim.run(300)
        return sim, first

    a, first_a = run()
    assert a.finders["gg"].all_pairs and a.rebuilds >= 2
    monkeypatch.setattr(P, "prefers_all_pairs", lambda *args: False)
    b, first_b = run()
    assert not b.finders["gg"].all_pairs and b.rebuilds == a.rebuilds
    np.testing.assert_array_equal(first_a, first_b)
    for x, y in zip(jax.tree_util.tree_leaves(a.systems), jax.tree_util.tree_leaves(b.systems)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    monkeypatch.undo()
    scene, system = packing(n=120, porosity=0.95)
    assert not Simulation(scene, system).finders["gg"].all_pairs
