r"""Central-difference (leapfrog / velocity-Verlet) motion with PFC local damping.

PFC cycle order: velocities and positions from the forces of the previous cycle, then the
contact forces at the new positions. Local damping [SRC, physics.md §5.1], per body and per
translational *and* rotational component k:

.. math:: F^d_k = -\alpha\,|F_k|\,\mathrm{sign}(v_k)

A free 1-dof oscillator loses amplitude by :math:`\sqrt{(1-\alpha)/(1+\alpha)}` per half cycle.
Fixed dofs take their prescribed velocity. Orientation is integrated with the exact
rotation of angle |w| dt (unit quaternion).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.contacts.geometry import safe_norm


def quat_mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], -1)


def rotation_quat(rotvec):
    ang = safe_norm(rotvec)
    axis = rotvec / jnp.where(ang > 0, ang, 1.0)[..., None]
    return jnp.concatenate([jnp.cos(0.5 * ang)[..., None], jnp.sin(0.5 * ang)[..., None] * axis], -1)


def local_damping(f, v, alpha):
    return -alpha[:, None] * jnp.abs(f) * jnp.sign(v)


def advance_motion(b, dt, damping: bool, kick=None):
    """One leapfrog update from the stored resultants: v += a * kick, x += v * dt, where
    kick = (dt_prev + dt)/2 keeps the staggered scheme second order when dt varies (equal to
    dt for a fixed step). Returns (bodies, v_mid, w_mid, damping work dissipated, constraint
    power): v_mid is the velocity at the integer time (for energies), the constraint power
    that of the prescribed-dof reactions."""
    kick = dt if kick is None else kick
    f, m = b.force, b.moment
    if damping:
        with jax.named_scope("local_damping"):
            fd = local_damping(f, b.velocity, b.damping)
            md = local_damping(m, b.omega, b.damping)
    else:
        fd = jnp.zeros_like(f)
        md = jnp.zeros_like(m)
    v = b.velocity + (f + fd) / b.mass[:, None] * kick
    w = b.omega + (m + md) / b.inertia[:, None] * kick
    fix_t, fix_r = b.fixed[:, :3], b.fixed[:, 3:]
    v = jnp.where(fix_t, b.prescribed[:, :3], v)
    w = jnp.where(fix_r, b.prescribed[:, 3:], w)
    v_mid = 0.5 * (v + b.velocity)
    w_mid = 0.5 * (w + b.omega)
    free_t, free_r = ~fix_t, ~fix_r
    dissipated = -kick * (jnp.sum(jnp.where(free_t, fd * v_mid, 0.0)) +
                        jnp.sum(jnp.where(free_r, md * w_mid, 0.0)))
    # reaction that holds a prescribed dof: R = -F (it cancels the resultant)
    constraint_power = -(jnp.sum(jnp.where(fix_t, f * v_mid, 0.0)) +
                         jnp.sum(jnp.where(fix_r, m * w_mid, 0.0)))
    q = quat_mul(rotation_quat(w * dt), b.orientation)
    q = q / safe_norm(q, keepdims=True)
    b = b.replace(position=b.position + v * dt, velocity=v, omega=w, orientation=q)
    return b, v_mid, w_mid, dissipated, constraint_power


def kinetic_energy(b, v, w):
    return 0.5 * (jnp.sum(b.mass[:, None] * v**2) + jnp.sum(b.inertia[:, None] * w**2))
