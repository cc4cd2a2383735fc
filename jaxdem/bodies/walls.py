"""Analytic walls: finite planar rectangles and finite cylinders, each with a prescribed velocity.

Planes face the bodies along their unit `normal`; a ball is in contact when its centre lies
within the rectangle's extent (|u|, |v| <= half extents) and its signed distance to the
plane is below its radius. Cylinders hold bodies inside; `radial_velocity` opens (+) or
closes (-) the radius. The walls' contact properties (linear law: E*, kappa*, mu) are
traced leaves so they can be differentiated or vmapped.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.tree import pytree
from jaxdem import validation as V


@pytree
class Walls:
    """Planes (P of them): point, normal, axis_u, axis_v (P,3); half_u, half_v (P,);
    velocity (P,3). Cylinders (C): center, axis (C,3); radius, half_height (C,);
    velocity (C,3); radial_velocity (C,). Contact properties per wall: plane_emod,
    plane_krat, plane_fric (P,), cyl_emod, cyl_krat, cyl_fric (C,). Outputs of the last
    force evaluation: plane_force, cyl_force (force by the bodies on the wall, (P,3)/(C,3)),
    plane_kn, cyl_kn (sum of contact normal stiffness), cyl_radial (sum of outward radial
    force on the cylinder).
    """
    point: jax.Array
    normal: jax.Array
    axis_u: jax.Array
    axis_v: jax.Array
    half_u: jax.Array
    half_v: jax.Array
    velocity: jax.Array
    plane_emod: jax.Array
    plane_krat: jax.Array
    plane_fric: jax.Array
    center: jax.Array
    axis: jax.Array
    radius: jax.Array
    half_height: jax.Array
    cyl_velocity: jax.Array
    radial_velocity: jax.Array
    cyl_emod: jax.Array
    cyl_krat: jax.Array
    cyl_fric: jax.Array
    plane_force: jax.Array
    plane_kn: jax.Array
    cyl_force: jax.Array
    cyl_radial: jax.Array
    cyl_kn: jax.Array

    @property
    def n_planes(self) -> int:
        return self.point.shape[-2]

    @property
    def n_cylinders(self) -> int:
        return self.center.shape[-2]

    def plane_stress(self):
        """Normal stress on each plane, tension positive (Pa): F_wall . n / area."""
        area = 4.0 * self.half_u * self.half_v
        return jnp.sum(self.plane_force * self.normal, -1) / area

    def cylinder_stress(self):
        """Radial stress on each cylinder, tension positive (Pa)."""
        area = 2.0 * jnp.pi * self.radius * 2.0 * self.half_height
        return -self.cyl_radial / area


def _unit(name, v):
    v = V.check_finite(name, v)
    nrm = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(nrm == 0):
        raise V.ConfigError(f"{name} must be non-zero vectors")
    return v / nrm


def _perp_axes(n):
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(n, a)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(n, u)


def make_walls(planes=(), cylinders=(), dtype=jnp.float64) -> Walls:
    """planes: dicts with point, normal, half_u, half_v, [axis_u], [velocity], emod, krat, fric.
    cylinders: dicts with center, axis, radius, half_height, [velocity], [radial_velocity],
    emod, krat, fric. Checks ranges and that no two walls overlap."""
    P, C = len(planes), len(cylinders)

    def col(items, key, default=None, width=None):
        vals = []
        for k, it in enumerate(items):
            if key not in it and default is None:
                raise V.ConfigError(f"wall {k}: missing field '{key}'")
            vals.append(it.get(key, default))
        shape = (len(items),) if width is None else (len(items), width)
        return np.asarray(vals, float).reshape(shape)

    point = V.check_finite("plane.point", col(planes, "point", width=3))
    normal = _unit("plane.normal", col(planes, "normal", width=3)) if P else np.zeros((0, 3))
    if P:
        u_auto, _ = _perp_axes(normal)
        u = np.stack([np.asarray(p["axis_u"], float) if "axis_u" in p else u_auto[k]
                      for k, p in enumerate(planes)])
        u = u - np.sum(u * normal, -1, keepdims=True) * normal
        u = _unit("plane.axis_u (must not be parallel to the normal)", u)
        v = np.cross(normal, u)
    else:
        u = v = np.zeros((0, 3))
    half_u = V.check_positive("plane.half_u", col(planes, "half_u"))
    half_v = V.check_positive("plane.half_v", col(planes, "half_v"))
    pvel = V.check_finite("plane.velocity", col(planes, "velocity", (0.0, 0.0, 0.0), 3))
    p_e = V.check_nonnegative("plane.emod", col(planes, "emod"))
    p_k = V.check_nonnegative("plane.krat", col(planes, "krat", 0.0))
    p_f = V.check_nonnegative("plane.fric", col(planes, "fric", 0.0))

    center = V.check_finite("cylinder.center", col(cylinders, "center", width=3))
    axis = _unit("cylinder.axis", col(cylinders, "axis", width=3)) if C else np.zeros((0, 3))
    radius = V.check_positive("cylinder.radius", col(cylinders, "radius"))
    hh = V.check_positive("cylinder.half_height", col(cylinders, "half_height"))
    cvel = V.check_finite("cylinder.velocity", col(cylinders, "velocity", (0.0, 0.0, 0.0), 3))
    cvr = V.check_finite("cylinder.radial_velocity", col(cylinders, "radial_velocity", 0.0))
    c_e = V.check_nonnegative("cylinder.emod", col(cylinders, "emod"))
    c_k = V.check_nonnegative("cylinder.krat", col(cylinders, "krat", 0.0))
    c_f = V.check_nonnegative("cylinder.fric", col(cylinders, "fric", 0.0))

    _check_no_overlap(point, normal, u, v, half_u, half_v)
    f = lambda a: jnp.asarray(a, dtype)
    return Walls(point=f(point), normal=f(normal), axis_u=f(u), axis_v=f(v), half_u=f(half_u),
                 half_v=f(half_v), velocity=f(pvel), plane_emod=f(p_e), plane_krat=f(p_k),
                 plane_fric=f(p_f), center=f(center), axis=f(axis), radius=f(radius),
                 half_height=f(hh), cyl_velocity=f(cvel), radial_velocity=f(cvr), cyl_emod=f(c_e),
                 cyl_krat=f(c_k), cyl_fric=f(c_f), plane_force=jnp.zeros((P, 3), dtype),
                 plane_kn=jnp.zeros((P,), dtype), cyl_force=jnp.zeros((C, 3), dtype),
                 cyl_radial=jnp.zeros((C,), dtype), cyl_kn=jnp.zeros((C,), dtype))


def _check_no_overlap(point, normal, u, v, hu, hv):
    """Two parallel planes that face each other need room between them; two coplanar
    planes with the same facing must not share area (a duplicated wall doubles the force)."""
    for a in range(len(point)):
        for b in range(a + 1, len(point)):
            c = float(normal[a] @ normal[b])
            if abs(abs(c) - 1.0) > 1e-9:
                continue
            sep = float((point[b] - point[a]) @ normal[a])
            d = point[b] - point[a]
            du, dv = abs(float(d @ u[a])), abs(float(d @ v[a]))
            shares = du < hu[a] + max(hu[b], hv[b]) and dv < hv[a] + max(hu[b], hv[b])
            if c < 0 and sep <= 0 and shares:
                raise V.ConfigError(
                    f"walls overlap: planes {a} and {b} face each other with separation {sep:.6g} m "
                    "(must be > 0)")
            if c > 0 and abs(sep) < 1e-12 and shares:
                raise V.ConfigError(f"walls overlap: planes {a} and {b} are coplanar and share area")


def no_walls(dtype=jnp.float64) -> Walls:
    return make_walls((), (), dtype)


def box_walls(lo, hi, emod, krat=0.0, fric=0.0, oversize=1.2, dtype=jnp.float64) -> Walls:
    """Six inward-facing planes of the box [lo, hi], each `oversize` times the face size
    (PFC makes vessel walls 1.2x oversize so corners stay closed as walls move)."""
    lo = V.check_finite("box.lo", lo)
    hi = V.check_finite("box.hi", hi)
    if np.any(hi <= lo):
        raise V.ConfigError(f"box: hi must exceed lo on every axis; got lo={lo}, hi={hi}")
    V.check_range("box.oversize", oversize, lo=1.0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    planes = []
    for ax in range(3):
        a1, a2 = (ax + 1) % 3, (ax + 2) % 3
        for side, sgn in ((lo, 1.0), (hi, -1.0)):
            p = mid.copy()
            p[ax] = side[ax]
            n = np.zeros(3)
            n[ax] = sgn
            eu = np.zeros(3)
            eu[a1] = 1.0
            # axis_v = n x u; sizes follow the axes it ends up on
            ev = np.cross(n, eu)
            planes.append(dict(point=p, normal=n, axis_u=eu, half_u=oversize * half[a1],
                               half_v=oversize * half[int(np.argmax(np.abs(ev)))], emod=emod,
                               krat=krat, fric=fric))
    return make_walls(planes, (), dtype)


def cylinder_vessel(center, radius, height, emod, krat=0.0, fric=0.0, oversize=1.2,
                    dtype=jnp.float64) -> Walls:
    """A vertical (z) cylinder plus two platens, as PFC's cylindrical vessel."""
    c = V.check_finite("cylinder.center", center)
    V.check_positive("cylinder.radius", radius)
    V.check_positive("cylinder.height", height)
    h2 = 0.5 * height
    planes = [dict(point=c + [0, 0, -h2], normal=[0, 0, 1.0], axis_u=[1.0, 0, 0],
                   half_u=oversize * radius, half_v=oversize * radius, emod=emod, krat=krat, fric=fric),
              dict(point=c + [0, 0, h2], normal=[0, 0, -1.0], axis_u=[1.0, 0, 0],
                   half_u=oversize * radius, half_v=oversize * radius, emod=emod, krat=krat, fric=fric)]
    cyl = [dict(center=c, axis=[0, 0, 1.0], radius=radius, half_height=oversize * h2, emod=emod,
                krat=krat, fric=fric)]
    return make_walls(planes, cyl, dtype)


