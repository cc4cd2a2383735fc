"""The grid calibration tests as pure dynamic runs (jaxdem/procedures/grid_tests/dynamic.py) and
the nested-checkpointed rollout (jaxdem/simulate.py): values against the static solution,
derivatives through the whole SRT against central finite differences.

The SRT here pulls at 1 m/s (ten times the configs' 0.1 m/s): the loading is complete (the
clamp reaches 1 % strain, every sample of 0.2-1 % enters the fit) in a tenth of the steps;
the full-size runs, MAT and ASM are in benchmarks/grid_dynamic.py."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import ParallelBondParams
from jaxdem.grid import generate_grid_set
from jaxdem.procedures.grid_tests import dynamic as GD
from jaxdem.procedures.grid_tests import static as GS
from jaxdem.procedures import grid_tests as GT
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system, with_params
from jaxdem.simulate import prepare, rollout

CFG = os.path.join(os.path.dirname(__file__), "..", "configs", "grids")
FAST = 1.0          # m/s


def setup(name, test="srt"):
    grid_cfg, tcfg = GT.load_test_setup(os.path.join(CFG, name + ".toml"), test)
    return generate_grid_set(grid_cfg), tcfg


@pytest.fixture(scope="module")
def beam_srt():
    grid, tcfg = setup("ss20_beam")
    dt = GD.DynamicGridTest(grid, "srt", tcfg, velocity=FAST)
    return grid, tcfg, dt, jax.jit(dt)


def central_difference(fn, values, name, rel=1e-5):
    h = rel * float(values[name])
    up, dn = dict(values), dict(values)
    up[name] = values[name] + h
    dn[name] = values[name] - h
    return (float(fn(up)) - float(fn(dn))) / (2 * h)


def check_against_fd(fn, grad, values, tol=1e-4, floor=1e-6):
    """Relative error of each derivative against its central difference (step 1e-5 of the
    value: truncation ~1e-10, round-off ~1e-12 / 1e-5 relative, both far below tol). A
    parameter the output hardly depends on (|x dF/dx| < floor |F|: nu for the SRT force,
    a sensitivity of ~1e-11) is compared at that floor instead, where the difference is
    round-off. Returns {name: (fd, error)}."""
    f0 = abs(float(fn(values)))
    out = {}
    for k in values:
        fd = central_difference(fn, values, k)
        scale = max(abs(fd), floor * f0 / abs(float(values[k])))
        out[k] = (fd, abs(float(grad[k]) - fd) / scale)
    return out


@pytest.mark.validation
def test_interface_mirrors_the_static_test(beam_srt):
    """The outputs are grid_tests.OUTPUTS' keys plus diagnostics, values0 the named
    parameters, the step count and dt fixed at set-up: a whole number of steps per sample,
    dt at most `safety` of the stiffness bound, 1 % strain the last sample."""
    grid, tcfg, dt, fn = beam_srt
    assert set(dt.values0) == set(GT.PARAM_NAMES["beam"])
    out = fn(dt.values0)
    assert set(GS.OUTPUTS["srt"]) <= set(out)
    assert dt.n_steps == dt.n_samples * dt.steps_per_sample
    assert dt.strain[-1] == pytest.approx(0.01, rel=1e-12)
    assert 0.69 < float(out["dt_ratio"]) <= 0.7 + 1e-9     # dt shortened to fit the samples
    assert dt.steps_per_sample * dt.n_samples * dt.dt * FAST == pytest.approx(0.01 * dt.gauge,
                                                                             rel=1e-12)


@pytest.mark.validation
def test_srt_agrees_with_the_static_solution(beam_srt):
    """SRT force at 1 % and the fitted stiffness against the linear static solution
    (grid_tests.static), which the driver reproduces to 0.001 % on this grid (results/statics.md).
    Within 0.1 %: at 1 m/s the viscous damping acts on the velocity relative to the pull's
    quasi-static field (frame 'static'), so what is left is inertia and the geometric
    non-linearity at 1 % strain (measured +0.011 % and -0.039 %). Damping relative to rest
    (frame 'rest') adds the viscous drag of the moving balls, +123 % measured at this speed:
    the check can fail."""
    grid, tcfg, dt, fn = beam_srt
    st = GS.StaticGridTest(grid, "srt", tcfg)
    ref = jax.jit(st)(st.values0)
    out = fn(dt.values0)
    for k in GS.OUTPUTS["srt"]:
        assert float(out[k]) == pytest.approx(float(ref[k]), rel=1e-3), k


@pytest.mark.validation
def test_srt_gradient_matches_finite_differences_beam(beam_srt):
    """Reverse mode through the whole SRT (nested checkpointing): d F(1 %) / d each beam
    parameter against central differences, relative error <= 1e-4 (float64)."""
    grid, tcfg, dt, run = beam_srt
    key = "force_at_1pct_N"
    fn = lambda v: run(v)[key]
    val, grad = dt.value_and_grad(key)(dt.values0)
    assert float(val) == pytest.approx(float(fn(dt.values0)), rel=1e-12)
    for k, (fd, err) in check_against_fd(fn, grad, dt.values0).items():
        assert err <= 1e-4, (k, float(grad[k]), fd, err)


@pytest.mark.validation
def test_srt_gradient_matches_finite_differences_pb():
    """Forward mode (a tangent per parameter) through the whole SRT of the parallel-bonded
    grid, for the fitted stiffness: each PB parameter against central differences, relative
    error <= 1e-4. Pulled at 4 m/s (the loading still complete) to keep the test short."""
    grid, tcfg = setup("ss20_pb")
    dt = GD.DynamicGridTest(grid, "srt", tcfg, velocity=4 * FAST)
    key = "stiffness_N_per_m"
    fn = jax.jit(lambda v: dt(v)[key])
    val, grad = dt.value_and_grad(key, mode="forward")(dt.values0)
    assert set(grad) == set(GT.PARAM_NAMES["pbond"])
    for k, (fd, err) in check_against_fd(fn, grad, dt.values0).items():
        assert err <= 1e-4, (k, float(grad[k]), fd, err)


@pytest.mark.validation
def test_local_damping_derivative_diverges(beam_srt):
    """The driver's local damping (-alpha |F| sign(v)) on the same path: the forward-mode
    derivative of F(1 %) wrt E through the whole SRT grows without bound (measured 4.8e+34
    N/Pa after 3,400 steps, where F / E, the derivative of a force proportional to E, is
    1.1e-7), while the viscous run's matches central differences (the tests above). The
    bound below, 1e3 x F / E, is far above any derivative the linear response can have."""
    grid, tcfg, _, _ = beam_srt
    dt = GD.DynamicGridTest(grid, "srt", tcfg, damping="local", velocity=FAST)
    fn = jax.jit(lambda v: dt(v)["force_at_1pct_N"])
    v0 = dt.values0
    val, tangent = jax.jit(lambda v: jax.jvp(lambda e: fn(dict(v, young=e)), (v["young"],),
                                             (jnp.ones_like(v["young"]),)))(v0)
    scale = float(val) / float(v0["young"])
    assert not np.isfinite(float(tangent)) or abs(float(tangent)) > 1e3 * scale


@pytest.mark.validation
def test_nested_rollout_is_the_plain_rollout_with_less_memory():
    """rollout with segments (nested checkpointing) and hoisted invariant leaves gives the
    plain scan's state to the last bit and its gradient to round-off; reverse mode then
    keeps fewer bytes of temporaries (compiled memory analysis) for 400 steps of a
    10-ball parallel-bonded chain."""
    n = 10
    x = np.zeros((n, 3))
    x[:, 0] = np.arange(n) * 2e-3
    fixed = np.zeros((n, 6), bool)
    fixed[0] = fixed[-1] = True
    presc = np.zeros((n, 6))
    presc[-1, 0] = 0.05
    b = make_spheres(x, 1e-3, density=950.0, group=GRID, fixed=fixed, prescribed=presc,
                     velocity=presc[:, :3], damping=0.3)
    sc = Scene((), (-0.02,) * 3, (0.04, 0.02, 0.02), skin=1e-3,
               timestep=TimestepPolicy("fixed"), viscous_damping=True,
               bonds=(BondInteraction("rib", "pbond"),))
    p = ParallelBondParams(jnp.asarray(7e8), jnp.asarray(2.0), jnp.full(n - 1, 0.8e-3))
    s0 = prepare(sc, make_system(sc, b, bonds=(np.stack([np.arange(n - 1), np.arange(1, n)]),),
                                 bond_params=(p,), dt=2e-8, velocity_time="half"))

    def force(e, **kw):
        s = with_params(s0, "rib", emod=e)
        s, _ = rollout(sc, s, 400, guard=False, **kw)
        return -s.bodies.force[-1, 0]

    e0 = jnp.asarray(7e8)
    plain = jax.jit(jax.value_and_grad(force)).lower(e0).compile()
    nested = jax.jit(jax.value_and_grad(lambda e: force(e, segments="sqrt", hoist=True))) \
        .lower(e0).compile()
    (f_plain, g_plain), (f_nested, g_nested) = plain(e0), nested(e0)
    assert float(f_nested) == float(f_plain)
    assert float(g_nested) == pytest.approx(float(g_plain), rel=1e-12)
    temp = lambda c: c.memory_analysis().temp_size_in_bytes
    assert temp(nested) < 0.5 * temp(plain)
