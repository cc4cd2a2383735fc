"""Linear static solver for bonded scenes (jaxdem/statics.py) and the static grid tests
(jaxdem/procedures/grid_tests/static.py): closed forms, the dynamic driver, implicit gradients."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import statics as S
from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import BeamParams, ParallelBondParams
from jaxdem.grid import generate_grid_set
from jaxdem.procedures.grid_tests import static as GS
from jaxdem.procedures import grid_tests as GT
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system, with_params

CFG = os.path.join(os.path.dirname(__file__), "..", "configs", "grids")
R = 1e-3
N = 6


# -- closed forms on a straight chain ---------------------------------------------------------

def chain_problem(law, params, prescribed_tip=None, load_tip=None):
    """N bonds along x, ball 0 clamped; the tip either held at `prescribed_tip` (6,) (all its
    dofs fixed) or free with the load `load_tip` (6,)."""
    x = np.zeros((N + 1, 3))
    x[:, 0] = np.arange(N + 1) * 2 * R
    fixed = np.zeros((N + 1, 6), bool)
    fixed[0] = True
    presc = np.zeros((N + 1, 6))
    load = np.zeros((N + 1, 6))
    if prescribed_tip is not None:
        fixed[-1] = True
        presc[-1] = prescribed_tip
    if load_tip is not None:
        load[-1] = load_tip
    b = make_spheres(x, R, density=950.0, group=GRID, fixed=fixed)
    sc = Scene((), (-0.02,) * 3, (0.04, 0.02, 0.02), skin=1e-3, timestep=TimestepPolicy("fixed"),
               bonds=(BondInteraction("rib", law),))
    s = make_system(sc, b, bonds=(np.stack([np.arange(N), np.arange(1, N + 1)]),),
                    bond_params=(params,))
    return sc, s, jnp.asarray(presc), jnp.asarray(load)


def test_straight_rib_is_springs_in_series():
    """A rib of N parallel bonds of different radii pulled by d: F = d / sum(1 / k_n,i),
    k_n,i = E* pi Rb_i^2 / (2R) (the tip's reaction equals the fixed end's)."""
    emod, rb = 0.7e9, np.linspace(0.4e-3, 0.9e-3, N)
    d = 1e-6
    sc, s, presc, load = chain_problem(
        "pbond", ParallelBondParams(jnp.asarray(emod), jnp.asarray(2.0), jnp.asarray(rb)),
        prescribed_tip=[d, 0, 0, 0, 0, 0])
    sol = S.solve_checked(sc, s, presc, load)
    kn = emod * np.pi * rb**2 / (2 * R)
    want = d / np.sum(1.0 / kn)
    assert float(-sol.force[-1, 0]) == pytest.approx(want, rel=1e-9)
    assert float(sol.force[0, 0]) == pytest.approx(want, rel=1e-9)
    assert float(sol.residual) <= 100 * S.DEFAULT_TOL
    # the free balls sit where the series springs put them
    u = np.asarray(sol.q[:, 0])
    np.testing.assert_allclose(np.diff(u), want / kn, rtol=1e-8)


@pytest.mark.parametrize("axis", ["in-plane", "out-of-plane"])
def test_beam_cantilever_is_exact_timoshenko(axis):
    """A cantilever of N beam bonds with a transverse tip force: the bond reproduces the
    12-dof Timoshenko element, so the static tip deflection and rotation are the closed forms
    F l^3/(3EI) + F l/(kappa G A) and F l^2/(2EI) to solver precision (the dynamic test in
    test_bonds.py reaches them within 1 %)."""
    e, nu, b, h = 1.2e9, 0.42, 2e-3, 1.5e-3
    g = e / (2 * (1 + nu))
    kappa = 10 * (1 + nu) / (12 + 11 * nu)
    ell, f = N * 2 * R, 0.01
    if axis == "in-plane":
        comp, rot, sign, i = 1, 5, 1.0, h * b**3 / 12
    else:
        comp, rot, sign, i = 2, 4, -1.0, b * h**3 / 12
    load = np.zeros(6)
    load[comp] = f
    p = BeamParams(jnp.asarray(e), jnp.asarray(nu), jnp.asarray(b), jnp.asarray(h),
                   jnp.full(N, 2 * R))
    sc, s, presc, ld = chain_problem("beam", p, load_tip=load)
    sol = S.solve_checked(sc, s, presc, ld)
    assert float(sol.q[-1, comp]) == pytest.approx(
        f * ell**3 / (3 * e * i) + f * ell / (kappa * g * b * h), rel=1e-9)
    assert float(sol.q[-1, rot]) == pytest.approx(sign * f * ell**2 / (2 * e * i), rel=1e-9)


@pytest.mark.validation
def test_unconverged_solve_is_flagged_and_raises():
    """maxiter = 2 leaves a residual far above the tolerance: solve_checked raises (it reads
    StaticSolution.converged); the iteration count of the full solve is more than 2."""
    p = BeamParams(jnp.asarray(1.2e9), jnp.asarray(0.42), jnp.asarray(2e-3), jnp.asarray(1.5e-3),
                   jnp.full(N, 2 * R))
    sc, s, presc, ld = chain_problem("beam", p, load_tip=[0, 0.01, 0, 0, 0, 0])
    free = S.free_dofs(s)
    with pytest.raises(S.StaticConvergenceError, match="residual"):
        S.solve_checked(sc, s, presc, ld, maxiter=2)
    k, res = jax.jit(lambda s: S.cg_iterations(sc, s, free, presc, ld))(s)
    assert 2 < int(k) < 10 * len(free) and float(res) <= S.DEFAULT_TOL


def test_chain_gradient_is_the_series_spring_derivative():
    """d F / d Rb_i of the series rib: F = d / sum(1/k_i) -> dF/dRb_i = F^2/d * 2 / (k_i Rb_i)
    (the implicit derivative through cg, exactly)."""
    emod, rb, d = 0.7e9, jnp.linspace(0.4e-3, 0.9e-3, N), 1e-6

    p = ParallelBondParams(jnp.asarray(emod), jnp.asarray(2.0), rb)
    sc, s, presc, ld = chain_problem("pbond", p, prescribed_tip=[d, 0, 0, 0, 0, 0])

    def force(radius):
        traced = with_params(s, "rib", radius=radius)
        return -S.solve_linear_static(sc, traced, S.free_dofs(s), presc, ld).force[-1, 0]

    g = jax.jit(jax.grad(force))(rb)
    kn = emod * np.pi * np.asarray(rb)**2 / (2 * R)
    f = d / np.sum(1.0 / kn)
    np.testing.assert_allclose(np.asarray(g), f**2 / d * 2.0 / (kn * np.asarray(rb)), rtol=1e-8)


# -- the grid tests ---------------------------------------------------------------------------

SRT_GRIDS = ["ss20_pb", "ss20_beam"]


def _srt_grid(name):
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), "srt")
    return generate_grid_set(grid_cfg), tcfg


@pytest.fixture(scope="module")
def static_srt():
    """name -> (StaticGridTest, its jitted call), shared so each compiles once."""
    out = {}
    for name in SRT_GRIDS:
        grid, tcfg = _srt_grid(name)
        st = GS.StaticGridTest(grid, "srt", tcfg)
        out[name] = st, jax.jit(st)
    return out


def test_traced_bond_params_equal_the_generators(static_srt):
    """bond_params(values=...) (jax.numpy Eq. 6 of the named multipliers) gives the
    generator's per-bond radii / sections."""
    for name, (st, _) in static_srt.items():
        _, p0 = GT.bond_params(st.grid, st.tcfg.beam_length)
        _, p1 = GT.bond_params(st.grid, st.tcfg.beam_length, values=st.values0)
        for a, b in zip(jax.tree_util.tree_leaves(p0), jax.tree_util.tree_leaves(p1)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-14)
    with pytest.raises(Exception, match="must name exactly"):
        GT.bond_params(st.grid, values={"young": 1.0})


