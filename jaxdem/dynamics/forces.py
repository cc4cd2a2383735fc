"""Contact force evaluation: every pair list and every wall, summed per body.

Only the kernels a scene uses are traced: the pair loop is over `scene.interactions`, the
plane and cylinder kernels exist only when the system has planes / cylinders (static shapes).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.contacts.geometry import ContactGeometry, PairHistory, ball_ball, safe_norm
from jaxdem.contacts.bonds import bond_update
from jaxdem.contacts.law import gather
from jaxdem.contacts.registry import bond_law, pair_law, wall_contact
from jaxdem.neighbors.pairs import PairList
from jaxdem.tree import pytree


@pytree
class ContactSums:
    """Per-body force (N,3), moment (N,3), stiffness (N,2) [translational, rotational], load
    (N,) sum of contact force magnitudes; and scalars: strain energy, slip and damping
    dissipation, moisture work of this step; bond_strain, the part of strain stored in
    bonds (the grid strain energy E_g, FISH gd_Estr)."""
    force: jax.Array
    moment: jax.Array
    stiffness: jax.Array
    load: jax.Array
    strain: jax.Array
    slip: jax.Array
    damping: jax.Array
    moisture: jax.Array
    bond_strain: jax.Array

    @staticmethod
    def zeros(n, dtype):
        z = jnp.zeros((), dtype)
        return ContactSums(jnp.zeros((n, 3), dtype), jnp.zeros((n, 3), dtype),
                           jnp.zeros((n, 2), dtype), jnp.zeros((n,), dtype), z, z, z, z, z)

    def __add__(self, o):
        return jax.tree_util.tree_map(jnp.add, self, o)


def pair_geometry(plist: PairList, b):
    """Kinematics of every slot of a pair list; (geometry, i, j clipped to bodies, valid)."""
    n = b.n
    i, j = plist.idx[0], plist.idx[1]
    valid = (i < n) & (j < n)
    ic, jc = jnp.clip(i, 0, n - 1), jnp.clip(j, 0, n - 1)
    g = ball_ball(b.position[ic], b.position[jc], b.radius[ic], b.radius[jc], b.velocity[ic],
                  b.velocity[jc], b.omega[ic], b.omega[jc], valid)
    return g, ic, jc, valid


def _pair_law(inter, params, plist: PairList, b, dt, near_gap, estimate=True):
    """Geometry and the law's result for every slot of a pair list: (g, ic, jc, valid, res)."""
    g, ic, jc, valid = pair_geometry(plist, b)
    law = pair_law(inter.law)
    res = law.evaluate(g, plist.history, gather(law, b, ic), gather(law, b, jc), params, dt,
                       inter, near_gap, estimate)
    return g, ic, jc, valid, res


def _pair_contacts(inter, params, plist: PairList, b, dt, near_gap, estimate=True):
    n = b.n
    i, j = plist.idx[0], plist.idx[1]
    g, ic, jc, valid, res = _pair_law(inter, params, plist, b, dt, near_gap, estimate)
    f2 = res.force
    k_t = res.stiffness_n + res.stiffness_s
    k_r1 = res.stiffness_s * jnp.sum(g.arm1**2, -1)
    k_r2 = res.stiffness_s * jnp.sum(g.arm2**2, -1)
    f, m, stiff, load = _scatter(n, i, j, valid, f2, jnp.zeros_like(f2), g.arm1, g.arm2, k_t, k_r1,
                                 k_r2)
    sums = ContactSums(f, m, stiff, load, jnp.sum(res.strain),
                       jnp.sum(res.slip), jnp.sum(res.damping),
                       jnp.sum(res.moisture_power) * dt, jnp.zeros_like(jnp.sum(res.strain)))
    return sums, PairList(plist.idx, res.history), res


