"""Scenes (static, hashable: what is traced) and systems (dynamic pytrees: what flows).

A `Scene` lists the interactions present; the step function is built from it, so a
grain-only dry scene never traces suction, bonds or walls it does not have. A `System`
holds every number that changes or may be differentiated / vmapped: body state, walls,
pair lists with history, contact parameters, the timestep and the energy ledger.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.bodies.spheres import GRAIN, Spheres
from jaxdem.bodies.walls import Walls, no_walls, wall_offsets
from jaxdem.contacts.geometry import PairHistory
from jaxdem.contacts.registry import (DEFAULT_BOND_LAW, DEFAULT_PAIR_LAW, bond_law, law_of,
                                      pair_law)
from jaxdem.neighbors.pairs import PairList
from jaxdem.tree import pytree
from jaxdem import validation as V


@dataclasses.dataclass(frozen=True)
class PairInteraction:
    """One kind of unbonded ball-ball contact: the law (a name in contacts/registry.py) used
    between bodies of `groups`. `wet`, `dashpot`: static switches of laws that implement
    them (the suction branch and the viscous damping of hill)."""
    name: str
    law: str = DEFAULT_PAIR_LAW
    groups: Tuple[int, int] = (GRAIN, GRAIN)
    wet: bool = False
    dashpot: bool = False

    def __post_init__(self):
        law = pair_law(self.law, f"interaction '{self.name}'.law")
        off = [k for k in ("wet", "dashpot") if getattr(self, k) and k not in law.switches]
        if off:
            raise V.ConfigError(f"interaction '{self.name}': the {self.law} law has no "
                                f"{'/'.join(off)} switch (it has {list(law.switches)})")


@dataclasses.dataclass(frozen=True)
class BondInteraction:
    """A static list of bonded pairs (grid ribs and junctions) using `law` (a name in
    contacts/registry.py, e.g. the linear parallel bond or the beam). Bonded pairs never
    also get an unbonded contact. `breakable` traces the law's strength check (off: pdPkg
    grids never break)."""
    name: str
    law: str = DEFAULT_BOND_LAW
    breakable: bool = False

    def __post_init__(self):
        law = bond_law(self.law, f"bond interaction '{self.name}'.law")
        if self.breakable and law.breaks is None:
            raise V.ConfigError(f"bond interaction '{self.name}': the {self.law} law defines "
                                "no breakage")


@dataclasses.dataclass(frozen=True)
class TimestepPolicy:
    """mode 'fixed' keeps System.dt; 'auto' sets every step
    dt = min(safety * min_i sqrt(m_i / sum k), kinematic * R_min / v_max, dt_max)
    from the tangent stiffnesses of the last force evaluation (PFC's stiffness constraint
    plus a kinematic one so a fresh, still-soft Hertz contact cannot be overrun)."""
    mode: str = "auto"
    safety: float = 0.8
    kinematic: float = 0.02
    dt_max: float = 1e-4

    def __post_init__(self):
        V.check_choice("timestep.mode", self.mode, ("fixed", "auto"))
        V.check_range("timestep.safety", self.safety, 0.0, 1.0, lo_open=True)
        V.check_positive("timestep.kinematic", self.kinematic)
        V.check_positive("timestep.dt_max", self.dt_max)


@dataclasses.dataclass(frozen=True)
class Scene:
    """Static description. domain_lo/hi must contain every body for the whole run; skin is
    the neighbor-list skin (m); energy_factor bounds kinetic energy by that multiple of the
    energy that has entered the system (instability check); controls: the registered
    controllers (jaxdem/dynamics/controllers) applied after each step, e.g. ("servo",
    "platens", "calm"); only these are traced, in registry order, and System.control holds
    {name: state} for each."""
    interactions: Tuple[PairInteraction, ...]
    domain_lo: Tuple[float, float, float]
    domain_hi: Tuple[float, float, float]
    skin: float
    timestep: TimestepPolicy = TimestepPolicy()
    local_damping: bool = False
    energy_factor: float = 2.0
    energy_floor: float = 1e-20
    bonds: Tuple[BondInteraction, ...] = ()
    controls: Tuple[str, ...] = ()
    viscous_damping: bool = False

    def __post_init__(self):
        from jaxdem.dynamics.controllers.registry import ordered
        if isinstance(self.controls, str):
            raise V.ConfigError(f"scene.controls: a tuple of controller names; got the string "
                                f"{self.controls!r}")
        object.__setattr__(self, "controls", ordered(self.controls))
        lo, hi = np.asarray(self.domain_lo, float), np.asarray(self.domain_hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise V.ConfigError(f"scene.domain: need hi > lo on all 3 axes; got {lo}, {hi}")
        V.check_positive("scene.skin", self.skin)
        V.check_range("scene.energy_factor", self.energy_factor, lo=1.0)
        if self.local_damping and self.viscous_damping:
            raise V.ConfigError("scene: local_damping and viscous_damping are exclusive; "
                                "choose one (bodies.damping is alpha for local, zeta for viscous)")
        names = [i.name for i in self.interactions] + [b.name for b in self.bonds]
        if len(set(names)) != len(names):
            raise V.ConfigError(f"scene.interactions and scene.bonds: duplicate names {names} "
                                "(each interaction is addressed by its name)")
        pairs = [tuple(sorted(i.groups)) for i in self.interactions]
        if len(set(pairs)) != len(pairs):
            raise V.ConfigError(f"scene.interactions: two laws for the same group pair {pairs}")

    @property
    def damping_mode(self) -> str:
        """none | local | viscous (dynamics.integrate.DAMPING_MODES)."""
        return "local" if self.local_damping else "viscous" if self.viscous_damping else "none"

    @property
    def wet(self) -> bool:
        return any(i.wet for i in self.interactions)


@pytree
class Energy:
    """Energy ledger (J). kinetic, strain: at the last completed integer time; slip,
    damping: dissipated so far; boundary: work done on the bodies by walls, applied
    forces, gravity and prescribed velocities; moisture: work done by suction forces;
    initial: kinetic + strain when the system was made; exchanged: initial plus the sum of
    |work| of every step (boundary and moisture), the most energy the bodies can ever have
    held, which bounds the kinetic energy of a stable run."""
    kinetic: jax.Array
    strain: jax.Array
    slip: jax.Array
    damping: jax.Array
    boundary: jax.Array
    moisture: jax.Array
    initial: jax.Array
    exchanged: jax.Array

    def available(self):
        return self.initial + self.boundary + self.moisture

    def balance(self):
        """kinetic + strain + dissipated - (initial + work in): zero for an exact integrator."""
        return (self.kinetic + self.strain + self.slip + self.damping) - self.available()


@pytree
class System:
    """Dynamic state of one specimen (add a leading axis for a vmapped batch).

    pairs: {interaction name: its PairList}; params: {interaction name: its law's params
    pytree}. bonds: {bond interaction name: its BondList}; bond_params: {bond interaction
    name: its law's params}. Change a parameter with `with_params`. Code that visits every
    interaction loops over the scene's (scene.interactions, scene.bonds: the order forces
    are summed in) and looks each one up by name.
    plane_history (N,P) and cyl_history (N,C): ball-wall contact history.
    x_ref (N,3): positions when the pair lists were built. wall_near (K,) int32: the bodies
    that can reach a wall before the next rebuild (empty slots N), the only ones evaluated
    against the walls; K = 0 (no driver maintains it): every body against every wall.
    wall_ref: the walls' offsets when wall_near was built (bodies.walls.wall_offsets), for the
    rebuild guard. stiffness (N,2): per-body sum
    of translational / rotational contact stiffness from the last force evaluation; load
    (N,) the sum of contact force magnitudes on each body (for the equilibrium ratio).
    strain: stored contact energy at the current positions; bond_strain: its part in bonds
    (the grid strain energy E_g). dt: the next step; dt_prev:
    the last one (the velocity kick spans their mean). control: {controller name: state}
    for each of `Scene.controls` (dynamics/controllers), {} if none.
    full_step () bool: True while bodies.velocity / omega hold the full-step values v(0),
    w(0) given to make_system (velocity_time='full'); the first force evaluation
    (dynamics/step.py `restart`, run by the Simulation driver) kicks them back half a step to
    the v(-1/2) the leapfrog stores and clears it. False in every started System.
    """
    bodies: Spheres
    walls: Walls
    pairs: dict
    params: dict
    bonds: dict
    bond_params: dict
    plane_history: PairHistory
    cyl_history: PairHistory
    x_ref: jax.Array
    wall_near: jax.Array
    wall_ref: tuple
    stiffness: jax.Array
    load: jax.Array
    strain: jax.Array
    bond_strain: jax.Array
    gravity: jax.Array
    dt: jax.Array
    dt_prev: jax.Array
    time: jax.Array
    step: jax.Array
    energy: Energy
    full_step: jax.Array
    control: object = None


def by_name(inters, given, what):
    """{interaction name: entry}: from a mapping keyed by name, or a sequence with one entry
    per interaction in scene order."""
    names = [i.name for i in inters]
    if isinstance(given, Mapping):
        if set(given) != set(names):
            raise V.ConfigError(f"{what}: need one entry per interaction {names}; "
                                f"got {sorted(given)}")
        return {n: given[n] for n in names}
    given = tuple(given)
    if len(given) != len(names):
        raise V.ConfigError(f"{what}: need one entry per interaction ({len(names)}: {names}), "
                            f"got {len(given)}")
    return dict(zip(names, given))


def check_params(law, where, p):
    if not isinstance(p, law.params):
        raise V.ConfigError(f"{where} must be {law.params.__name__}; got {type(p).__name__}")
    law.check(p, where)


def with_params(system: System, name: str, **values) -> System:
    """The system with fields of interaction `name`'s parameters (pair or bond) replaced,
    e.g. with_params(s, "grain-grain", fric=0.6). A value broadcasts against the field, so a
    scalar reaches every member of a batched System (leading axis) and a (B,) array gives
    one per member. Concrete values are range-checked by the law; traced ones (inside jit
    or grad) are taken as they are."""
    table = "params" if name in system.params else "bond_params"
    have = getattr(system, table)
    if name not in have:
        raise V.ConfigError(f"with_params: no interaction '{name}'; have "
                            f"{sorted(system.params) + sorted(system.bond_params)}")
    p = have[name]
    fields = [f.name for f in dataclasses.fields(p)]
    bad = sorted(set(values) - set(fields))
    if bad:
        raise V.ConfigError(f"with_params: {type(p).__name__} has no field {bad}; valid: {fields}")

    def put(old, v):
        old = jnp.asarray(old)
        v = jnp.asarray(v, old.dtype)
        return jnp.broadcast_to(v, jnp.broadcast_shapes(old.shape, v.shape))

    p = p.replace(**{k: put(getattr(p, k), v) for k, v in values.items()})
    law_of(p).check(p, name)
    return system.replace(**{table: {**have, name: p}})


def interaction_cutoff(inter: PairInteraction, bodies: Spheres) -> float:
    """Largest centre distance at which a pair of this interaction can come into contact."""
    r = np.asarray(bodies.radius)
    g = np.asarray(bodies.group)
    ra = r[g == inter.groups[0]].max(initial=0.0)
    rb = r[g == inter.groups[1]].max(initial=0.0)
    # wet bridges reach further, but the list keeps them by identity (neighbors/pairs.py)
    return float(ra + rb)


def check_system_inputs(scene: Scene, bodies: Spheres, walls: Walls, params):
    """Bad input fails here, before compilation. Returns params by interaction name."""
    params = by_name(scene.interactions, params, "params")
    for inter in scene.interactions:
        check_params(pair_law(inter.law), f"params['{inter.name}']", params[inter.name])
    x = V.check_finite("bodies.position", bodies.position)
    lo, hi = np.asarray(scene.domain_lo), np.asarray(scene.domain_hi)
    out = np.any((x < lo) | (x > hi), axis=1)
    if out.any():
        k = int(np.argmax(out))
        raise V.ConfigError(f"bodies.position: body {k} at {x[k]} lies outside the scene domain "
                            f"[{lo}, {hi}]")
    return params


VELOCITY_TIMES = ("full", "half")


def make_system(scene: Scene, bodies: Spheres, walls: Walls | None = None, params=(),
                dt=1e-6, gravity=(0.0, 0.0, 0.0), bonds=(), bond_params=(), control=None,
                velocity_time="full") -> System:
    """Assemble a System with empty pair lists (the simulation driver fills them).
    params: {interaction name: params} (or one per scene interaction, in order); bonds,
    bond_params: the same for the scene's bond interactions, bonds (2, B) int arrays of
    bonded pairs. control: {name: state} for each of scene.controls
    (jaxdem.dynamics.controllers.init_controls).

    velocity_time: when the given bodies.velocity / omega are taken.
    'full' (default): at t = 0, beside the positions x(0) (velocities from another code, an
    experiment, or bodies at rest at the start). The central-difference integrator stores
    v(n-1/2) beside x(n), so the first force evaluation, where the pair lists, the forces
    and the (automatic) timestep of the first step first exist (`restart` in
    dynamics/step.py, run when a `Simulation` is made, also via `prepare`), applies a half
    kick back: v(-1/2) = v(0) - dt/2 a(0), w(-1/2) = w(0) - dt/2 (M/I)(0), with a(0) from
    the resultant at x(0) (contacts, walls, bonds, gravity, applied forces and moments) and
    dt the first step's. With Scene.local_damping the resultant includes the PFC local
    damping force at the full-step velocity, -alpha |F| sign(v(0)): the model's
    acceleration at t = 0 (for a dof at rest sign 0, i.e. no damping). Fixed dofs are not
    kicked: every step holds them at their prescribed velocity. The energy ledger opens with
    the kinetic energy of v(0), the value the first step books again (its mid velocity).
    The kick is not done here: the pair lists are still empty and an automatic dt is not
    known yet, so System.full_step carries the request to that first evaluation (make_step
    and rollout assume a started System: Simulation or prepare).
    'half': the given velocities already are v(-1/2) (taken from another leapfrog code at
    its half step, or bodies at rest until a load starts at t = 0: genesis, compress, the
    grid tests); nothing is kicked and the ledger opens with their kinetic energy."""
    V.check_choice("velocity_time", velocity_time, VELOCITY_TIMES)
    walls = no_walls(bodies.position.dtype) if walls is None else walls
    params = check_system_inputs(scene, bodies, walls, params)
    from jaxdem.dynamics.controllers.registry import check_controls
    check_controls(scene, control, walls)
    control = {} if control is None else dict(control)
    bond_lists, bond_params = check_bonds(scene, bodies, bonds, bond_params)
    bond_params = {k: jax.tree_util.tree_map(lambda a: jnp.asarray(a, bodies.position.dtype), p)
                   for k, p in bond_params.items()}
    V.check_positive("dt", dt)
    dtype = bodies.position.dtype
    n = bodies.n
    zero = jnp.zeros((), dtype)
    pairs = {inter.name: PairList(jnp.full((2, 0), n, jnp.int32), PairHistory.zeros(0, dtype))
             for inter in scene.interactions}
    return System(bodies=bodies, walls=walls, pairs=pairs, params=params,
                  bonds=bond_lists, bond_params=bond_params,
                  plane_history=_wall_history(n, walls.n_planes, dtype),
                  cyl_history=_wall_history(n, walls.n_cylinders, dtype),
                  x_ref=bodies.position, wall_near=jnp.zeros((0,), jnp.int32),
                  wall_ref=wall_offsets(walls), stiffness=jnp.zeros((n, 2), dtype),
                  load=jnp.zeros((n,), dtype), strain=zero, bond_strain=zero,
                  gravity=jnp.asarray(gravity, dtype), dt=jnp.asarray(dt, dtype),
                  dt_prev=jnp.asarray(dt, dtype), time=zero,
                  step=jnp.zeros((), jnp.int32),
                  energy=Energy(zero, zero, zero, zero, zero, zero, zero, zero),
                  full_step=jnp.asarray(velocity_time == "full"), control=control)


def check_bonds(scene, bodies, bonds, bond_params):
    """(bond lists by name, bond params by name)."""
    from jaxdem.contacts.bonds import BondState
    from jaxdem.neighbors.pairs import BondList
    bonds = by_name(scene.bonds, bonds, "bonds")
    bond_params = by_name(scene.bonds, bond_params, "bond_params")
    out = {}
    x = np.asarray(bodies.position)
    dtype = bodies.position.dtype
    for inter in scene.bonds:
        idx, p = np.asarray(bonds[inter.name]), bond_params[inter.name]
        if idx.ndim != 2 or idx.shape[0] != 2:
            raise V.ConfigError(f"bonds '{inter.name}': shape must be (2, B); got {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= bodies.n or np.any(idx[0] == idx[1])):
            raise V.ConfigError(f"bonds '{inter.name}': indices must be distinct bodies in [0, {bodies.n})")
        check_params(bond_law(inter.law), inter.name, p)
        b = idx.shape[1]
        d = x[idx[1]] - x[idx[0]]
        n = d / np.linalg.norm(d, axis=1, keepdims=True)
        # frame t1: the component of +z normal to the bond (the grid normal for flat grids)
        t = np.array([0.0, 0.0, 1.0]) - n[:, 2:3] * n
        bad = np.linalg.norm(t, axis=1) < 1e-9
        t[bad] = np.cross(n[bad], [1.0, 0.0, 0.0])
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        z = jnp.zeros((b,), dtype)
        state = BondState(z, jnp.zeros((b, 3), dtype), z, jnp.zeros((b, 3), dtype),
                          jnp.asarray(t, dtype), jnp.zeros((b,), bool))
        out[inter.name] = BondList(jnp.asarray(idx, jnp.int32), state)
    return out, bond_params


def _wall_history(n, w, dtype):
    return PairHistory(jnp.zeros((n, w, 3), dtype), jnp.zeros((n, w), jnp.int32))
