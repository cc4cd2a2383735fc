"""Material genesis: servo walls, the packing phases, materials on disk, bad input.

The specimens here are small (about 50 grains of the AG grading in a 60 x 60 x 90 mm box)
so that a whole genesis runs in seconds; the full AG / AG_SS20 materials are run by
benchmarks/genesis_table.py.
"""
import dataclasses
import os

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import validation as V
from jaxdem.bodies import box_walls, make_spheres
from jaxdem.bodies.vessel import servo_state, vessel_lengths, wall_stress
from jaxdem.dynamics.controllers import init_controls, servo_error
from jaxdem.dynamics.step import make_step
from jaxdem.procedures import genesis as G
from jaxdem.scene import Scene, TimestepPolicy, make_system
from jaxdem.simulate import Simulation

GRID_TOML = os.path.join(os.path.dirname(__file__), "..", "configs", "grids", "ss20_pb.toml")


def small_config(grid=None, **packing):
    raw = dict(name="small", grains=dict(fric=0.4, damping=0.7),
               grading=dict(kind="uniform", d_lo=0.014, d_hi=0.020),
               vessel=dict(kind="polyaxial", size=[0.06, 0.06, 0.09], emod=5e8),
               packing=dict(dict(seed=3, pressure=2e5, cloud_porosity=0.58, n_lim=60000,
                                 check_every=250), **packing))
    if grid:
        raw["grid"] = grid
    return G.material_from_dict(raw, base_dir=os.path.dirname(GRID_TOML))


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("genesis")
    summary, gen = G.run_genesis(small_config(), str(out), progress=False)
    return summary, gen, out


# -- servo ----------------------------------------------------------------------------------

def _one_ball_in_box(target, v_lim=0.5, dtype=jnp.float64):
    """One fixed ball in the middle of a box whose six walls start 2 mm away from it."""
    r = 0.01
    b = make_spheres([[0.0, 0.0, 0.0]], [r], fixed=np.ones((1, 6), bool), dtype=dtype)
    walls = box_walls(np.full(3, -(r + 0.002)), np.full(3, r + 0.002), emod=5e8, dtype=dtype)
    sc = Scene((), (-0.05,) * 3, (0.05,) * 3, skin=1e-3,
               timestep=TimestepPolicy("fixed"), controls=("servo",))
    c = init_controls(walls, sc.controls, dtype,
                      servo=dict(target=target, active=True, v_lim=v_lim))
    return sc, make_system(sc, b, walls, (), dt=2e-6, control=c)


@pytest.mark.validation
def test_servo_in_float32():
    """The same servo in float32 reaches the target pressure to 1e-3: a wall coordinate of
    0.012 m has an ulp of ~1e-9 m against a ~7e-6 m overlap, so P is resolved to ~2e-4."""
    sc, s = _one_ball_in_box(2e5, dtype=jnp.float32)
    sim = Simulation(sc, s)
    sim.run(7500)
    st = sim.system
    assert st.walls.point.dtype == jnp.float32 and st.control["servo"].gain.dtype == jnp.float32
    assert float(servo_error(st)) < 1e-3


def test_servo_closes_at_v_lim_then_holds_the_target_pressure():
    """With no wall contact the servo closes at exactly v_lim; once touching, the gain
    G = alpha A / (sum k dt) drives the pressure to the target. The single ball is held, so
    the end state is exact: P = k_n delta / A with the linear facet law k_n = pi R E*
    (docs/model.md §2). Tolerance 1e-6: the servo's fixed point, reached geometrically."""
    target = 2e5
    sc, s = _one_ball_in_box(target)
    sim = Simulation(sc, s)
    sim.run(1)
    w = sim.system.walls
    speed = np.linalg.norm(np.asarray(w.velocity), axis=1)
    np.testing.assert_allclose(speed, 0.5, rtol=1e-12)
    # still closing after 1.5 mm of travel at 0.5 m/s: 1500 steps of 2e-6 s
    sim.run(1499)
    assert np.all(np.asarray(servo_state(sim.system.walls)[1]) == 0)
    sim.run(6000)
    st = sim.system
    p, kn, area = (np.asarray(a) for a in servo_state(st.walls))
    assert float(servo_error(st)) < 1e-6
    L = np.asarray(vessel_lengths(st.walls))
    delta = 0.5 * (2 * 0.01 - L)                  # overlap with each wall
    k = np.pi * 0.01 * 5e8
    np.testing.assert_allclose(k * delta / (0.5 * area), target, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(wall_stress(st.walls)), -target, rtol=1e-6)


