"""Batches: the memory estimate against XLA's own accounting, the fit check, and a sharded
batch running through Simulation as one program with the unsharded batch's numbers."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from helpers import packing
from jaxdem import parallel
from jaxdem import validation as V
from jaxdem.simulate import Simulation

HERE = os.path.dirname(os.path.abspath(__file__))


def batch_of(n, batch, **kw):
    """`batch` members of one packing, each with its velocities scaled differently."""
    sc, s = packing(n=n, seed=1, porosity=0.7, **kw)
    members = [s.replace(bodies=s.bodies.replace(velocity=s.bodies.velocity * (1 + 0.1 * k)))
               for k in range(batch)]
    return sc, jax.tree_util.tree_map(lambda *a: jnp.stack(a), *members)


def xla_peak(sim):
    """argument + output + temp bytes of the Simulation's compiled chunk loop."""
    m = sim._run.lower(sim.systems, jnp.asarray(sim.chunk, jnp.int32)).compile().memory_analysis()
    return m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes


def lists(table):
    """The lists of System.pairs / System.bonds ({interaction name: list})."""
    return table.values() if isinstance(table, dict) else table


def sizes(sim):
    s = sim.systems
    return dict(n_bodies=s.bodies.position.shape[1],
                pair_slots=sum(p.idx.shape[-1] for p in lists(s.pairs)),
                n_bonds=sum(b.idx.shape[-1] for b in lists(s.bonds)), dtype=s.bodies.position.dtype,
                n_walls=s.walls.n_planes + s.walls.n_cylinders)


@pytest.mark.parametrize("n, batch", [(100, 1), (200, 2)])
def test_estimate_brackets_xla_memory_analysis(n, batch):
    """The estimate errs high and within 1.5x of XLA's argument + output + temp of the real
    chunk loop. Bounds: >= 1.0, because every coefficient was rounded up from measurements
    (an estimate below XLA's own number would let a batch through that cannot run); <= 1.5
    with the near-wall list counted as every body (the default: its size is unknown before a
    Simulation exists; measured 1.16 at n=200), and <= 1.15 with the list's real size given
    (measured 1.03: what is left is the rounding of the coefficients)."""
    sc, systems = batch_of(n, batch)
    sim = Simulation(sc, systems, batched=True, chunk=64)
    xla = xla_peak(sim)
    k = sizes(sim)
    worst = parallel.batch_memory_bytes(**k, batch=batch)
    given = parallel.batch_memory_bytes(**k, batch=batch, wall_slots=sim.systems.wall_near.shape[-1])
    assert 1.0 <= worst / xla <= 1.5, (worst, xla)
    assert 1.0 <= given / xla <= 1.15, (given, xla)
    # the state part is the System's own size, field by field
    state = sum(a.size * a.dtype.itemsize for a in jax.tree_util.tree_leaves(sim.systems))
    own = batch * parallel.state_bytes(**k, wall_slots=sim.systems.wall_near.shape[-1])
    assert abs(own / state - 1) < 0.03, (own, state)