@pytest.mark.parametrize("name", SRT_GRIDS)
@pytest.mark.validation
def test_static_srt_matches_the_dynamic_test(static_srt, name):
    """The dynamic SRT (clamp pulled at 0.1 m/s, damped, read at 1 %) against the linear
    static solve of the same clamps: F at 1 % within 0.1 % (measured: 0.02 % PB, < 0.01 %
    beamed), and so the secant stiffness F(1 %) / delta. The dynamic `stiffness_N_per_m` (a
    line fitted over 0.2-1 %) is not compared: the start of the pull adds a force offset
    (inertia and local damping; F/delta falls from +20 % at the first sample to the static
    value), which lowers the fitted slope by 0.5 % (PB) / 0.1 % (beamed)."""
    st, fn = static_srt[name]
    dyn, _ = GT.srt(st.grid, st.tcfg)
    out = fn(st.values0)
    assert bool(out["converged"])
    assert float(out["force_at_1pct_N"]) == pytest.approx(dyn["force_at_1pct_N"], rel=1e-3)
    secant = dyn["force_at_1pct_N"] / (0.01 * dyn["gauge_length_m"])
    assert float(out["stiffness_N_per_m"]) == pytest.approx(secant, rel=1e-3)


@pytest.mark.parametrize("name", SRT_GRIDS)
@pytest.mark.validation
def test_srt_gradient_matches_central_differences(static_srt, name):
    """Implicit gradients (cg's adjoint) of the static SRT force wrt every named parameter
    against central differences of the same static model. Step h = 1e-4 p: truncation
    ~ (h/p)^2 ~ 1e-8 relative and solver noise ~ 1e-12 / 1e-4 ~ 1e-8 (measured: 1e-3 p
    shows the truncation at 1e-7, 1e-5 p the noise at 1e-7). Error measured on the
    logarithmic sensitivity p dF/dp / F, so a parameter F does not depend on (nu: pure axial
    tension) is judged on F's scale, not against zero."""
    st, fn = static_srt[name]
    value, grad = st.value_and_grad("force_at_1pct_N")(st.values0)
    assert set(grad) == set(GT.PARAM_NAMES[st.law])
    f = lambda v: fn(v)["force_at_1pct_N"]
    for k, p in st.values0.items():
        h = 1e-4 * float(p)
        fd = (float(f(dict(st.values0, **{k: p + h}))) - float(f(dict(st.values0, **{k: p - h})))) / (2 * h)
        scale = max(abs(fd), abs(float(value)) / abs(float(p)))
        assert abs(float(grad[k]) - fd) <= 1e-6 * scale, (k, float(grad[k]), fd)
    # and the sensitivities are not trivially zero: E* (E) scales the force linearly
    e = "emod" if st.law == "pbond" else "young"
    assert float(grad[e]) * float(st.values0[e]) == pytest.approx(float(value), rel=1e-8)


