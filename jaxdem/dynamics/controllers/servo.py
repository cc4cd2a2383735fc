"""Wall servo [docs/model.md §6.1; SRC ft.fis `_mvsActive, _mvsGainCompute,
_mvsEnforceVlimit`]. Per direction d (a wall pair, or the cylinder wall):
    G_d = alpha A_d / (sum_k_n,d dt)      recomputed every `gain_every` steps
    v_d = clip(G_d (P_d - P_target,d), -v_lim, v_lim);  v_d = -v_lim while sum_k_n,d = 0
and each wall of an active direction moves outward at v_d (P above target opens the vessel).
Target, v_lim and the on/off switches are traced: they can differ between members of a
vmapped batch and change without recompiling.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies.vessel import BOX, n_directions, servo_state, vessel_kind
from jaxdem.dynamics.controllers.base import Controller
from jaxdem.tree import pytree


@pytree
class ServoState:
    """target (D,) Pa; active (D,) bool; gain (D,) m/(s Pa), 0 = to be computed;
    v_lim () m/s; alpha () gain factor; gain_every () int32 steps."""
    target: jax.Array
    active: jax.Array
    gain: jax.Array
    v_lim: jax.Array
    alpha: jax.Array
    gain_every: jax.Array


def init(walls, target=0.0, active=False, v_lim=1.0, alpha=0.5, gain_every=25,
         dtype=jnp.float64) -> ServoState:
    d = n_directions(walls)
    tgt = np.broadcast_to(np.asarray(target, float), (d,))
    act = np.broadcast_to(np.asarray(active, bool), (d,))
    if np.any(act & ~(tgt > 0)):
        raise V.ConfigError(f"servo.target: the pressure of an active servo must be > 0 Pa; got {tgt}")
    V.check_positive("servo.v_lim", v_lim)
    V.check_range("servo.alpha", alpha, 0.0, 1.0, lo_open=True)
    V.check_int("servo.gain_every", gain_every, lo=1)
    a = lambda v: jnp.asarray(v, dtype)
    return ServoState(a(tgt), jnp.asarray(act), jnp.zeros((d,), dtype), a(v_lim), a(alpha),
                      jnp.asarray(gain_every, jnp.int32))


def set_wall_speeds(walls, on, v):
    """Walls of the directions `on` (D,) moving outward at v (D,); the others unchanged."""
    if vessel_kind(walls) == BOX:
        vel = jnp.where(jnp.repeat(on, 2)[:, None], -jnp.repeat(v, 2)[:, None] * walls.normal,
                        walls.velocity)
        return walls.replace(velocity=vel)
    vel = jnp.where(on[1], -v[1] * walls.normal, walls.velocity)
    radial = jnp.where(on[0], v[0], walls.radial_velocity[0])
    return walls.replace(velocity=vel, radial_velocity=walls.radial_velocity.at[0].set(radial))


def apply(state: ServoState, system):
    """Refreshed gain; the active directions' walls at their servo speed."""
    walls, dt, step = system.walls, system.dt_prev, system.step
    p, kn, area = servo_state(walls)
    touching = kn > 0
    fresh = state.alpha * area / (jnp.where(touching, kn, 1.0) * dt)
    refresh = (step % state.gain_every == 0) | (state.gain <= 0)
    gain = jnp.where(refresh, jnp.where(touching, fresh, 0.0), state.gain)
    v = jnp.where(touching & (gain > 0),
                  jnp.clip(gain * (p - state.target), -state.v_lim, state.v_lim),
                  -state.v_lim)
    return state.replace(gain=gain), system.replace(walls=set_wall_speeds(walls, state.active, v))


def check(state: ServoState, walls):
    if state.target.shape != (n_directions(walls),):
        raise V.ConfigError(f"control['servo']: {state.target.shape[0]} servo directions for a "
                            f"vessel with {n_directions(walls)}")


def servo_error(system):
    """max_d |P_d - target_d| / target_d over the active directions (0 if none is active)."""
    c = system.control["servo"]
    p = servo_state(system.walls)[0]
    err = jnp.abs(p - c.target) / jnp.where(c.target > 0, c.target, 1.0)
    return jnp.max(jnp.where(c.active, err, 0.0))


CONTROLLER = Controller(init=init, apply=apply, check=check)
