r"""Measurement spheres: average stress, porosity and coordination number inside regions.

PFC-style "measure" regions [docs/model.md §6.3; SRC `ft.fis::_mvMakeMeasRegions, mv_mStress,
mv_mPoros`; PFC 6 measure doc, general_components/measure/measure_quantities.html]:

* Stress, tension positive: :math:`\bar\sigma = -\frac1V \sum_c F^{(c)} \otimes L^{(c)}` over
  the contacts whose contact point lies in the region, F the force on piece 2 and
  L = x2 - x1 the branch vector between the two centres. Pair-list contacts and bonds
  (grid bonds are contacts too) both count; walls do not. The raw tensor is returned, not
  symmetrized: it is symmetric at static equilibrium, and its skew part is a check on it.
* Porosity: n = 1 - V_mat / V_reg with
  V_mat = sum_balls V(ball ∩ region) - sum_{contacts in region, overlap > 0} V(ball1 ∩ ball2).
  A ball fully inside contributes its volume, a cut one the ball-region lens, so one lens
  formula covers all balls.
* Coordination number: over the bodies whose centre lies in the region, the mean number of
  active contacts (pair and bond) they take part in.

`groups` (static tuple of group ids, e.g. (GRAIN,)) restricts the counted bodies; a contact
then counts only if both of its bodies are counted. SI units throughout.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contacts.geometry import safe_norm
from jaxdem.dynamics.forces import contact_forces
from jaxdem.tree import pytree
from jaxdem import validation as V


@pytree
class Regions:
    """K measurement spheres: center (K,3) (m), radius (K,) (m)."""
    center: jax.Array
    radius: jax.Array

    @property
    def volume(self):
        return 4.0 / 3.0 * jnp.pi * self.radius**3


@pytree
class RegionMeasure:
    """Per region (K,): stress (K,3,3) Pa, tension positive (raw, not symmetrized);
    porosity (K,); coordination (K,) mean contacts per counted body with centre inside
    (0 where none); n_contacts (K,) active contacts with point inside; n_bodies (K,)
    counted bodies with centre inside."""
    stress: jax.Array
    porosity: jax.Array
    coordination: jax.Array
    n_contacts: jax.Array
    n_bodies: jax.Array


def vessel_regions(lo, hi, dtype=jnp.float64) -> Regions:
    """The three pdPkg spheres of a box vessel [lo, hi] (m): on the axis of the largest
    dimension, radius R_m = 0.4 min(L), centres at the box centre and centre +-(0.4 L_max - R_m)
    along that axis, so together they span 0.8 L_max. AG 120 x 120 x 240 mm: R_m = 48 mm,
    centres at z = -48, 0, +48 mm."""
    lo = V.check_finite("vessel_regions.lo", lo)
    hi = V.check_finite("vessel_regions.hi", hi)
    if lo.shape != (3,) or hi.shape != (3,):
        raise V.ConfigError(f"vessel_regions.lo/hi must have shape (3,); got {lo.shape}, {hi.shape}")
    if np.any(hi <= lo):
        k = int(np.argmax(hi <= lo))
        raise V.ConfigError(f"vessel_regions.hi must exceed vessel_regions.lo on every axis; "
                            f"axis {k}: lo {lo[k]!r}, hi {hi[k]!r}")
    size = hi - lo
    mid = 0.5 * (lo + hi)
    axis = int(np.argmax(size))
    r_m = 0.4 * size.min()
    off = np.zeros(3)
    off[axis] = 0.4 * size[axis] - r_m
    centers = np.stack([mid - off, mid, mid + off])
    return Regions(jnp.asarray(centers, dtype), jnp.full((3,), r_m, dtype))


def lens_volume(r1, r2, d):
    """Volume of the intersection of two spheres of radii r1, r2 at centre distance d
    (broadcasting): 0 for d >= r1 + r2, the smaller sphere for d <= |r1 - r2|, else
    pi (r1+r2-d)^2 (d^2 + 2d(r1+r2) - 3(r1-r2)^2) / (12 d). That form has no cancelling
    differences near tangency, unlike the cap-sum form of docs/model.md §6.3 (same value)."""
    s = r1 + r2
    dr = r1 - r2
    contained = d <= jnp.abs(dr)      # includes d = 0
    disjoint = d >= s
    part = ~contained & ~disjoint
    dd = jnp.where(part, d, 1.0)      # d > |r1 - r2| >= 0 here: no 0/0, clean gradients
    v = jnp.pi * (s - dd) ** 2 * (dd**2 + 2.0 * dd * s - 3.0 * dr**2) / (12.0 * dd)
    small = 4.0 / 3.0 * jnp.pi * jnp.minimum(r1, r2) ** 3
    return jnp.where(contained, small, jnp.where(disjoint, 0.0, v))


def _all_contacts(scene, system):
    """Every pair and bond slot concatenated: (i, j, active, force, point, overlap)."""
    forces = contact_forces(scene, system)
    lists = [forces[i.name] for i in scene.interactions + scene.bonds]
    dtype = system.bodies.position.dtype
    if not lists:
        z = jnp.zeros((0,), jnp.int32)
        return (z, z, jnp.zeros((0,), bool), jnp.zeros((0, 3), dtype),
                jnp.zeros((0, 3), dtype), jnp.zeros((0,), dtype))
    fields = ("i", "j", "valid", "force", "point", "overlap")
    return tuple(jnp.concatenate([getattr(c, f) for c in lists]) for f in fields)


def measure_regions(scene, system, regions: Regions, groups=None) -> RegionMeasure:
    """Stress, porosity and coordination in each region (docs/model.md §6.3). Pure; jit with
    `static_argnums=(0, 3)`; vmap over systems (and/or regions). groups: None (all bodies)
    or a tuple of group ids whose bodies (and the contacts between them) are counted."""
    b = system.bodies
    x, r = b.position, b.radius
    n = b.n
    if groups is None:
        counted = jnp.ones((n,), bool)
    else:
        counted = jnp.isin(b.group, jnp.asarray(tuple(groups), b.group.dtype))
    c, rad = regions.center, regions.radius                          # (K,3), (K,)
    vol = 4.0 / 3.0 * jnp.pi * rad**3

    i, j, active, force, point, overlap = _all_contacts(scene, system)
    use = active & counted[i] & counted[j]
    branch = x[j] - x[i]                                             # L = x2 - x1
    in_reg = safe_norm(point[None] - c[:, None], -1) < rad[:, None]   # (K,P)
    w = (in_reg & use[None]).astype(x.dtype)
    stress = -jnp.einsum("kp,pa,pb->kab", w, force, branch) / vol[:, None, None]

    # solid volume: ball ∩ region for every counted ball, minus the double-counted
    # ball-ball overlaps of the contacts in the region
    dist = safe_norm(x[None] - c[:, None], -1)                       # (K,N)
    v_balls = jnp.sum(jnp.where(counted[None], lens_volume(r[None], rad[:, None], dist), 0.0), 1)
    v_c = lens_volume(r[i], r[j], safe_norm(branch, -1))
    v_c = jnp.where(overlap > 0, v_c, 0.0)
    v_mat = v_balls - jnp.sum(w * v_c[None], 1)
    porosity = 1.0 - v_mat / vol

    # contact ends per body (empty slots and uncounted contacts go to the dump segment n)
    ends = jnp.concatenate([jnp.where(use, i, n), jnp.where(use, j, n)])
    per_body = jax.ops.segment_sum(jnp.ones(ends.shape, x.dtype), ends, num_segments=n + 1)[:n]
    inside = (dist < rad[:, None]) & counted[None]                   # (K,N)
    n_bodies = jnp.sum(inside, 1, dtype=jnp.int32)
    ends_in = jnp.sum(jnp.where(inside, per_body[None], 0.0), 1)
    coordination = jnp.where(n_bodies > 0, ends_in / jnp.maximum(n_bodies, 1), 0.0)
    n_contacts = jnp.sum(in_reg & use[None], 1, dtype=jnp.int32)
    return RegionMeasure(stress, porosity, coordination, n_contacts, n_bodies)


def mean_stress(m: RegionMeasure):
    """sigma_m = trace(sigma)/3 per region (Pa, tension positive)."""
    return jnp.trace(m.stress, axis1=-2, axis2=-1) / 3.0


def axial_radial(m: RegionMeasure, axis: int = 2):
    """(sigma_a, sigma_r) per region: the diagonal component along `axis` and the mean of
    the other two (Pa, tension positive); sigma_m = (sigma_a + 2 sigma_r)/3."""
    diag = jnp.diagonal(m.stress, axis1=-2, axis2=-1)
    others = [k for k in range(3) if k != axis]
    return diag[..., axis], 0.5 * (diag[..., others[0]] + diag[..., others[1]])


def average(m: RegionMeasure) -> RegionMeasure:
    """Mean over the regions (the material value of pdPkg: the average of the three spheres,
    docs/model.md §6.3, MEMO fn. 17). Counts are averaged too (float): the pdPkg spheres
    overlap, so a sum would count shared contacts twice."""
    return RegionMeasure(jnp.mean(m.stress, -3), jnp.mean(m.porosity, -1),
                         jnp.mean(m.coordination, -1), jnp.mean(m.n_contacts, -1),
                         jnp.mean(m.n_bodies, -1))


def wall_contact_dyadic(scene, system):
    """(3,3) sum over ball-wall contacts of f (x) (x_c - x_b), f the wall force on the ball
    (the wall part of the Love formula; stress x volume, tension positive)."""
    from jaxdem.dynamics.forces import _cylinder_geometry, _plane_geometry, _wall_contacts
    b, w = system.bodies, system.walls
    dt = jnp.zeros((), b.position.dtype)
    total = jnp.zeros((3, 3), b.position.dtype)
    if w.n_planes:
        geom, _, _ = _plane_geometry(b, w)
        res = _wall_contacts(geom, system.plane_history, b, w.plane_emod, w.plane_krat,
                             w.plane_fric, dt, scene.skin)
        total = total + jnp.einsum("nwa,nwb->ab", res.force, geom.arm2)
    if w.n_cylinders:
        geom, _, _, _ = _cylinder_geometry(b, w)
        res = _wall_contacts(geom, system.cyl_history, b, w.cyl_emod, w.cyl_krat, w.cyl_fric,
                             dt, scene.skin)
        total = total + jnp.einsum("nwa,nwb->ab", res.force, geom.arm2)
    return total


def vessel_average_stress(scene, system):
    """(3,3) Love-formula average stress over the whole vessel volume, tension positive:
    sigma = (1/V) [ -sum_contacts F (x) L + sum_wall contacts f (x) (x_c - x_b) ]
    with f the wall force on the ball. In static equilibrium this equals the wall-based
    stress exactly, so it checks the contact bookkeeping behind the measurement spheres;
    the spheres themselves sample only the interior."""
    from jaxdem.bodies.vessel import vessel_volume
    x = system.bodies.position
    i, j, active, force, point, overlap = _all_contacts(scene, system)
    total = -jnp.einsum("p,pa,pb->ab", active.astype(x.dtype), force, x[j] - x[i])
    return (total + wall_contact_dyadic(scene, system)) / vessel_volume(system.walls)