@pytest.mark.validation
def test_cylinder_servo_reaches_radial_and_axial_targets():
    """Cylindrical vessel: four held balls at radius 30 mm in the mid-plane; the cylinder
    wall servo (radius) and the platen servo (z) reach their own targets. End state exact:
    P_r = 4 k delta_r / (2 pi R_c H) and P_z = 4 k delta_z / (pi R_c^2) with k = pi R E*
    (tolerance 1e-6: the servo's fixed point)."""
    from jaxdem.bodies import cylinder_vessel
    r, ring = 0.01, 0.03
    ang = np.arange(4) * np.pi / 2
    x = np.stack([ring * np.cos(ang), ring * np.sin(ang), np.zeros(4)], 1)
    b = make_spheres(x, [r] * 4, fixed=np.ones((4, 6), bool))
    walls = cylinder_vessel(np.zeros(3), ring + r + 0.002, 2 * r + 0.004, emod=5e8)
    sc = Scene((), (-0.1,) * 3, (0.1,) * 3, skin=1e-3, timestep=TimestepPolicy("fixed"),
               controls=("servo",))
    target = np.array([1e5, 3e5])                        # (r, z)
    c = init_controls(walls, sc.controls, servo=dict(target=target, active=True, v_lim=0.5))
    sim = Simulation(sc, make_system(sc, b, walls, (), dt=2e-6, control=c))
    sim.run(12000)
    st = sim.system
    assert float(servo_error(st)) < 1e-6
    L = np.asarray(vessel_lengths(st.walls))            # (D, D, H)
    k = np.pi * r * 5e8
    d_r = ring + r - 0.5 * L[0]
    d_z = r - 0.5 * L[2]
    np.testing.assert_allclose(4 * k * d_r / (np.pi * L[0] * L[2]), target[0], rtol=1e-6)
    np.testing.assert_allclose(4 * k * d_z / (0.25 * np.pi * L[0] ** 2), target[1], rtol=1e-6)
    sig = np.asarray(wall_stress(st.walls))
    np.testing.assert_allclose(sig, -target[[0, 0, 1]], rtol=1e-6)


def test_wall_strain_of_a_moved_box():
    """Engineering strains (L - L0)/L0 and the volumetric strain of a box whose walls moved
    by known amounts (exact up to round-off)."""
    from jaxdem.bodies.vessel import wall_strain
    lo, hi = np.array([-0.05, -0.05, -0.1]), np.array([0.05, 0.05, 0.1])
    w = box_walls(lo, hi, emod=5e8)
    shift = np.array([[0.001, 0, 0], [-0.001, 0, 0], [0, 0.002, 0], [0, 0, 0], [0, 0, 0.004], [0, 0, 0]])
    w2 = w.replace(point=w.point + shift)
    eps = np.asarray(wall_strain(w2, np.asarray(vessel_lengths(w))))
    want = np.array([-0.002 / 0.1, -0.002 / 0.1, -0.004 / 0.2])
    np.testing.assert_allclose(eps[:3], want, rtol=1e-12)
    np.testing.assert_allclose(eps[3], np.prod(1 + want) - 1, rtol=1e-12)


def test_servo_gain_formula():
    """The gain after a refresh step equals alpha * A / (sum k_n * dt) (docs/model.md §6.2),
    to round-off (1e-12)."""
    sc, s = _one_ball_in_box(1e5)
    sim = Simulation(sc, s)
    sim.run(3500)              # the walls touch after 2 mm at 0.5 m/s: 2000 steps
    st = sim.system
    _, kn, area = (np.asarray(a) for a in servo_state(st.walls))
    assert np.all(kn > 0)
    # advance to just after a refresh step (step % 25 == 0)
    sim.run(25 - int(st.step) % 25)
    st = sim.system
    _, kn, area = (np.asarray(a) for a in servo_state(st.walls))
    want = 0.5 * area / (kn * float(st.dt_prev))
    np.testing.assert_allclose(np.asarray(st.control["servo"].gain), want, rtol=1e-12)


