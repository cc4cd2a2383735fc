"""Material genesis with grid embedment: boundary-contraction packing in a servo-controlled
vessel, then finalization [memo §2.5, §3.1; docs/model.md §6.1-6.3].

Phases (each a loop of compiled chunks; the host only tests the criterion between chunks):
  calm      friction 0, velocities zeroed every `calm_every` steps, walls fixed, until the
            largest grain-grain overlap is <= overlap_ratio x the smaller diameter;
  relax     free cycling until |sigma_m(walls)| <= relax_pressure x P_m or aratio <= eps_lim;
  confine   friction mu_CA, servo on every wall direction to P_m, until every servo is within
            eps_P of P_m and aratio <= eps_lim; then the walls stop;
  embed     (grid only) the grid balls are freed and `confine` is repeated;
  finalize  friction mu on all grain-grain contacts, grain velocities and spins zeroed,
            walls fixed, cycle to aratio <= eps_lim.
Each phase has the step limit n_lim; a phase that does not converge saves the state and
raises GenesisError naming the criterion that failed.

Ensembles: the packing friction mu_CA, the material pressure P_m and the seed are inputs of
`build` per batch member (friction and pressure are traced leaves of the System, the seed
only moves grains), so many specimens of one grain count run as one vmapped program.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
import tomllib
from functools import lru_cache, partial
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import GRAIN, GRID, box_walls, cylinder_vessel, make_spheres
from jaxdem.bodies.vessel import stress_invariants, vessel_bounds, vessel_lengths, wall_stress
from jaxdem.dynamics.controllers import init_controls, servo_error
from jaxdem.dynamics.forces import contact_forces, pair_geometry
from jaxdem.dynamics.step import average_ratio
from jaxdem.dynamics.timestep import scale_group_mass
from jaxdem.grid import generate_grid_set, load_grid_config
from jaxdem.measure import measure_regions, vessel_average_stress, vessel_regions
from jaxdem.procedures.driver import PhaseDriver
from jaxdem.procedures.grading import Grading
from jaxdem.procedures.packing import VesselShape, check_inside, grain_cloud, grid_exclusion_volume
from jaxdem.contacts import hill_params, linear_params
from jaxdem.scene import (BondInteraction, PairInteraction, Scene, TimestepPolicy, make_system,
                          with_params)
from jaxdem.simulate import ConvergenceError, Simulation, batched_criterion

PHASES = ("calm", "relax", "confine", "embed", "finalize")
# list headroom: the packing densifies from the cloud to the final state, and every growth of
# a list changes array shapes (a recompile). jax-md's candidate buffers cost only at
# rebuilds, so they get ample room; our compacted pair list costs every step, so less.
CAPACITY, PAIR_CAPACITY = 4.0, 2.0


class GenesisError(ConvergenceError):
    """A genesis phase did not converge within n_lim steps; `path` holds the saved state."""

    def __init__(self, msg, path=None):
        self.path = path
        super().__init__(msg + (f"; state saved to {path}" if path else ""))


# -- configuration ------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class GrainConfig:
    """Hill material (memo Table 4, hill group; SI): density, Young's modulus, Poisson's ratio,
    final friction mu, local damping alpha, dashpot ratio alpha_h, suction psi (dry: 0)."""
    density: float = 2650.0
    young: float = 29e9
    poisson: float = 0.15
    fric: float = 0.4
    damping: float = 0.7
    damp_h: float = 0.0
    suction: float = 0.0

    def __post_init__(self):
        V.check_positive("grains.density", self.density)
        V.check_positive("grains.young", self.young)
        V.check_poisson("grains.poisson", self.poisson)
        V.check_nonnegative("grains.fric", self.fric)
        V.check_range("grains.damping", self.damping, 0.0, 1.0, hi_open=True)
        V.check_range("grains.damp_h", self.damp_h, 0.0, 1.0)
        V.check_nonnegative("grains.suction", self.suction)


@dataclasses.dataclass(frozen=True)
class VesselConfig:
    """kind 'polyaxial' (size = (x, y, z) extents) or 'cylindrical' (radius, height; axis z),
    centred on `center`; frictionless walls of effective modulus emod (Pa)."""
    kind: str = "polyaxial"
    size: Tuple[float, float, float] = (0.12, 0.12, 0.24)
    radius: float = 0.085
    height: float = 0.24
    center: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    emod: float = 5e8

    def __post_init__(self):
        V.check_choice("vessel.kind", self.kind, ("polyaxial", "cylindrical"))
        object.__setattr__(self, "size", tuple(float(v) for v in V.check_positive("vessel.size", self.size)))
        if len(self.size) != 3:
            raise V.ConfigError(f"vessel.size: need 3 extents (x, y, z); got {self.size}")
        object.__setattr__(self, "center", tuple(float(v) for v in V.check_finite("vessel.center", self.center)))
        V.check_positive("vessel.radius", self.radius)
        V.check_positive("vessel.height", self.height)
        V.check_positive("vessel.emod", self.emod)

    def shape(self) -> VesselShape:
        c = np.asarray(self.center)
        if self.kind == "polyaxial":
            half = 0.5 * np.asarray(self.size)
            return VesselShape("box", lo=c - half, hi=c + half)
        return VesselShape("cylinder", center=c, radius=self.radius, height=self.height)


@dataclasses.dataclass(frozen=True)
class PackingConfig:
    """Memo Table 4, packing group (SI): seed S_RN, material pressure P_m, servo tolerance
    eps_P, equilibrium limit eps_lim (average ratio), step limit n_lim per phase, cloud
    porosity n_c, packing friction mu_CA, servo velocity limit v_lim [fistPkg 1.0 m/s].
    PFC procedure constants [SRC ft.fis]: servo gain factor and refresh, calming interval,
    overlap ratio ending the calm phase, relax pressure ratio. check_every: steps between
    host checks. exclusion: 'drop' or 'resample' grains that intrude the grid region.
    grid_density_scale [PROP]: grid-ball mass factor while the freed grid packs (the embed
    phase; finalize restores the real masses, which the material keeps; 1 = real masses).
    regions: the measurement spheres are sized from the 'nominal' vessel of the config
    (docs/model.md §6.3: R_m = 48 mm for AG) or [PROP] from the 'current' specimen (the vessel
    as the walls now stand, the final one for the material). The AG vessel contracts from
    120 to ~105 mm, so nominal spheres reach to 5 mm of the walls; benchmarks/genesis_seeds.py
    compares the two."""
    seed: int = 10000
    pressure: float = 1e6
    tol_pressure: float = 1e-2
    aratio: float = 8e-3
    n_lim: int = 2_000_000
    cloud_porosity: float = 0.58
    fric_ca: float = 0.0
    v_lim: float = 1.0
    servo_alpha: float = 0.5
    gain_every: int = 25
    calm_every: int = 5
    overlap_ratio: float = 0.25
    relax_pressure: float = 1e-3
    check_every: int = 500
    exclusion: str = "drop"
    grid_density_scale: float = 1.0
    regions: str = "nominal"

    def __post_init__(self):
        V.check_int("packing.seed", self.seed, lo=0)
        V.check_range("packing.pressure", self.pressure, lo=0.0, lo_open=True)
        V.check_range("packing.tol_pressure", self.tol_pressure, 0.0, 1.0, True, True)
        V.check_range("packing.aratio", self.aratio, 0.0, 1.0, True, True)
        V.check_int("packing.n_lim", self.n_lim, lo=1)
        V.check_range("packing.cloud_porosity", self.cloud_porosity, 0.0, 1.0, True, True)
        V.check_nonnegative("packing.fric_ca", self.fric_ca)
        V.check_positive("packing.v_lim", self.v_lim)
        V.check_range("packing.servo_alpha", self.servo_alpha, 0.0, 1.0, lo_open=True)
        V.check_int("packing.gain_every", self.gain_every, lo=1)
        V.check_int("packing.calm_every", self.calm_every, lo=1)
        V.check_range("packing.overlap_ratio", self.overlap_ratio, 0.0, 1.0, lo_open=True)
        V.check_range("packing.relax_pressure", self.relax_pressure, 0.0, 1.0, True)
        V.check_int("packing.check_every", self.check_every, lo=1)
        V.check_choice("packing.exclusion", self.exclusion, ("drop", "resample"))
        V.check_range("packing.grid_density_scale", self.grid_density_scale, lo=1.0)
        V.check_choice("packing.regions", self.regions, ("current", "nominal"))


@dataclasses.dataclass(frozen=True)
class MaterialConfig:
    name: str
    grains: GrainConfig
    grading: Grading
    vessel: VesselConfig
    packing: PackingConfig
    grid: Optional[str] = None           # grid TOML path (absolute, or relative to the config)
    grid_variant: Optional[str] = None
    precision: str = "float64"
    skin: float = 0.0                    # neighbor skin (m); 0: a tenth of the smallest grain
    safety: float = 0.8                  # timestep safety factor [PROP, docs/model.md §5.2]
    source: str = ""                     # the TOML text the config came from
    base_dir: str = "."                  # where relative paths in it resolve

    def __post_init__(self):
        V.check_choice("precision", self.precision, ("float32", "float64"))
        V.check_nonnegative("skin", self.skin)
        V.check_range("safety", self.safety, 0.0, 1.0, lo_open=True)


def material_from_dict(raw, base_dir=".", source="") -> MaterialConfig:
    """A material from a TOML document ({"material": {...}}) or its [material] table, strictly
    (jaxdem.config): unknown tables and keys, wrong types and bad values anywhere in it, a
    missing or invalid grid file, are one ConfigError listing them all."""
    from typing import Tuple as T
    from jaxdem import config as C
    p = C.Problems()
    keys = [f.name for f in dataclasses.fields(MaterialConfig)]
    m, prefix = C.section(raw, "material", p, valid=keys)
    grid = m.get("grid") if isinstance(m, dict) else None
    grid_path = grid_variant = None
    gpath = C.join(prefix, "grid")
    if grid is not None:
        if not isinstance(grid, dict) or "config" not in grid:
            p.add(f"{gpath}: need a table with 'config' (grid TOML) and optional 'variant'; "
                  f"got {C.describe(grid)}")
        g = C.from_schema(grid, gpath, {"config": str, "variant": str}, p) if isinstance(grid, dict) else None
        if g is not None and "config" in g:
            grid_path = g["config"]
            if not os.path.isabs(grid_path):
                grid_path = os.path.normpath(os.path.join(base_dir, grid_path))
            grid_variant = g.get("variant")
            if not os.path.exists(grid_path):
                p.add(f"{gpath}.config: file not found: {grid_path}")
            else:
                with p.collect():                # the grid file and the variant must load too
                    load_grid_config(grid_path, grid_variant)
    cfg = C.from_table(MaterialConfig, m, prefix, p, skip=("grid",),
                       types={"grading.bins": T[T[float, float, float], ...]},
                       given=dict(grid=grid_path, grid_variant=grid_variant, source=source,
                                  base_dir=os.path.abspath(base_dir)))
    p.raise_if_any()
    return cfg


def load_material_config(path) -> MaterialConfig:
    """material_from_dict of a TOML file; every problem (file, syntax, tables, keys, values)
    is one ConfigError naming the file."""
    from jaxdem import config as C
    raw, text = C.read_toml_text(path)
    p = C.Problems(path)
    with p.collect():
        return material_from_dict(raw, os.path.dirname(os.path.abspath(path)), text)
    p.raise_if_any()


def material_to_dict(cfg: MaterialConfig) -> dict:
    """The config as a TOML-like mapping, from its fields (not the text it was read from), so
    a config changed in code (`with_packing`, `dataclasses.replace`) is stored as it ran;
    `material_from_dict` reads it back."""
    grading = {k: v for k, v in dataclasses.asdict(cfg.grading).items()
               if v is not None and not (k == "bins" and not v)}
    m = dict(name=cfg.name, precision=cfg.precision, skin=cfg.skin, safety=cfg.safety,
             grains=dataclasses.asdict(cfg.grains), grading=grading,
             vessel=dataclasses.asdict(cfg.vessel), packing=dataclasses.asdict(cfg.packing))
    if cfg.grid is not None:
        m["grid"] = dict(config=cfg.grid, **({"variant": cfg.grid_variant} if cfg.grid_variant else {}))
    return {"material": m}


def with_packing(cfg: MaterialConfig, **kw) -> MaterialConfig:
    return dataclasses.replace(cfg, packing=dataclasses.replace(cfg.packing, **kw))


# -- building the specimen ----------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Member:
    """What varies between ensemble members: seed, packing friction, material pressure."""
    seed: int
    fric_ca: float
    pressure: float


def default_member(cfg: MaterialConfig) -> Member:
    p = cfg.packing
    return Member(p.seed, p.fric_ca, p.pressure)


def _dtype(cfg):
    return jnp.float64 if cfg.precision == "float64" else jnp.float32


def make_grid(cfg: MaterialConfig):
    if cfg.grid is None:
        return None
    grid = generate_grid_set(load_grid_config(cfg.grid, cfg.grid_variant))
    lo, hi = grid.bounds()
    check_inside(lo, hi, cfg.vessel.shape())
    return grid


def _cloud(cfg, grid, seed):
    rng = np.random.default_rng(seed)
    shape = cfg.vessel.shape()
    excl = grid.exclusion_contains if grid is not None else None
    v_ex = grid_exclusion_volume(grid, shape) if grid is not None else None
    return grain_cloud(cfg.grading, shape, cfg.packing.cloud_porosity, rng, exclusion=excl,
                       mode=cfg.packing.exclusion, exclusion_volume=v_ex)


# the vessel's controllers; the platens stay off here but their reference lengths (the
# vessel's starting size) are part of the material the triaxial test starts from
CONTROLS = ("servo", "platens", "calm")


def make_scene(cfg: MaterialConfig, grid, d_min) -> Scene:
    shape = cfg.vessel.shape()
    lo, hi = shape.bounds()
    margin = 0.25 * float(np.min(hi - lo))
    inter = [PairInteraction("grain-grain", "hill", (GRAIN, GRAIN), wet=cfg.grains.suction > 0,
                             dashpot=cfg.grains.damp_h > 0)]
    bonds = ()
    if grid is not None:
        from jaxdem.procedures.grid_tests import bond_params
        inter.append(PairInteraction("grain-grid", "linear", (GRAIN, GRID)))
        bonds = (BondInteraction("grid", bond_params(grid)[0]),)
    skin = cfg.skin if cfg.skin > 0 else 0.1 * d_min
    return Scene(tuple(inter), tuple(lo - margin), tuple(hi + margin), skin=skin,
                 timestep=TimestepPolicy("auto", safety=cfg.safety), local_damping=True,
                 bonds=bonds, controls=CONTROLS)


def build(cfg: MaterialConfig, members=None, grid="make"):
    """(scene, systems, info): the grain cloud (and the fixed grid) in the vessel, one System
    per member stacked on a leading axis. Bad input fails here, before compilation."""
    members = [default_member(cfg)] if members is None else list(members)
    for k, m in enumerate(members):
        V.check_range(f"member {k}: pressure", m.pressure, lo=0.0, lo_open=True)
        V.check_nonnegative(f"member {k}: fric_ca", m.fric_ca)
    dtype = _dtype(cfg)
    grid = make_grid(cfg) if grid == "make" else grid
    clouds = [_cloud(cfg, grid, m.seed) for m in members]
    counts = {len(c[1]) for c in clouds}
    if len(counts) > 1:
        raise V.ConfigError(f"ensemble: the seeds give different grain counts {sorted(counts)}; "
                            "use packing.exclusion = 'resample' for a fixed count")
    g = cfg.grains
    shape = cfg.vessel.shape()
    if cfg.vessel.kind == "polyaxial":
        walls = box_walls(shape.lo, shape.hi, emod=cfg.vessel.emod, dtype=dtype)
    else:
        walls = cylinder_vessel(shape.center, shape.radius, shape.height, emod=cfg.vessel.emod,
                                dtype=dtype)
    d_min = min(float(np.min(c[1])) for c in clouds) * 2.0
    scene = make_scene(cfg, grid, d_min)
    systems = []
    for m, (x, r, info) in zip(members, clouds):
        bodies = _bodies(cfg, grid, x, r, dtype)
        params = {"grain-grain": hill_params(fric=0.0, suction=0.0, damp=g.damp_h, dtype=dtype)}
        bonds, bparams = {}, {}
        if grid is not None:
            from jaxdem.procedures.grid_tests import bond_params
            gc = grid.config
            params["grain-grid"] = linear_params(gc.gs_emod, gc.gs_krat, gc.gs_fric, dtype=dtype)
            # grid balls follow the grains in the body arrays
            bonds = {"grid": grid.bonds.T + len(r)}
            bparams = {"grid": bond_params(grid, dtype=dtype)[1]}
        control = init_controls(walls, CONTROLS, dtype,
                                servo=dict(target=m.pressure, active=False, v_lim=cfg.packing.v_lim,
                                           alpha=cfg.packing.servo_alpha,
                                           gain_every=cfg.packing.gain_every),
                                calm=dict(every=0))
        # 'half': the cloud is at rest half a step before its start (keeps materials bit-exact)
        systems.append(make_system(scene, bodies, walls, params, bonds=bonds,
                                   bond_params=bparams, control=control, velocity_time="half"))
    systems = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *systems)
    info = dict(clouds[0][2], n_grains=int(len(clouds[0][1])),
                n_grid_balls=0 if grid is None else grid.n_balls,
                n_grid_bonds=0 if grid is None else grid.n_bonds)
    return scene, systems, info, grid


def _bodies(cfg, grid, x, r, dtype):
    g = cfg.grains
    n = len(r)
    if grid is None:
        return make_spheres(x, r, density=g.density, young=g.young, poisson=g.poisson,
                            damping=g.damping, group=GRAIN, dtype=dtype)
    gc = grid.config
    m = grid.n_balls
    cat = lambda a, b: np.concatenate([np.broadcast_to(a, (n,)), np.broadcast_to(b, (m,))])
    fixed = np.zeros((n + m, 6), bool)
    fixed[n:] = True                       # step 1: the grid is held during packing
    return make_spheres(np.concatenate([x, grid.position]), cat(r, grid.radius),
                        density=cat(g.density, gc.density),
                        young=cat(g.young, g.young), poisson=cat(g.poisson, g.poisson),
                        damping=cat(g.damping, gc.damp), group=cat(GRAIN, GRID).astype(np.int32),
                        fixed=fixed, dtype=dtype)


def material_regions(cfg: MaterialConfig, walls):
    """The measurement spheres of a material (packing.regions): from the nominal vessel of
    the config, or from the vessel as these (one specimen's) walls now stand."""
    if cfg.packing.regions == "nominal":
        lo, hi = cfg.vessel.shape().bounds()
    else:
        lo, hi = vessel_bounds(walls)
    return vessel_regions(lo, hi, dtype=_dtype(cfg))


# -- criteria (pure System -> bool; cached so each compiles once) ---------------------------

def max_overlap_ratio(system):
    """Largest grain-grain overlap over the smaller of the two diameters."""
    g, ic, jc, valid = pair_geometry(system.pairs[0], system.bodies)
    r = system.bodies.radius
    ratio = -g.gap / (2.0 * jnp.minimum(r[ic], r[jc]))
    return jnp.max(jnp.where(valid, ratio, 0.0), initial=0.0)


def wall_mean_pressure(system):
    """Wall-based mean pressure -sigma_m (Pa, compression positive)."""
    return -stress_invariants(wall_stress(system.walls))[2]


@lru_cache(maxsize=None)
def criterion(phase, overlap_ratio, relax_pressure, tol_pressure, aratio):
    if phase == "calm":
        return lambda s: max_overlap_ratio(s) <= overlap_ratio
    if phase == "relax":
        return lambda s: ((jnp.abs(wall_mean_pressure(s))
                           <= relax_pressure * s.control["servo"].target[0])
                          | (average_ratio(s) <= aratio))
    if phase in ("confine", "embed"):
        return lambda s: (servo_error(s) <= tol_pressure) & (average_ratio(s) <= aratio)
    return lambda s: average_ratio(s) <= aratio


CRITERION_TEXT = {
    "calm": "max overlap ratio <= {overlap_ratio}",
    "relax": "|wall mean stress| <= {relax_pressure} P_m or aratio <= {aratio}",
    "confine": "every servo within {tol_pressure} of P_m and aratio <= {aratio}",
    "embed": "every servo within {tol_pressure} of P_m and aratio <= {aratio} (grid free)",
    "finalize": "aratio <= {aratio}",
}


def _criterion_for(cfg, phase):
    p = cfg.packing
    return criterion(phase, p.overlap_ratio, p.relax_pressure, p.tol_pressure, p.aratio)


# -- phase entry actions (pure, per member) -----------------------------------------------

def _set_fric(s, mu):
    return with_params(s, "grain-grain", fric=mu)


def _set_control(s, name, state):
    return s.replace(control={**s.control, name: state})


def _calm(s, every):
    return _set_control(s, "calm", s.control["calm"].replace(every=every.astype(jnp.int32)))


def _calm_off(s):
    c = s.control["calm"]
    return _set_control(s, "calm", c.replace(every=jnp.zeros_like(c.every)))


def _servo(s, on):
    c = s.control["servo"]
    c = c.replace(active=jnp.broadcast_to(on, c.active.shape), gain=jnp.zeros_like(c.gain))
    w = s.walls
    if not on:   # servo off: the walls stop where they are
        w = w.replace(velocity=jnp.zeros_like(w.velocity),
                      radial_velocity=jnp.zeros_like(w.radial_velocity))
    return s.replace(control={**s.control, "servo": c}, walls=w)


def _free_grid(s):
    b = s.bodies
    grid = (b.group == GRID)[:, None]
    return s.replace(bodies=b.replace(fixed=jnp.where(grid, False, b.fixed)))


def _scaled_grid(s, factor):
    """Grid masses x factor while the free grid packs (docs/model.md §5.3); 1 leaves s as is."""
    return s if factor == 1.0 else scale_group_mass(s, GRID, factor)


def _still_grains(s):
    b = s.bodies
    grain = (b.group == GRAIN)[:, None]
    return s.replace(bodies=b.replace(velocity=jnp.where(grain, 0.0, b.velocity),
                                      omega=jnp.where(grain, 0.0, b.omega)))


def enter_phase(sim, cfg, phase, members):
    """Apply the entry action of a phase to every member."""
    dtype = sim.systems.dt.dtype
    n = len(members)
    scale = cfg.packing.grid_density_scale
    if phase == "calm":
        every = jnp.full((n,), cfg.packing.calm_every, jnp.int32)
        sim.apply(lambda s, k: _calm(_set_fric(s, jnp.zeros((), dtype)), k), every)
    elif phase == "relax":
        sim.apply(_calm_off)
    elif phase == "confine":
        mu = jnp.asarray([m.fric_ca for m in members], dtype)
        sim.apply(lambda s, mu: _servo(_set_fric(s, mu), True), mu)
    elif phase == "embed":
        sim.apply(lambda s: _servo(_scaled_grid(_free_grid(s), scale), True))
    elif phase == "finalize":
        mu = jnp.full((n,), cfg.grains.fric, dtype)
        # the material keeps real grid masses: undo the embed phase's scaling
        sim.apply(lambda s, mu: _still_grains(_servo(_set_fric(_scaled_grid(s, 1.0 / scale), mu),
                                                     False)), mu)


def leave_phase(sim, phase):
    if phase in ("confine", "embed"):
        sim.apply(lambda s: _servo(s, False))


def current_shape(walls) -> VesselShape:
    """Host: the vessel's present specimen space as a VesselShape."""
    from jaxdem.bodies.vessel import BOX, vessel_kind
    lo, hi = vessel_bounds(walls)
    if vessel_kind(walls) == BOX:
        return VesselShape.box(lo, hi)
    return VesselShape.cylinder(0.5 * (lo + hi), 0.5 * (hi[0] - lo[0]), hi[2] - lo[2])


def escaped_grains(system):
    """Host: (N,) bool, grains whose centre lies outside the current vessel."""
    inside = current_shape(system.walls).contains(np.asarray(system.bodies.position), 0.0)
    return ~inside & (np.asarray(system.bodies.group) == GRAIN)


def remove_bodies(system, keep):
    """Host: the System without the bodies where `keep` is False. Bonds are renumbered; the
    pair lists are emptied (the driver rebuilds them; used after the frictionless calm
    phase, where no shear history exists yet)."""
    keep = np.asarray(keep, bool)
    new_id = np.cumsum(keep) - 1
    take = lambda a: jnp.asarray(np.asarray(a)[keep])
    bonds = []
    for bl in system.bonds:
        idx = np.asarray(bl.idx)
        if not keep[idx].all():
            raise V.ConfigError("remove_bodies: cannot remove a bonded (grid) ball")
        bonds.append(bl.replace(idx=jnp.asarray(new_id[idx], jnp.int32)))
    n_new = int(keep.sum())
    pairs = tuple(pl.replace(idx=jnp.full((2, 0), n_new, jnp.int32),
                             history=jax.tree_util.tree_map(lambda a: a[:0], pl.history))
                  for pl in system.pairs)
    return system.replace(
        bodies=jax.tree_util.tree_map(take, system.bodies), pairs=pairs, bonds=tuple(bonds),
        plane_history=jax.tree_util.tree_map(take, system.plane_history),
        cyl_history=jax.tree_util.tree_map(take, system.cyl_history),
        x_ref=take(system.x_ref), stiffness=take(system.stiffness), load=take(system.load),
        wall_near=jnp.zeros((0,), jnp.int32))     # its indices are stale: the driver rebuilds it


# -- measurement --------------------------------------------------------------------------

@lru_cache(maxsize=None)
def _monitor(scene):
    def one(s, regions):
        m = measure_regions(scene, s, regions)
        sigma_m = jnp.trace(m.stress, axis1=-2, axis2=-1) / 3.0
        return dict(step=s.step, time=s.time, wall_pressure=wall_mean_pressure(s),
                    measured_pressure=-jnp.mean(sigma_m), servo_error=servo_error(s),
                    aratio=average_ratio(s), porosity=jnp.mean(m.porosity),
                    overlap_ratio=max_overlap_ratio(s), grid_strain=s.bond_strain, dt=s.dt)
    return jax.jit(jax.vmap(one))


@partial(jax.jit, static_argnums=0)
def _report_arrays(scene, system, regions):
    """Everything the report needs from the device, in one compiled function."""
    return (contact_forces(scene, system), measure_regions(scene, system, regions),
            vessel_average_stress(scene, system))


def material_report(scene, system, regions):
    """Host summary of one finished specimen (numbers against memo §3.1)."""
    lists, m, whole = _report_arrays(scene, system, regions)
    out = {}
    names = [i.name for i in scene.interactions] + [f"bond:{b.name}" for b in scene.bonds]
    for name, c in zip(names, lists):
        act = np.asarray(c.valid)
        f = np.linalg.norm(np.asarray(c.force), axis=-1)
        out[f"contacts_{name}"] = int(act.sum())
        out[f"max_force_{name}_N"] = float(f[act].max()) if act.any() else 0.0
    sm = np.trace(np.asarray(m.stress), axis1=-2, axis2=-1) / 3.0
    sa, sr, swm, sd = (float(v) for v in stress_invariants(wall_stress(system.walls)))
    b = system.bodies
    grains = np.asarray(b.group) == GRAIN
    whole = np.trace(np.asarray(whole)) / 3.0
    out.update(
        n_grains=int(grains.sum()), n_grid_balls=int((~grains).sum()),
        vessel_average_mean_stress_Pa=float(whole),
        porosity=float(np.mean(np.asarray(m.porosity))),
        porosity_regions=[float(v) for v in np.asarray(m.porosity)],
        coordination=float(np.mean(np.asarray(m.coordination))),
        measured_mean_stress_Pa=float(np.mean(sm)),
        measured_mean_stress_regions_Pa=[float(v) for v in sm],
        wall_stress_axial_Pa=sa, wall_stress_radial_Pa=sr, wall_mean_stress_Pa=swm,
        wall_deviator_Pa=sd, vessel_lengths_m=[float(v) for v in np.asarray(vessel_lengths(system.walls))],
        grid_strain_energy_J=float(system.bond_strain), aratio=float(average_ratio(system)),
        steps=int(system.step), simulated_time_s=float(system.time))
    return out


# -- running ------------------------------------------------------------------------------

class Genesis(PhaseDriver):
    """Host driver of one genesis (a batch of members). `run()` goes through the phases;
    `checkpoint` (an HDF5 path) is written every `checkpoint_every` steps and at each phase
    change; `Genesis.resume(path, cfg)` continues a checkpointed run."""

    def __init__(self, cfg: MaterialConfig, members=None, progress=True, checkpoint=None,
                 checkpoint_every=None, state=None):
        """state: an HDF5 checkpoint path whose System replaces the freshly built one."""
        self.cfg = cfg
        self.members = [default_member(cfg)] if members is None else list(members)
        self.progress, self.checkpoint, self.checkpoint_every = progress, checkpoint, checkpoint_every
        self.scene, systems, self.info, self.grid = build(cfg, self.members)
        if state is not None:          # a checkpoint (HDF5 path): its arrays, this structure
            from jaxdem.io.hdf5 import load_tree
            systems = load_tree(state, systems, "system")
        self.sim = _simulation(self.scene, systems, cfg)
        self.monitor = _monitor(self.scene)
        self.deleted = np.zeros(len(self.members), int)
        self.forced = []
        self._start_phases()

    @property
    def phases(self):
        return tuple(p for p in PHASES if p != "embed" or self.grid is not None)

    def member_regions(self, k=0):
        """The measurement spheres of member k (packing.regions)."""
        return material_regions(self.cfg, member_system(self.sim.systems, k).walls)

    @property
    def regions(self):
        return self.member_regions(0)

    def _record(self):
        regions = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
            self.member_regions(k) for k in range(len(self.members))])
        row = jax.tree_util.tree_map(np.asarray, self.monitor(self.sim.systems, regions))
        row["phase"] = np.full(row["step"].shape, self.phase, np.int32)
        self.history.append(row)
        return row

    def _say(self, row, name, force=False):
        if not self.progress:
            return
        now = time.time()
        if not force and now - getattr(self, "_last", 0.0) < 3.0:
            return
        self._last = now
        self._show(f"P_wall {row['wall_pressure'].mean() / 1e3:.2f} kPa, "
                   f"P_meas {row['measured_pressure'].mean() / 1e3:.2f} kPa, "
                   f"servo err {row['servo_error'].max():.3g}, aratio {row['aratio'].max():.3g}, "
                   f"n {row['porosity'].mean():.4f}, dt {row['dt'].min():.3g}, "
                   f"rebuilds {self.sim.rebuilds}, realloc {self.sim.reallocations}")

    def fingerprint(self):
        return material_fingerprint(self.cfg, self.members)

    def save(self, path):
        """The whole driver state (systems, records, phase position), atomically."""
        from jaxdem.io.atomic import atomic_path
        from jaxdem.io.hdf5 import save_records
        attrs = dict(kind="genesis-checkpoint", config_toml=self.cfg.source,
                     config_json=json.dumps(material_to_dict(self.cfg)), deleted=[int(v) for v in self.deleted],
                     members=[dataclasses.asdict(m) for m in self.members],
                     fingerprint=self.fingerprint(), **self._position())
        with atomic_path(path) as tmp:
            self.sim.save(tmp, attrs=attrs)
            if self.history:
                save_records(tmp, self.records())

    @classmethod
    def resume(cls, path, cfg: MaterialConfig, force=False, **kw):
        """Continue the checkpoint at `path` with `cfg`; a checkpoint made by another config
        or code version is refused (MismatchError naming the fields) unless force, and
        the differences are then kept in `.forced`."""
        from jaxdem.io import fingerprint as fp
        from jaxdem.io.hdf5 import load_attrs
        attrs = load_attrs(path, "system", kind="genesis-checkpoint")
        members = [Member(**m) for m in json.loads(attrs["members"])]
        forced = fp.require_same(fp.read(attrs), material_fingerprint(cfg, members),
                                 f"the checkpoint {path}", force,
                                 "start over (drop --resume, or another --out) or pass --force "
                                 "to continue it anyway")
        g = cls(cfg, members, state=path, **kw)
        g._restore_position(attrs)
        g.deleted = np.asarray(json.loads(attrs["deleted"]), int)
        g.history = g._load_history(path)
        g.forced = forced
        return g

    def _delete_escaped(self):
        """Memo §2.5 step 3: grains expelled through the walls while calming are deleted."""
        sys_ = self.sim.systems
        out = np.stack([escaped_grains(member_system(sys_, k)) for k in range(len(self.members))])
        counts = out.sum(axis=1)
        self.deleted = self.deleted + counts
        if not counts.any():
            return
        if len(set(counts.tolist())) > 1 or len(self.members) > 1:
            raise GenesisError(f"calm phase expelled {counts.tolist()} grains from the ensemble "
                               "members; deleting them would give members different sizes")
        if self.progress:
            print(f"[{self.cfg.name}] deleting {int(counts[0])} grains expelled while calming",
                  flush=True)
        new = remove_bodies(member_system(sys_, 0), ~out[0])
        self._retire_sim()
        self.sim = _simulation(self.scene, jax.tree_util.tree_map(lambda a: a[None], new), self.cfg)
        self.sim.apply(lambda s: s)          # forces without the deleted grains

    # -- the phases (driver.PhaseDriver runs them) -------------------------------------
    @property
    def n_lim(self):
        return self.cfg.packing.n_lim

    def _enter(self, name):
        enter_phase(self.sim, self.cfg, name, self.members)

    def _criterion(self, name):
        check = batched_criterion(_criterion_for(self.cfg, name))
        return lambda: np.asarray(check(self.sim.systems))

    def _chunk(self, name):
        return self.cfg.packing.check_every

    def _leave(self, name):
        leave_phase(self.sim, name)

    def _after(self, name):
        if name == "calm":
            self._delete_escaped()

    def _failure(self, name, row, path):
        p = self.cfg.packing
        text = CRITERION_TEXT[name].format(**dataclasses.asdict(p))
        return GenesisError(f"genesis phase '{name}' did not converge within n_lim = "
                            f"{p.n_lim} steps: criterion '{text}' failed (servo error "
                            f"{row['servo_error'].max():.3g}, aratio "
                            f"{row['aratio'].max():.3g}, overlap ratio "
                            f"{row['overlap_ratio'].max():.3g})", path)


