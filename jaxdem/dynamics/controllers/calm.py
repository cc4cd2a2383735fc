"""Calming: every free velocity zeroed every `every` steps (0: off) [docs/model.md §6.2].
The kinetic energy removed is booked as damping. While calming is on, grains pushed through
the vessel's walls are expected (genesis deletes them afterwards), so the instability check
lets them go."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.dynamics.controllers.base import Controller
from jaxdem.tree import pytree


@pytree
class CalmState:
    """every () int32 steps between calmings (0: off)."""
    every: jax.Array


def init(walls=None, every=0, dtype=None) -> CalmState:
    V.check_int("calm.every", every, lo=0)
    return CalmState(jnp.asarray(every, jnp.int32))


def apply(state: CalmState, system):
    b, step = system.bodies, system.step
    on = (state.every > 0) & (step % jnp.maximum(state.every, 1) == 0)
    free_t, free_r = ~b.fixed[:, :3], ~b.fixed[:, 3:]
    v = jnp.where(on & free_t, 0.0, b.velocity)
    w = jnp.where(on & free_r, 0.0, b.omega)
    removed = 0.5 * (jnp.sum(b.mass[:, None] * (b.velocity**2 - v**2))
                     + jnp.sum(b.inertia[:, None] * (b.omega**2 - w**2)))
    e = system.energy
    return state, system.replace(bodies=b.replace(velocity=v, omega=w),
                                 energy=e.replace(damping=e.damping + removed))


def expelling(state: CalmState):
    return state.every > 0


CONTROLLER = Controller(init=init, apply=apply, expelling=expelling)
