"""The device side of the triaxial test, pure functions of one member's System: the state
changes that start each phase (`_seat`, `_zero_strains`, `_load`), the end criteria
(`seat_criterion`, `finished`), the records (`record_stage`, `wall_response`,
`trace_record`, the full record `_monitor`) and the strain of the measurement spheres
(`displacement_strain`). jaxdem.procedures.triaxial.grad reuses them."""
from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp

from jaxdem.contacts.hill import WET
from jaxdem.bodies.vessel import (BOX, direction_lengths, n_directions, stress_invariants,
                                  vessel_kind, vessel_volume, wall_stress)
from jaxdem.dynamics.controllers import control_strain, servo_error, strain_landed
from jaxdem.dynamics.forces import contact_forces
from jaxdem.dynamics.step import average_ratio
from jaxdem.dynamics.timestep import scale_group_mass
from jaxdem.measure import measure_regions


def axial_direction(walls) -> int:
    """The servo direction of the specimen axis: z of the box (2), z of the cylinder (1)."""
    return n_directions(walls) - 1


# -- pure per-member state changes --------------------------------------------------------

def scale_grid_mass(s, factor):
    """[PROP] the grid balls' mass and inertia times `factor` (the grains keep theirs)."""
    from jaxdem.bodies import GRID
    return scale_group_mass(s, GRID, factor)


def _seat(s, pc, rate, factor):
    """All servos on at P_c, no strain control; the servo speed limit from the platen speed."""
    c, p = s.control["servo"], s.control["platens"]
    v_lim = factor * 0.5 * rate * jnp.max(p.length0)
    c = c.replace(target=jnp.full_like(c.target, pc), active=jnp.ones_like(c.active),
                  gain=jnp.zeros_like(c.gain), v_lim=v_lim.astype(c.v_lim.dtype))
    p = p.replace(strain_on=jnp.zeros_like(p.strain_on), rate=rate.astype(p.rate.dtype))
    return s.replace(control={**s.control, "servo": c, "platens": p})


def _zero_strains(s):
    """Reference lengths = the current ones (docs/model.md §7: strains zeroed before loading)."""
    p = s.control["platens"]
    p = p.replace(length0=direction_lengths(s.walls).astype(p.length0.dtype))
    return s.replace(control={**s.control, "platens": p})


def _load(s, schedule, tol, axis):
    """Strains zeroed; the axial platens strain-controlled through the schedule of target
    strains (tension +), landing within tol; the lateral servos stay on at P_c."""
    s = _zero_strains(s)
    c, p = s.control["servo"], s.control["platens"]
    on = jnp.arange(c.active.shape[0]) == axis
    dt = p.strain_target.dtype
    p = p.replace(strain_on=on, schedule=schedule.astype(dt),
                  stage=jnp.zeros_like(p.stage), step_stage=jnp.zeros_like(p.stage),
                  strain_target=jnp.where(on, schedule[0], 0.0).astype(dt),
                  strain_tol=tol.astype(p.strain_tol.dtype))
    return s.replace(control={**s.control, "servo": c.replace(active=~on), "platens": p})


@lru_cache(maxsize=None)
def seat_criterion(tol_pressure, aratio):
    return lambda s: (servo_error(s) <= tol_pressure) & (average_ratio(s) <= aratio)


def finished(s):
    """The last stage of the schedule has landed."""
    p = s.control["platens"]
    return (p.stage == p.schedule.shape[0] - 1) & strain_landed(p, s.walls)


def record_stage(s):
    """The stage a record belongs to: the loading stage its step ran in, -1 before loading."""
    p = s.control["platens"]
    return jnp.where(jnp.any(p.strain_on), p.step_stage, -1)


def wall_response(s):
    """Wall-based (sigma_a, sigma_r, sigma_d, eps_a, eps_r, eps_v), tension positive
    (docs/model.md §7: eps_v = eps_a + 2 eps_r)."""
    sa, sr, _, sd = stress_invariants(wall_stress(s.walls))
    eps = control_strain(s)
    eps_a = eps[axial_direction(s.walls)]
    eps_r = 0.5 * (eps[0] + eps[1]) if vessel_kind(s.walls) == BOX else eps[0]
    return dict(sigma_a=sa, sigma_r=sr, sigma_d=sd, eps_a=eps_a, eps_r=eps_r,
                eps_v=eps_a + 2.0 * eps_r)


def trace_record(s):
    """The light per-step record (wall-based response; the peak of a cycle is a step)."""
    return dict(step=s.step, time=s.time, stage=record_stage(s), servo_error=servo_error(s),
                **wall_response(s))


# -- measurement --------------------------------------------------------------------------

def displacement_strain(x, x0, regions):
    """(K,3,3) small strain (tension +) of each region: the symmetric part of the least-
    squares displacement gradient of the bodies whose reference centre x0 lies inside."""
    d = jnp.linalg.norm(x0[None] - regions.center[:, None], axis=-1)
    w = (d < regions.radius[:, None]).astype(x.dtype)                 # (K,N)
    nw = jnp.maximum(jnp.sum(w, 1), 1.0)
    xm = jnp.einsum("kn,na->ka", w, x0) / nw[:, None]
    u = x - x0
    um = jnp.einsum("kn,na->ka", w, u) / nw[:, None]
    dx = x0[None] - xm[:, None]                                        # (K,N,3)
    du = u[None] - um[:, None]
    a = jnp.einsum("kn,kna,knb->kab", w, dx, dx)
    b = jnp.einsum("kn,kna,knb->kab", w, du, dx)
    grad = jnp.linalg.solve(a, jnp.swapaxes(b, -1, -2))               # (dx^T dx)^-1 dx^T du
    grad = jnp.swapaxes(grad, -1, -2)                                  # du_a / dx_b
    return 0.5 * (grad + jnp.swapaxes(grad, -1, -2))


@lru_cache(maxsize=None)
def _monitor(scene):
    from jaxdem.procedures.genesis import GRAIN_PAIRS
    def one(s, x0, regions):
        m = measure_regions(scene, s, regions)
        hill = contact_forces(scene, s)[GRAIN_PAIRS]
        wet = jnp.sum(hill.valid & (s.pairs[GRAIN_PAIRS].history.moisture == WET))
        fmax = jnp.max(jnp.where(hill.valid, jnp.linalg.norm(hill.force, axis=-1), 0.0))
        return dict(step=s.step, time=s.time, stage=record_stage(s), **wall_response(s),
                    volume=vessel_volume(s.walls), servo_error=servo_error(s),
                    aratio=average_ratio(s), meas_stress=jnp.mean(m.stress, 0),
                    meas_strain=jnp.mean(displacement_strain(s.bodies.position, x0, regions), 0),
                    porosity=jnp.mean(m.porosity), coordination=jnp.mean(m.coordination),
                    wet_bridges=wet, max_force=fmax, grid_strain=s.bond_strain,
                    kinetic=s.energy.kinetic, dt=s.dt)
    return jax.jit(jax.vmap(one))
