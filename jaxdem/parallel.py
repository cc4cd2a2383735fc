"""Batches of ensemble members: how many fit in memory, and sharding them over devices.

A batch of members runs as one vmapped program (`jaxdem.simulate.Simulation(scene, systems,
batched=True)`); its leading axis is the member axis. This module answers two questions a
driver (the `jaxdem ensemble` command) asks before it starts one:

* how much memory will the batch's time loop take, and how many members fit
  (`batch_memory_bytes`, `memory_available_bytes`, `largest_batch`, `check_batch_fits`);
* how to spread the members over the visible devices (`shard_batch`).

Memory estimate
---------------
The peak of one compiled chunk (`lax.while_loop` of the vmapped step, simulate._compiled) is,
in XLA's own accounting (`jax.jit(f).lower(...).compile().memory_analysis()`),
argument + output + temp. Per member:

* argument = output = the System (the loop's input and its result are separate buffers: the
  driver does not donate them). Its size follows from the fields of scene.System, counted
  in `state_bytes` (f = bytes of the float dtype): per body 43 f + 10 bytes (Spheres: 37
  floats, group int32, fixed 6 bools; x_ref, stiffness, load), per pair slot 3 f + 12
  (PairList idx 2 int32; PairHistory shear 3 f, moisture int32), per bond 17 f + 9 (BondList
  idx; BondState 11 f + broken; per-bond parameters, at most 6 f), per body and wall
  3 f + 4 (ball-wall history) and one int32 of the near-wall list, per wall 28 f, plus
  64 f of scalars (energy ledger, dt, parameters, controls).
* temp: the per-step temporaries of the force kernel (dynamics/forces.py), with the loop
  carry aliased in place: per pair slot 48 f + 16 (the contact geometry, the gathered body
  data, the law's result and the two scatter rows of every slot), per body 16 f + 16 (the
  integrator, the resultants, the guard), per body-wall slot 22 f + 8 (the (K, W) wall
  grid) and 128 f per wall (scattering it back to the N bodies), per bond 64 f + 16
  (geometry, stiffnesses, the incremental update and its frame), 96 f of scalars.
  The near-wall list K is not known before a Simulation is made: `wall_slots` defaults to
  every body (K = N, the worst case, also what `near_walls=False` evaluates).

These coefficients were measured (pair, body and wall ones by varying the skin, N and the
walls separately; XLA's temp grows by exactly 384 B = 48 f64 per pair slot), then rounded
up. Measured ratio estimate / XLA (argument + output + temp, per member; XLA's numbers are
exactly linear in the batch, B = 1, 2, 4), jax 0.10, CPU backend, float64 unless said;
the columns: XLA's bytes per member, the estimate / XLA with the near-wall list counted as
every body (the default), and with its real size given (`wall_slots`):

    tests.helpers.packing N=100, box of 6 walls      0.29 MB   1.03   1.02
    packing N=200, box                               0.49 MB   1.22   1.05
    packing N=200, box, float32                      0.26 MB   1.20   1.04
    packing N=200, box, skin 5 mm (683 slots)        0.73 MB   1.09   1.09
    packing N=800, box                               1.64 MB   1.41   1.07
    packing N=800, no walls                          1.12 MB   1.02   1.02
    packing N=800, box, near_walls=False             2.19 MB   1.05   1.05
    genesis specimen, no grid (51 grains)            0.26 MB   1.20   1.13
    genesis specimen, one 2x2 grid (264 bonds)       0.59 MB   1.28   1.05

So the estimate errs high: by at most 13 % when the near-wall list's size is given, and by
the share of the wall grid that the default counts in excess when it is not (the list holds
the bodies within two skins of a wall: a quarter to a half of a small packing, less of a
large one). Full table and method: docs/parallel.md; tests/test_parallel.py checks two
sizes.

XLA's number is a lower bound of the device's use: the compiled code, jax-md's candidate
buffers (`Simulation.nbrs`, resident between chunks: int32 pairs, measured 0.8 % of the
estimate), its transient cell lists at rebuilds and a `record` function's buffer come on
top; `largest_batch` and `check_batch_fits` keep 20 % of the memory free
(`reserve`) for those.

Sharding
--------
`shard_batch` places the member axis of every leaf over a one-axis mesh ("batch") of the
local devices, so the vmapped chunk runs as one SPMD program with each device stepping
its own members (members never interact: no communication inside a step). A batch that
does not divide by the device count is refused (ConfigError), not padded: a padded member
would run, be written and be averaged like a real one. See docs/parallel.md.
"""
from __future__ import annotations

