"""Scenes (static, hashable: what is traced) and systems (dynamic pytrees: what flows).

A `Scene` lists the interactions present; the step function is built from it, so a
grain-only dry scene never traces suction, bonds or walls it does not have. A `System`
holds every number that changes or may be differentiated / vmapped: body state, walls,
pair lists with history, contact parameters, the timestep and the energy ledger.
"""
from __future__ import annotations

import dataclasses
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.bodies.spheres import GRAIN, Spheres
from jaxdem.bodies.walls import Walls, no_walls, wall_offsets
from jaxdem.contacts.geometry import PairHistory
from jaxdem.contacts.hill import HillParams
from jaxdem.contacts.linear import LinearParams
from jaxdem.neighbors.pairs import PairList
from jaxdem.tree import pytree
from jaxdem import validation as V

LAWS = ("hill", "linear")
BOND_LAWS = ("pbond", "beam")


@dataclasses.dataclass(frozen=True)
class PairInteraction:
    """One kind of unbonded ball-ball contact: the law used between bodies of `groups`.
    `wet` traces the suction branch of hill, `dashpot` its viscous damping."""
    name: str
    law: str = "hill"
    groups: Tuple[int, int] = (GRAIN, GRAIN)
    wet: bool = False
    dashpot: bool = False

    def __post_init__(self):
        V.check_choice(f"interaction '{self.name}'.law", self.law, LAWS)
        if self.law != "hill" and (self.wet or self.dashpot):
            raise V.ConfigError(f"interaction '{self.name}': wet/dashpot apply to the hill law only")


@dataclasses.dataclass(frozen=True)
class BondInteraction:
    """A static list of bonded pairs (grid ribs and junctions) using `law`: 'pbond' (linear
    parallel bond) or 'beam'. Bonded pairs never also get an unbonded contact. `breakable`
    traces the parallel-bond strength check (off: pdPkg grids never break)."""
    name: str
    law: str = "pbond"
    breakable: bool = False

    def __post_init__(self):
        V.check_choice(f"bond interaction '{self.name}'.law", self.law, BOND_LAWS)
        if self.breakable and self.law != "pbond":
            raise V.ConfigError(f"bond interaction '{self.name}': breakage is defined for pbond only")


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
    energy that has entered the system (instability check); servo traces the vessel
    controls (wall servo, calming) after each step, and the System then carries a Control."""
    interactions: Tuple[PairInteraction, ...]
    domain_lo: Tuple[float, float, float]
    domain_hi: Tuple[float, float, float]
    skin: float
    timestep: TimestepPolicy = TimestepPolicy()
    local_damping: bool = False
    energy_factor: float = 2.0
    energy_floor: float = 1e-20
    bonds: Tuple[BondInteraction, ...] = ()
    servo: bool = False
    viscous_damping: bool = False

    def __post_init__(self):
        lo, hi = np.asarray(self.domain_lo, float), np.asarray(self.domain_hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise V.ConfigError(f"scene.domain: need hi > lo on all 3 axes; got {lo}, {hi}")
        V.check_positive("scene.skin", self.skin)
        V.check_range("scene.energy_factor", self.energy_factor, lo=1.0)
        if self.local_damping and self.viscous_damping:
            raise V.ConfigError("scene: local_damping and viscous_damping are exclusive; "
                                "choose one (bodies.damping is alpha for local, zeta for viscous)")
        names = [i.name for i in self.interactions]
        if len(set(names)) != len(names):
            raise V.ConfigError(f"scene.interactions: duplicate names {names}")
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

    pairs / params: one PairList and one HillParams|LinearParams per scene interaction.
    bonds / bond_params: one BondList and one ParallelBondParams|BeamParams per scene bond
    interaction.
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
    the last one (the velocity kick spans their mean). control: the vessel's servo and
    calming state (dynamics/control.py) in a `Scene.servo` scene, else None.
    full_step () bool: True while bodies.velocity / omega hold the full-step values v(0),
    w(0) given to make_system (velocity_time='full'); the first force evaluation
    (dynamics/step.py `restart`, run by the Simulation driver) kicks them back half a step to
    the v(-1/2) the leapfrog stores and clears it. False in every started System.
    """
    bodies: Spheres
    walls: Walls
    pairs: tuple
    params: tuple
    bonds: tuple
    bond_params: tuple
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


def hill_params(fric=0.4, suction=0.0, damp=0.0, rupture=2.0, dtype=jnp.float64) -> HillParams:
    V.check_nonnegative("hill.fric", fric)
    V.check_nonnegative("hill.suction", suction)
    V.check_range("hill.damp", damp, 0.0, 1.0)
    V.check_positive("hill.rupture", rupture)
    a = lambda v: jnp.asarray(v, dtype)
    return HillParams(a(fric), a(suction), a(damp), a(rupture))


def linear_params(emod, krat=0.0, fric=0.0, dtype=jnp.float64) -> LinearParams:
    V.check_nonnegative("linear.emod", emod)
    V.check_nonnegative("linear.krat", krat)
    V.check_nonnegative("linear.fric", fric)
    a = lambda v: jnp.asarray(v, dtype)
    return LinearParams(a(emod), a(krat), a(fric))


