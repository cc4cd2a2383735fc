"""Triaxial test: strain-controlled platens, seating, load-unload stages, moisture,
traced test inputs, resume, results on disk, bad input.

The specimen is the small genesis material of test_genesis.py (about 50 grains of the AG
grading in a 60 x 60 x 90 mm box at 200 kPa), so a whole test runs in seconds; the AG
examples themselves are run by benchmarks/triaxial_table.py.
"""
import dataclasses
import json
import os

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import validation as V
from jaxdem.bodies import box_walls, make_spheres
from jaxdem.contacts.hill import WET
from jaxdem.dynamics.controllers import control_strain, init_controls
from jaxdem.dynamics.step import make_step
from jaxdem.procedures import genesis as G
from jaxdem.procedures import triaxial as T
from jaxdem.procedures.triaxial import analysis as TA
from jaxdem.contacts import hill_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system

from helpers import stand_in_case
from test_genesis import small_config

# the small test: confinement = the material pressure, 0.5 % cycle at 2 /s (~700 steps a stage)
TEST = T.TestConfig(confinement=2e5, strain_rate=2.0, cycle_strain=5e-3, seat_aratio=1e-4,
                    record_every=25, check_every=250, n_lim=100000)


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    out = tmp_path_factory.mktemp("material")
    G.run_genesis(small_config(), str(out), progress=False)
    return str(out / "material.h5")


def _specimens(path, n=1, wet=False):
    scene, system, cfg, _ = G.load_material(path)
    systems = jax.tree_util.tree_map(lambda a: jnp.stack([a] * n), system)
    return T.scene_for_test(scene, wet), systems


@pytest.fixture(scope="module")
def dry_run(material):
    scene, systems = _specimens(material)
    tri = T.Triaxial(TEST, scene, systems, progress=False).run()
    return tri, tri.records(), tri.trace()


# -- strain-controlled platens ----------------------------------------------------------------

def _platens_on_z(**control):
    """One free ball in a 0.1 m box whose z walls are strain-controlled at 10 /s (the other
    control fields as given); fixed dt = 1e-5 s. (system, jitted step)."""
    b = make_spheres(np.zeros((1, 3)), [0.005], density=2650.0, young=29e9, poisson=0.15)
    walls = box_walls(np.full(3, -0.05), np.full(3, 0.05), emod=5e8)
    sc = Scene((PairInteraction("gg", "hill"),), (-0.1,) * 3, (0.1,) * 3, skin=1e-3,
               timestep=TimestepPolicy("fixed"), controls=("servo", "platens"))
    c = init_controls(walls, sc.controls, servo=dict(target=1.0, active=False))
    c["platens"] = c["platens"].replace(strain_on=jnp.array([False, False, True]),
                                        rate=jnp.asarray(10.0), **control)
    s = make_system(sc, b, walls, (hill_params(),), dt=1e-5, control=c)
    return s, jax.jit(lambda s: make_step(sc)(s)[0])


def test_strain_control_lands_on_the_target_and_holds():
    """A wall pair under strain control moves at most at 1/2 rate L0 per wall, lands on the
    target strain to rounding (1e-12: the last step's velocity is the exact remainder) and
    then stays; the other directions are untouched."""
    s, step = _platens_on_z(strain_target=jnp.array([0, 0, -0.01]))
    speeds, strains = [], []
    for _ in range(150):        # 0.01 strain at 10 /s = 1e-3 s = 100 steps, then hold
        s = step(s)
        speeds.append(float(jnp.max(jnp.abs(s.walls.velocity[4:, 2]))))
        strains.append(np.asarray(control_strain(s)))
    strains = np.asarray(strains)
    assert max(speeds) <= 0.5 * 10.0 * 0.1 * (1 + 1e-12)
    assert abs(strains[-1, 2] + 0.01) < 1e-12
    assert np.all(np.abs(strains[105:, 2] + 0.01) < 1e-12)        # holds after landing
    assert np.all(strains[:, :2] == 0.0)
    assert speeds[-1] < 1e-9