def test_servo_traced_only_in_servo_scenes():
    """Only the controllers a scene lists are in its compiled step, each under its own
    control_<name> scope: a servo-only scene has no platens, calm or plate code, a scene
    without controllers none at all, and listing them all traces every one."""
    from jaxdem.dynamics.controllers import CONTROLLERS
    sc, s = _one_ball_in_box(1e5)

    def lowered(scene, control):
        s2 = make_system(scene, s.bodies, s.walls, (), dt=2e-6, control=control)
        return jax.jit(make_step(scene)).lower(Simulation(scene, s2).system).as_text(debug_info=True)

    txt = lowered(sc, s.control)
    assert "control_servo" in txt
    for name in set(CONTROLLERS) - {"servo"}:
        assert f"control_{name}" not in txt, name
    sc0 = dataclasses.replace(sc, controls=())
    txt0 = lowered(sc0, None)
    assert not [n for n in CONTROLLERS if f"control_{n}" in txt0]
    sc_all = dataclasses.replace(sc, controls=tuple(CONTROLLERS))
    txt_all = lowered(sc_all, init_controls(s.walls, sc_all.controls,
                                            plate=dict(plane=5, target=10.0)))
    for name in CONTROLLERS:
        assert f"control_{name}" in txt_all, name


def test_control_mismatch_is_a_config_error():
    sc, s = _one_ball_in_box(1e5)
    with pytest.raises(V.ConfigError, match="control"):
        make_system(dataclasses.replace(sc, controls=()), s.bodies, s.walls, (), control=s.control)
    with pytest.raises(V.ConfigError, match="control"):
        make_system(dataclasses.replace(sc, controls=("servo", "calm")), s.bodies, s.walls, (),
                    control=s.control)
    with pytest.raises(V.ConfigError, match="servo.target"):
        init_controls(s.walls, ("servo",), servo=dict(target=0.0, active=True))
    with pytest.raises(V.ConfigError, match="not registered"):
        Scene((), (-0.05,) * 3, (0.05,) * 3, skin=1e-3, controls=("servo", "thermostat"))
    with pytest.raises(V.ConfigError, match="does not list"):
        init_controls(s.walls, ("servo",), calm=dict(every=5))
    # the controllers run in registry order whatever the order listed
    sc2 = Scene((), (-0.05,) * 3, (0.05,) * 3, skin=1e-3, controls=("calm", "platens", "servo"))
    assert sc2.controls == ("calm", "servo", "platens")


# -- a whole genesis ------------------------------------------------------------------------

