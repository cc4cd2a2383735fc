r"""Bonded contacts inside the grid: linear parallel bond and beam, one incremental kernel.

Both are finite-size elastic interfaces carrying a force and a moment, updated
incrementally in the rotating contact frame (PFC linearpbond, [SRC/PROP] docs/model.md §3.2).
Per bond: axial stiffness K_n, shear stiffnesses K_s1, K_s2 along the two in-plane frame
axes (t1, t2 = n x t1), twist K_t and bending K_b1, K_b2 about t1, t2:

.. math::
   \bar F_n \mathrel{+}= K_n\,\Delta\delta_n,\qquad
   \bar F_s \mathrel{-}= \textstyle\sum_k K_{s,k}(\Delta\delta_s\cdot t_k)\,t_k,\qquad
   \bar M_t \mathrel{-}= K_t\,\Delta\theta_t,\qquad
   \bar M_b \mathrel{-}= \textstyle\sum_k K_{b,k}(\Delta\theta_b\cdot t_k)\,t_k

with the increments at the contact point over one step. Before each increment the stored
shear force, bending moment and frame are carried with the contact: projected on the new
contact plane (magnitude kept) and turned by the mean spin about the normal. This keeps the
bond objective under large rigid rotations (the ASM test turns junctions by ~10 degrees).

Parallel bond [SRC §3.1]: A = pi Rb^2, I = pi Rb^4/4, J = 2I, k_n = E*/(R1+R2), k_s = k_n/kappa*;
K_n = k_n A, K_s = k_s A (both axes), K_t = k_s J, K_b = k_n I (both axes).

Beam [PROP §4]: a b x h rectangle (b in the grid plane, h along the grid normal t1), length L
(centre distance, or R1+R2 as a switch): K_n = EA/L, K_t = GJ/L (Roark's J), bending about the
grid normal t1 K_b1 = E I_z/L (I_z = h b^3/12), about the in-plane axis t2 K_b2 = E I_y/L
(I_y = b h^3/12), and the shear stiffness tied to bending, K_s = 12 E I/((1+Phi) L^3)
(Timoshenko Phi = 12 E I/(kappa G A L^2)). With the contact point at mid-length this
reproduces the end forces of a 12-dof Timoshenko beam element exactly (docs/model.md §4.2).
Strain energy: 1/2 (F_n^2/K_n + sum F_s,k^2/K_s,k + M_t^2/K_t + sum M_b,k^2/K_b,k).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.tree import pytree
from jaxdem.contacts.geometry import safe_norm, tangential
from jaxdem.contacts.law import BondLaw, check_fields


@pytree
class BondState:
    """fn (B,) axial force, tension positive; fs (B,3) shear force on piece 2; mt (B,) twist
    moment on piece 2 about n; mb (B,3) bending moment on piece 2; frame (B,3) unit axis t1
    in the contact plane (the grid normal for grid bonds); broken (B,) bool."""
    fn: jax.Array
    fs: jax.Array
    mt: jax.Array
    mb: jax.Array
    frame: jax.Array
    broken: jax.Array


@pytree
class BondStiffness:
    """Per-bond stiffnesses (B,): kn, ks1, ks2, kt, kb1, kb2."""
    kn: jax.Array
    ks1: jax.Array
    ks2: jax.Array
    kt: jax.Array
    kb1: jax.Array
    kb2: jax.Array


@pytree
class ParallelBondParams:
    """emod E* (Pa), krat kappa* (> 0), radius Rb (m): scalars or per-bond (B,).
    tensile, shear: strengths sigma_c, tau_c (Pa) and beta the moment-contribution factor,
    used only by a `breakable` bond interaction (pdPkg grids have infinite strength)."""
    emod: jax.Array
    krat: jax.Array
    radius: jax.Array
    tensile: jax.Array = float("inf")
    shear: jax.Array = float("inf")
    beta: jax.Array = 1.0


@pytree
class BeamParams:
    """young E, poisson nu, width b (in the grid plane), height h (along t1), length L (m),
    all per bond (B,) or scalars."""
    young: jax.Array
    poisson: jax.Array
    width: jax.Array
    height: jax.Array
    length: jax.Array


def parallel_bond_stiffness(p: ParallelBondParams, r1, r2) -> BondStiffness:
    area = jnp.pi * p.radius**2
    inertia = 0.25 * jnp.pi * p.radius**4
    kn = p.emod / (r1 + r2)
    ks = kn / p.krat
    return BondStiffness(kn * area, ks * area, ks * area, ks * 2.0 * inertia, kn * inertia,
                         kn * inertia)


def rectangle_torsion_constant(b, h):
    """St-Venant J of a b x h rectangle (Roark): beta a c^3, a the long side, c the short."""
    a, c = jnp.maximum(b, h), jnp.minimum(b, h)
    beta = 1.0 / 3.0 - 0.21 * (c / a) * (1.0 - c**4 / (12.0 * a**4))
    return beta * a * c**3


def beam_stiffness(p: BeamParams) -> BondStiffness:
    e, nu, b, h, length = p.young, p.poisson, p.width, p.height, p.length
    g = e / (2.0 * (1.0 + nu))
    area = b * h
    i_y = b * h**3 / 12.0      # bending about the in-plane axis (deflection along t1)
    i_z = h * b**3 / 12.0      # bending about the grid normal (deflection in the plane)
    kappa = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)

    def shear(i):
        phi = 12.0 * e * i / (kappa * g * area * length**2)
        return 12.0 * e * i / ((1.0 + phi) * length**3)

    # shear along t1 (the grid normal) bends about the in-plane axis t2 (I_y), shear along
    # t2 bends about t1 (I_z); moments about t1 / t2 pair with the same inertias
    return BondStiffness(e * area / length, shear(i_y), shear(i_z),
                         g * rectangle_torsion_constant(b, h) / length, e * i_z / length,
                         e * i_y / length)


def rotate_about(v, axis, angle):
    """Rodrigues rotation of vectors v (B,3) about unit axes (B,3) by angles (B,)."""
    c, s = jnp.cos(angle)[:, None], jnp.sin(angle)[:, None]
    return v * c + jnp.cross(axis, v) * s + axis * jnp.sum(axis * v, -1, keepdims=True) * (1.0 - c)


def _carry_with_plane(v, n, spin):
    """Project onto the plane normal to n keeping |v|, then turn by the spin about n."""
    mag = safe_norm(v)
    proj = tangential(v, n)
    pm = safe_norm(proj)
    proj = proj * jnp.where(pm > 0, mag / jnp.where(pm > 0, pm, 1.0), 0.0)[:, None]
    return rotate_about(proj, n, spin)


def parallel_bond_breaks(state: BondState, p: ParallelBondParams):
    """PFC strength check: sigma = F_n/A + beta |M_b| Rb/I >= sigma_c (tension) or
    tau = |F_s|/A + beta |M_t| Rb/J >= tau_c breaks the bond for good."""
    area = jnp.pi * p.radius**2
    inertia = 0.25 * jnp.pi * p.radius**4
    sigma = state.fn / area + p.beta * safe_norm(state.mb) * p.radius / inertia
    tau = safe_norm(state.fs) / area + p.beta * jnp.abs(state.mt) * p.radius / (2.0 * inertia)
    return state.broken | (sigma >= p.tensile) | (tau >= p.shear)


def bond_update(geom, omega1, omega2, state: BondState, k: BondStiffness, dt):
    """One incremental step. Returns (force on piece 2 (B,3), moment on piece 2 (B,3),
    new state, strain energy (B,)). Piece 1 takes the opposite force and moment; a broken
    bond carries nothing."""
    n = geom.normal
    spin = 0.5 * jnp.sum((omega1 + omega2) * n, -1) * dt
    t1 = _carry_with_plane(state.frame, n, spin)
    t1 = t1 / jnp.where(safe_norm(t1) > 0, safe_norm(t1), 1.0)[:, None]
    t2 = jnp.cross(n, t1)
    fs = _carry_with_plane(state.fs, n, spin)
    mb = _carry_with_plane(state.mb, n, spin)

    du = geom.rel_velocity * dt
    dn = jnp.sum(du * n, -1)
    ds = du - dn[:, None] * n
    dth = (omega2 - omega1) * dt
    dtw = jnp.sum(dth * n, -1)
    db = dth - dtw[:, None] * n

    def along(v, a):
        return jnp.sum(v * a, -1)

    fn = state.fn + k.kn * dn
    fs = fs - (k.ks1 * along(ds, t1))[:, None] * t1 - (k.ks2 * along(ds, t2))[:, None] * t2
    mt = state.mt - k.kt * dtw
    mb = mb - (k.kb1 * along(db, t1))[:, None] * t1 - (k.kb2 * along(db, t2))[:, None] * t2

    force = -fn[:, None] * n + fs          # tension pulls piece 2 back towards piece 1
    moment = mt[:, None] * n + mb

    def e(f, kk):
        return jnp.where(kk > 0, f**2 / (2.0 * jnp.where(kk > 0, kk, 1.0)), 0.0)

    strain = (e(fn, k.kn) + e(along(fs, t1), k.ks1) + e(along(fs, t2), k.ks2) + e(mt, k.kt)
              + e(along(mb, t1), k.kb1) + e(along(mb, t2), k.kb2))
    intact = geom.valid & ~state.broken
    valid = intact[:, None]
    new = BondState(fn, fs, mt, mb, t1, state.broken)
    return (jnp.where(valid, force, 0.0), jnp.where(valid, moment, 0.0), new,
            jnp.where(intact, strain, 0.0))


def _strength(name, value):
    # an infinite strength is the unbreakable default
    V.check_range(name, np.where(np.isinf(value), 1.0, value), lo=0.0, lo_open=True)


PBOND_RULES = {"emod": V.check_positive, "krat": V.check_positive, "radius": V.check_positive,
               "tensile": _strength, "shear": _strength,
               "beta": lambda n, v: V.check_range(n, v, 0.0, 1.0)}
BEAM_RULES = {"young": V.check_positive, "poisson": V.check_poisson, "width": V.check_positive,
              "height": V.check_positive, "length": V.check_positive}

PBOND = BondLaw(params=ParallelBondParams, reads=("radius",),
                check=lambda p, where="pbond": check_fields(p, where, PBOND_RULES),
                stiffness=lambda b1, b2, p: parallel_bond_stiffness(p, b1["radius"], b2["radius"]),
                breaks=parallel_bond_breaks)
BEAM = BondLaw(params=BeamParams, reads=(),
               check=lambda p, where="beam": check_fields(p, where, BEAM_RULES),
               stiffness=lambda b1, b2, p: beam_stiffness(p))
