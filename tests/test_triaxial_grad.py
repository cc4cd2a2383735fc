"""Derivatives of the resilient modulus through the differentiable load-unload cycle
(jaxdem.procedures.triaxial.grad): forward mode, reverse mode and central differences agree.

The specimen is a stand-in small enough to compile and run in seconds: 32 grains on a
jittered face-centred cubic lattice (radii +-0.2 %, so neighbours overlap by up to ~4e-3 R
or just miss) in a six-wall servo box at 200 kPa. The cycle (viscous damping at zeta = 0.3
relative to the box's affine deformation, the module's default 'frame' damping) re-seats it
for 150 steps at the given properties, then loads to 0.1 % axial strain and unloads (101
steps a stage).
benchmarks/triaxial_grad.py measures the same on a ~300-grain genesis material.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import box_walls, make_spheres
from jaxdem.dynamics.controllers import init_controls
from jaxdem.dynamics.integrate import viscous_damping
from jaxdem.dynamics.step import restart
from jaxdem.procedures.triaxial import grad as TG
from jaxdem.contacts import hill_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system

E0, MU0, P_C = 29e9, 0.4, 2e5
CFG = TG.GradCycleConfig(confinement=P_C, cycle_strain=1e-3, strain_rate=2.0, dt=5e-6,
                         zeta=0.3, damping="frame", n_seat=150, segment=0)


def fcc_specimen(cells=(2, 2, 2), radius=0.01, jitter=2e-3, seed=0):
    """(scene, system): a jittered FCC packing touching a servo box (every wall at P_C)."""
    rng = np.random.default_rng(seed)
    a = 2.0 * np.sqrt(2.0) * radius
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cell = np.stack(np.meshgrid(*[np.arange(c) for c in cells], indexing="ij"), -1).reshape(-1, 3)
    x = ((cell[:, None, :] + basis[None]) * a).reshape(-1, 3)
    x = x + rng.uniform(-1, 1, x.shape) * 1e-4 * radius
    r = radius * (1.0 + jitter * rng.uniform(-1, 1, len(x)))
    lo, hi = (x - r[:, None]).min(0) + 1e-6, (x + r[:, None]).max(0) - 1e-6
    b = make_spheres(x, r, density=2650.0, young=E0, poisson=0.15, damping=CFG.zeta)
    walls = box_walls(lo, hi, emod=5e8)
    size = hi - lo
    sc = Scene((PairInteraction("gg", "hill"),), tuple(lo - size), tuple(hi + size), skin=2e-3,
               timestep=TimestepPolicy("fixed"), controls=("servo", "platens"),
               viscous_damping=True)
    ctl = init_controls(walls, sc.controls, servo=dict(target=P_C, active=True, v_lim=0.1))
    s = make_system(sc, b, walls, (hill_params(fric=MU0),), dt=CFG.dt, control=ctl,
                    velocity_time="half")
    return sc, s


@pytest.fixture(scope="module")
def specimen():
    sc, s = fcc_specimen()
    return TG.differentiable_specimen(sc, s, skin=2e-3, cfg=CFG)


def _values(emod=E0, fric=MU0):
    return {"emod": jnp.asarray(emod), "fric": jnp.asarray(fric)}


def test_frame_damping_cancels_the_drag_of_a_body_moving_with_the_frame():
    """box_frame_velocity interpolates the wall velocities affinely (exact at the walls and
    the centre), and frame_damping_force cancels the engine's viscous damping force of a
    body that moves with the frame, and only of it. Tolerance 1e-12 relative: the same
    products in float64, rounding only."""
    sc, s = fcc_specimen()
    w = s.walls
    v_wall = np.zeros((6, 3))
    v_wall[4, 2], v_wall[5, 2] = 0.01, -0.01          # platens approach: eps_dot_z < 0
    v_wall[0, 0], v_wall[1, 0] = -0.002, 0.004        # x walls apart, centre drifting +x
    w = w.replace(velocity=jnp.asarray(v_wall))
    pts = np.asarray(w.point)
    lo = np.array([pts[0, 0], pts[2, 1], pts[4, 2]])
    hi = np.array([pts[1, 0], pts[3, 1], pts[5, 2]])
    probe = jnp.asarray(np.stack([lo, hi, 0.5 * (lo + hi)]))
    vf = np.asarray(TG.box_frame_velocity(w, probe))
    np.testing.assert_allclose(vf[0], [-0.002, 0.0, 0.01], rtol=1e-12)
    np.testing.assert_allclose(vf[1], [0.004, 0.0, -0.01], rtol=1e-12)
    np.testing.assert_allclose(vf[2], [0.001, 0.0, 0.0], rtol=1e-12, atol=1e-15)
    s = restart(sc, s, jnp.asarray(True))
    b = s.bodies
    v_frame = TG.box_frame_velocity(w, b.position)
    f_frame = TG.frame_damping_force(b, s.stiffness, v_frame)
    f_with, _ = viscous_damping(b.replace(velocity=v_frame), s.stiffness)
    scale = float(jnp.max(jnp.abs(f_with)))
    assert scale > 0
    np.testing.assert_allclose(np.asarray(f_with + f_frame), 0.0, atol=1e-12 * scale)
    f_rest, _ = viscous_damping(b.replace(velocity=jnp.zeros_like(v_frame)), s.stiffness)
    np.testing.assert_allclose(np.asarray(f_rest + f_frame), np.asarray(f_frame), atol=1e-12 * scale)


@pytest.mark.validation
def test_resilient_modulus_derivatives_match_central_differences(specimen):
    """d MR / dE and d MR / d mu by forward mode (jvp) and by reverse mode (grad through the
    checkpointed scan) against central differences at h = 1e-5 relative, with the
    frame-relative viscous damping.

    Tolerances: grad vs jvp 1e-8 relative (the same derivative by two orderings of the same
    float64 operations: rounding only). FD vs jvp 1e-4 relative. Measured on this specimen
    (FD/AD - 1 for E; mu, with the pair slots that open/close + slip at other steps between
    the +-h runs): h = 1e-2: -6.0e-3 (14 + 48); -2.5e-2 (8 + 53); h = 1e-3: -4.1e-4
    (4 + 10); -1.3e-2 (0 + 7); h = 1e-4: 4.7e-6 (0 + 1); -1.2e-4 (0 + 1); h = 1e-5:
    -5.8e-7 (0); 5.3e-7 (0); h = 1e-6: -3.2e-6 (0); -9.8e-6 (0); h = 1e-7: 5.8e-5;
    -3.0e-5 (rounding). So FD measures the derivative once the steps are small enough that
    no contact switches; at h = 1e-5 the errors are ~200x below 1e-4, which in turn is far
    below the error of a derivative that loses a dependence (with the stiffness sums of the
    frame damping term cut from the derivative by stop_gradient, forward mode was off by
    +19 % (E) and -4 % (mu)). The event count is asserted too: fewer than 3 pair slots
    switch differently at h = 1e-5."""
    sc, s = specimen
    cycle = TG.make_cycle(sc, s, CFG, events=True)

    def run(v, t, system):
        out, tan = jax.jvp(lambda x: cycle(x, system), (v,), (t,))
        return out, tan["mr"]

    run = jax.jit(run)
    base, d_e = run(_values(), _values(1.0, 0.0), s)
    _, d_mu = run(_values(), _values(0.0, 1.0), s)
    d_e, d_mu = float(d_e), float(d_mu)
    assert bool(base["guard_ok"])              # the fixed lists held for the whole cycle
    assert bool(base["crossed"])               # the unload reached zero deviator
    assert float(base["mr"]) > 0 and float(base["q_peak"]) > 0
    # contacts do open/close and slip in the nominal cycle: the test is not of a linear spring
    changes = TG.contact_changes(base, int(base["n_load"]))
    assert changes["pairs_open_or_close"] > 0 and changes["pairs_slipping"] > 0

    mr = TG.make_cycle(sc, s, CFG)
    g = jax.jit(jax.grad(lambda v, system: mr(v, system)["mr"]))(_values(), s)
    assert float(g["emod"]) == pytest.approx(d_e, rel=1e-8)
    assert float(g["fric"]) == pytest.approx(d_mu, rel=1e-8)

    zero = _values(0.0, 0.0)
    for name, x0, d in (("emod", E0, d_e), ("fric", MU0, d_mu)):
        h = 1e-5 * x0
        vp, vm = _values(), _values()
        vp[name], vm[name] = jnp.asarray(x0 + h), jnp.asarray(x0 - h)
        (op, _), (om, _) = run(vp, zero, s), run(vm, zero, s)
        changed = TG.compare_events(op, om)
        assert changed["pairs_open_close_differ"] + changed["pairs_slip_differ"] < 3, changed
        fd = (float(op["mr"]) - float(om["mr"])) / (2 * h)
        assert abs(d) > 0
        assert fd == pytest.approx(d, rel=1e-4), name