def test_a_schedule_of_targets_advances_on_the_device():
    """Targets (-1 %, -0.5 %): the second applies from the step after the first lands; the
    landing step is labelled with the stage it ran in; the last target holds."""
    s, step = _platens_on_z(strain_target=jnp.array([0, 0, -0.01]),
                            schedule=jnp.array([-0.01, -0.005]), strain_tol=jnp.asarray(1e-9))
    rows = []
    for _ in range(200):
        s = step(s)
        rows.append((float(control_strain(s)[2]), int(s.control["platens"].step_stage),
                     int(s.control["platens"].stage)))
    eps, ran, now = (np.asarray(v) for v in zip(*rows))
    k = int(np.argmax(ran == 1))                         # first step run in stage 1
    assert abs(eps[k - 1] + 0.01) < 1e-12 and ran[k - 1] == 0 and now[k - 1] == 1
    assert eps[k] > eps[k - 1]                           # reversed right after landing
    assert abs(eps[-1] + 0.005) < 1e-12 and now[-1] == 1


# -- the test on the small material -------------------------------------------------------------

@pytest.mark.validation
def test_stages_end_on_their_strains_under_the_confinement(dry_run):
    """Each stage ends on its target axial strain (within tol_strain of the increment) with
    the lateral servo near P_c; strains were zeroed at the start of loading."""
    tri, rec, tr = dry_run
    stage = tr["stage"][:, 0]
    ea = tr["eps_a"][:, 0]
    for k, target in ((0, -TEST.cycle_strain), (1, 0.0)):
        last = np.nonzero(stage == k)[0][-1]
        assert abs(ea[last] - target) <= TEST.tol_strain * TEST.cycle_strain
        lateral = -tr["sigma_r"][last, 0]
        # the lateral servo lags the moving platens at the fast 2 /s of this small test: over
        # five seeds of this material the stage-end error was 1-6.5 % and the largest during
        # loading 6.7 %; over seeds 1-6 natively and with AVX2 code (12 packings) the
        # stage-end error was 0.9-5.5 % and the largest over both stages 9.8 % (max_servo_
        # error_loading); 10 eps_P bounds the stage ends (a lateral wall held still instead would
        # see the lateral stress rise by several P_c here). Every run reports its own
        # (max_servo_error_loading; about 1 % for AG at 1 /s)
        assert abs(lateral - TEST.confinement) <= 10 * TEST.tol_pressure * TEST.confinement
    first = np.nonzero(rec["stage"][:, 0] == 0)[0][0]
    assert rec["eps_a"][first, 0] == 0.0
    # loading compresses and raises the deviator (compression +)
    peak = np.nonzero(stage == 0)[0][-1]
    assert -tr["sigma_d"][peak, 0] > 0.1 * TEST.confinement