def _simulation(scene, systems, cfg):
    """The driver for stacked member systems: a single member runs the plain (unvmapped)
    step, which is ~1.4x faster; `sim.systems` keeps the leading member axis either way."""
    batched = systems.dt.shape[0] > 1
    state = systems if batched else member_system(systems, 0)
    return Simulation(scene, state, batched=batched, chunk=cfg.packing.check_every,
                      capacity_multiplier=CAPACITY, pair_multiplier=PAIR_CAPACITY)


def member_system(systems, k):
    return jax.tree_util.tree_map(lambda a: a[k], systems)


def material_fingerprint(cfg: MaterialConfig, members=None) -> dict:
    """The fingerprint (jaxdem.io.fingerprint) of a genesis: every value of the material
    config, the grid set's values in place of its file path, and the members."""
    from jaxdem.io import fingerprint as fp
    members = [default_member(cfg)] if members is None else members
    m = dict(material_to_dict(cfg)["material"])
    # n_lim only says when to give up: a run resumed with a larger one continues the same run
    m["packing"] = {k: v for k, v in m["packing"].items() if k != "n_lim"}
    if cfg.grid is not None:
        gcfg = load_grid_config(cfg.grid, cfg.grid_variant)
        m["grid"] = dict(variant=cfg.grid_variant, set=dataclasses.asdict(gcfg))
    return fp.make(dict(material=m, members=[dataclasses.asdict(k) for k in members]))


