r"""Linear spring-dashpot contact (ball-ball): a constant-stiffness law with viscous damping.

.. math:: F_n = k_n\delta + c_n\dot\delta,\quad c_n = 2\zeta\sqrt{m^* k_n},\quad
          m^* = \frac{m_1m_2}{m_1+m_2}

active while the overlap delta > 0 (the dashpot may pull at the end of a contact, which is
what makes the restitution coefficient closed-form: :math:`e = \exp(-\pi\zeta/\sqrt{1-\zeta^2})`).
Shear: :math:`k_s = \kappa k_n`, incremental with Coulomb slip at :math:`\mu\max(F_n, 0)`.
Strain energy :math:`\tfrac12 k_n\delta^2 + |F_s|^2/(2k_s)`; the dashpot's work is booked
as damping.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.contacts.geometry import ContactResult, PairHistory, shear_energy, shear_update
from jaxdem.contacts.law import PairLaw, check_fields
from jaxdem.tree import pytree


@pytree
class DashpotParams:
    """kn > 0 normal stiffness (N/m), zeta in [0, 1) damping ratio, kratio >= 0 shear to
    normal stiffness, fric mu >= 0."""
    kn: jax.Array
    zeta: jax.Array
    kratio: jax.Array
    fric: jax.Array


RULES = {"kn": V.check_positive,
         "zeta": lambda n, v: V.check_range(n, v, 0.0, 1.0, hi_open=True),
         "kratio": V.check_nonnegative, "fric": V.check_nonnegative}


def check(p: DashpotParams, where="spring-dashpot"):
    check_fields(p, where, RULES)


def dashpot_params(kn, zeta=0.0, kratio=0.0, fric=0.0, dtype=jnp.float64) -> DashpotParams:
    a = lambda v: jnp.asarray(v, dtype)
    p = DashpotParams(a(kn), a(zeta), a(kratio), a(fric))
    check(p)
    return p


def evaluate(geom, hist, body1, body2, params, dt, inter, near_gap, estimate):
    delta = -geom.gap
    active = geom.valid & (delta > 0)
    n = geom.normal
    vn = -jnp.sum(geom.rel_velocity * n, -1)          # d(delta)/dt
    m1, m2 = body1["mass"], body2["mass"]
    c = 2.0 * params.zeta * jnp.sqrt(m1 * m2 / (m1 + m2) * params.kn)
    kn = jnp.broadcast_to(params.kn, delta.shape)
    ks = kn * params.kratio
    f_visc = c * vn
    fn = jnp.where(active, kn * delta + f_visc, 0.0)
    fs_old = jnp.where(active[:, None], hist.shear, 0.0)
    fs, slip = shear_update(fs_old, geom, ks, params.fric * jnp.maximum(fn, 0.0), dt)
    fs = jnp.where(active[:, None], fs, 0.0)
    # the force on piece 2 pushes it along +n when compressed
    force = jnp.where(active[:, None], fn[:, None] * n + fs, 0.0)
    near = geom.valid & (geom.gap < near_gap)
    zero = jnp.zeros_like(delta)
    return ContactResult(force=force, active=active, history=PairHistory(fs, hist.moisture),
                         stiffness_n=jnp.where(near, kn, 0.0), stiffness_s=jnp.where(near, ks, 0.0),
                         strain=jnp.where(active, 0.5 * kn * delta**2, 0.0) + shear_energy(fs, ks),
                         slip=jnp.where(active, slip, 0.0),
                         damping=jnp.where(active, f_visc * vn, 0.0) * dt, moisture_power=zero)


LAW = PairLaw(params=DashpotParams, check=check, reads=("mass",), evaluate=evaluate)