def _scatter(n, i, j, valid, f2, m2, arm1, arm2, k_t, k_r1, k_r2):
    """Sum pair forces (f2, m2 on piece 2; the opposite on piece 1) and stiffnesses per body."""
    mag = safe_norm(f2)[:, None]
    v1 = jnp.concatenate([-f2, jnp.cross(arm1, -f2) - m2, k_t[:, None], k_r1[:, None], mag], axis=1)
    v2 = jnp.concatenate([f2, jnp.cross(arm2, f2) + m2, k_t[:, None], k_r2[:, None], mag], axis=1)
    ids = jnp.concatenate([jnp.where(valid, i, n), jnp.where(valid, j, n)])
    tot = jax.ops.segment_sum(jnp.concatenate([v1, v2]), ids, num_segments=n + 1)[:n]
    return tot[:, 0:3], tot[:, 3:6], tot[:, 6:8], tot[:, 8]


def _bond_law(inter, params, blist, b, dt):
    """Geometry, stiffness and the incremental update of every bond:
    (g, ic, jc, valid, k, f2, m2, state, strain)."""
    g, ic, jc, valid = pair_geometry(blist, b)
    law = bond_law(inter.law)
    k = law.stiffness(gather(law, b, ic), gather(law, b, jc), params)
    f2, m2, state, strain = bond_update(g, b.omega[ic], b.omega[jc], blist.state, k, dt)
    return g, ic, jc, valid, k, f2, m2, state, strain


def _bond_contacts(inter, params, blist, b, dt):
    g, _, _, valid, k, f2, m2, state, strain = _bond_law(inter, params, blist, b, dt)
    if inter.breakable:
        with jax.named_scope("bond_strength"):
            state = state.replace(broken=bond_law(inter.law).breaks(state, params))
    ks = jnp.maximum(k.ks1, k.ks2)
    k_t = k.kn + ks
    k_rot = k.kt + jnp.maximum(k.kb1, k.kb2)
    f, m, stiff, load = _scatter(b.n, blist.idx[0], blist.idx[1], valid, f2, m2, g.arm1, g.arm2,
                                 k_t, k_rot + ks * jnp.sum(g.arm1**2, -1),
                                 k_rot + ks * jnp.sum(g.arm2**2, -1))
    z = jnp.zeros((), f.dtype)
    e = jnp.sum(strain)
    return ContactSums(f, m, stiff, load, e, z, z, z, e), blist.replace(state=state)


def _plane_geometry(b, w, real=None):
    """Ball-plane kinematics on the (N, P) grid; real (N,) bool masks padding rows."""
    rel = b.position[:, None, :] - w.point[None]
    s = jnp.sum(rel * w.normal[None], -1)
    u = jnp.sum(rel * w.axis_u[None], -1)
    v = jnp.sum(rel * w.axis_v[None], -1)
    r = b.radius[:, None]
    inside = (jnp.abs(u) <= w.half_u[None]) & (jnp.abs(v) <= w.half_v[None])
    if real is not None:
        inside = inside & real[:, None]
    valid = inside & (s > 0)
    gap = s - r
    n = jnp.broadcast_to(w.normal[None], rel.shape)
    xc = b.position[:, None, :] - (r + 0.5 * gap)[..., None] * n
    arm2 = xc - b.position[:, None, :]
    v_wall = jnp.broadcast_to(w.velocity[None], rel.shape)
    vrel = b.velocity[:, None, :] + jnp.cross(b.omega[:, None, :], arm2) - v_wall
    crossed = inside & (s <= 0)
    return ContactGeometry(n, gap, xc, vrel, xc - w.point[None], arm2, valid), v_wall, crossed


def _cylinder_geometry(b, w, real=None):
    rel = b.position[:, None, :] - w.center[None]
    z = jnp.sum(rel * w.axis[None], -1)
    radial = rel - z[..., None] * w.axis[None]
    rr = safe_norm(radial)
    rhat = radial / jnp.where(rr > 0, rr, 1.0)[..., None]
    rc = w.radius[None]
    r = b.radius[:, None]
    inside = jnp.abs(z) <= w.half_height[None]
    if real is not None:
        inside = inside & real[:, None]
    valid = inside & (rr < rc) & (rr > 0)
    gap = (rc - rr) - r
    n = -rhat
    xc = b.position[:, None, :] - (r + 0.5 * gap)[..., None] * n
    arm2 = xc - b.position[:, None, :]
    v_wall = w.cyl_velocity[None] + w.radial_velocity[None, :, None] * rhat
    vrel = b.velocity[:, None, :] + jnp.cross(b.omega[:, None, :], arm2) - v_wall
    crossed = inside & (rr >= rc)
    return ContactGeometry(n, gap, xc, vrel, xc - w.center[None], arm2, valid), v_wall, rhat, crossed


