"""Measurement of a genesis specimen: the quantities of the phase criteria (overlap ratio,
wall pressure), grains escaped from the vessel and their removal (host side), the
per-chunk monitor and the final material report."""
from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import GRAIN
from jaxdem.bodies.vessel import stress_invariants, vessel_bounds, vessel_lengths, wall_stress
from jaxdem.dynamics.controllers import servo_error
from jaxdem.dynamics.forces import contact_forces, pair_geometry
from jaxdem.dynamics.step import average_ratio
from jaxdem.measure import measure_regions, vessel_average_stress
from jaxdem.procedures.genesis.config import GRAIN_PAIRS
from jaxdem.procedures.packing import VesselShape


# -- quantities of the phase criteria -------------------------------------------------------

def max_overlap_ratio(system):
    """Largest grain-grain overlap over the smaller of the two diameters."""
    g, ic, jc, valid = pair_geometry(system.pairs[GRAIN_PAIRS], system.bodies)
    r = system.bodies.radius
    ratio = -g.gap / (2.0 * jnp.minimum(r[ic], r[jc]))
    return jnp.max(jnp.where(valid, ratio, 0.0), initial=0.0)


def wall_mean_pressure(system):
    """Wall-based mean pressure -sigma_m (Pa, compression positive)."""
    return -stress_invariants(wall_stress(system.walls))[2]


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
    bonds = {}
    for name, bl in system.bonds.items():
        idx = np.asarray(bl.idx)
        if not keep[idx].all():
            raise V.ConfigError("remove_bodies: cannot remove a bonded (grid) ball")
        bonds[name] = bl.replace(idx=jnp.asarray(new_id[idx], jnp.int32))
    n_new = int(keep.sum())
    pairs = {name: pl.replace(idx=jnp.full((2, 0), n_new, jnp.int32),
                              history=jax.tree_util.tree_map(lambda a: a[:0], pl.history))
             for name, pl in system.pairs.items()}
    return system.replace(
        bodies=jax.tree_util.tree_map(take, system.bodies), pairs=pairs, bonds=bonds,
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
    labels = ([(i.name, i.name) for i in scene.interactions]
              + [(b.name, f"bond:{b.name}") for b in scene.bonds])
    for key, name in labels:
        c = lists[key]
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


