"""Material vessels: the polyaxial cell (six planes) and the cylindrical cell (cylinder + two
platens), and their wall-based stress and strain [docs/model.md §6.2, SRC ft.fis].

A vessel is an ordinary `Walls` whose layout is recognised from its static shapes:
* box: six planes in `box_walls` order (x-lo, x-hi, y-lo, y-hi, z-lo, z-hi);
* cylinder: two platens (bottom, top) and one cylinder, as `cylinder_vessel` makes them.
Servo directions are (x, y, z) for the box and (r, z) for the cylinder. Pressures are
compression positive (P = -sigma); stresses are tension positive. Areas and lengths are the
*current* ones (walls are 1.2x oversize, so the wall extents are not the specimen's).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V

BOX, CYLINDER = "box", "cylinder"


def vessel_kind(walls) -> str:
    """'box' or 'cylinder' from the wall counts (static); ConfigError for anything else."""
    p, c = walls.n_planes, walls.n_cylinders
    if p == 6 and c == 0:
        return BOX
    if p == 2 and c == 1:
        return CYLINDER
    raise V.ConfigError(f"vessel: need six planes (polyaxial) or two platens and a cylinder; "
                        f"got {p} planes and {c} cylinders")


def n_directions(walls) -> int:
    return 3 if vessel_kind(walls) == BOX else 2


def _separation(walls, a, b):
    return jnp.sum((walls.point[..., b, :] - walls.point[..., a, :]) * walls.normal[..., a, :], -1)


def vessel_lengths(walls):
    """(3,) current specimen extents: (Lx, Ly, Lz) for the box, (D, D, H) for the cylinder."""
    if vessel_kind(walls) == BOX:
        return jnp.stack([_separation(walls, 2 * k, 2 * k + 1) for k in range(3)], -1)
    d = 2.0 * walls.radius[..., 0]
    return jnp.stack([d, d, _separation(walls, 0, 1)], -1)


def direction_lengths(walls):
    """(D,) the specimen length along each servo direction: (Lx, Ly, Lz) for the box,
    (D, H) for the cylinder."""
    L = vessel_lengths(walls)
    return L if vessel_kind(walls) == BOX else L[..., 1:]


def vessel_volume(walls):
    L = vessel_lengths(walls)
    if vessel_kind(walls) == BOX:
        return L[..., 0] * L[..., 1] * L[..., 2]
    return 0.25 * jnp.pi * L[..., 0] ** 2 * L[..., 2]


def _push(walls, k):
    """Compressive normal force of the bodies on plane k (N)."""
    return -jnp.sum(walls.plane_force[..., k, :] * walls.normal[..., k, :], -1)


def servo_state(walls):
    """Per servo direction: (pressure P_d (Pa, compression +), sum of wall contact normal
    stiffness (N/m), servo area A_d (m^2): 2 x one platen's area for a wall pair, the lateral
    area for the cylinder [docs/model.md §6.2])."""
    L = vessel_lengths(walls)
    if vessel_kind(walls) == BOX:
        faces = jnp.stack([L[..., 1] * L[..., 2], L[..., 2] * L[..., 0], L[..., 0] * L[..., 1]], -1)
        push = jnp.stack([_push(walls, 2 * k) + _push(walls, 2 * k + 1) for k in range(3)], -1)
        kn = jnp.stack([walls.plane_kn[..., 2 * k] + walls.plane_kn[..., 2 * k + 1]
                        for k in range(3)], -1)
        return push / (2.0 * faces), kn, 2.0 * faces
    lateral = jnp.pi * L[..., 0] * L[..., 2]
    platen = 0.25 * jnp.pi * L[..., 0] ** 2
    p = jnp.stack([walls.cyl_radial[..., 0] / lateral,
                   (_push(walls, 0) + _push(walls, 1)) / (2.0 * platen)], -1)
    kn = jnp.stack([walls.cyl_kn[..., 0], walls.plane_kn[..., 0] + walls.plane_kn[..., 1]], -1)
    return p, kn, jnp.stack([lateral, 2.0 * platen], -1)


def wall_stress(walls):
    """(3,) wall-based principal stresses (sigma_x, sigma_y, sigma_z), tension positive; the
    cylinder gives (sigma_r, sigma_r, sigma_z)."""
    p = servo_state(walls)[0]
    if vessel_kind(walls) == BOX:
        return -p
    return -jnp.stack([p[..., 0], p[..., 0], p[..., 1]], -1)


def stress_invariants(sigma):
    """(sigma_a, sigma_r, sigma_m, sigma_d) from (3,) principal stresses with z the axis:
    sigma_r = (sigma_x + sigma_y)/2, sigma_m = (sigma_a + 2 sigma_r)/3, sigma_d = sigma_a - sigma_r."""
    sa = sigma[..., 2]
    sr = 0.5 * (sigma[..., 0] + sigma[..., 1])
    return sa, sr, (sa + 2.0 * sr) / 3.0, sa - sr


def wall_strain(walls, lengths0):
    """(3,) engineering strains of the vessel, tension positive: (L - L0) / L0, and the
    volumetric strain (V - V0)/V0 as a 4th entry."""
    L = vessel_lengths(walls)
    L0 = jnp.asarray(lengths0, L.dtype)
    if vessel_kind(walls) == BOX:
        v, v0 = jnp.prod(L, -1), jnp.prod(L0, -1)
    else:
        v, v0 = L[..., 0] ** 2 * L[..., 2], L0[..., 0] ** 2 * L0[..., 2]
    return jnp.concatenate([(L - L0) / L0, ((v - v0) / v0)[..., None]], -1)


def vessel_bounds(walls):
    """Host: (lo (3,), hi (3,)) of the specimen space inside the vessel."""
    L = np.asarray(vessel_lengths(walls))
    if vessel_kind(walls) == BOX:
        pts = np.asarray(walls.point)
        lo = np.array([pts[0, 0], pts[2, 1], pts[4, 2]])
        return lo, lo + L
    c = np.asarray(walls.center)[0]
    z0 = float(np.asarray(walls.point)[0, 2])
    r = 0.5 * L[0]
    return np.array([c[0] - r, c[1] - r, z0]), np.array([c[0] + r, c[1] + r, z0 + L[2]])
