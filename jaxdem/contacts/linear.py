r"""Linear contact model (walls, grid-grain, unbonded grid-grid) with the PFC deformability method.

[SRC, docs/model.md §2]

.. math:: k_n = \frac{A E^*}{L},\quad A = \pi\bar r^2,\quad k_s = k_n/\kappa^*\ (0\ \text{if}\ \kappa^*=0)

ball-ball: :math:`\bar r = \min(R_1,R_2)`, :math:`L = R_1+R_2`; ball-facet: :math:`\bar r = L = R`.
Active iff the gap is negative; :math:`F_n = k_n\delta \ge 0` (no tension); incremental shear
with Coulomb slip at :math:`\mu F_n`. Strain energy :math:`\tfrac12(F_n^2/k_n + |F_s|^2/k_s)`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.tree import pytree
from jaxdem.contacts.geometry import ContactResult, PairHistory, shear_energy, shear_update
from jaxdem.contacts.law import PairLaw, check_fields


@pytree
class LinearParams:
    """emod E* >= 0 (Pa), krat kappa* >= 0 (0: no shear stiffness), fric mu >= 0."""
    emod: jax.Array
    krat: jax.Array
    fric: jax.Array


RULES = {"emod": V.check_nonnegative, "krat": V.check_nonnegative, "fric": V.check_nonnegative}


def check(p: LinearParams, where="linear"):
    check_fields(p, where, RULES)


def linear_params(emod, krat=0.0, fric=0.0, dtype=jnp.float64) -> LinearParams:
    a = lambda v: jnp.asarray(v, dtype)
    p = LinearParams(a(emod), a(krat), a(fric))
    check(p)
    return p


def linear_stiffness(r1, r2, emod, krat, facet: bool = False):
    if facet:       # piece 1 is the wall; r2 is the ball
        kn = jnp.pi * r2 * emod
    else:
        rbar = jnp.minimum(r1, r2)
        kn = jnp.pi * rbar**2 * emod / (r1 + r2)
    ks = jnp.where(krat > 0, kn / jnp.where(krat > 0, krat, 1.0), 0.0)
    return kn, ks


def linear_contact(geom, hist: PairHistory, r1, r2, params: LinearParams, dt,
                   facet: bool = False, near_gap=0.0) -> ContactResult:
    """Force on piece 2. The timestep stiffnesses also count pairs closer than `near_gap`
    (they reach full stiffness on their first step of contact)."""
    delta = -geom.gap
    active = geom.valid & (delta > 0)
    kn, ks = linear_stiffness(r1, r2, params.emod, params.krat, facet)
    kn = jnp.broadcast_to(kn, delta.shape)
    ks = jnp.broadcast_to(ks, delta.shape)
    near = geom.valid & (geom.gap < near_gap)
    fn = jnp.where(active, kn * delta, 0.0)
    fs_old = jnp.where(active[:, None], hist.shear, 0.0)
    fs, slip = shear_update(fs_old, geom, ks, params.fric * fn, dt)
    fs = jnp.where(active[:, None], fs, 0.0)
    force = jnp.where(active[:, None], fn[:, None] * geom.normal + fs, 0.0)
    strain = jnp.where(active, 0.5 * kn * delta**2, 0.0) + shear_energy(fs, ks)
    zero = jnp.zeros_like(delta)
    return ContactResult(force=force, active=active, history=PairHistory(fs, hist.moisture),
                         stiffness_n=jnp.where(near, kn, 0.0), stiffness_s=jnp.where(near, ks, 0.0),
                         strain=strain, slip=jnp.where(active, slip, 0.0), damping=zero,
                         moisture_power=zero)


def evaluate(geom, hist, body1, body2, params, dt, inter, near_gap, estimate):
    return linear_contact(geom, hist, body1["radius"], body2["radius"], params, dt,
                          near_gap=near_gap)


def facet_contact(geom, hist, radius, emod, krat, fric, dt, near_gap):
    """Ball-facet slots (piece 1 the wall, piece 2 the ball of `radius`), wall properties
    per slot."""
    return linear_contact(geom, hist, radius, radius, LinearParams(emod, krat, fric), dt,
                          facet=True, near_gap=near_gap)


LAW = PairLaw(params=LinearParams, check=check, reads=("radius",), evaluate=evaluate)