# -- MAT and ASM against the dynamic tests (slow: the dynamic runs take minutes) --------------

@pytest.mark.slow
@pytest.mark.parametrize("name", ["ss20_pb", "ss20_beam"])
def test_static_mat_matches_the_dynamic_test(name):
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), "mat")
    grid = generate_grid_set(grid_cfg)
    dyn, _ = GT.mat(grid, tcfg)
    out = jax.jit(GS.StaticGridTest(grid, "mat", tcfg))(GT.grid_param_values(grid))
    assert bool(out["converged"])
    assert float(out["effective_modulus_Pa"]) == pytest.approx(dyn["effective_modulus_Pa"], rel=5e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ss20_pb", "ss20_beam"])
def test_static_asm_is_the_small_force_limit_of_the_dynamic_test(name):
    """The linear k_t equals the dynamic one at a tenth of the memo's force (0.59 N: within
    0.2 %); at 5.9 N the dynamic grid is already stiffer (stress stiffening, a geometric
    non-linearity the linear model leaves out: +1.3 % beamed, +2.3 % PB, measured)."""
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), "asm")
    grid = generate_grid_set(grid_cfg)
    st = GS.StaticGridTest(grid, "asm", tcfg)
    k_static = float(jax.jit(st)(st.values0)["stiffness_Nm_per_deg"])
    small, _ = GT.asm(grid, tcfg, force=0.1 * tcfg.asm_force)
    assert k_static == pytest.approx(small["stiffness_Nm_per_deg"], rel=2e-3)
    full, _ = GT.asm(grid, tcfg)
    assert full["stiffness_Nm_per_deg"] > k_static * 1.005


@pytest.mark.slow
@pytest.mark.parametrize("name,test,key", [("ss20_pb", "mat", "effective_modulus_Pa"),
                                           ("ss20_pb", "asm", "stiffness_Nm_per_deg")])
def test_mat_asm_gradients_match_central_differences(name, test, key):
    """As for the SRT (step 1e-4 p, log-sensitivity error): measured 4e-8 (MAT), 2e-9 (ASM)."""
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), test)
    st = GS.StaticGridTest(generate_grid_set(grid_cfg), test, tcfg)
    value, grad = st.value_and_grad(key)(st.values0)
    fn = jax.jit(st)
    f = lambda v: float(fn(v)[key])
    for k, p in st.values0.items():
        h = 1e-4 * float(p)
        fd = (f(dict(st.values0, **{k: p + h})) - f(dict(st.values0, **{k: p - h}))) / (2 * h)
        assert abs(float(grad[k]) - fd) <= 1e-6 * max(abs(fd), abs(float(value)) / abs(float(p))), k