# -- materials on disk --------------------------------------------------------------------

def save_material(path, gen: Genesis, member=0, summary=None):
    """Every body, bond, contact (with its shear and moisture history), the walls and servo
    state of one member, with the config text, as HDF5 (bit-exact)."""
    from jaxdem.io.hdf5 import save_records, save_tree
    from jaxdem.io.atomic import atomic_path
    s = member_system(gen.sim.systems, member)
    attrs = dict(kind="material", name=gen.cfg.name, config_toml=gen.cfg.source,
                 config_dir=gen.cfg.base_dir, config_json=json.dumps(material_to_dict(gen.cfg)),
                 member=dataclasses.asdict(gen.members[member]),
                 fingerprint=material_fingerprint(gen.cfg, [gen.members[member]]),
                 scene=repr(gen.scene), summary=summary or {})
    rec = gen.records()
    with atomic_path(path) as tmp:
        save_tree(tmp, s, "system", attrs=attrs, mode="w")
        if rec:
            save_records(tmp, jax.tree_util.tree_map(lambda a: a[:, member] if a.ndim > 1 else a, rec))


def load_material(path, cfg: MaterialConfig | None = None, base_dir=None):
    """(scene, system, cfg, grid) of a saved material. The config comes from the file
    unless given (relative grid paths resolve against base_dir, by default the folder of
    the config the material was made from)."""
    from jaxdem.io.hdf5 import load_attrs, load_tree
    attrs = load_attrs(path, "system", kind="material")
    if cfg is None:
        base_dir = base_dir or attrs.get("config_dir", ".")
        raw = (json.loads(attrs["config_json"]) if "config_json" in attrs
               else tomllib.loads(attrs["config_toml"]))
        cfg = material_from_dict(raw, base_dir, attrs["config_toml"])
    member = Member(**json.loads(attrs["member"]))
    scene, template, _, grid = build(cfg, [member])
    system = load_tree(path, member_system(template, 0), "system")
    return scene, system, cfg, grid