import jax
import numpy as np

from jaxdem.validation import ConfigError

RESERVE = 0.8          # the share of the available memory a batch may take
AXIS = "batch"         # the mesh axis the member axis is sharded over

# the estimate's coefficients, per item: (floats, extra bytes); see the module docstring
_STATE = dict(body=(43, 10), slot=(3, 12), bond=(17, 9), body_wall=(3, 4), wall=(28, 0),
              scalars=(64, 0))
_TEMP = dict(body=(16, 16), slot=(48, 16), bond=(64, 16), wall_slot=(22, 8), wall=(128, 0),
             scalars=(96, 0))


def _bytes(coef, count, f):
    floats, extra = coef
    return int(count) * (floats * f + extra)


def _itemsize(dtype):
    return int(np.dtype(dtype).itemsize)


def _counts(n_bodies, pair_slots, n_bonds, n_walls, wall_slots):
    for name, v in (("n_bodies", n_bodies), ("pair_slots", pair_slots), ("n_bonds", n_bonds),
                    ("n_walls", n_walls)):
        if int(v) < 0:
            raise ConfigError(f"memory estimate: {name} must be >= 0; got {v}")
    k = int(n_bodies) if wall_slots is None else int(wall_slots)
    k = k if n_walls else 0
    return dict(body=int(n_bodies), slot=int(pair_slots), bond=int(n_bonds),
                wall_slot=k * int(n_walls), wall=int(n_walls), scalars=1)


def state_bytes(n_bodies, pair_slots, n_bonds, dtype, n_walls=0, wall_slots=None) -> int:
    """Bytes of one member's System (scene.System): bodies, pair lists with history, bonds
    with state and per-bond parameters, walls with the ball-wall history (N x W) and the
    near-wall list (wall_slots int32)."""
    f = _itemsize(dtype)
    c = _counts(n_bodies, pair_slots, n_bonds, n_walls, wall_slots)
    c["body_wall"] = int(n_bodies) * int(n_walls)
    near = 4 * (c["wall_slot"] // int(n_walls)) if n_walls else 0
    return sum(_bytes(_STATE[k], c[k], f) for k in _STATE) + near


def temp_bytes(n_bodies, pair_slots, n_bonds, dtype, n_walls=0, wall_slots=None) -> int:
    """Bytes of one member's per-step temporaries (the force kernel's, in XLA's `temp`)."""
    f = _itemsize(dtype)
    c = _counts(n_bodies, pair_slots, n_bonds, n_walls, wall_slots)
    return sum(_bytes(_TEMP[k], c[k], f) for k in _TEMP)


def batch_memory_bytes(n_bodies: int, pair_slots: int, n_bonds: int, dtype, batch: int,
                       n_walls: int = 0, wall_slots=None) -> int:
    """Estimated peak memory (bytes) of one batch's time loop: `batch` members' state as the
    loop's argument and its output, plus the per-step temporaries. pair_slots: the slots of
    every pair list of a member together (their capacity, not the contacts); n_bonds: the
    bonds of every bond list; n_walls: planes + cylinders; wall_slots: the near-wall list's
    size (None: every body, the worst case)."""
    if int(batch) < 0:
        raise ConfigError(f"memory estimate: batch must be >= 0; got {batch}")
    args = (n_bodies, pair_slots, n_bonds, dtype, n_walls, wall_slots)
    return int(batch) * (2 * state_bytes(*args) + temp_bytes(*args))


def _meminfo_available():
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import os
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def memory_available_bytes(device=None) -> int:
    """Usable memory (bytes) of `device` (default: the first local device): on an
    accelerator what its allocator still has (memory_stats bytes_limit - bytes_in_use),
    on the CPU the host's available RAM (/proc/meminfo MemAvailable)."""
    device = jax.local_devices()[0] if device is None else device
    if device.platform == "cpu":
        return _meminfo_available()
    stats = device.memory_stats() or {}
    if "bytes_limit" not in stats:
        raise ConfigError(f"memory_available_bytes: {device} reports no memory limit "
                          "(memory_stats() has no bytes_limit); pass `available` explicitly")
    return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))


