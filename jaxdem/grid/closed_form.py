"""Closed-form pieces of the geogrid geometry (memo Eqs. 2-6, docs/model.md §3.6 and §4).

The PB half-rib ball sizes (Eqs. 2-4), the join balls (Eq. 5), the Eq. (6) profile of the
bond radius and beam section along a rib, and the equal-overlap string of a beamed half rib.
Plain functions of the grid's lengths (any consistent unit): jaxdem.grid.geometry builds the
grid set from them, and eq6_coeffs, pb_bond_radius and beam_section also take jax.numpy
(xp=) for traced, differentiable section sizes.
"""
from __future__ import annotations

import math

import numpy as np

from jaxdem import validation as V


# ---------------------------------------------------------------------------
# closed-form pieces (lengths in any consistent unit)

def solve_alpha(D_n, l_r, kappa_r, n_c, tol=1e-15, max_iter=100) -> float:
    """α of Eq. (2): f(α) = (D_n − l_r)/(2 κ_r D_n) + Σ_{b=1}^{n_c} α^{b−1} = 0 [§3.6].

    Newton-Raphson from the right of the root: f is increasing and convex for α > 0,
    so the iterates decrease monotonically onto it.
    """
    V.check_positive("D_n", D_n)
    V.check_positive("l_r", l_r)
    V.check_range("kappa_r", kappa_r, 0.0, 1.0, True, True)
    n_c = V.check_int("n_c", n_c, lo=2)
    target = (l_r - D_n) / (2.0 * kappa_r * D_n)        # Σ α^{b−1} must equal this
    if not target > 1.0:
        raise V.ConfigError(f"l_r must exceed D_n (1 + 2 kappa_r) = {D_n * (1 + 2 * kappa_r)!r} "
                            f"for Eq. (2) to have a root; got {l_r!r}")
    powers = np.arange(n_c, dtype=float)
    # at α0 the last term alone reaches the target, so f(α0) >= 0
    alpha = max(1.0, target ** (1.0 / (n_c - 1)))
    for _ in range(max_iter):
        f = np.sum(alpha ** powers) - target
        df = np.sum(powers[1:] * alpha ** (powers[1:] - 1.0))
        step = f / df
        alpha -= step
        if abs(step) <= tol * alpha:
            return float(alpha)
    raise RuntimeError(f"solve_alpha: Newton-Raphson did not converge (alpha={alpha})")


def pb_half_rib(D_n, l_r, kappa_r, n_c) -> dict:
    """Core and mid-rib balls of one PB half rib, s from the node-ball centre [Eqs. 3-4].

    D_c^(b) = α^{b−1} κ_r D_n, s_c^(b) = s_c^(b−1) + ½D_c^(b−1) + ½D_c^(b);
    D_m^(b) = 2α/(1+α)² (D_c^(b) + D_c^(b+1)), D_m^(n_c) = 2D_c^(n_c) − D_m^(n_c−1) (tip);
    s_m^(b) = s_c^(b) + ½D_c^(b). The b = n_c mid ball is the tip ball at s = l_r/2.
    """
    alpha = solve_alpha(D_n, l_r, kappa_r, n_c)
    D_c = kappa_r * D_n * alpha ** np.arange(n_c, dtype=float)
    prev = np.concatenate([[D_n], D_c[:-1]])
    s_c = np.cumsum(0.5 * prev + 0.5 * D_c)
    D_m = np.empty(n_c)
    D_m[:-1] = 2.0 * alpha / (1.0 + alpha) ** 2 * (D_c[:-1] + D_c[1:])
    D_m[-1] = 2.0 * D_c[-1] - D_m[-2]
    s_m = s_c + 0.5 * D_c
    return dict(alpha=alpha, D_c=D_c, s_c=s_c, D_m=D_m, s_m=s_m)