def run_genesis(cfg: MaterialConfig, out_dir=None, progress=True, checkpoint_every=None,
                resume=False, members=None, force=False, callbacks=None):
    """Genesis of one material: phases, then figures, summary.json and material.h5 in out_dir.

    With an out_dir the run keeps out_dir/checkpoint.h5 (written atomically at every phase
    change, every `checkpoint_every` steps and on Ctrl-C). resume: continue that checkpoint
    if there is one; it must come from the same config and code (force: continue anyway,
    the differences recorded in the summary as `forced_mismatch`). material.h5 is written
    last, atomically: its presence means the genesis finished; the checkpoint then goes."""
    t0 = time.time()
    ckpt = os.path.join(out_dir, "checkpoint.h5") if out_dir else None
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
    if resume and ckpt and os.path.exists(ckpt):
        gen = Genesis.resume(ckpt, cfg, force=force, progress=progress, checkpoint=ckpt,
                             checkpoint_every=checkpoint_every)
        if progress:
            print(f"[{cfg.name}] resuming {ckpt} at step {gen.resumed_from}", flush=True)
    else:
        gen = Genesis(cfg, members, progress=progress, checkpoint=ckpt,
                      checkpoint_every=checkpoint_every)
    fail = os.path.join(out_dir, "failed_state.h5") if out_dir else None
    gen.run(fail_path=fail, callbacks=callbacks)     # callbacks: jaxdem.callbacks
    reports = [material_report(gen.scene, member_system(gen.sim.systems, k), gen.member_regions(k))
               for k in range(len(gen.members))]
    summary = dict(name=cfg.name, members=[dataclasses.asdict(m) for m in gen.members],
                   cloud=gen.info, deleted_grains=[int(v) for v in gen.deleted], phases=gen.phase_log,
                   run_time_s=time.time() - t0, earlier_run_time_s=gen.earlier_s,
                   resumed_from_step=gen.resumed_from, forced_mismatch=gen.forced,
                   **gen.counters(), precision=cfg.precision, fingerprint=gen.fingerprint(),
                   report=reports[0] if len(reports) == 1 else reports)
    if out_dir:
        from jaxdem.io.atomic import write_json
        summary["figures"] = write_figures(gen, out_dir)
        write_json(os.path.join(out_dir, "summary.json"), summary)
        save_material(os.path.join(out_dir, "material.h5"), gen, 0, summary=dict(
            porosity=reports[0]["porosity"], n_grains=reports[0]["n_grains"]))
        if ckpt and os.path.exists(ckpt):
            os.remove(ckpt)          # the material supersedes the checkpoint
    return summary, gen