def _wall_contacts(geom, hist: PairHistory, b, emod, krat, fric, dt, near_gap):
    """The ball-wall law (contacts/registry.py `wall_contact`) on the (N, W) grid of slots."""
    n_b, n_w = geom.gap.shape
    flat = jax.tree_util.tree_map(lambda a: a.reshape((n_b * n_w,) + a.shape[2:]), geom)
    h = jax.tree_util.tree_map(lambda a: a.reshape((n_b * n_w,) + a.shape[2:]), hist)
    r = jnp.broadcast_to(b.radius[:, None], (n_b, n_w)).reshape(-1)
    per_slot = (jnp.broadcast_to(a[None], (n_b, n_w)).reshape(-1) for a in (emod, krat, fric))
    res = wall_contact(flat, h, r, *per_slot, dt, near_gap)
    unflat = lambda a: a.reshape((n_b, n_w) + a.shape[1:])
    return jax.tree_util.tree_map(unflat, res)


def _wall_sums(res, geom):
    f = res.force                                   # on the ball, (N, W, 3)
    k_t = res.stiffness_n + res.stiffness_s
    k_r = res.stiffness_s * jnp.sum(geom.arm2**2, -1)
    return ContactSums(jnp.sum(f, 1), jnp.sum(jnp.cross(geom.arm2, f), 1),
                       jnp.stack([jnp.sum(k_t, 1), jnp.sum(k_r, 1)], -1),
                       jnp.sum(safe_norm(f), 1), jnp.sum(res.strain),
                       jnp.sum(res.slip), jnp.zeros_like(jnp.sum(res.slip)),
                       jnp.zeros_like(jnp.sum(res.slip)), jnp.zeros_like(jnp.sum(res.slip)))


def evaluate_contacts(scene, system, dt):
    """All contact forces at the current positions, using relative-motion increments over
    `dt` for the incremental shear laws. Returns (system with new histories and wall
    outputs, ContactSums, wall_power, crossed) where wall_power is the power the walls put
    into the bodies (W) and crossed (N,) flags balls whose centres passed through a wall."""
    b = system.bodies
    dtype = b.position.dtype
    sums = ContactSums.zeros(b.n, dtype)
    new_pairs = {}
    for inter in scene.interactions:
        with jax.named_scope(f"pair_{inter.law}"):
            s, new_pairs[inter.name], _ = _pair_contacts(
                inter, system.params[inter.name], system.pairs[inter.name], b, dt, scene.skin,
                scene.timestep.mode == "auto")
        sums = sums + s
    new_bonds = {}
    for inter in scene.bonds:
        with jax.named_scope(f"bond_{inter.law}"):
            s, new_bonds[inter.name] = _bond_contacts(inter, system.bond_params[inter.name],
                                                      system.bonds[inter.name], b, dt)
        sums = sums + s
    w = system.walls
    crossed = jnp.zeros((b.n,), bool)
    power = jnp.zeros((), dtype)
    plane_hist, cyl_hist = system.plane_history, system.cyl_history
    near = system.wall_near if system.wall_near.shape[-1] else None
    if w.n_planes:
        with jax.named_scope("plane_walls"):
            w, s, plane_hist, p, cr = _near_walls(_planes, b, w, plane_hist, dt, scene.skin, near)
        sums, power, crossed = sums + s, power + p, crossed | cr
    if w.n_cylinders:
        with jax.named_scope("cylinder_walls"):
            w, s, cyl_hist, p, cr = _near_walls(_cylinders, b, w, cyl_hist, dt, scene.skin, near)
        sums, power, crossed = sums + s, power + p, crossed | cr
    system = system.replace(pairs=new_pairs, bonds=new_bonds, walls=w,
                            plane_history=plane_hist,
                            cyl_history=cyl_hist)
    return system, sums, power, crossed


