"""Building a genesis specimen: the grid, the grain cloud, the scene (interactions, bonds,
vessel controllers) and one System per ensemble member stacked on a leading axis, the
material's measurement spheres, and the member accessor of such a stack."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import GRAIN, GRID, box_walls, cylinder_vessel, make_spheres
from jaxdem.bodies.vessel import vessel_bounds
from jaxdem.dynamics.controllers import init_controls
from jaxdem.grid import generate_grid_set, load_grid_config
from jaxdem.measure import vessel_regions
from jaxdem.procedures.genesis.config import GRAIN_PAIRS, GRID_PAIRS, MaterialConfig, default_member
from jaxdem.procedures.packing import check_inside, grain_cloud, grid_exclusion_volume
from jaxdem.contacts import hill_params, linear_params
from jaxdem.scene import BondInteraction, PairInteraction, Scene, TimestepPolicy, make_system


# -- building the specimen ----------------------------------------------------------------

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
    inter = [PairInteraction(GRAIN_PAIRS, "hill", (GRAIN, GRAIN), wet=cfg.grains.suction > 0,
                             dashpot=cfg.grains.damp_h > 0)]
    bonds = ()
    if grid is not None:
        from jaxdem.procedures.grid_tests import bond_params
        inter.append(PairInteraction(GRID_PAIRS, "linear", (GRAIN, GRID)))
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
        params = {GRAIN_PAIRS: hill_params(fric=0.0, suction=0.0, damp=g.damp_h, dtype=dtype)}
        bonds, bparams = {}, {}
        if grid is not None:
            from jaxdem.procedures.grid_tests import bond_params
            gc = grid.config
            params[GRID_PAIRS] = linear_params(gc.gs_emod, gc.gs_krat, gc.gs_fric, dtype=dtype)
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


def member_system(systems, k):
    return jax.tree_util.tree_map(lambda a: a[k], systems)