def write_figures(gen: Genesis, out_dir):
    """Mean stress vs step for walls and measurement regions (memo Fig. 37), and a side
    view of grains and grid."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    from jaxdem.io.atomic import save_figure
    rec = gen.records()
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 4))
    step = rec["step"][:, 0]
    ax.plot(step, rec["wall_pressure"][:, 0] / 1e6, color="red", label="walls")
    ax.plot(step, rec["measured_pressure"][:, 0] / 1e6, color="black", label="measurement spheres")
    for entry in gen.phase_log:
        ax.axvline(entry["start"], color="0.8", lw=0.8)
        ax.text(entry["start"], 0.02, entry["phase"], rotation=90, fontsize=7, color="0.4",
                va="bottom", transform=ax.get_xaxis_transform())
    pm = gen.members[0].pressure / 1e6
    ax.axhline(pm, color="0.5", ls="--", lw=0.8, label="P_m")
    # the calm phase starts from cloud overlaps far above P_m: keep P_m's scale readable
    top = float(np.nanmax(rec["measured_pressure"][:, 0])) / 1e6
    ax.set_ylim(-0.05 * pm, 1.6 * pm)
    if top > 1.6 * pm:
        ax.text(0.99, 0.97, f"calm phase off scale (up to {top:.3g} MPa)", transform=ax.transAxes,
                ha="right", va="top", fontsize=7, color="0.4")
    ax.set_xlabel("step")
    ax.set_ylabel("mean stress, compression + (MPa)")
    ax.set_title(f"{gen.cfg.name}: mean stress during genesis (cf. memo Fig. 37)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    p = os.path.join(out_dir, "mean_stress.png")
    save_figure(fig, p, dpi=120)
    plt.close(fig)
    paths.append(p)

    s = member_system(gen.sim.systems, 0)
    x = np.asarray(s.bodies.position)
    r = np.asarray(s.bodies.radius)
    grp = np.asarray(s.bodies.group)
    gr = grp == GRAIN
    fig, axes = plt.subplots(1, 2, figsize=(8, 6))
    lo, hi = vessel_bounds(s.walls)
    mid = 0.5 * (lo + hi)
    for ax, (a, b, cut, lab) in zip(axes, ((0, 2, 1, "x-z"), (1, 2, 0, "y-z"))):
        # a section through the vessel centre: each ball cut by the plane shows its circle
        d = x[:, cut] - mid[cut]
        hit = np.abs(d) < r
        rc = np.sqrt(np.maximum(r**2 - d**2, 0.0))
        ax.add_collection(PatchCollection([Circle((x[k, a], x[k, b]), rc[k])
                                           for k in np.nonzero(hit & gr)[0]],
                                          facecolor="tan", edgecolor="0.3", lw=0.4))
        if (~gr).any():
            ax.add_collection(PatchCollection([Circle((x[k, a], x[k, b]), rc[k])
                                               for k in np.nonzero(hit & ~gr)[0]],
                                              facecolor="tab:red", edgecolor="none"))
            near = ~gr & (np.abs(d) < 0.5 * (hi[cut] - lo[cut]))
            ax.scatter(x[near, a], x[near, b], s=0.3, color="tab:red", alpha=0.3,
                       label="grid balls (all, projected)")
            ax.legend(loc="upper right", fontsize=7)
        ax.add_patch(plt.Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], fill=False,
                                   color="k", lw=1))
        ax.set_xlim(lo[a] - 0.01, hi[a] + 0.01)
        ax.set_ylim(lo[b] - 0.01, hi[b] + 0.01)
        ax.set_aspect("equal")
        ax.set_title(f"{lab} section through the centre")
        ax.set_xlabel("m")
    fig.suptitle(f"{gen.cfg.name} at the end of genesis: {int(gr.sum())} grains")
    fig.tight_layout()
    p = os.path.join(out_dir, "material.png")
    save_figure(fig, p, dpi=120)
    plt.close(fig)
    paths.append(p)
    return paths
