"""Controls applied after every step of a vessel scene (`Scene.servo`): the wall servo and
calming [docs/model.md §6.1-6.2; SRC ft.fis `_mvsActive, _mvsGainCompute, _mvsEnforceVlimit`].

Servo, per direction d (a wall pair, or the cylinder wall):
    G_d = alpha A_d / (sum_k_n,d dt)      recomputed every `gain_every` steps
    v_d = clip(G_d (P_d - P_target,d), -v_lim, v_lim);  v_d = -v_lim while sum_k_n,d = 0
and each wall of the direction moves outward at v_d (P above target opens the vessel).
A direction under strain control (the triaxial platens) instead moves its wall pair toward
the target engineering strain eps_t (tension +) of its reference length L0, at most at the
loading speed 1/2 rate L0 per wall [docs/model.md §7, SRC ct.fis `ctLoadingPhase`]:
    v_d = clip((L0 (1 + eps_t) - L) / (2 dt), -1/2 rate L0, +1/2 rate L0)
so a stage lands on its target strain (no overshoot). A schedule of targets (the stages of a
triaxial test) advances on the device: once every strain-controlled direction is within
strain_tol of its target, the next target applies from the next step, so each member of a
batch runs its own stages without waiting for the host; after the last one the platens hold.
Calming zeroes every free velocity every `calm_every` steps (0: off).
All numbers are traced, so the target pressure, v_lim and the on/off switches can differ
between members of a vmapped batch and change without recompiling.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies.vessel import BOX, direction_lengths, n_directions, servo_state, vessel_kind
from jaxdem.tree import pytree


@pytree
class Control:
    """target (D,) Pa; active (D,) bool; gain (D,) m/(s Pa), 0 = to be computed;
    v_lim () m/s; alpha () gain factor; gain_every, calm_every () int32 steps;
    strain_on (D,) bool strain-controlled directions (they override the servo);
    strain_target (D,) engineering strain, tension +; length0 (D,) m reference lengths;
    rate () 1/s loading strain rate; schedule (S,) the successive targets of the
    strain-controlled directions; stage () int32 index of the present one; step_stage ()
    the stage the last step ran in (what a record of that step belongs to); strain_tol ()
    landing tolerance (strain)."""
    target: jax.Array
    active: jax.Array
    gain: jax.Array
    v_lim: jax.Array
    alpha: jax.Array
    gain_every: jax.Array
    calm_every: jax.Array
    strain_on: jax.Array
    strain_target: jax.Array
    length0: jax.Array
    rate: jax.Array
    schedule: jax.Array
    stage: jax.Array
    step_stage: jax.Array
    strain_tol: jax.Array


def make_control(walls, target=0.0, active=False, v_lim=1.0, alpha=0.5, gain_every=25,
                 calm_every=0, dtype=jnp.float64) -> Control:
    d = n_directions(walls)
    tgt = np.broadcast_to(np.asarray(target, float), (d,))
    act = np.broadcast_to(np.asarray(active, bool), (d,))
    if np.any(act & ~(tgt > 0)):
        raise V.ConfigError(f"servo.target: the pressure of an active servo must be > 0 Pa; got {tgt}")
    V.check_positive("servo.v_lim", v_lim)
    V.check_range("servo.alpha", alpha, 0.0, 1.0, lo_open=True)
    V.check_int("servo.gain_every", gain_every, lo=1)
    V.check_int("calm_every", calm_every, lo=0)
    a = lambda v: jnp.asarray(v, dtype)
    return Control(a(tgt), jnp.asarray(act), jnp.zeros((d,), dtype), a(v_lim), a(alpha),
                   jnp.asarray(gain_every, jnp.int32), jnp.asarray(calm_every, jnp.int32),
                   jnp.zeros((d,), bool), jnp.zeros((d,), dtype),
                   direction_lengths(walls).astype(dtype), a(0.0), jnp.zeros((1,), dtype),
                   jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), a(0.0))


def servo_update(control: Control, walls, dt, step):
    """(control with refreshed gain, walls with servo velocities) after a force evaluation."""
    p, kn, area = servo_state(walls)
    touching = kn > 0
    fresh = control.alpha * area / (jnp.where(touching, kn, 1.0) * dt)
    refresh = (step % control.gain_every == 0) | (control.gain <= 0)
    gain = jnp.where(refresh, jnp.where(touching, fresh, 0.0), control.gain)
    v = jnp.where(touching & (gain > 0),
                  jnp.clip(gain * (p - control.target), -control.v_lim, control.v_lim),
                  -control.v_lim)
    L0 = control.length0
    lengths = direction_lengths(walls)
    # the stage the step just ran in; on landing, the next target of the schedule
    landed = strain_landed(control, walls) & jnp.any(control.strain_on)
    last = control.schedule.shape[0] - 1
    advance = landed & (control.stage < last)
    stage = jnp.where(advance, control.stage + 1, control.stage)
    target = jnp.where(control.strain_on & advance, control.schedule[stage], control.strain_target)
    control = control.replace(step_stage=control.stage, stage=stage, strain_target=target)
    v_load = 0.5 * control.rate * L0
    v_strain = jnp.clip((L0 * (1.0 + target) - lengths) / (2.0 * dt), -v_load, v_load)
    v = jnp.where(control.strain_on, v_strain, v)
    moving = control.active | control.strain_on
    if vessel_kind(walls) == BOX:
        v_planes = jnp.repeat(v, 2)
        on = jnp.repeat(moving, 2)
        vel = jnp.where(on[:, None], -v_planes[:, None] * walls.normal, walls.velocity)
        walls = walls.replace(velocity=vel)
    else:
        vel = jnp.where(moving[1], -v[1] * walls.normal, walls.velocity)
        radial = jnp.where(moving[0], v[0], walls.radial_velocity[0])
        walls = walls.replace(velocity=vel, radial_velocity=walls.radial_velocity.at[0].set(radial))
    return control.replace(gain=gain), walls


def calm(control: Control, bodies, step):
    """(bodies, kinetic energy removed): free velocities zeroed on calming steps."""
    on = (control.calm_every > 0) & (step % jnp.maximum(control.calm_every, 1) == 0)
    free_t, free_r = ~bodies.fixed[:, :3], ~bodies.fixed[:, 3:]
    v = jnp.where(on & free_t, 0.0, bodies.velocity)
    w = jnp.where(on & free_r, 0.0, bodies.omega)
    removed = 0.5 * (jnp.sum(bodies.mass[:, None] * (bodies.velocity**2 - v**2))
                     + jnp.sum(bodies.inertia[:, None] * (bodies.omega**2 - w**2)))
    return bodies.replace(velocity=v, omega=w), removed


def apply_controls(system):
    """Servo and calming on a System that has just completed a step."""
    c = system.control
    b, removed = calm(c, system.bodies, system.step)
    c, walls = servo_update(c, system.walls, system.dt_prev, system.step)
    e = system.energy
    return system.replace(bodies=b, walls=walls, control=c,
                          energy=e.replace(damping=e.damping + removed))


def direction_strain(control, walls):
    """(D,) engineering strain of each direction from its reference length (tension +)."""
    return direction_lengths(walls) / control.length0 - 1.0


def control_strain(system):
    return direction_strain(system.control, system.walls)


def strain_landed(control, walls):
    """Every strain-controlled direction within strain_tol of its target (True if none)."""
    err = jnp.abs(direction_strain(control, walls) - control.strain_target)
    return jnp.all(jnp.where(control.strain_on, err <= control.strain_tol, True))


def servo_error(system):
    """max_d |P_d - target_d| / target_d over the active directions (0 if none is active)."""
    c = system.control
    p = servo_state(system.walls)[0]
    err = jnp.abs(p - c.target) / jnp.where(c.target > 0, c.target, 1.0)
    return jnp.max(jnp.where(c.active, err, 0.0))