def interaction_cutoff(inter: PairInteraction, bodies: Spheres) -> float:
    """Largest centre distance at which a pair of this interaction can come into contact."""
    r = np.asarray(bodies.radius)
    g = np.asarray(bodies.group)
    ra = r[g == inter.groups[0]].max(initial=0.0)
    rb = r[g == inter.groups[1]].max(initial=0.0)
    # wet bridges reach further, but the list keeps them by identity (neighbors/pairs.py)
    return float(ra + rb)


def check_system_inputs(scene: Scene, bodies: Spheres, walls: Walls, params):
    """Bad input fails here, before compilation."""
    if len(params) != len(scene.interactions):
        raise V.ConfigError(f"params: need one entry per interaction "
                            f"({len(scene.interactions)}), got {len(params)}")
    for inter, p in zip(scene.interactions, params):
        want = HillParams if inter.law == "hill" else LinearParams
        if not isinstance(p, want):
            raise V.ConfigError(f"params for '{inter.name}' must be {want.__name__}")
    x = V.check_finite("bodies.position", bodies.position)
    lo, hi = np.asarray(scene.domain_lo), np.asarray(scene.domain_hi)
    out = np.any((x < lo) | (x > hi), axis=1)
    if out.any():
        k = int(np.argmax(out))
        raise V.ConfigError(f"bodies.position: body {k} at {x[k]} lies outside the scene domain "
                            f"[{lo}, {hi}]")


VELOCITY_TIMES = ("full", "half")


def make_system(scene: Scene, bodies: Spheres, walls: Walls | None = None, params=(),
                dt=1e-6, gravity=(0.0, 0.0, 0.0), bonds=(), bond_params=(), control=None,
                velocity_time="full") -> System:
    """Assemble a System with empty pair lists (the simulation driver fills them).
    bonds: one (2, B) int array of bonded pairs per scene bond interaction.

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
    grid tests); nothing is kicked and the ledger opens with their kinetic energy, as
    before this option existed."""
    V.check_choice("velocity_time", velocity_time, VELOCITY_TIMES)
    walls = no_walls(bodies.position.dtype) if walls is None else walls
    check_system_inputs(scene, bodies, walls, params)
    if scene.servo != (control is not None):
        raise V.ConfigError("control: a Scene with servo=True needs a Control (make_control), "
                            "and a scene without servo takes none")
    if control is not None:
        from jaxdem.bodies.vessel import n_directions
        if control.target.shape != (n_directions(walls),):
            raise V.ConfigError(f"control: {control.target.shape[0]} servo directions for a vessel "
                                f"with {n_directions(walls)}")
    bond_lists = check_bonds(scene, bodies, bonds, bond_params)
    bond_params = tuple(jax.tree_util.tree_map(lambda a: jnp.asarray(a, bodies.position.dtype), p)
                        for p in bond_params)
    V.check_positive("dt", dt)
    dtype = bodies.position.dtype
    n = bodies.n
    zero = jnp.zeros((), dtype)
    pairs = tuple(PairList(jnp.full((2, 0), n, jnp.int32), PairHistory.zeros(0, dtype))
                  for _ in scene.interactions)
    return System(bodies=bodies, walls=walls, pairs=pairs, params=tuple(params),
                  bonds=bond_lists, bond_params=tuple(bond_params),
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
    from jaxdem.contacts.bonds import BeamParams, BondState, ParallelBondParams
    from jaxdem.neighbors.pairs import BondList
    if len(bonds) != len(scene.bonds) or len(bond_params) != len(scene.bonds):
        raise V.ConfigError(f"bonds: need one bond array and one params entry per scene bond "
                            f"interaction ({len(scene.bonds)})")
    out = []
    x = np.asarray(bodies.position)
    dtype = bodies.position.dtype
    for inter, idx, p in zip(scene.bonds, bonds, bond_params):
        idx = np.asarray(idx)
        if idx.ndim != 2 or idx.shape[0] != 2:
            raise V.ConfigError(f"bonds '{inter.name}': shape must be (2, B); got {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= bodies.n or np.any(idx[0] == idx[1])):
            raise V.ConfigError(f"bonds '{inter.name}': indices must be distinct bodies in [0, {bodies.n})")
        want = ParallelBondParams if inter.law == "pbond" else BeamParams
        if not isinstance(p, want):
            raise V.ConfigError(f"bond params for '{inter.name}' must be {want.__name__}")
        for f in dataclasses.fields(p):
            val = getattr(p, f.name)
            if f.name == "poisson":
                V.check_poisson(f"{inter.name}.poisson", val)
            elif f.name in ("tensile", "shear"):
                V.check_range(f"{inter.name}.{f.name}", np.where(np.isinf(val), 1.0, val), lo=0.0, lo_open=True)
            elif f.name == "beta":
                V.check_range(f"{inter.name}.beta", val, 0.0, 1.0)
            else:
                V.check_positive(f"{inter.name}.{f.name}", val)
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
        out.append(BondList(jnp.asarray(idx, jnp.int32), state))
    return tuple(out)


def _wall_history(n, w, dtype):
    return PairHistory(jnp.zeros((n, w, 3), dtype), jnp.zeros((n, w), jnp.int32))