def _near_walls(kernel, b, w, hist, dt, near_gap, near):
    """A wall kernel on the bodies `near` (K,) only (empty slots N; None: on all bodies):
    their rows are gathered, evaluated and scattered back. A body left out has no wall
    contact, so its force is zero and its history stays zero (Simulation keeps `near`
    valid: every body within reach of a wall until the next rebuild)."""
    if near is None:
        return kernel(b, w, hist, dt, near_gap)
    n = b.n
    rows = jnp.clip(near, 0, n - 1)
    take = lambda a: a[rows]
    w, s, h, p, cr = kernel(jax.tree_util.tree_map(take, b), w, jax.tree_util.tree_map(take, hist),
                            dt, near_gap, near < n)
    put = lambda full, part: full.at[near].set(part, mode="drop")
    add = lambda part: jnp.zeros((n,) + part.shape[1:], part.dtype).at[near].add(part, mode="drop")
    s = s.replace(force=add(s.force), moment=add(s.moment), stiffness=add(s.stiffness),
                  load=add(s.load))
    hist = jax.tree_util.tree_map(put, hist, h)
    crossed = jnp.zeros((n,), bool).at[near].set(cr, mode="drop")
    return w, s, hist, p, crossed


def _planes(b, w, hist, dt, near_gap, real=None):
    geom, v_wall, crossed = _plane_geometry(b, w, real)
    res = _wall_contacts(geom, hist, b, w.plane_emod, w.plane_krat, w.plane_fric, dt, near_gap)
    kn_active = jnp.where(res.active, res.stiffness_n, 0.0)
    w = w.replace(plane_force=-jnp.sum(res.force, 0), plane_kn=jnp.sum(kn_active, 0))
    return (w, _wall_sums(res, geom), res.history, jnp.sum(res.force * v_wall),
            jnp.any(crossed, 1))


def _cylinders(b, w, hist, dt, near_gap, real=None):
    geom, v_wall, rhat, crossed = _cylinder_geometry(b, w, real)
    res = _wall_contacts(geom, hist, b, w.cyl_emod, w.cyl_krat, w.cyl_fric, dt, near_gap)
    kn_active = jnp.where(res.active, res.stiffness_n, 0.0)
    w = w.replace(cyl_force=-jnp.sum(res.force, 0),
                  cyl_radial=-jnp.sum(jnp.sum(res.force * rhat, -1), 0),
                  cyl_kn=jnp.sum(kn_active, 0))
    return (w, _wall_sums(res, geom), res.history, jnp.sum(res.force * v_wall),
            jnp.any(crossed, 1))


@pytree
class ContactForces:
    """Per-slot contact data of one pair or bond list (P slots): i, j (P,) body indices
    (clipped to valid bodies), valid (P,) bool: a real pair whose contact is active (pair
    laws: `res.active`; bonds: not broken), force (P,3) on piece 2, point (P,3) contact
    point, overlap (P,) = max(-gap, 0) (m)."""
    i: jax.Array
    j: jax.Array
    valid: jax.Array
    force: jax.Array
    point: jax.Array
    overlap: jax.Array


def contact_forces(scene, system):
    """Contact forces at the current state, for post-processing (measurement regions).

    {name: ContactForces}: the scene's pair interactions, then its bond interactions (the
    scene keeps all their names distinct). A jitted call returns the dict in sorted key
    order: visit it through the scene's interactions, as below. Evaluated with dt = 0, so the incremental shear / bond forces are the stored ones and
    nothing is advanced; the system is not changed. Pure and jittable (scene static)."""
    b = system.bodies
    dt = jnp.zeros((), b.position.dtype)
    out = {}
    for inter in scene.interactions:
        g, ic, jc, valid, res = _pair_law(inter, system.params[inter.name],
                                          system.pairs[inter.name], b, dt, scene.skin,
                                          scene.timestep.mode == "auto")
        out[inter.name] = ContactForces(ic, jc, valid & res.active, res.force, g.point,
                                        jnp.maximum(-g.gap, 0.0))
    for inter in scene.bonds:
        params, blist = system.bond_params[inter.name], system.bonds[inter.name]
        # no strength check: at dt = 0 the state is the stored one, checked when it was made
        g, ic, jc, _, _, f2, _, _, _ = _bond_law(inter, params, blist, b, dt)
        out[inter.name] = ContactForces(ic, jc, g.valid & ~blist.state.broken, f2, g.point,
                                        jnp.maximum(-g.gap, 0.0))
    return out
