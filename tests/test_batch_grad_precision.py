"""vmap, grad and precision: the same physics in every mode."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contacts import hill_params
from jaxdem.simulate import Simulation, prepare, rollout

from helpers import packing


def _stack(systems):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *systems)


@pytest.mark.validation
def test_vmapped_batch_equals_separate_runs():
    """4 specimens differing in seed and friction as one vmapped program == 4 runs."""
    members = []
    for k, mu in enumerate((0.0, 0.2, 0.4, 0.8)):
        sc, s = packing(n=80, porosity=0.72, shrink=1.1, seed=k, fric=mu, dt=2e-6)
        members.append(s)
    # identical group layout and N: only values differ
    batch = Simulation(sc, _stack(members), batched=True)
    batch.run(400)
    for k, s in enumerate(members):
        one = Simulation(sc, s)
        one.run(400)
        xb = np.asarray(batch.systems.bodies.position[k])
        xo = np.asarray(one.system.bodies.position)
        # same operations; vectorised reductions may differ by ulps, amplified over
        # 400 contact-rich steps: 1e-10 m is 1e-8 of a grain diameter
        assert np.abs(xb - xo).max() < 1e-10
        assert int(batch.systems.step[k]) == int(one.system.step)


@pytest.mark.validation
def test_grad_through_100_steps_matches_finite_differences():
    """d/dE of a scalar (sum of x-weighted positions and kinetic energy) after 100 steps,
    reverse mode through lax.scan with jax.checkpoint, vs central differences (h = 1e-5 E)."""
    sc, s = packing(n=40, porosity=0.72, shrink=1.005, seed=11, fric=0.4, velocity=0.2, dt=5e-7,
                    skin=4e-3,
                    walls=False)
    s = prepare(sc, s)
    w = jnp.asarray(np.random.default_rng(0).normal(size=s.bodies.position.shape))

    def objective(young):
        b = s.bodies.replace(young=jnp.full_like(s.bodies.young, young))
        out, ok = rollout(sc, s.replace(bodies=b), 100)
        return jnp.sum(out.bodies.position * w) * 1e3 + out.energy.kinetic, ok

    e0 = 29e9
    (val, ok), g = jax.value_and_grad(objective, has_aux=True)(e0)
    assert bool(ok)
    h = 1e-5 * e0
    fd = (objective(e0 + h)[0] - objective(e0 - h)[0]) / (2 * h)
    assert abs(float(g)) > 0
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.validation
def test_float32_agrees_with_float64():
    """The same loaded packing in both precisions. At the start, contact energy agrees to
    2e-4 (float32 rounds 0.05 m coordinates to ~4e-9 m, i.e. 5e-5 of the ~1e-4 m overlaps,
    and energy goes as delta^2.5). After 100 steps the trajectories have drifted apart by
    the amplified round-off (measured: 2e-7 m, 7e-4 in energy); tolerances 1e-6 m and 2e-3."""
    out = {}
    for dt in (jnp.float32, jnp.float64):
        sc, s = packing(n=100, porosity=0.72, shrink=1.005, seed=2, dtype=dt, dt=5e-7, velocity=1.0)
        sim = Simulation(sc, s)
        start = float(sim.system.strain)
        sim.run(100)
        out[dt] = (start, sim.system)
    (e32_0, s32), (e64_0, s64) = out[jnp.float32], out[jnp.float64]
    assert s32.bodies.position.dtype == jnp.float32 and s32.dt.dtype == jnp.float32
    assert e64_0 > 0 and e32_0 == pytest.approx(e64_0, rel=2e-4)
    x32 = np.asarray(s32.bodies.position, np.float64)
    assert np.abs(x32 - np.asarray(s64.bodies.position)).max() < 1e-6
    assert float(s32.strain) == pytest.approx(float(s64.strain), rel=2e-3)