@pytest.mark.validation
def test_resilient_modulus_matches_the_trace(dry_run):
    """analyse() against an independent recomputation from the per-step trace: the secant
    from the peak to the zero-deviator crossing (linear interpolation between the two steps
    around it) to 1e-9; the slope is positive. The measurement-based MR comes from the
    records (every 25 steps), and which records it gets is the packing's luck: over seeds
    1-6, natively and with XLA_FLAGS=--xla_cpu_max_isa=AVX2 (12 packings), the measured
    deviator reached zero 1 to 17 records after the peak record, or not in the stage; the
    measured MR had 2 to 21 points in 10 of them, and in 2 (seed 3 with AVX2, seed 6
    natively) the measured strain was still growing when the deviator reached zero, so it
    is unavailable. Hence its definition is checked when it is available, a reason when not."""
    tri, rec, tr = dry_run
    out = T.analyse(tr, rec)
    stage = tr["stage"][:, 0]
    ea, q = -tr["eps_a"][:, 0], -tr["sigma_d"][:, 0]
    un = np.nonzero(stage == 1)[0]
    peak = un[0] - 1
    qq, ee = q[peak:un[-1] + 1], ea[peak:un[-1] + 1]
    k = np.nonzero(qq <= 0)[0]
    if k.size:
        k = k[0]
        e0 = ee[k - 1] + qq[k - 1] / (qq[k - 1] - qq[k]) * (ee[k] - ee[k - 1])
    else:
        e0 = ee[-1]
    mr = qq[0] / (ee[0] - e0)
    assert out["resilient_modulus_Pa"] == pytest.approx(mr, rel=1e-9)
    assert out["deviator_at_peak_Pa"] == pytest.approx(q[peak], rel=1e-12)
    # the least-squares slope of the steps from the peak to zero deviator: the deviator falls
    # with the axial strain (43-1063 MPa, r2 0.34-0.92 over the 12 packings above)
    assert out["resilient_modulus_slope_Pa"] > 0
    assert json.loads(json.dumps(out, allow_nan=False)) == out           # strict JSON
    _check_unavailable_entries(out)
    m = out["resilient_modulus_measured"]
    if m is None:
        assert out["resilient_modulus_measured_Pa"] is None
        assert out["resilient_modulus_measured_Pa_unavailable"]
    else:
        # the peak is the last loading record, the end the zero crossing (or the last record)
        r = TA._member(rec, 0)
        ron = np.nonzero(r["stage"] >= 0)[0]
        pk = ron[np.nonzero(r["stage"][ron] == 0)[0][-1]]
        ms = r["meas_stress"][pk]
        assert m["peak_stress"] == pytest.approx(-(ms[2, 2] - 0.5 * (ms[0, 0] + ms[1, 1])), rel=1e-12)
        assert m["peak_strain"] == pytest.approx(-r["meas_strain"][pk, 2, 2], rel=1e-12)
        assert m["n_points"] >= 2 and m["recoverable_strain"] > 0 and m["end_stress"] >= 0
        # secant = drop / recovered strain by definition: one division, 1e-12
        assert out["resilient_modulus_measured_Pa"] == m["secant"] == pytest.approx(
            (m["peak_stress"] - m["end_stress"]) / m["recoverable_strain"], rel=1e-12)
    assert out["peak_axial_strain"] == pytest.approx(TEST.cycle_strain, rel=TEST.tol_strain)


def _check_unavailable_entries(d, where="result"):
    """The representation of unavailable quantities (jaxdem.measure.response): a None value
    has a `<key>_unavailable` reason beside it, and so has a table of values holding None
    entries without reasons of their own (by_fraction); every reason belongs to such a
    key; nested result dicts follow the same rule."""
    for k, v in d.items():
        if k.endswith("_unavailable"):
            base = k[:-len("_unavailable")]
            assert isinstance(v, str) and v, (where, k)
            assert base in d and (d[base] is None or isinstance(d[base], dict)), (where, k)
        elif v is None or (isinstance(v, dict) and any(
                x is None and f"{kk}_unavailable" not in v for kk, x in v.items())):
            assert isinstance(d.get(f"{k}_unavailable"), str), (where, k)
        if isinstance(v, dict) and f"{k}_unavailable" not in d:     # a nested result
            _check_unavailable_entries(v, f"{where}.{k}")


def _synthetic_run(rec_stage, rec_q, rec_e, wall_unload=2e8):
    """A made-up finished test of one member in the layout Triaxial gives (tension positive,
    (rows, members)): 5 seating steps, 50 loading steps to 0.5 % at q = 1e8 eps_a (peak
    5e5 Pa), 50 unloading steps back to 0 at d q / d eps_a = wall_unload (2e8: zero
    deviator at 0.25 %, then extension; None: the deviator is -1e5 Pa from the first
    unloading step on), eps_v = 0.1 eps_a contracting to the end of loading. The records
    carry the given stage, measured deviator and axial strain (compression positive)."""
    ns, nl, nu = 5, 50, 50
    e_up = np.linspace(0.0, 0.005, nl + 1)[1:]
    e_dn = 0.005 - np.linspace(0.0, 0.005, nu + 1)[1:]
    e = np.r_[np.zeros(ns), e_up, e_dn]
    q_dn = np.full(nu, -1e5) if wall_unload is None else 5e5 - wall_unload * (0.005 - e_dn)
    q = np.r_[np.zeros(ns), 1e8 * e_up, q_dn]
    stage = np.r_[np.full(ns, -1), np.zeros(nl), np.ones(nu)].astype(np.int32)
    col = lambda a: np.asarray(a)[:, None]
    n = e.size
    trace = dict(step=col(np.arange(1, n + 1)), stage=col(stage), eps_a=col(-e), sigma_d=col(-q),
                 eps_v=col(-0.1 * e), sigma_r=col(np.full(n, -2e5)),
                 servo_error=col(np.full(n, 1e-3)))
    m = len(rec_stage)
    ms = np.zeros((m, 1, 3, 3))
    ms[:, 0, 0, 0] = ms[:, 0, 1, 1] = -2e5
    ms[:, 0, 2, 2] = -2e5 - np.asarray(rec_q, float)
    me = np.zeros((m, 1, 3, 3))
    me[:, 0, 2, 2] = -np.asarray(rec_e, float)
    rec = dict(step=col(10 * np.arange(m)), stage=col(np.asarray(rec_stage, np.int32)),
               meas_stress=ms, meas_strain=me, porosity=col(np.full(m, 0.4)),
               sigma_r=col(np.full(m, -2e5)), wet_bridges=col(np.zeros(m, np.int32)))
    return trace, rec