@pytest.mark.validation
def test_small_genesis_converges_and_reports(small_run):
    """Every phase's criterion holds where the phase ended; the material is at the target
    pressure (walls within eps_P = 1e-2 at the end of confinement; the finalization changes
    friction only, so allow 2 eps_P after it) and in equilibrium (aratio <= 8e-3)."""
    summary, gen, out = small_run
    r = summary["report"]
    assert [p["phase"] for p in summary["phases"]] == ["calm", "relax", "confine", "finalize"]
    assert r["aratio"] <= gen.cfg.packing.aratio
    assert abs(-r["wall_mean_stress_Pa"] / 2e5 - 1) <= 2 * gen.cfg.packing.tol_pressure
    rec = gen.records()
    confine = np.nonzero(rec["phase"][:, 0] == 2)[0]
    assert rec["servo_error"][confine[-1], 0] <= gen.cfg.packing.tol_pressure
    assert rec["aratio"][confine[-1], 0] <= gen.cfg.packing.aratio
    # a frictionless pack of near-uniform spheres: porosity between RCP-like and loose values
    # (measured 0.370-0.404 over seeds 1-6, natively and with XLA_FLAGS=--xla_cpu_max_isa=AVX2)
    assert 0.30 < r["porosity"] < 0.45
    # The spheres' coordination counts rattlers and no wall contacts, so the isostatic 4-6 of
    # the load-bearing grains is no bound on it: it is the packing's luck, 3.37-4.93 over the
    # same 12 packings (mean 4.43, s.d. 0.46; the former bound 4.0 failed natively for seeds
    # 5 and 6). 2.5 is 4 s.d. below the mean; the contact count (a connected load-bearing
    # network has more contacts than grains; measured 1.5-1.85 per grain) holds for any packing.
    assert r["coordination"] > 2.5
    assert r["contacts_grain-grain"] > r["n_grains"]
    assert r["measured_mean_stress_Pa"] < 0
    # the Love average over the whole vessel (contacts and wall contacts) is the wall stress
    # in equilibrium; the unbalanced forces (aratio <= 8e-3) allow a few per mille
    print("vessel average / wall", r["vessel_average_mean_stress_Pa"] / r["wall_mean_stress_Pa"])
    assert abs(r["vessel_average_mean_stress_Pa"] / r["wall_mean_stress_Pa"] - 1) < 1e-2
    # the grains the cloud made, less any expelled while calming
    assert r["n_grains"] == summary["cloud"]["n_grains"] - sum(summary["deleted_grains"])
    for f in ("material.h5", "summary.json", "mean_stress.png", "material.png"):
        assert os.path.exists(os.path.join(out, f))
    # friction: mu_CA during confinement, mu afterwards
    assert float(gen.sim.systems.params["grain-grain"].fric[0]) == 0.4


@pytest.mark.validation
def test_material_round_trip_is_bit_exact(small_run):
    """Every leaf of the saved System (bodies, walls, contacts with shear and moisture
    history, servo state) comes back with the same dtype and bits."""
    summary, gen, out = small_run
    scene, system, cfg, grid = G.load_material(os.path.join(out, "material.h5"))
    want = G.member_system(gen.sim.systems, 0)
    a, ta = jax.tree_util.tree_flatten(want)
    b, tb = jax.tree_util.tree_flatten(system)
    assert ta == tb
    for x, y in zip(a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y)
    assert cfg.name == "small" and scene == gen.scene
    with h5py.File(os.path.join(out, "material.h5"), "r") as f:
        assert "history" in f and "system" in f


@pytest.mark.validation
def test_checkpoint_resume_is_bit_exact(tmp_path):
    """A genesis interrupted after a checkpoint and resumed from it ends in exactly the state
    of the uninterrupted run (same chunks, same pair lists, same arithmetic)."""
    cfg = small_config(n_lim=60000)
    _, ref = G.run_genesis(cfg, str(tmp_path / "ref"), progress=False)

    ckpt = str(tmp_path / "ckpt.h5")
    gen = G.Genesis(cfg, progress=False, checkpoint=ckpt, checkpoint_every=1000)
    stop_at = int(ref.sim.systems.step[0]) // 2
    real_record = gen._record

    def interrupted():
        if int(gen.sim.systems.step[0]) >= stop_at:
            raise KeyboardInterrupt
        return real_record()

    gen._record = interrupted
    with pytest.raises(KeyboardInterrupt):
        gen.run()
    resumed = G.Genesis.resume(ckpt, cfg, progress=False)
    assert 0 < int(resumed.sim.systems.step[0]) < int(ref.sim.systems.step[0])
    resumed.run()
    a = jax.tree_util.tree_leaves(ref.sim.systems.bodies)
    b = jax.tree_util.tree_leaves(resumed.sim.systems.bodies)
    for x, y in zip(a, b):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert int(resumed.sim.systems.step[0]) == int(ref.sim.systems.step[0])


@pytest.mark.validation
def test_n_lim_stops_with_the_state_saved(tmp_path):
    """A phase that cannot converge in n_lim steps raises GenesisError naming the phase and
    its criterion, and leaves a loadable state."""
    cfg = small_config(n_lim=500)
    with pytest.raises(G.GenesisError, match="did not converge within n_lim = 500") as exc:
        G.run_genesis(cfg, str(tmp_path), progress=False)
    msg = str(exc.value)
    assert "criterion" in msg and exc.value.path and os.path.exists(exc.value.path)
    with h5py.File(exc.value.path, "r") as f:
        assert "system" in f


