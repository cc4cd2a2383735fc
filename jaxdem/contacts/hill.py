r"""Hill contact model (grain-grain): Hertz + Mindlin-type shear + Coulomb slip + suction.

Normal (surface) force, exact by the fistPkg two-grain test [DER, docs/model.md §1.2]:

.. math:: F^h = h_n \delta^{3/2},\quad h_n = \tfrac43 E^*\sqrt{R^*},\quad
          \frac1{E^*} = \frac{1-\nu_1^2}{E_1} + \frac{1-\nu_2^2}{E_2},\quad R^* = \frac{R_1R_2}{R_1+R_2}

Shear [PROP §1.3]: :math:`k_s = 8G^*\sqrt{R^*\delta}`, :math:`1/G^* = (2-\nu_1)/G_1 + (2-\nu_2)/G_2`,
incremental :math:`F_s \leftarrow \mathrm{rot}(F_s) - k_s\Delta\delta_s`, slip at
:math:`|F_s| = \mu F^h` (friction on the *surface* force, so a wet contact at zero net
force still carries shear).

Moisture [DER §1.5]: a wet contact pulls with :math:`F_m = \psi\pi\bar r^2`,
:math:`\bar r = \min(R_1,R_2)`, constant while the gap is below the rupture distance
:math:`g_r = c_r\bar r` ([PROP] c_r = 2). Beyond g_r the bridge ruptures for good.
Net normal force (compression +): :math:`F_n = F^h - F_m` (+ dashpot).

Dashpot [PROP §1.4]: :math:`c = 2\alpha_h\sqrt{m_c k}` on normal and shear, with the tangent
stiffnesses; pdPkg uses alpha_h = 0, and the kernel is only traced when a scene asks for it.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.tree import pytree
from jaxdem.contacts.geometry import (ContactResult, PairHistory, safe_pow, safe_sqrt,
                                      shear_energy, shear_update, tangential)
from jaxdem.contacts.law import PairLaw, check_fields

DRY, RUPTURED, WET = 0, 1, 2


@pytree
class HillParams:
    """Contact properties (scalars or per-pair arrays): fric mu >= 0, suction psi >= 0 (Pa),
    damp alpha_h in [0, 1], rupture c_r > 0 (g_r = c_r min(R1, R2))."""
    fric: jax.Array
    suction: jax.Array
    damp: jax.Array
    rupture: jax.Array


RULES = {"fric": V.check_nonnegative, "suction": V.check_nonnegative,
         "damp": lambda n, v: V.check_range(n, v, 0.0, 1.0), "rupture": V.check_positive}


def check(p: HillParams, where="hill"):
    check_fields(p, where, RULES)


def hill_params(fric=0.4, suction=0.0, damp=0.0, rupture=2.0, dtype=jnp.float64) -> HillParams:
    a = lambda v: jnp.asarray(v, dtype)
    p = HillParams(a(fric), a(suction), a(damp), a(rupture))
    check(p)
    return p


def hertz_coefficients(r1, r2, e1, e2, nu1, nu2):
    """(h_n, s_s): F^h = h_n delta^1.5 and k_s = s_s delta^0.5."""
    e_star = 1.0 / ((1.0 - nu1**2) / e1 + (1.0 - nu2**2) / e2)
    r_star = r1 * r2 / (r1 + r2)
    g1, g2 = e1 / (2.0 * (1.0 + nu1)), e2 / (2.0 * (1.0 + nu2))
    g_star = 1.0 / ((2.0 - nu1) / g1 + (2.0 - nu2) / g2)
    sq = jnp.sqrt(r_star)
    return 4.0 / 3.0 * e_star * sq, 8.0 * g_star * sq


def _suction(geom, moisture, r1, r2, params):
    """State machine wet -> ruptured beyond g_r, and the bridge force psi pi rbar^2."""
    rbar = jnp.minimum(r1, r2)
    wet_now = geom.valid & (moisture == WET)
    ruptures = wet_now & (geom.gap > params.rupture * rbar)
    bridged = wet_now & ~ruptures
    f_moist = jnp.where(bridged, params.suction * jnp.pi * rbar**2, 0.0)
    return jnp.where(ruptures, RUPTURED, moisture), f_moist, bridged


def _dashpot(geom, touching, kn, ks, mstar, damp):
    """[PROP] viscous damping with critical ratio alpha_h on the tangent stiffnesses."""
    n = geom.normal
    vn = jnp.sum(geom.rel_velocity * n, -1)
    vt = tangential(geom.rel_velocity, n)
    cn = 2.0 * damp * safe_sqrt(mstar * kn)
    cs = 2.0 * damp * safe_sqrt(mstar * ks)
    fd = -(cn * vn)[:, None] * n - cs[:, None] * vt
    return jnp.where(touching[:, None], fd, 0.0)


def hill_contact(geom, hist: PairHistory, r1, r2, e1, e2, nu1, nu2, m1, m2, params: HillParams,
                 dt, wet: bool = False, dashpot: bool = False, near_gap=0.0,
                 estimate: bool = True) -> ContactResult:
    """Force on piece 2 for every pair slot. `wet`/`dashpot` are static: a dry scene never
    traces the suction branch, an undamped one never the dashpot.

    The stiffnesses returned for the timestep are those the contact is about to reach: for a
    pair closer than `near_gap`, the tangent at max(delta, delta_impact, delta_moist) with
    delta_impact = (15 m* v_n^2 / (16 E* sqrt(R*)))^(2/5) the Hertz impact overlap at the
    current normal speed and delta_moist = (F_m / h_n)^(2/3) the wet equilibrium overlap.
    A fresh contact, whose own tangent is still ~0, therefore cannot be overrun. With
    `estimate` False (a fixed timestep) the plain tangents are returned and nothing extra
    is computed."""
    delta = -geom.gap
    touching = geom.valid & (delta > 0)
    hn, ss = hertz_coefficients(r1, r2, e1, e2, nu1, nu2)
    d_pos = jnp.where(touching, delta, 0.0)
    sqrt_d = safe_sqrt(d_pos)
    f_surface = hn * d_pos * sqrt_d          # delta^1.5 without a pow
    kn = 1.5 * hn * sqrt_d
    ks = ss * sqrt_d
    n = geom.normal
    vn = jnp.sum(geom.rel_velocity * n, -1)
    mstar = m1 * m2 / (m1 + m2)
    near = geom.valid & (geom.gap < near_gap)
    if estimate:   # 15 m* v^2 / (16 E* sqrt R*) = 1.25 m* v^2 / h_n
        d_est = jnp.maximum(d_pos, safe_pow(1.25 * mstar * vn**2 / hn, 0.4))

    moisture = hist.moisture
    f_moist = jnp.zeros_like(delta)
    moisture_power = jnp.zeros_like(delta)
    active = touching
    if wet:
        with jax.named_scope("hill_suction"):
            moisture, f_moist, bridged = _suction(geom, moisture, r1, r2, params)
        active = touching | bridged
        moisture_power = -f_moist * vn      # attraction does positive work while closing
        if estimate:                        # its equilibrium overlap
            d_est = jnp.maximum(d_est, safe_pow(f_moist / hn, 2.0 / 3.0))

    if estimate:
        sqrt_est = safe_sqrt(jnp.where(near, d_est, 0.0))
        kn_dt, ks_dt = 1.5 * hn * sqrt_est, ss * sqrt_est
    else:
        kn_dt, ks_dt = kn, ks
    fs_old = jnp.where(touching[:, None], hist.shear, 0.0)
    fs, slip = shear_update(fs_old, geom, ks, params.fric * f_surface, dt)
    fs = jnp.where(touching[:, None], fs, 0.0)
    slip = jnp.where(touching, slip, 0.0)
    fn = f_surface - f_moist
    strain = 0.4 * hn * d_pos * d_pos * sqrt_d + shear_energy(fs, ks)

    damping = jnp.zeros_like(delta)
    force = fn[:, None] * n + fs
    if dashpot:
        with jax.named_scope("hill_dashpot"):
            fd = _dashpot(geom, touching, kn, ks, mstar, params.damp)
        force = force + fd
        damping = -jnp.sum(fd * geom.rel_velocity, -1) * dt
    force = jnp.where(active[:, None], force, 0.0)
    return ContactResult(force=force, active=active, history=PairHistory(fs, moisture),
                         stiffness_n=kn_dt, stiffness_s=ks_dt, strain=strain, slip=slip,
                         damping=damping, moisture_power=moisture_power)


def evaluate(geom, hist, body1, body2, params, dt, inter, near_gap, estimate):
    return hill_contact(geom, hist, body1["radius"], body2["radius"], body1["young"],
                        body2["young"], body1["poisson"], body2["poisson"], body1["mass"],
                        body2["mass"], params, dt, wet=inter.wet, dashpot=inter.dashpot,
                        near_gap=near_gap, estimate=estimate)


LAW = PairLaw(params=HillParams, check=check, reads=("radius", "young", "poisson", "mass"),
              evaluate=evaluate, switches=("wet", "dashpot"))