def test_check_batch_fits_refuses_and_names_the_largest_batch():
    k = dict(n_bodies=5000, pair_slots=12000, n_bonds=3000, dtype=jnp.float64, n_walls=6)
    one = parallel.batch_memory_bytes(**k, batch=1)
    assert parallel.batch_memory_bytes(**k, batch=7) == 7 * one
    available = int(10.5 * one / parallel.RESERVE)        # room for 10 members, not 11
    assert parallel.largest_batch(**k, available=available) == 10
    parallel.check_batch_fits(**k, batch=10, available=available)
    with pytest.raises(V.ConfigError, match=r"ensemble: 11 members .* the largest batch that "
                                            r"fits is 10"):
        parallel.check_batch_fits(**k, batch=11, available=available, where="ensemble")
    with pytest.raises(V.ConfigError, match="not even one"):
        parallel.check_batch_fits(**k, batch=1, available=one // 2)


def test_memory_available_is_positive_and_below_the_host():
    a = parallel.memory_available_bytes()
    assert 0 < a <= os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def test_shard_batch_is_a_no_op_on_one_device():
    if len(jax.local_devices()) != 1:
        pytest.skip("more than one device")
    tree = {"a": jnp.zeros((3, 2))}
    assert parallel.shard_batch(tree) is tree


SHARDED = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
sys.path.insert(0, {here!r})
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
import jaxdem.validation as V
from jaxdem import parallel
from jaxdem.simulate import Simulation
from test_parallel import batch_of
sc, systems = batch_of({n}, {batch}, walls={walls})
try:
    parallel.shard_batch({{"x": np.zeros((3, 5)), "y": np.zeros(3)}})
    raise SystemExit("a batch of 3 on 2 devices was not refused")
except V.ConfigError as e:
    assert "does not divide over 2 devices" in str(e), e
plain = Simulation(sc, systems, batched=True, chunk=64)
split = Simulation(sc, parallel.shard_batch(systems), batched=True, chunk=64)
# the fresh (all-zero) pair histories come back replicated: XLA computes them as constants
lost = [jax.tree_util.keystr(p) for p, a in jax.tree_util.tree_flatten_with_path(split.systems)[0]
        if a.ndim >= 2 and a.size and tuple(a.sharding.spec)[:1] != ("batch",)]
assert all(k.startswith(".pairs") and k.endswith(".history.moisture") for k in lost), lost
split.systems = parallel.shard_batch(split.systems)
def peak(sim):
    import jax.numpy as jnp
    m = sim._run.lower(sim.systems, jnp.asarray(64, jnp.int32)).compile().memory_analysis()
    return m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
ratio = peak(split) / peak(plain) if {walls} else None    # XLA's numbers are per device
assert ratio is None or ratio < 0.55, ratio
assert parallel.is_sharded(split.systems), "lost at the start"
plain.run({steps}); split.run({steps})
assert split.rebuilds == plain.rebuilds and split.rebuilds > 0, (split.rebuilds, plain.rebuilds)
assert parallel.is_sharded(split.systems), "lost after the run's chunks and rebuilds"
for name in ("position", "velocity", "force", "moment"):
    a = np.asarray(getattr(plain.systems.bodies, name))
    b = np.asarray(getattr(split.systems.bodies, name))
    assert np.array_equal(a, b), (name, np.abs(a - b).max())
print("OK", split.rebuilds, ratio)
"""


@pytest.mark.parametrize("walls", [False, pytest.param(True, marks=pytest.mark.validation)])
def test_sharded_batch_runs_as_one_program_with_the_same_numbers(walls):
    """2 host 'devices' (XLA_FLAGS set before jax is imported, so in a subprocess): the
    sharded batch keeps its sharding through chunks and rebuilds, and gives bitwise the
    unsharded batch's positions, velocities, forces and moments (each member's arithmetic
    is the same program on one device: no reduction crosses members). Without walls in the
    fast tier (compiles take ~40 s of it); the box of walls (near-wall list, wall kernels)
    in the validation tier, which also checks that XLA's per-device memory of the sharded
    chunk is half the unsharded one's (two more compiles)."""
    code = SHARDED.format(here=HERE, batch=2, n=60, steps=300, walls=walls)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=os.path.dirname(HERE))
    assert out.returncode == 0 and "OK" in out.stdout, out.stdout[-3000:] + out.stderr[-3000:]


def _flight(scale, steps=1500):
    """64 balls on a 5 cm lattice in free flight (no contact within the run: the gaps are
    3 cm, a ball travels at most ~1.3 cm), velocities `scale` times one random set."""
    import numpy as np
    from jaxdem.bodies import make_spheres
    from jaxdem.contacts import hill_params
    from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
    g = np.arange(4) * 0.05
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    v = np.random.default_rng(3).normal(0.0, 0.3, x.shape) * scale
    b = make_spheres(x, np.full(len(x), 0.01), density=2650.0, young=29e9, poisson=0.15,
                     velocity=v)
    sc = Scene((PairInteraction("gg", "hill"),), (-0.1,) * 3, (0.25,) * 3, skin=1.5e-3,
               timestep=TimestepPolicy("fixed"))
    return sc, make_system(sc, b, params=(hill_params(),), dt=1e-5)


def test_a_batch_rebuilds_as_often_as_the_member_that_moves_most():
    """The neighbour-list policy of a batch: its lists are rebuilt, for every member, at the
    steps where some member's guard (a body within half a skin of where its list was built)
    fails. Where one member moves at least as far as every other over every interval (here:
    the same flight at 1x, 0.5x and 0.25x the speed), the batch therefore rebuilds exactly
    when, and as often as, that member alone: never more often than its fastest-moving
    member needs. (Where no member dominates, e.g. one moves early and another late, the
    count lies between the largest member's alone and the sum of theirs: any policy that
    keeps every member's list valid must rebuild for each of them.) Exact counts."""
    import jax
    import jax.numpy as jnp
    from jaxdem.simulate import Simulation
    alone = []
    for scale in (1.0, 0.5, 0.25):
        sc, s = _flight(scale)
        sim = Simulation(sc, s, chunk=100)
        sim.run(1500)
        alone.append(sim.rebuilds)
    sc, _ = _flight(1.0)
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[_flight(k)[1] for k in (1.0, 0.5, 0.25)])
    sim = Simulation(sc, batch, batched=True, chunk=100)
    sim.run(1500)
    assert alone[0] > alone[1] > alone[2] > 0          # the members need different counts
    assert sim.rebuilds == alone[0]