@pytest.mark.validation
def test_ensemble_members_are_one_vmapped_program():
    """Two members with different seed, mu_CA and pressure (resample mode: a fixed grain
    count) run as one batch; each ends at its own pressure within eps_P (and the servo
    targets are the traced per-member values)."""
    cfg = small_config(exclusion="resample", n_lim=80000)
    members = [G.Member(seed=1, fric_ca=0.0, pressure=2e5), G.Member(seed=2, fric_ca=0.2, pressure=4e5)]
    gen = G.Genesis(cfg, members, progress=False)
    gen.run()
    rec = gen.records()
    confine = np.nonzero(rec["phase"][:, 0] == 2)[0][-1]
    np.testing.assert_allclose(rec["wall_pressure"][confine], [2e5, 4e5], rtol=cfg.packing.tol_pressure * 1.5)
    np.testing.assert_array_equal(np.asarray(gen.sim.systems.control["servo"].target),
                                  [[2e5] * 3, [4e5] * 3])
    # different seeds: different packings
    x = np.asarray(gen.sim.systems.bodies.position)
    assert not np.allclose(x[0], x[1])


# -- grid embedment -------------------------------------------------------------------------

def _small_grid_toml(tmp_path):
    text = open(GRID_TOML).read()
    path = tmp_path / "grid.toml"
    # one {2,2} grid (a single aperture) centred in the small vessel
    text = text.replace("n_g = 3 ", "n_g = 1 ").replace("n_x = 3 ", "n_x = 2 ").replace(
        "n_y = 3\n", "n_y = 2\n").replace("c = [-0.039, -0.039, -0.060]", "c = [-0.0195, -0.0195, 0.0]")
    path.write_text(text)
    return str(path)


@pytest.mark.validation
def test_grid_embedment_bonds_follow_the_grains(tmp_path):
    """The grid's bonds join grid balls (indices after the grains), the grid is fixed until
    the embed phase and free afterwards, and it stores strain energy at the end. Its masses
    are x100 (packing.grid_density_scale) only while it packs free: the material keeps the
    real ones."""
    cfg = small_config(grid=dict(config=_small_grid_toml(tmp_path)), cloud_porosity=0.5,
                       grid_density_scale=100.0, n_lim=80000)
    scene, systems, info, grid = G.build(cfg)
    s = G.member_system(systems, 0)
    n = info["n_grains"]
    idx = np.asarray(s.bonds["grid"].idx)
    assert idx.min() >= n and idx.max() == n + grid.n_balls - 1
    np.testing.assert_array_equal(idx - n, grid.bonds.T)
    assert np.asarray(s.bodies.fixed)[n:].all() and not np.asarray(s.bodies.fixed)[:n].any()
    x = np.asarray(s.bodies.position)[:n]
    r = np.asarray(s.bodies.radius)[:n]
    assert not grid.exclusion_contains(x, r).any()
    mass0 = np.asarray(s.bodies.mass)
    gen = G.Genesis(cfg, progress=False)
    gen.run(until="embed")
    mass = np.asarray(G.member_system(gen.sim.systems, 0).bodies.mass)
    np.testing.assert_allclose(mass[n:], 100.0 * mass0[n:], rtol=1e-12)
    np.testing.assert_array_equal(mass[:n], mass0[:n])
    gen.run()
    st = G.member_system(gen.sim.systems, 0)
    np.testing.assert_allclose(np.asarray(st.bodies.mass), mass0, rtol=1e-12)
    assert [p["phase"] for p in gen.phase_log] == ["calm", "relax", "confine", "embed", "finalize"]
    assert not np.asarray(st.bodies.fixed).any()
    rep = G.material_report(gen.scene, st, gen.regions)
    assert rep["grid_strain_energy_J"] > 0
    assert rep["contacts_grain-grid"] > 0 and rep["contacts_bond:grid"] == grid.n_bonds


