r"""Central-difference (leapfrog / velocity-Verlet) motion with PFC local or viscous damping.

PFC cycle order: velocities and positions from the forces of the previous cycle, then the
contact forces at the new positions. Local damping [SRC, docs/model.md §5.1], per body and per
translational *and* rotational component k:

.. math:: F^d_k = -\alpha\,|F_k|\,\mathrm{sign}(v_k)

A free 1-dof oscillator loses amplitude by :math:`\sqrt{(1-\alpha)/(1+\alpha)}` per half cycle.
Its sign(v) makes the damped trajectory non-differentiable in practice: tangents through
many steps grow without bound (docs/model.md §5.1a). Viscous damping, the smooth option
for differentiating through a run (Scene.viscous_damping), uses the same per-body number as
a critical-damping ratio zeta:

.. math:: F^d = -2\zeta\sqrt{m\,k_t}\,v, \qquad M^d = -2\zeta\sqrt{I\,k_r}\,\omega

with k_t, k_r the body's translational / rotational stiffness sums of the last force
evaluation (System.stiffness; they count the contacts the timestep counts, touching or
within its near gap), so each body's own mode is damped at the ratio zeta whatever the
stiffness; a body with zero stiffness sums is undamped.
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


def _sqrt_pos(x):
    """sqrt(x) for x > 0, else 0, with a finite derivative everywhere (x = 0: no contact)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def viscous_damping(b, stiffness):
    """(force, moment) of viscous damping at the stored velocities (module docstring)."""
    c_t = 2.0 * b.damping * _sqrt_pos(b.mass * stiffness[:, 0])
    c_r = 2.0 * b.damping * _sqrt_pos(b.inertia * stiffness[:, 1])
    return -c_t[:, None] * b.velocity, -c_r[:, None] * b.omega


DAMPING_MODES = ("none", "local", "viscous")


def damping_forces(mode, b, stiffness=None):
    """(force, moment) of the scene's damping (mode: none | local | viscous) on bodies b,
    from its stored resultants b.force / b.moment and velocities."""
    if mode == "local":
        with jax.named_scope("local_damping"):
            return local_damping(b.force, b.velocity, b.damping), local_damping(
                b.moment, b.omega, b.damping)
    if mode == "viscous":
        with jax.named_scope("viscous_damping"):
            return viscous_damping(b, stiffness)
    return jnp.zeros_like(b.force), jnp.zeros_like(b.moment)


def advance_motion(b, dt, damping="none", kick=None, stiffness=None):
    """One leapfrog update from the stored resultants: v += a * kick, x += v * dt, where
    kick = (dt_prev + dt)/2 keeps the staggered scheme second order when dt varies (equal to
    dt for a fixed step). damping: a DAMPING_MODES entry (stiffness (N,2) needed for
    'viscous'; True / False read as local / none). Returns (bodies, v_mid, w_mid, damping work dissipated, constraint
    power): v_mid is the velocity at the integer time (for energies), the constraint power
    that of the prescribed-dof reactions."""
    kick = dt if kick is None else kick
    f, m = b.force, b.moment
    if isinstance(damping, bool):
        damping = "local" if damping else "none"
    fd, md = damping_forces(damping, b, stiffness)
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