# -- which bodies can reach a wall (the per-step wall kernels evaluate only those) ---------

def wall_offsets(w: Walls):
    """Where the walls stand, for the rebuild guard: (plane offsets point . normal (P,),
    cylinder centres (C,3), cylinder radii (C,)). Walls only translate (and cylinders change
    radius), so these say how far each has moved."""
    return (jnp.sum(w.point * w.normal, -1), w.center, w.radius)


def wall_travel(w: Walls, ref):
    """Largest distance any wall surface has moved since `ref` = wall_offsets(then) (m)."""
    off, center, radius = wall_offsets(w)
    t = jnp.zeros((), w.point.dtype)
    if w.n_planes:
        t = jnp.maximum(t, jnp.max(jnp.abs(off - ref[0])))
    if w.n_cylinders:
        shift = jnp.sqrt(jnp.sum((center - ref[1]) ** 2, -1))
        t = jnp.maximum(t, jnp.max(shift + jnp.abs(radius - ref[2])))
    return t


def min_wall_gap(x, r, w: Walls):
    """(N,) the smallest surface gap of each ball to any wall (m; negative in contact or
    behind a wall), from the walls' unbounded surfaces: a ball beyond a wall's extent gets
    a gap too small, never too large, so a selection by it misses nobody."""
    gap = jnp.full(r.shape, jnp.inf, x.dtype)
    if w.n_planes:
        s = jnp.sum((x[:, None, :] - w.point[None]) * w.normal[None], -1)
        gap = jnp.minimum(gap, jnp.min(s - r[:, None], 1))
    if w.n_cylinders:
        rel = x[:, None, :] - w.center[None]
        z = jnp.sum(rel * w.axis[None], -1)
        rr = jnp.sqrt(jnp.sum((rel - z[..., None] * w.axis[None]) ** 2, -1))
        gap = jnp.minimum(gap, jnp.min(w.radius[None] - rr - r[:, None], 1))
    return gap
