"""Spherical bodies: the dynamic state of every ball in a scene.

Shapes: N bodies; vectors are (N, 3); per-dof arrays are (N, 6) ordered
(x, y, z, rx, ry, rz). Units SI (m, kg, s, Pa).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.tree import pytree
from jaxdem import validation as V

GRAIN = 0
GRID = 1
WALL_GROUP_NAMES = {GRAIN: "grain", GRID: "grid"}


@pytree
class Spheres:
    """Ball state.

    position (N,3), velocity (N,3) and omega (N,3) angular velocity [in a started System the
    leapfrog's half step v(n-1/2) beside x(n); as given to make_system, the full step v(0)
    unless it is told velocity_time='half' (scene.make_system)], orientation (N,4) unit
    quaternion (w,x,y,z), radius (N,), mass (N,), inertia (N,) [2/5 m R^2 for a solid sphere], young (N,), poisson (N,) surface
    properties used by the hill law, group (N,) int (GRAIN, GRID, ...),
    fixed (N,6) bool: the dof's velocity is held at `prescribed` (N,6),
    applied_force (N,3), applied_moment (N,3), damping (N,) local-damping factor.
    force (N,3), moment (N,3): the resultant acting at the current position
    (contact + applied), kept so the next step can use it.
    """
    position: jax.Array
    velocity: jax.Array
    omega: jax.Array
    orientation: jax.Array
    radius: jax.Array
    mass: jax.Array
    inertia: jax.Array
    young: jax.Array
    poisson: jax.Array
    group: jax.Array
    fixed: jax.Array
    prescribed: jax.Array
    applied_force: jax.Array
    applied_moment: jax.Array
    damping: jax.Array
    force: jax.Array
    moment: jax.Array

    @property
    def n(self) -> int:
        return self.position.shape[-2]


def make_spheres(position, radius, density=2650.0, young=29e9, poisson=0.15, velocity=None,
                 omega=None, group=GRAIN, damping=0.0, fixed=None, prescribed=None,
                 applied_force=None, applied_moment=None, dtype=jnp.float64) -> Spheres:
    """Validated constructor. Scalars broadcast to all bodies. velocity / omega: at t = 0
    (full step) by default; scene.make_system's velocity_time says which."""
    pos = V.check_finite("position", position)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise V.ConfigError(f"position must have shape (N, 3); got {pos.shape}")
    n = pos.shape[0]
    if n < 1:
        raise V.ConfigError("position: need at least one body")

    def per_body(name, value, check):
        a = check(name, np.broadcast_to(np.asarray(value, float), (n,)))
        return jnp.asarray(a, dtype)

    def vec(name, value, width=3):
        if value is None:
            return jnp.zeros((n, width), dtype)
        a = V.check_finite(name, np.broadcast_to(np.asarray(value, float), (n, width)))
        return jnp.asarray(a, dtype)

    r = per_body("radius", radius, V.check_positive)
    rho = per_body("density", density, V.check_positive)
    e = per_body("young", young, V.check_positive)
    nu = per_body("poisson", poisson, V.check_poisson)
    alpha = per_body("damping", damping, lambda nm, v: V.check_range(nm, v, 0.0, 1.0, hi_open=True))
    m = 4.0 / 3.0 * jnp.pi * r**3 * rho
    g = np.broadcast_to(np.asarray(group), (n,)).astype(np.int32)
    if fixed is None:
        fix = jnp.zeros((n, 6), bool)
    else:
        fix = jnp.asarray(np.broadcast_to(np.asarray(fixed, bool), (n, 6)))
    quat = jnp.zeros((n, 4), dtype).at[:, 0].set(1.0)
    return Spheres(position=jnp.asarray(pos, dtype), velocity=vec("velocity", velocity),
                   omega=vec("omega", omega), orientation=quat, radius=r, mass=m,
                   inertia=0.4 * m * r**2, young=e, poisson=nu, group=jnp.asarray(g),
                   fixed=fix, prescribed=vec("prescribed", prescribed, 6),
                   applied_force=vec("applied_force", applied_force),
                   applied_moment=vec("applied_moment", applied_moment), damping=alpha,
                   force=jnp.zeros((n, 3), dtype), moment=jnp.zeros((n, 3), dtype))