def test_analysis_reports_an_optional_quantity_unavailable_instead_of_failing(tmp_path):
    """analyse() of a finished test never raises over an optional quantity. Records whose
    unload branch reaches zero deviator right after the peak record (2 points: the
    reviewer's machine, record_every 25) give the measurement-based secant, its fits
    unavailable; a measured strain still growing while the deviator falls, or no record in
    the unloading stage at all, give no measured MR, with the reason. The wall-based MR is
    the same in every case; the dict is strict JSON; the study table prints n/a with the
    reason below it; the figures are still written. Exact inputs (straight lines), so the
    secants are known: 1e-9 covers the rounding of linspace strains in the interpolation."""
    from jaxdem.measure.response import unavailable_reasons
    from jaxdem.procedures.study import summary_table
    stage = [-1, 0, 0, 0, 1, 1]
    # peak record (4e5 Pa at 0.4 %), then -1e5 Pa at 0.3 %: crossing at 0.32 %, secant 5e8
    trace, rec = _synthetic_run(stage, [0, 1e5, 3e5, 4e5, -1e5, -2e5],
                                [0, 1e-3, 3e-3, 4e-3, 3e-3, 2e-3])
    two = T.analyse(trace, rec)
    assert json.loads(json.dumps(two, allow_nan=False)) == two
    _check_unavailable_entries(two)
    assert two["resilient_modulus_Pa"] == pytest.approx(2e8, rel=1e-9)      # 5e5 Pa / 0.25 %
    assert two["resilient_modulus_slope_Pa"] == pytest.approx(2e8, rel=1e-9)
    assert two["resilient_modulus_measured_Pa"] == pytest.approx(5e8, rel=1e-9)
    meas = two["resilient_modulus_measured"]
    assert meas["n_points"] == 2 and meas["slope"] is None and "3 points" in meas["slope_unavailable"]
    assert two["dilation_reached"] is False and two["dilation_onset_strain"] is None
    assert "not reached" in two["dilation_onset_strain_unavailable"]

    lagging = T.analyse(*_synthetic_run(stage, [0, 1e5, 3e5, 4e5, -1e5, -2e5],
                                        [0, 1e-3, 3e-3, 4e-3, 4.2e-3, 4.1e-3]))
    no_unload = T.analyse(*_synthetic_run([-1, 0, 0, 0, 0], [0, 1e5, 3e5, 4e5, 4.5e5],
                                          [0, 1e-3, 3e-3, 4e-3, 4.5e-3]))
    for out, why in ((lagging, "does not recover"), (no_unload, "no unloading stage")):
        assert json.loads(json.dumps(out, allow_nan=False)) == out
        _check_unavailable_entries(out)
        assert out["resilient_modulus_Pa"] == two["resilient_modulus_Pa"]
        for k in ("resilient_modulus_measured_Pa", "resilient_modulus_measured"):
            assert out[k] is None and why in out[f"{k}_unavailable"]
        assert set(unavailable_reasons(out)) == {"resilient_modulus_measured_Pa",
                                                 "resilient_modulus_measured",
                                                 "dilation_onset_strain"}
    # a wall deviator that is in extension from the first unloading step: the headline
    # secant from 2 points (peak, crossing at 5/6 of the first step: 5e5 / (1e-4 * 5/6)),
    # its slope fit unavailable
    steep = T.analyse(*_synthetic_run(stage, [0, 1e5, 3e5, 4e5, -1e5, -2e5],
                                      [0, 1e-3, 3e-3, 4e-3, 3e-3, 2e-3], wall_unload=None))
    _check_unavailable_entries(steep)
    assert steep["resilient_modulus_Pa"] == pytest.approx(5e5 / (1e-4 * 5 / 6), rel=1e-9)
    assert steep["resilient_modulus_slope_Pa"] is None

    summary = dict(cases=dict(two=two, lagging=lagging, steep=steep),
                   run_time_s=dict(two=1.0, lagging=1.0, steep=1.0), gain_factors=[])
    text = summary_table(summary)
    assert "| two | 0.4000 | 200.0 | 200.0 | 500.0 |" in text and "not reached" in text
    assert "| lagging | 0.4000 | 200.0 | 200.0 | n/a [1] |" in text
    assert "[1] n/a: lagging, resilient_modulus_measured_Pa: " in text and "does not recover" in text
    assert "[2] n/a: steep, resilient_modulus_slope_Pa: " in text
    for out in (two, lagging, steep):
        d = tmp_path / str(len(os.listdir(tmp_path)))
        d.mkdir()
        paths = T.write_figures(trace, [out], "synthetic", str(d))
        assert len(paths) == 2 and all(os.path.getsize(p) > 0 for p in paths)


