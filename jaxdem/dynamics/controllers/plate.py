"""Force-controlled plate: one plane wall moved along its normal so that the normal force
the bodies push on it tracks a target F_t (a load cell under a press, a drop weight held
at constant force). Per step, with F the push and k_n the plate's contact stiffness:
    v = clip(alpha (F - F_t) / (k_n dt), -v_lim, v_lim);   v = -v_lim while k_n = 0
and the plate moves outward (against its normal) at v: above the target it backs off,
below it advances. alpha in (0, 1] is the fraction of the force error removed per step
in quasi-static contact. Target, speed limit and gain are traced leaves.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.dynamics.controllers.base import Controller
from jaxdem.tree import pytree


@pytree
class PlateState:
    """plane () int32 the driven plane wall; target () N compressive force; v_lim () m/s;
    alpha () fraction of the force error removed per step."""
    plane: jax.Array
    target: jax.Array
    v_lim: jax.Array
    alpha: jax.Array


def init(walls, plane=0, target=1.0, v_lim=0.1, alpha=0.5, dtype=jnp.float64) -> PlateState:
    V.check_int("plate.plane", plane, lo=0, hi=walls.n_planes - 1)
    V.check_positive("plate.target", target)
    V.check_positive("plate.v_lim", v_lim)
    V.check_range("plate.alpha", alpha, 0.0, 1.0, lo_open=True)
    a = lambda v: jnp.asarray(v, dtype)
    return PlateState(jnp.asarray(plane, jnp.int32), a(target), a(v_lim), a(alpha))


def push(state: PlateState, walls):
    """The compressive normal force of the bodies on the plate (N)."""
    return -jnp.dot(walls.plane_force[state.plane], walls.normal[state.plane])


def apply(state: PlateState, system):
    w, dt = system.walls, system.dt_prev
    kn = w.plane_kn[state.plane]
    touching = kn > 0
    v = jnp.where(touching,
                  jnp.clip(state.alpha * (push(state, w) - state.target)
                           / (jnp.where(touching, kn, 1.0) * dt), -state.v_lim, state.v_lim),
                  -state.v_lim)
    vel = w.velocity.at[state.plane].set(-v * w.normal[state.plane])
    return state, system.replace(walls=w.replace(velocity=vel))


CONTROLLER = Controller(init=init, apply=apply)