def join_geometry(D_n) -> dict:
    """Join balls [Eq. 5]: D_j = D_n/2, φ = asin(D_j/(D_n+D_j)), β = π/4 − φ.

    Centres at radius (D_n + D_j)/2 from the node centre (touching the node ball) and at
    ±β from the half-rib axis; the two join balls of one node quadrant touch on its bisector.
    """
    D_j = 0.5 * D_n
    phi = math.asin(D_j / (D_n + D_j))
    return dict(D_j=D_j, phi=phi, beta=math.pi / 4 - phi, radius=0.5 * (D_n + D_j))


def eq6_coeffs(v_node, v_mid, D_n, l_r, xp=math):
    """(a, b) of Eq. (6): v(s) = a e^{b s}, b = ln(v_n/v_m) 2/(D_n − l_r), a = v_n e^{−b D_n/2}.

    xp: the module for log/exp (math; jax.numpy for traced v_node, v_mid: statics.py)."""
    b = xp.log(v_node / v_mid) * 2.0 / (D_n - l_r)
    return v_node * xp.exp(-b * D_n / 2.0), b


def eq6(s, v_node, v_mid, D_n, l_r, xp=np):
    """Eq. (6) profile (PB radius R̄, or beam b, h) at distance s from a node centre [§3.6, §4].

    Mirrored about mid rib (s → l_r − s beyond l_r/2) and clamped to the node value for
    s < D_n/2. xp=jax.numpy: v_node, v_mid may be traced (differentiable section sizes).
    """
    a, b = eq6_coeffs(v_node, v_mid, D_n, l_r, math if xp is np else xp)
    s = np.asarray(s, float)
    s = np.clip(np.minimum(s, l_r - s), 0.5 * D_n, 0.5 * l_r)
    return a * xp.exp(b * s)


def pb_bond_radius(bond_s, D_n, l_r, rad_node, rad_mid, rmul_join, xp=np):
    """Parallel-bond radius of each bond (B,): Eq. (6) at bond_s between R̄_n and R̄_m on the
    ribs, λ̄_j D_j/2 (D_j = D_n/2) on the join bonds (bond_s NaN). The generator's
    GridSet.pb_radius; with xp=jax.numpy a traced function of (R̄_n, R̄_m, λ̄_j)."""
    s = np.asarray(bond_s, float)
    return xp.where(np.isnan(s), rmul_join * 0.25 * D_n,
                    eq6(np.nan_to_num(s), rad_node, rad_mid, D_n, l_r, xp))


def beam_section(bond_s, D_n, l_r, b_n, b_m, h_n, h_m, xp=np):
    """(b, h) of each beam (B,): Eq. (6) at bond_s between the node and mid-rib values.
    The generator's GridSet.beam_b, beam_h; with xp=jax.numpy traced in (b_n, b_m, h_n, h_m)."""
    return eq6(bond_s, b_n, b_m, D_n, l_r, xp), eq6(bond_s, h_n, h_m, D_n, l_r, xp)


def beam_string(D_n, l_r, D_m):
    """Equal-overlap string of one beamed half rib [§4]: returns (N, δ, s).

    N = smallest integer with δ = (D_n/2 + D_m/2 + (N−1)D_m − l_r/2)/N >= 0; the N balls
    of diameter D_m sit at s_k = D_n/2 + D_m/2 − δ + (k−1)(D_m − δ), the last at l_r/2.
    """
    V.check_positive("D_n", D_n)
    V.check_positive("D_m", D_m)
    V.check_range("l_r", l_r, lo=D_n, lo_open=True)
    # δ >= 0  <=>  N >= (l_r − D_n + D_m)/(2 D_m); the tolerance keeps an exact fit exact
    n = max(1, math.ceil((l_r - D_n + D_m) / (2.0 * D_m) - 1e-9))
    delta = (0.5 * D_n + 0.5 * D_m + (n - 1) * D_m - 0.5 * l_r) / n
    s = 0.5 * D_n + 0.5 * D_m - delta + np.arange(n) * (D_m - delta)
    s[-1] = 0.5 * l_r                                     # exact, no round-off drift
    return n, delta, s
