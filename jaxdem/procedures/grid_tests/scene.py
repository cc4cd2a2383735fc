"""The grid-only scene of the calibration tests: the named calibration parameters
(PARAM_NAMES, grid_param_values), the traced bond parameters (bond_params) and grid_system."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import BeamParams, ParallelBondParams
from jaxdem.grid import PB_BIAXIAL, GridSet, beam_section, pb_bond_radius
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system

# the calibration parameters of each bond law, by name (GridSetConfig fields)
PARAM_NAMES = {"pbond": ("emod", "krat", "pb_rad_node", "pb_rad_mid", "pb_rmul_join"),
               "beam": ("young", "poisson", "b_n", "b_m", "h_n", "h_m")}


def grid_param_values(grid: GridSet, dtype=jnp.float64):
    """The calibration parameters of a grid as a dict by name (PARAM_NAMES), from its config."""
    law = "pbond" if grid.config.kind == PB_BIAXIAL else "beam"
    return {k: jnp.asarray(getattr(grid.config, k), dtype) for k in PARAM_NAMES[law]}


def bond_params(grid: GridSet, length_mode="centre", dtype=jnp.float64, values=None):
    """Traced bond parameters of a grid (ParallelBondParams or BeamParams).

    values: None, the generator's per-bond arrays (GridSet.pb_radius, beam_b, beam_h); or a
    dict of the calibration parameters by name (PARAM_NAMES; traced, e.g. under jax.grad):
    E*, kappa* (or E, nu) go in directly and the per-bond radii (sections) are the same Eq. (6)
    profile as the generator's, in jax.numpy, of R_n, R_m, lambda_j (b_n, b_m, h_n, h_m)."""
    cfg = grid.config
    a = lambda v: jnp.asarray(v, dtype)
    if values is not None:
        law = "pbond" if cfg.kind == PB_BIAXIAL else "beam"
        if set(values) != set(PARAM_NAMES[law]):
            raise V.ConfigError(f"bond_params: values must name exactly {PARAM_NAMES[law]}; got "
                                f"{sorted(values)}")
        values = {k: a(v) for k, v in values.items()}
    if cfg.kind == PB_BIAXIAL:
        if values is None:
            return "pbond", ParallelBondParams(a(cfg.emod), a(cfg.krat), a(grid.pb_radius))
        radius = pb_bond_radius(grid.bond_s, cfg.D_n, cfg.l_r, values["pb_rad_node"],
                                values["pb_rad_mid"], values["pb_rmul_join"], xp=jnp)
        return "pbond", ParallelBondParams(values["emod"], values["krat"], a(radius))
    i, j = grid.bonds[:, 0], grid.bonds[:, 1]
    if length_mode == "centre":
        length = np.linalg.norm(grid.position[j] - grid.position[i], axis=1)
    else:
        length = grid.radius[i] + grid.radius[j]
    if values is None:
        return "beam", BeamParams(a(cfg.young), a(cfg.poisson), a(grid.beam_b), a(grid.beam_h),
                                  a(length))
    b, h = beam_section(grid.bond_s, cfg.D_n, cfg.l_r, values["b_n"], values["b_m"],
                        values["h_n"], values["h_m"], xp=jnp)
    return "beam", BeamParams(values["young"], values["poisson"], b, h, a(length))


GRID_BONDS = "grid"    # the name of a grid's bond interaction


def grid_system(grid: GridSet, fixed, prescribed, applied_force=None, length_mode="centre",
                dtype=jnp.float64, margin=0.05):
    cfg = grid.config
    bodies = make_spheres(grid.position, grid.radius, density=cfg.density, group=GRID,
                          damping=cfg.damp, fixed=fixed, prescribed=prescribed,
                          velocity=np.asarray(prescribed)[:, :3], applied_force=applied_force,
                          dtype=dtype)
    law, params = bond_params(grid, length_mode, dtype)
    lo, hi = grid.bounds()
    scene = Scene((), tuple(lo - margin), tuple(hi + margin), skin=0.5 * cfg.D_n,
                  timestep=TimestepPolicy("auto", dt_max=1e-4), local_damping=cfg.damp > 0,
                  bonds=(BondInteraction(GRID_BONDS, law),))
    # 'half': the grid is at rest until its load / clamp motion starts at t = 0 (bit-exact)
    system = make_system(scene, bodies, bonds={GRID_BONDS: grid.bonds.T},
                         bond_params={GRID_BONDS: params},
                         velocity_time="half")
    return scene, system
