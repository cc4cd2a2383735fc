"""Strain-controlled platens [docs/model.md §7, SRC ct.fis `ctLoadingPhase`]. A direction
under strain control moves its wall pair toward the target engineering strain eps_t
(tension +) of its reference length L0, at most at the loading speed 1/2 rate L0 per wall:
    v_d = clip((L0 (1 + eps_t) - L) / (2 dt), -1/2 rate L0, +1/2 rate L0)
so a stage lands on its target strain (no overshoot). A schedule of targets (the stages of a
triaxial test) advances on the device: once every strain-controlled direction is within
strain_tol of its target, the next target applies from the next step, so each member of a
batch runs its own stages without waiting for the host; after the last one the platens hold.
Listed after the servo, the platens override it in the strain-controlled directions.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.bodies.vessel import direction_lengths, n_directions
from jaxdem.dynamics.controllers.base import Controller
from jaxdem.dynamics.controllers.servo import set_wall_speeds
from jaxdem.tree import pytree


@pytree
class PlatensState:
    """strain_on (D,) bool strain-controlled directions; strain_target (D,) engineering
    strain, tension +; length0 (D,) m reference lengths; rate () 1/s loading strain rate;
    schedule (S,) the successive targets of the strain-controlled directions; stage () int32
    index of the present one; step_stage () the stage the last step ran in (what a record of
    that step belongs to); strain_tol () landing tolerance (strain)."""
    strain_on: jax.Array
    strain_target: jax.Array
    length0: jax.Array
    rate: jax.Array
    schedule: jax.Array
    stage: jax.Array
    step_stage: jax.Array
    strain_tol: jax.Array


def init(walls, dtype=jnp.float64) -> PlatensState:
    """Off (no strain-controlled direction); reference lengths = the vessel's present ones."""
    d = n_directions(walls)
    a = lambda v: jnp.asarray(v, dtype)
    return PlatensState(jnp.zeros((d,), bool), jnp.zeros((d,), dtype),
                        direction_lengths(walls).astype(dtype), a(0.0), jnp.zeros((1,), dtype),
                        jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), a(0.0))


def direction_strain(state: PlatensState, walls):
    """(D,) engineering strain of each direction from its reference length (tension +)."""
    return direction_lengths(walls) / state.length0 - 1.0


def control_strain(system):
    return direction_strain(system.control["platens"], system.walls)


def strain_landed(state: PlatensState, walls):
    """Every strain-controlled direction within strain_tol of its target (True if none)."""
    err = jnp.abs(direction_strain(state, walls) - state.strain_target)
    return jnp.all(jnp.where(state.strain_on, err <= state.strain_tol, True))


def apply(state: PlatensState, system):
    """The next stage on landing; the strain-controlled directions' walls at their speed."""
    walls, dt = system.walls, system.dt_prev
    landed = strain_landed(state, walls) & jnp.any(state.strain_on)
    last = state.schedule.shape[0] - 1
    advance = landed & (state.stage < last)
    stage = jnp.where(advance, state.stage + 1, state.stage)
    target = jnp.where(state.strain_on & advance, state.schedule[stage], state.strain_target)
    state = state.replace(step_stage=state.stage, stage=stage, strain_target=target)
    L0 = state.length0
    v_load = 0.5 * state.rate * L0
    v = jnp.clip((L0 * (1.0 + target) - direction_lengths(walls)) / (2.0 * dt), -v_load, v_load)
    return state, system.replace(walls=set_wall_speeds(walls, state.strain_on, v))


def check(state: PlatensState, walls):
    if state.length0.shape != (n_directions(walls),):
        raise V.ConfigError(f"control['platens']: {state.length0.shape[0]} directions for a "
                            f"vessel with {n_directions(walls)}")


CONTROLLER = Controller(init=init, apply=apply, check=check)
