"""The time step, built from a static Scene: `step = make_step(scene)`, a pure function
System -> System that jit, vmap, scan and grad all accept."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.dynamics.controllers.registry import apply_controls, expelling
from jaxdem.dynamics.forces import evaluate_contacts
from jaxdem.dynamics.integrate import advance_motion, damping_forces, kinetic_energy
from jaxdem.dynamics.timestep import auto_timestep

OK, NAN, ENERGY, LEFT_DOMAIN, CROSSED_WALL, TOO_FAST = range(6)
STATUS_TEXT = {OK: "ok", NAN: "non-finite position or velocity",
               ENERGY: "kinetic energy grew beyond all the energy exchanged with the system",
               LEFT_DOMAIN: "body left the scene domain (it escaped every wall)",
               CROSSED_WALL: "body centre passed through a wall",
               TOO_FAST: "a body moves more than half the neighbor skin in one step"}


def move_walls(w, dt):
    return w.replace(point=w.point + w.velocity * dt, center=w.center + w.cyl_velocity * dt,
                     radius=w.radius + w.radial_velocity * dt)


def _wall_speed(w):
    s = jnp.zeros((), w.point.dtype)
    if w.n_planes:
        s = jnp.maximum(s, jnp.max(jnp.linalg.norm(w.velocity, axis=-1)))
    if w.n_cylinders:
        s = jnp.maximum(s, jnp.max(jnp.linalg.norm(w.cyl_velocity, axis=-1) + jnp.abs(w.radial_velocity)))
    return s


def _resultants(system, sums, b):
    ext = b.applied_force + b.mass[:, None] * system.gravity[None]
    return b.replace(force=sums.force + ext, moment=sums.moment + b.applied_moment), ext


def _next_dt(scene, system, b, stiffness):
    if scene.timestep.mode == "fixed":
        return system.dt
    return auto_timestep(scene.timestep, b, stiffness, _wall_speed(system.walls), scene.skin)


def half_kick_back(scene, b, dt, stiffness=None):
    """Full-step velocities to the leapfrog's half step: v(-1/2) = v(0) - dt/2 a(0), and
    the same for omega, from the resultants b.force / b.moment at x(0) (contacts, walls,
    bonds, gravity, applied). With local damping a(0) includes the damping force at the
    full-step velocity, -alpha |F| sign(v(0)) (none on a dof at rest); with viscous damping
    -c v(0) (stiffness: the per-body sums at x(0)). Fixed dofs are left as they are (the
    step holds them at their prescribed velocity)."""
    fd, md = damping_forces(scene.damping_mode, b, stiffness)
    f, m = b.force + fd, b.moment + md
    h = 0.5 * dt
    v = jnp.where(b.fixed[:, :3], b.velocity, b.velocity - f / b.mass[:, None] * h)
    w = jnp.where(b.fixed[:, 3:], b.omega, b.omega - m / b.inertia[:, None] * h)
    return b.replace(velocity=v, omega=w)


def restart(scene, system, fresh):
    """Evaluate contacts at the current positions (no shear increment) and restart the
    leapfrog stagger. fresh (traced bool): open the energy ledger (a new system), else book
    the jump in stored energy as energy put in, so the balance still closes (after the
    caller changed the state, e.g. make_wet or a new friction). One function for both, so a
    scene compiles its contact kernels once for either use. A system made with full-step
    velocities (System.full_step, make_system's velocity_time='full') is kicked back half a
    step here, with the first step's dt, once the forces at x(0) exist (`half_kick_back`);
    the ledger and the automatic timestep use v(0), before the kick."""
    system, sums, _, _ = evaluate_contacts(scene, system, jnp.zeros((), system.dt.dtype))
    b, _ = _resultants(system, sums, system.bodies)
    ke = kinetic_energy(b, b.velocity, b.omega)     # v(0) when full_step, else v(-1/2) as given
    e = system.energy
    jump = sums.strain - system.strain
    e = e.replace(kinetic=jnp.where(fresh, ke, e.kinetic), strain=sums.strain,
                  initial=jnp.where(fresh, ke + sums.strain, e.initial + jump),
                  exchanged=jnp.where(fresh, ke + sums.strain, e.exchanged + jnp.abs(jump)))
    system = system.replace(bodies=b, strain=sums.strain, stiffness=sums.stiffness,
                            load=sums.load, bond_strain=sums.bond_strain, energy=e)
    dt = _next_dt(scene, system, b, sums.stiffness)
    kicked = half_kick_back(scene, b, dt, sums.stiffness)
    due = system.full_step
    b = b.replace(velocity=jnp.where(due, kicked.velocity, b.velocity),
                  omega=jnp.where(due, kicked.omega, b.omega))
    return system.replace(bodies=b, dt=dt, dt_prev=dt, full_step=jnp.zeros_like(due))


def velocity_kick(scene, system):
    """The span of the velocity update: dt for a fixed step, (dt_prev + dt)/2 for a varying
    one (staggered leapfrog, second order)."""
    if scene.timestep.mode == "fixed":
        return system.dt
    return 0.5 * (system.dt_prev + system.dt)


def make_step(scene):
    def step(system):
        dt = system.dt
        kick = velocity_kick(scene, system)
        b, v_mid, w_mid, damp_work, constraint_power = advance_motion(
            system.bodies, dt, scene.damping_mode, kick, system.stiffness)
        ke = kinetic_energy(b, v_mid, w_mid)
        moved = system.replace(bodies=b, walls=move_walls(system.walls, dt))
        moved, sums, wall_power, crossed = evaluate_contacts(scene, moved, dt)
        b, ext = _resultants(moved, sums, b)
        ext_power = jnp.sum(ext * v_mid) + jnp.sum(b.applied_moment * w_mid)
        e = system.energy
        w_in = (wall_power + ext_power + constraint_power) * kick
        e = e.replace(kinetic=ke, strain=system.strain, slip=e.slip + sums.slip,
                      damping=e.damping + damp_work + sums.damping, boundary=e.boundary + w_in,
                      moisture=e.moisture + sums.moisture,
                      exchanged=e.exchanged + jnp.abs(w_in) + jnp.abs(sums.moisture))
        out = moved.replace(bodies=b, strain=sums.strain, stiffness=sums.stiffness, load=sums.load,
                            bond_strain=sums.bond_strain,
                            time=system.time + dt, step=system.step + 1, energy=e, dt_prev=dt)
        out = apply_controls(scene, out)    # only the scene's controllers are traced
        return out.replace(dt=_next_dt(scene, out, out.bodies, sums.stiffness)), crossed
    return step


def stability_status(scene, system, crossed):
    """(code, body): the first problem found after a step, or (OK, -1). While a vessel is
    calming (the overlap-removal phase of genesis) grains may be expelled through its walls:
    that is expected (a controller's `expelling`), and the procedure deletes them afterwards
    [memo §2.5, docs/model.md §6.1]."""
    b = system.bodies
    if scene.controls:
        crossed = crossed & ~expelling(scene, system)
    finite = jnp.all(jnp.isfinite(b.position), 1) & jnp.all(jnp.isfinite(b.velocity), 1)
    lo = jnp.asarray(scene.domain_lo, b.position.dtype)
    hi = jnp.asarray(scene.domain_hi, b.position.dtype)
    outside = jnp.any((b.position < lo) | (b.position > hi), 1) & finite
    e = system.energy
    ke_body = 0.5 * b.mass * jnp.sum(b.velocity**2, -1)
    blown = e.kinetic > scene.energy_factor * e.exchanged + scene.energy_floor
    code = jnp.where(~jnp.all(finite), NAN,
           jnp.where(jnp.any(outside), LEFT_DOMAIN,
           jnp.where(jnp.any(crossed), CROSSED_WALL,
           jnp.where(blown, ENERGY, OK))))
    body = jnp.where(code == NAN, jnp.argmin(finite),
           jnp.where(code == LEFT_DOMAIN, jnp.argmax(outside),
           jnp.where(code == CROSSED_WALL, jnp.argmax(crossed),
           jnp.where(code == ENERGY, jnp.argmax(ke_body), -1))))
    return code.astype(jnp.int32), body.astype(jnp.int32)


def average_ratio(system):
    """PFC's mechanical average ratio [PROP form, docs/model.md §6.1]: the mean unbalanced force
    over the moving bodies divided by their mean contact + applied load. Bonded grids also
    carry moments, so moments enter both sums as forces at the body's radius (|M|/R)."""
    b = system.bodies
    ft, fr = ~b.fixed[:, :3], ~b.fixed[:, 3:]
    unbal = (jnp.linalg.norm(jnp.where(ft, b.force, 0.0), axis=-1)
             + jnp.linalg.norm(jnp.where(fr, b.moment, 0.0), axis=-1) / b.radius)
    scale = (system.load + jnp.linalg.norm(b.applied_force, axis=-1)
             + jnp.linalg.norm(b.applied_moment, axis=-1) / b.radius)
    moving = jnp.any(~b.fixed, -1)
    num = jnp.sum(jnp.where(moving, unbal, 0.0))
    den = jnp.sum(jnp.where(moving, scale, 0.0))
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)
