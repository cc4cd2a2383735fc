"""Stable timestep from current masses and contact stiffnesses [SRC + PROP, docs/model.md §5.2].

Per body: dt_i = min(sqrt(m_i / sum k_tran), sqrt(I_i / sum k_rot)) with the tangent
stiffnesses of the contacts acting on it (Hertz: 1.5 h_n delta^1/2 and k_s); dt =
safety * min_i dt_i. Bodies with every dof fixed do not count. A kinematic bound keeps a
body from moving more than `kinematic` * R_min in one step, by its velocity
(dt <= k R_min / v_max) or by its acceleration from rest (dt <= sqrt(k R_min / a_max)),
and no body crosses more than a quarter of the neighbor skin per step.
"""
from __future__ import annotations

import jax.numpy as jnp


def stiffness_timestep(bodies, stiffness):
    moving = ~jnp.all(bodies.fixed, axis=1)
    k_t, k_r = stiffness[:, 0], stiffness[:, 1]
    big = jnp.asarray(jnp.finfo(bodies.mass.dtype).max, bodies.mass.dtype)
    dt_t = jnp.where(moving & (k_t > 0), jnp.sqrt(bodies.mass / jnp.where(k_t > 0, k_t, 1.0)), big)
    dt_r = jnp.where(moving & (k_r > 0), jnp.sqrt(bodies.inertia / jnp.where(k_r > 0, k_r, 1.0)), big)
    return jnp.minimum(jnp.min(dt_t), jnp.min(dt_r))


def auto_timestep(policy, bodies, stiffness, wall_speed=0.0, skin=None):
    dt = policy.safety * stiffness_timestep(bodies, stiffness)
    free = ~jnp.all(bodies.fixed[:, :3], axis=1)
    vmax = jnp.max(jnp.linalg.norm(bodies.velocity, axis=-1)) + wall_speed
    amax = jnp.max(jnp.where(free, jnp.linalg.norm(bodies.force, axis=-1) / bodies.mass, 0.0))
    reach = policy.kinematic * jnp.min(bodies.radius)
    dt_v = jnp.where(vmax > 0, reach / jnp.where(vmax > 0, vmax, 1.0), policy.dt_max)
    dt_a = jnp.where(amax > 0, jnp.sqrt(reach / jnp.where(amax > 0, amax, 1.0)), policy.dt_max)
    dt = jnp.minimum(jnp.minimum(dt, jnp.minimum(dt_v, dt_a)), policy.dt_max)
    if skin is not None:    # no body crosses more than a quarter of the skin in one step
        vb = jnp.max(jnp.linalg.norm(bodies.velocity, axis=-1))
        dt = jnp.minimum(dt, jnp.where(vb > 0, 0.25 * skin / jnp.where(vb > 0, vb, 1.0), dt))
    return dt.astype(bodies.mass.dtype)


def scale_group_mass(system, group, factor):
    """[PROP, docs/model.md §5.3] mass and rotational inertia of the bodies of `group` times
    `factor` (the others keep theirs): density scaling of light bodies that would otherwise set
    the timestep (the grid balls), for quasi-static procedures only."""
    b = system.bodies
    f = jnp.where(b.group == group, factor, 1.0).astype(b.mass.dtype)
    return system.replace(bodies=b.replace(mass=b.mass * f, inertia=b.inertia * f))
