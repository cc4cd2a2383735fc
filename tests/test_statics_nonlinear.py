"""Geometrically non-linear static solver (statics.solve_nonlinear_static, internal_force) and
the non-linear static grid tests: a large-rotation closed form, the small-displacement limit,
convergence reporting, implicit gradients against central differences."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import statics as S
from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import BeamParams
from jaxdem.grid import generate_grid_set
from jaxdem.procedures.grid_tests import static as GS
from jaxdem.procedures import grid_tests as GT
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system, with_params

jax.config.update("jax_enable_x64", True)

CFG = os.path.join(os.path.dirname(__file__), "..", "configs", "grids")
R = 1e-3
N = 6
E, NU, B, H = 1.2e9, 0.42, 2e-3, 1.5e-3


def beam_chain():
    """N beam bonds along x (length 2R), ball 0 clamped, the others free."""
    x = np.zeros((N + 1, 3))
    x[:, 0] = np.arange(N + 1) * 2 * R
    fixed = np.zeros((N + 1, 6), bool)
    fixed[0] = True
    b = make_spheres(x, R, density=950.0, group=GRID, fixed=fixed)
    sc = Scene((), (-0.02,) * 3, (0.04, 0.02, 0.02), skin=1e-3, timestep=TimestepPolicy("fixed"),
               bonds=(BondInteraction("rib", "beam"),))
    p = BeamParams(*(jnp.full(N, v) for v in (E, NU, B, H, 2 * R)))
    s = make_system(sc, b, bonds=(np.stack([np.arange(N), np.arange(1, N + 1)]),),
                    bond_params=(p,))
    return sc, s


KB = E * (H * B**3 / 12) / (2 * R)                 # K_b1 of one bond (in-plane bending)
TIP = 0.5                                          # rad, 29 degrees at the tip


def tip_load(angle, force=0.0):
    """A dead tip moment about z that bends the chain to `angle` at the tip, and a dead tip
    force along y."""
    return jnp.zeros((N + 1, 6)).at[-1, 5].set(KB * angle / N).at[-1, 1].set(force)


@pytest.fixture(scope="module")
def chain():
    """(scene, system, substeps -> jitted (system, load, tol, max_newton) -> solution): one
    compilation per sub-increment count, shared by the chain tests (tol and max_newton are
    traced)."""
    sc, s = beam_chain()
    free = S.free_dofs(s)
    fns = {}

    def solver(substeps):
        if substeps not in fns:
            fns[substeps] = jax.jit(lambda sy, f, tol, mx: S.solve_nonlinear_static(
                sc, sy, free, None, f, tol, substeps=substeps, max_newton=mx))
        return fns[substeps]
    return sc, s, solver


@pytest.mark.validation
def test_pure_bending_of_a_chain_is_the_polygon_arc(chain):
    """A tip moment M bends every bond by phi = M / K_b with no force (each ball balances M
    in and out), so the exact large-rotation solution is a polygon: ball i turned by i phi,
    bond i along the angle (i + 1/2) phi, lengths kept. The rotations are exact to solver
    precision (rtol 1e-10: the bending increments are linear in the spins); the tip position
    carries the straight-path sub-increment error O(1 / substeps^2) (measured 1.1e-3 and
    2.7e-4 of arc length x tip angle at 2 and 4 sub-increments for a 29 degree tip; the
    bounds 2e-3 and 5e-4 leave a factor 2), and halving the sub-increment divides it by ~4
    (bound: more than 3)."""
    sc, s, solver = chain
    phi = TIP / N
    ang = (np.arange(N) + 0.5) * phi
    want = np.array([2 * R * np.cos(ang).sum() - N * 2 * R, 2 * R * np.sin(ang).sum()])
    err = {}
    for k in (2, 4):
        sol = solver(k)(s, tip_load(TIP), 1e-11, 25)
        assert bool(sol.converged) and float(sol.residual) <= 1e-11
        q = np.asarray(sol.q)
        np.testing.assert_allclose(q[:, 5], np.arange(N + 1) * phi, rtol=1e-10, atol=1e-14)
        err[k] = np.abs(q[-1, :2] - want).max() / (N * 2 * R * TIP)
    assert err[2] < 2e-3 and err[4] < 5e-4
    assert err[2] / err[4] > 3.0
    # the arc is far from the linear answer (tip on the x axis): x shortening 40 x the error
    assert abs(want[0]) > 40 * err[2] * N * 2 * R * TIP


def test_nonlinear_chain_reduces_to_the_linear_solve_at_small_load(chain):
    """At 1e-6 of the moment above (tip angle 5e-7 rad) plus a 1e-6 N tip force the
    non-linear and linear deflections and rotations agree to rtol 1e-6: the geometric terms
    are O(angle) ~ 5e-7 of the response, the solver tolerances (1e-11, 1e-12) far below."""
    sc, s, solver = chain
    load = tip_load(5e-7, 1e-6)
    lin = S.solve_checked(sc, s, None, load)
    nl = solver(2)(s, load, 1e-11, 25)
    assert bool(nl.converged)
    np.testing.assert_allclose(np.asarray(nl.q)[1:, [1, 5]], np.asarray(lin.q)[1:, [1, 5]],
                               rtol=1e-6)


@pytest.mark.validation
def test_unconverged_nonlinear_solve_is_flagged_and_raises(chain):
    """One Newton iteration cannot reach 1e-10 on the large-rotation chain: converged False,
    the residual reported, and the host wrapper raises."""
    sc, s, solver = chain
    sol = solver(2)(s, tip_load(TIP, 0.05), 1e-10, 1)
    assert not bool(sol.converged)
    assert float(sol.residual) > 1e-10 and int(sol.iterations) == 1
    with pytest.raises(S.StaticConvergenceError, match="Newton"):
        S.solve_nonlinear_checked(sc, s, None, tip_load(TIP, 0.05), max_newton=1)


@pytest.mark.slow
def test_chain_implicit_gradient_matches_central_differences(chain):
    """The large-rotation chain (29 degree tip moment and a transverse tip force): the
    implicit gradient (custom_root adjoint, reverse mode) of the tip deflection wrt Young's
    modulus, the section width (every bond) and the tip force, against central differences
    of the same non-linear solve at step 1e-4 p, within 1e-6 on the log-sensitivity scale
    max(|fd|, |y| / p): truncation (1e-4)^2 ~ 1e-8 x the curvature, solve noise
    1e-11 / 1e-4 ~ 1e-7 at the Newton tolerance 1e-11 (1e-12 is below the residual floor
    of this chain). Slow: the reverse-mode compilation of the non-linear solve."""
    sc, s, solver = chain
    free = S.free_dofs(s)
    def system(e, b):
        return with_params(s, "rib", young=e * jnp.ones(N), width=b * jnp.ones(N))

    def implicit(e, b, fy):
        sol = S.solve_nonlinear_static(sc, system(e, b), free, None, tip_load(TIP, fy), 1e-11)
        return sol.q[-1, 1]

    x0 = (jnp.asarray(E), jnp.asarray(B), jnp.asarray(0.05))
    value, grad = jax.jit(jax.value_and_grad(implicit, argnums=(0, 1, 2)))(*x0)
    fwd = solver(2)

    def f(*x):
        sol = fwd(system(x[0], x[1]), tip_load(TIP, x[2]), 1e-11, 25)
        assert bool(sol.converged)
        return float(sol.q[-1, 1])
    for i in range(3):
        h = 1e-4 * float(x0[i])
        xp = list(x0); xp[i] = x0[i] + h
        xm = list(x0); xm[i] = x0[i] - h
        fd = (f(*xp) - f(*xm)) / (2 * h)
        scale = max(abs(fd), abs(float(value)) / abs(float(x0[i])))
        assert abs(float(grad[i]) - fd) <= 1e-6 * scale, (i, float(grad[i]), fd)
    assert abs(float(grad[0])) * E > 0.1 * abs(float(value))      # a real sensitivity


# -- the grid tests -----------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name", ["ss20_pb", "ss20_beam"])
def test_nonlinear_srt_value_and_gradient(name):
    """SRT (clamp at 1 % strain): the non-linear force equals the linear one within 0.1 %
    (measured +0.007 % PB: the pull straightens the junctions; the linear solve matches the
    dynamic test within 0.02 %, test_statics.py), with the same output keys. Implicit
    gradient (custom_root adjoint) wrt every named parameter (PB: E*, kappa*, R_n, R_m,
    lambda_j; beam: E, nu, b_n, b_m, h_n, h_m) against central differences of the same
    non-linear model at step 1e-4 p, error on the log-sensitivity scale max(|fd|, |F| / p)
    within 1e-6: truncation (1e-4)^2 ~ 1e-8, and the Newton tolerance 1e-12 keeps the solve
    noise near 1e-8 (at 1e-10 the noise, 1e-10 |b| / (1e-4 F) with |b| the clamp's
    out-of-balance force, showed 1e-5 on E*). Measured: <= 1e-7 (PB). Slow (the value-and-
    gradient compilation of the non-linear solve: minutes on a shared 2-core machine)."""
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), "srt")
    grid = generate_grid_set(grid_cfg)
    lin = GS.StaticGridTest(grid, "srt", tcfg)
    nl = GS.StaticGridTest(grid, "srt", tcfg, nonlinear=True, tol=1e-12)
    key = "force_at_1pct_N"
    assert set(jax.eval_shape(nl, nl.values0)) == set(jax.eval_shape(lin, lin.values0))
    vg = nl.value_and_grad(key)                     # one compilation: FD values from it too
    value, grad = vg(nl.values0)
    assert float(value) == pytest.approx(float(jax.jit(lin)(lin.values0)[key]), rel=1e-3)
    assert set(grad) == set(GT.PARAM_NAMES[nl.law])
    f = lambda v: float(vg(v)[0])
    for k, p in nl.values0.items():
        h = 1e-4 * float(p)
        fd = (f(dict(nl.values0, **{k: p + h})) - f(dict(nl.values0, **{k: p - h}))) / (2 * h)
        scale = max(abs(fd), abs(float(value)) / abs(float(p)))
        assert abs(float(grad[k]) - fd) <= 1e-6 * scale, (k, float(grad[k]), fd)