@pytest.mark.validation
def test_wetting_bridges_the_close_pairs_and_later_contacts_stay_dry(material):
    """make_wet at the start wets exactly the pairs within the gap (counted here from the
    positions); no bridge is created later; suction is traced only in the wet scene."""
    scene, systems = _specimens(material, wet=True)
    member = T.TestMember(2e5, 3e4, 2.0, 5e-3)
    tri = T.Triaxial(TEST, scene, systems, [member], progress=False)
    tri.run(until="wet")
    s = jax.tree_util.tree_map(lambda a: a[0], tri.sim.systems)
    x, r = np.asarray(s.bodies.position), np.asarray(s.bodies.radius)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1) - r[:, None] - r[None]
    expect = int(np.sum(np.triu(d <= TEST.wet_gap, 1)))
    plist = s.pairs["grain-grain"]
    wet = int(np.sum(np.asarray(plist.history.moisture) == WET))
    assert wet == expect > 0
    tri.run()
    rec = tri.records()
    assert np.all(np.diff(rec["wet_bridges"][:, 0]) <= 0)       # only ruptures, no new bridges
    assert T.analyse(tri.trace(), rec)["wet_bridges_start"] == expect


@pytest.mark.validation
def test_test_inputs_are_traced_per_member(material):
    """Two specimens with different confinement, suction, strain rate and cycle strain run
    as one vmapped program, each on its own targets; the dry one holds no bridge."""
    scene, systems = _specimens(material, n=2, wet=True)
    members = [T.TestMember(2e5, 0.0, 2.0, 5e-3), T.TestMember(3e5, 3e4, 3.0, 3e-3)]
    tri = T.Triaxial(TEST, scene, systems, members, progress=False).run()
    tr = tri.trace()
    bridges = tri.records()["wet_bridges"][0]
    assert bridges[0] == 0 < bridges[1]
    for k, m in enumerate(members):
        peak = np.nonzero(tr["stage"][:, k] == 0)[0][-1]      # each member's own stage switch
        assert tr["eps_a"][peak, k] == pytest.approx(-m.cycle_strain, rel=TEST.tol_strain)
        # the servo lag bound of test_stages_end_on_their_strains_under_the_confinement
        assert -tr["sigma_r"][peak, k] == pytest.approx(m.confinement, rel=10 * TEST.tol_pressure)
        assert abs(tr["eps_a"][-1, k]) <= TEST.tol_strain * m.cycle_strain
    # the faster member (3 /s, 0.3 %) reverses sooner after its own start of loading than
    # the other: stages are per member (and so is the start: each seats on its own)
    turn = [np.argmax(tr["stage"][:, k] == 1) - np.argmax(tr["stage"][:, k] >= 0) for k in (0, 1)]
    assert turn[1] < turn[0]
    assert tri.sim.batched


