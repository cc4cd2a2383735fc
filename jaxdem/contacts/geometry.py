"""Contact kinematics shared by every law.

Conventions (docs/model.md §0): the normal n points from piece 1 to piece 2; gap
g = |x2 - x1| - R1 - R2 (overlap = -g); the contact point is the centre of the overlap,
x_c = x1 + (R1 + g/2) n; the relative velocity is that of piece 2 with respect to piece 1
at x_c. Laws return the force on piece 2 as F_n n + F_s with F_n compression-positive;
piece 1 takes the opposite.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.tree import pytree

FAR = 1e10  # gap given to empty pair slots: never in contact, finite so gradients stay clean


@pytree
class ContactGeometry:
    """normal (P,3), gap (P,), point (P,3), rel_velocity (P,3), arm1/arm2 (P,3) = x_c - x_i,
    valid (P,) bool: the pair slot holds a real pair."""
    normal: jax.Array
    gap: jax.Array
    point: jax.Array
    rel_velocity: jax.Array
    arm1: jax.Array
    arm2: jax.Array
    valid: jax.Array


@pytree
class PairHistory:
    """Per-contact state carried from step to step: shear (P,3) force on piece 2 in the
    contact plane; moisture (P,) int32, 0 dry, 1 dry & ruptured, 2 wet (hill only)."""
    shear: jax.Array
    moisture: jax.Array

    @staticmethod
    def zeros(p, dtype):
        return PairHistory(jnp.zeros((p, 3), dtype), jnp.zeros((p,), jnp.int32))


@pytree
class ContactResult:
    """force (P,3) on piece 2; active (P,) bool; history; stiffness_n/s (P,) tangent
    stiffnesses for the timestep; strain (P,) stored energy; slip, damping (P,) energy
    dissipated this step; moisture_power (P,) power of the suction force (W)."""
    force: jax.Array
    active: jax.Array
    history: PairHistory
    stiffness_n: jax.Array
    stiffness_s: jax.Array
    strain: jax.Array
    slip: jax.Array
    damping: jax.Array
    moisture_power: jax.Array


def safe_norm(v, axis=-1, keepdims=False):
    """|v| with a zero (not NaN) gradient at v = 0."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_pow(x, p):
    pos = x > 0
    return jnp.where(pos, jnp.where(pos, x, 1.0) ** p, 0.0)


def ball_ball(x1, x2, r1, r2, v1, v2, w1, w2, valid) -> ContactGeometry:
    d = x2 - x1
    dist = safe_norm(d)
    ok = valid & (dist > 0)
    n = d / jnp.where(ok, dist, 1.0)[:, None]
    gap = jnp.where(ok, dist - r1 - r2, FAR)
    xc = x1 + (r1 + 0.5 * jnp.where(ok, gap, 0.0))[:, None] * n
    a1, a2 = xc - x1, xc - x2
    vrel = (v2 + jnp.cross(w2, a2)) - (v1 + jnp.cross(w1, a1))
    return ContactGeometry(n, gap, xc, vrel, a1, a2, ok)


def tangential(v, n):
    return v - jnp.sum(v * n, -1, keepdims=True) * n


def rotate_into_plane(fs, n):
    """Project a stored shear force onto the current contact plane, keeping its magnitude."""
    mag = safe_norm(fs)
    proj = tangential(fs, n)
    pmag = safe_norm(proj)
    scale = jnp.where(pmag > 0, mag / jnp.where(pmag > 0, pmag, 1.0), 0.0)
    return proj * scale[:, None]


def shear_update(fs_old, geom, ks, limit, dt):
    """Incremental elastic shear with Coulomb slip.

    F_s <- rot(F_s) - k_s dt v_t ;  |F_s| <= limit.  Returns (F_s, slip work >= 0).
    The slip work of one step is |F|(|F_trial| - |F|)/k_s (plastic part of the increment)."""
    vt = tangential(geom.rel_velocity, geom.normal)
    trial = rotate_into_plane(fs_old, geom.normal) - (ks * dt)[:, None] * vt
    tmag = safe_norm(trial)
    lim = jnp.maximum(limit, 0.0)
    slipping = tmag > lim
    scale = jnp.where(slipping, lim / jnp.where(slipping, tmag, 1.0), 1.0)
    fs = trial * scale[:, None]
    fmag = jnp.minimum(tmag, lim)
    ks_safe = jnp.where(ks > 0, ks, 1.0)
    slip = jnp.where(slipping & (ks > 0), fmag * (tmag - fmag) / ks_safe, 0.0)
    return fs, slip


def shear_energy(fs, ks):
    return jnp.where(ks > 0, jnp.sum(fs * fs, -1) / (2.0 * jnp.where(ks > 0, ks, 1.0)), 0.0)