def largest_batch(n_bodies, pair_slots, n_bonds, dtype, n_walls=0, available=None,
                  reserve=RESERVE, wall_slots=None) -> int:
    """The most members whose estimated peak stays within `reserve` of `available` bytes
    (default: memory_available_bytes() of the first device). 0 if not even one fits.
    For a batch sharded over D devices, each holds batch / D members: pass one device's
    memory and multiply the result by D."""
    available = memory_available_bytes() if available is None else int(available)
    one = batch_memory_bytes(n_bodies, pair_slots, n_bonds, dtype, 1, n_walls, wall_slots)
    return int(reserve * available // one) if one else 0


def check_batch_fits(n_bodies, pair_slots, n_bonds, dtype, batch, n_walls=0, available=None,
                     where="batch", reserve=RESERVE, wall_slots=None) -> None:
    """Raise ConfigError when `batch` members are estimated to need more than `reserve` of
    the `available` memory; the message names the estimate, the memory available and the
    largest batch that fits (largest_batch with the same arguments)."""
    available = memory_available_bytes() if available is None else int(available)
    need = batch_memory_bytes(n_bodies, pair_slots, n_bonds, dtype, batch, n_walls, wall_slots)
    if need <= reserve * available:
        return
    most = largest_batch(n_bodies, pair_slots, n_bonds, dtype, n_walls, available, reserve,
                         wall_slots)
    gib = 2.0 ** 30
    raise ConfigError(
        f"{where}: {batch} members need an estimated {need / gib:.3g} GiB ({need} bytes: "
        f"{n_bodies} bodies, {pair_slots} pair slots, {n_bonds} bonds, {n_walls} walls, "
        f"{np.dtype(dtype).name}), more than {reserve:.0%} of the {available / gib:.3g} GiB "
        f"available; the largest batch that fits is {most}"
        + ("" if most else " (not even one member: a smaller specimen or float32)"))


def _mesh(devices):
    from jax.sharding import Mesh
    return Mesh(np.asarray(devices), (AXIS,))


def shard_batch(tree, devices=None):
    """`tree` (a batched System, or any pytree whose leaves share a leading member axis) with
    that axis sharded over `devices` (default: every local device) on a one-axis mesh named
    "batch" (jax.sharding.Mesh + NamedSharding). With one device it is returned unchanged.
    0-d leaves are replicated. A batch that does not divide by the device count raises
    ConfigError (it is not padded)."""
    from jax.sharding import NamedSharding, PartitionSpec
    devices = list(jax.local_devices() if devices is None else devices)
    if len(devices) <= 1:
        return tree
    leaves = jax.tree_util.tree_leaves(tree)
    sizes = {int(np.shape(a)[0]) for a in leaves if np.ndim(a)}
    if len(sizes) > 1:
        raise ConfigError(f"shard_batch: the leaves' leading (member) axes differ: {sorted(sizes)}")
    if not sizes:
        return tree
    batch = sizes.pop()
    d = len(devices)
    if batch % d:
        lo, hi = batch // d * d, -(-batch // d) * d
        raise ConfigError(f"shard_batch: a batch of {batch} members does not divide over {d} "
                          f"devices; use a multiple of {d} (e.g. {lo or hi} or {hi}) or fewer "
                          "devices")
    mesh = _mesh(devices)
    split, whole = NamedSharding(mesh, PartitionSpec(AXIS)), NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, split if np.ndim(a) else whole), tree)


def is_sharded(tree) -> bool:
    """True when every leaf of `tree` that holds per-member arrays (ndim >= 2, not empty) is
    split over more than one device along its leading (member) axis: what shard_batch makes
    and what Simulation keeps through its chunks and rebuilds. (B,) leaves XLA computes as
    constants (bond_strain of a scene without bonds, full_step) and empty leaves (the
    cylinder fields of a box) may come back replicated: a few bytes per member.)"""
    from jax.sharding import NamedSharding
    leaves = [a for a in jax.tree_util.tree_leaves(tree)
              if isinstance(a, jax.Array) and a.ndim >= 2 and a.size]
    return bool(leaves) and all(isinstance(a.sharding, NamedSharding)
                                and len(a.sharding.device_set) > 1
                                and tuple(a.sharding.spec)[:1] == (AXIS,) for a in leaves)