@pytest.mark.validation
def test_checkpoint_resume_is_bit_exact(material, tmp_path):
    """Interrupt in the middle of loading, save, restore into a fresh driver and finish: the
    records and the per-step trace equal those of an uninterrupted run bit for bit."""
    scene, systems = _specimens(material)
    ref = T.Triaxial(TEST, scene, systems, progress=False).run()
    ckpt = str(tmp_path / "ckpt.h5")
    a = T.Triaxial(TEST, scene, systems, progress=False)
    a.run(until="seat")
    a.run(max_steps=400)                   # into the loading stage
    assert a.phases[a.phase] == "load" and a.entered
    a.save(ckpt)
    b = T.Triaxial(TEST, scene, systems, progress=False).restore(ckpt)
    b.run()
    rec, full = b.records(), ref.records()
    for k in ("eps_a", "sigma_d", "eps_v", "meas_strain", "step"):
        np.testing.assert_array_equal(rec[k], full[k])
    for k in ("eps_a", "sigma_d", "stage"):
        np.testing.assert_array_equal(b.trace()[k], ref.trace()[k])


@pytest.mark.parametrize("change, field", [
    (dict(confinement=0.0), "test.confinement"), (dict(strain_rate=-1.0), "test.strain_rate"),
    (dict(cycle_strain=0.5), "test.cycle_strain"), (dict(stages=(-1.0, 0.0)), "test.stages"),
    (dict(suction=-5.0), "test.suction"), (dict(record_every=0), "test.record_every")])
def test_bad_test_input_names_the_field(change, field):
    with pytest.raises(V.ConfigError, match=field):
        dataclasses.replace(TEST, **change)


@pytest.mark.validation
def test_suction_on_a_dry_scene_is_refused(material):
    scene, systems = _specimens(material, wet=False)
    with pytest.raises(V.ConfigError, match="not declared wet"):
        T.Triaxial(TEST, scene, systems, [T.TestMember(2e5, 2e4, 2.0, 5e-3)], progress=False)


TRIAXIAL_TOML = """
[triaxial]
name = "small_dry"
material = "{material}"
[triaxial.test]
confinement = 2.0e5
strain_rate = 2.0
cycle_strain = 5.0e-3
seat_aratio = 1.0e-4
record_every = 25
check_every = 250
"""