# -- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("change, field", [
    (dict(packing=dict(pressure=0.0)), "packing.pressure"),
    (dict(packing=dict(pressure=-1e5)), "packing.pressure"),
    (dict(packing=dict(cloud_porosity=1.2)), "packing.cloud_porosity"),
    (dict(grading=dict(kind="binned", bins=[[0.01, 0.02, 0.5], [0.02, 0.03, 0.4]])), "grading.bins"),
    (dict(vessel=dict(kind="box")), "vessel.kind"),
    (dict(packing=dict(exclusion="keep")), "packing.exclusion"),
    (dict(colour="red"), "unknown field"),
])
def test_bad_material_input_names_the_field(change, field):
    raw = dict(name="bad", grading=dict(kind="uniform", d_lo=0.014, d_hi=0.020))
    for k, v in change.items():
        raw[k] = dict(raw.get(k, {}), **v) if isinstance(v, dict) else v
    with pytest.raises(V.ConfigError, match=field):
        G.build(G.material_from_dict(raw))


def test_grid_outside_vessel_is_a_config_error():
    cfg = small_config(grid=dict(config=GRID_TOML))      # the 3-grid AG set in a 60 mm box
    with pytest.raises(V.ConfigError, match="grid"):
        G.build(cfg)


def test_unreachable_cloud_porosity_is_a_config_error(tmp_path):
    """With the grid's exclusion region taking part of the vessel, a nearly solid cloud
    cannot be placed."""
    cfg = small_config(grid=dict(config=_small_grid_toml(tmp_path)), cloud_porosity=0.001)
    with pytest.raises(V.ConfigError, match="cannot be reached"):
        G.build(cfg)


SMALL_TOML = """
[material]
name = "small"
[material.grains]
fric = 0.4
damping = 0.7
[material.grading]
kind = "uniform"
d_lo = 0.014
d_hi = 0.020
[material.vessel]
kind = "polyaxial"
size = [0.06, 0.06, 0.09]
emod = 5.0e8
[material.packing]
seed = 3
pressure = 2.0e5
cloud_porosity = 0.58
n_lim = 60000
check_every = 250
"""


@pytest.mark.validation
def test_cli_genesis_writes_material_summary_and_figures(tmp_path, capsys):
    """`jaxdem genesis CONFIG --out DIR` (the same small material as above, so the compiled
    step is shared): exit 0 and the three kinds of output; with --n-lim too small, exit 3
    and a message naming the criterion; a bad field, exit 2."""
    from jaxdem.cli import main
    import json
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    out = tmp_path / "out"
    assert main(["genesis", str(cfg), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["report"]["n_grains"] > 30
    for f in ("material.h5", "mean_stress.png", "material.png"):
        assert (out / f).exists()
    assert main(["genesis", str(cfg), "--out", str(tmp_path / "fail"), "--n-lim", "300"]) == 3
    assert "criterion" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL_TOML.replace("pressure = 2.0e5", "pressure = -1.0"))
    assert main(["genesis", str(bad), "--out", str(tmp_path / "bad")]) == 2
    assert "packing.pressure" in capsys.readouterr().err


def test_a_config_changed_in_code_is_stored_as_it_ran(tmp_path):
    """The config stored with a material comes from the config's fields, so a change made in
    code (with_packing, dataclasses.replace) is what load_material reads back, not the stale
    TOML text; the round trip material_to_dict -> material_from_dict is the identity."""
    cfg = small_config()
    changed = G.with_packing(dataclasses.replace(
        cfg, grading=dataclasses.replace(cfg.grading, multiplier=1.1)), fric_ca=0.3, seed=7)
    back = G.material_from_dict(G.material_to_dict(changed), changed.base_dir, changed.source)
    assert back == changed
    binned = dataclasses.replace(cfg, grading=G.Grading(kind="binned", bins=((0.01, 0.012, 0.4),
                                                                          (0.012, 0.02, 0.6))))
    assert G.material_from_dict(G.material_to_dict(binned), binned.base_dir, binned.source) == binned