@pytest.mark.validation
def test_cli_triaxial_writes_results_summary_and_figures(material, tmp_path, capsys):
    """`jaxdem triaxial CONFIG --out DIR` from a saved material: exit 0, results.h5 with the
    records, summary.json with the response; an unknown field is exit 2 naming it."""
    from jaxdem.cli import main
    cfg = tmp_path / "t.toml"
    cfg.write_text(TRIAXIAL_TOML.format(material=material))
    out = tmp_path / "out"
    assert main(["triaxial", str(cfg), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"]["resilient_modulus_Pa"] > 0
    with h5py.File(out / "results.h5", "r") as f:
        assert "eps_a" in f["history"] and f["history"]["eps_a"].shape[0] > 10
    for p in summary["figures"]:
        assert os.path.exists(p)
    bad = tmp_path / "bad.toml"
    bad.write_text(TRIAXIAL_TOML.format(material=material).replace("strain_rate", "strainrate"))
    assert main(["triaxial", str(bad), "--out", str(tmp_path / "bad")]) == 2
    assert "strainrate" in capsys.readouterr().err


STUDY_CASE = TRIAXIAL_TOML.replace('name = "small_dry"', 'name = "{name}"').replace(
    "confinement = 2.0e5", "confinement = {pc}")


@pytest.mark.validation
def test_study_runs_cases_tables_gain_factor_and_resumes(material, tmp_path, capsys):
    """`jaxdem study CONFIG --out DIR`: every case, the summary table, a gain factor from
    the library function, results.h5 with every case; a second call reads the finished
    cases back instead of running them."""
    from jaxdem.cli import main
    from jaxdem.measure.response import gain_factor
    for name, pc in (("a", "2.0e5"), ("b", "2.5e5")):
        (tmp_path / f"{name}.toml").write_text(STUDY_CASE.format(material=material, name=name, pc=pc))
    (tmp_path / "study.toml").write_text('[study]\nname = "small"\ncases = ["a.toml", "b.toml"]\n'
                                         'gain = [["b", "a"]]\n')
    out = tmp_path / "out"
    assert main(["study", str(tmp_path / "study.toml"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| a |" in text and "| b |" in text and "gain factor b / a" in text
    s = json.loads((out / "summary.json").read_text())
    ra, rb = s["cases"]["a"], s["cases"]["b"]
    expect = gain_factor([rb["porosity"]], [rb["resilient_modulus_Pa"]], [ra["porosity"]],
                         [ra["resilient_modulus_Pa"]])
    assert s["gain_factors"][0]["ratio"] == pytest.approx(expect.ratio, rel=1e-12)
    with h5py.File(out / "results.h5", "r") as f:
        assert {"a", "b"} <= set(f) and "trace" in f["a"]
    assert main(["study", str(tmp_path / "study.toml"), "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("done earlier") == 2


def test_the_main_job_and_every_shipped_config_load():
    """The README's main job (configs/studies/ag.toml) and the eight triaxial configs load,
    with their materials; C5Q's grid fits its vessel (checked when the grid is made)."""
    from jaxdem.procedures.study import load_study_config
    root = os.path.join(os.path.dirname(__file__), "..", "configs")
    study = load_study_config(os.path.join(root, "studies", "ag.toml"))
    assert len(study.cases) == 2 and study.gain == (("AG_SS20_dry", "AG_dry"),)
    names = set()
    for mat in ("ag", "ag_ss20", "c5q", "c5q_ss20"):
        for moist in ("dry", "wet"):
            cfg = T.load_triaxial_config(os.path.join(root, "triaxial", f"{mat}_{moist}.toml"))
            names.add(cfg.name)
            m = G.load_material_config(cfg.material_path)
            assert (cfg.test.suction > 0) == (moist == "wet")
            if m.grid is not None:
                G.make_grid(m)
    assert len(names) == 8
    with open(os.path.join(root, "..", "run.sh")) as fh:
        assert "jaxdem study configs/studies/ag.toml" in fh.read()


@pytest.mark.validation
def test_seating_that_stalls_is_reported_not_hidden(material):
    """An unreachable seat_aratio: after seat_n_lim steps with the servo within eps_P the
    test loads anyway and records the phase as unconverged; with the servo off target
    (an impossible eps_P) it stops with TriaxialError instead."""
    scene, systems = _specimens(material)
    t = dataclasses.replace(TEST, seat_aratio=1e-14, seat_n_lim=500)
    tri = T.Triaxial(t, scene, systems, progress=False).run()
    assert [u["phase"] for u in tri._unconverged] == ["seat"]
    assert tri.phase == len(tri.phases)
    t = dataclasses.replace(t, tol_pressure=1e-13)
    with pytest.raises(T.TriaxialError, match="seat"):
        T.Triaxial(t, scene, systems, progress=False).run()


def test_grid_mass_scaling_touches_only_the_grid():
    """test.grid_density_scale multiplies the grid balls' mass and inertia, not the grains'."""
    from jaxdem.bodies import GRID, GRAIN
    b = make_spheres(np.zeros((3, 3)) + np.arange(3)[:, None] * 0.1, [0.005, 0.001, 0.001],
                     density=2650.0, young=29e9, poisson=0.15,
                     group=np.array([GRAIN, GRID, GRID], np.int32))
    s = make_system(Scene((PairInteraction("gg", "hill"),), (-1.0,) * 3, (1.0,) * 3, skin=1e-3),
                    b, params=(hill_params(),))
    out = T.scale_grid_mass(s, 100.0)
    np.testing.assert_allclose(np.asarray(out.bodies.mass), np.asarray(b.mass) * [1, 100, 100], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(out.bodies.inertia), np.asarray(b.inertia) * [1, 100, 100],
                               rtol=1e-15)


def test_a_fresh_study_makes_each_material_again_once(tmp_path, monkeypatch):
    """`jaxdem study --fresh` starts over: a material already on disk is made again, once per
    study for the first case that uses it (both cases here share it), and without --fresh it
    is reused. The genesis and the test are stood in for: this checks the decisions only."""
    from jaxdem.io.hdf5 import save_tree
    from jaxdem.procedures import study as S
    from jaxdem.procedures import triaxial as T
    root = os.path.join(os.path.dirname(__file__), "..", "configs")
    geneses = []

    def fake_genesis(mcfg, mdir, **kw):
        geneses.append((mdir, kw.get("resume")))
        raise RuntimeError("genesis called")
    monkeypatch.setattr("jaxdem.procedures.genesis.run_genesis", fake_genesis)
    monkeypatch.setattr("jaxdem.procedures.genesis.load_material", lambda *a, **k: (None, None, None, None))
    cfg = T.load_triaxial_config(os.path.join(root, "triaxial", "ag_dry.toml"))
    mdir = tmp_path / "mat"
    mdir.mkdir()
    # a finished material of this config (its fingerprint is what reuse checks)
    save_tree(str(mdir / "material.h5"), {"x": np.zeros(1)}, "system", mode="w",
                attrs=dict(kind="material", fingerprint=G.material_fingerprint(
                    G.load_material_config(cfg.material_path))))
    (mdir / "summary.json").write_text("{}")
    T.prepare_material(cfg, str(mdir), progress=False)               # on disk: reused
    assert geneses == []
    with pytest.raises(RuntimeError, match="genesis called"):
        T.prepare_material(cfg, str(mdir), progress=False, resume=True, remake=True)
    assert geneses == [(str(mdir), False)]                             # not resumed either

    calls = []

    def fake_test(t, case_dir, **kw):
        calls.append(kw["remake_material"])
        return stand_in_case(case_dir)
    monkeypatch.setattr(S, "run_triaxial", fake_test)
    monkeypatch.setattr(S, "write_study_figures", lambda out, names: [])
    study = S.load_study_config(os.path.join(root, "studies", "ag_all.toml"))
    S.run_study(study, str(tmp_path / "study"), progress=False, fresh=True)
    assert calls == [True, True, False, False]   # ag, ag_ss20 made again; the wet cases share them
    calls.clear()
    S.run_study(study, str(tmp_path / "study2"), progress=False, fresh=False)
    assert calls == [False] * 4


@pytest.mark.validation
def test_members_seat_and_load_on_their_own_schedules(material):
    """Per-member seating: in one batch a member confined at 4e5 Pa (twice the material's
    pressure) seats far longer than one at 2e5 Pa; the earlier one starts loading at its
    own seat test instead of holding until both are seated. Each member's per-step trace
    up to its `done_at` equals the same member run alone, and so do its start of loading
    and its end, to 1e-9 relative (measured bit-identical on this CPU). "Alone" is a batch
    of two copies of the member, so both runs execute the same vmapped step: a Triaxial of
    one runs the plain step, whose round-off differs from the vmapped one under the loop's
    compile options, and a servo-controlled test amplifies that (5e-5 in eps_a here); the
    ensemble's early-finish test compares against true single runs. With one seat end for
    the whole batch the 2e5 member would start loading at the other's seat end and the start
    steps would differ, so the test fails."""
    scene, systems = _specimens(material, n=2)
    members = [T.TestMember(2e5, 0.0, 2.0, 5e-3), T.TestMember(4e5, 0.0, 2.0, 5e-3)]
    tri = T.Triaxial(TEST, scene, systems, members, progress=False).run()
    assert tri.loading_at[0] < tri.loading_at[1]          # seated at different tests
    from jaxdem.procedures.ensemble import member_view
    tr, rec = tri.trace(), tri.records()
    for k, m in enumerate(members):
        twins = jax.tree_util.tree_map(lambda a: jnp.stack([a[k], a[k]]), systems)
        alone = T.Triaxial(TEST, scene, twins, [m, m], progress=False).run()
        assert (alone.loading_at[0], alone.done_at[0]) == (tri.loading_at[k], tri.done_at[k])
        ta, tb = alone.trace(), member_view(tr, k, tri.done_at[k])
        assert len(tb["step"]) == len(ta["step"])
        for key in ("eps_a", "sigma_d", "sigma_r", "eps_v", "stage", "step"):
            a, b = ta[key][:, 0], tb[key][:, 0]
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.max(np.abs(a)), err_msg=key)
        ra = TA.analyse(ta, alone.records(), 0)
        rb = TA.analyse(tb, member_view(rec, k, tri.done_at[k]), 0)
        for key in ("porosity", "resilient_modulus_Pa", "deviator_at_peak_Pa", "steps"):
            assert rb[key] == pytest.approx(ra[key], rel=1e-9), key
