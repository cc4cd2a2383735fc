"""The calibrate package (static path): transforms, the loss's gradient, a self-consistent
calibration, the identifiability analysis, the CLI function and its config errors. SRT only
(the static SRT of the SS20 PB grid solves in ~10 ms; ASM takes seconds per call)."""
import argparse
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from jaxdem.calibrate.core import Problem, Target, identifiability, minimize   # noqa: E402
from jaxdem.calibrate.run import calibrated_grid_toml, load_calibration_config  # noqa: E402
from jaxdem.config import toml_string  # noqa: E402
from jaxdem.calibrate.transforms import Bounded                                 # noqa: E402
from jaxdem.validation import ConfigError                                # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")
GRID = os.path.abspath(os.path.join(ROOT, "configs", "grids", "ss20_pb.toml"))
E0, RM0 = 7.0e8, 1.0e-3          # the config's emod and pb_rad_mid


@pytest.fixture(scope="module")
def srt_tests():
    """The SS20 PB static SRT, built once and shared by every Problem here."""
    return Problem(GRID, [Target("srt", "force_at_1pct_N", 100.0)],
                   [Bounded("emod", 1e7, 1e11)]).tests


@pytest.mark.parametrize("b", [Bounded("a", 2.0), Bounded("b", 1e7, 1e11), Bounded("c", -1.0, 3.0)])
def test_transforms_round_trip_and_stay_inside_bounds(b):
    """to_param(to_free(p)) = p to 1e-12 over the range, and any z (even +-40) maps strictly
    inside (lo, hi); a value on a bound is refused (never clipped)."""
    hi = b.hi if b.hi is not None else 1e6
    ps = np.linspace(b.lo, hi, 9)[1:-1] if b.lo <= 0 else np.geomspace(b.lo, hi, 9)[1:-1]
    for p in ps:
        assert float(b.to_param(jnp.asarray(b.to_free(p)))) == pytest.approx(p, rel=1e-12)
    for z in np.linspace(-30, 30, 13):
        p = float(b.to_param(jnp.asarray(z)))
        assert p > b.lo and (b.hi is None or p < b.hi)
    with pytest.raises(ConfigError, match=b.name):
        b.to_free(b.lo)
    with pytest.raises(ConfigError, match="lo must be > 0"):
        Bounded("x", 0.0)


def test_loss_gradient_matches_central_differences(srt_tests):
    """d loss / d z of a two-parameter, two-target loss (SRT force and stiffness, different
    weights) against central differences in z, step h = 1e-5 (z is a log scale: a relative
    step of ~1e-5 in p; truncation ~h^2 ~ 1e-10, CG noise ~1e-12 / h ~ 1e-7 of the loss
    scale): relative error <= 1e-4."""
    pr = Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0, 1.0),
                        Target("srt", "stiffness_N_per_m", 2.0e5, 0.5)],
                 [Bounded("emod", 1e7, 1e11), Bounded("pb_rad_mid", 1e-4)],
                 start={"emod": 4.2e8, "pb_rad_mid": 1.3e-3}, tests=srt_tests)
    z = jnp.asarray(pr.z0)
    v, g = pr.value_and_grad(z)
    h = 1e-5
    for i in range(len(z)):
        e = jnp.zeros_like(z).at[i].set(h)
        fd = (float(pr.value(z + e)) - float(pr.value(z - e))) / (2 * h)
        assert abs(float(g[i]) - fd) <= 1e-4 * abs(fd), (i, float(g[i]), fd)
    assert float(v) > 0.01


@pytest.mark.validation
def test_self_consistent_calibration_recovers_emod(srt_tests):
    """Target = the model's own SRT force at E* = 6.3e8 Pa; L-BFGS from 40 % below recovers
    E* to 1e-7 relative (the residual at gtol = 1e-8 is ~1e-9) in a few value-and-grad
    calls; Nelder-Mead on the same loss needs many more forward calls, Adam many more
    iterations."""
    true = 6.3e8
    st = srt_tests["srt"]
    f_true = float(jax.jit(st)(dict(st.values0, emod=jnp.asarray(true)))["force_at_1pct_N"])
    pr = Problem(GRID, [Target("srt", "force_at_1pct_N", f_true)], [Bounded("emod", 1e7, 1e11)],
                 start={"emod": 0.6 * true}, tests=srt_tests)
    r = minimize(pr, "lbfgs")
    assert r["params"]["emod"] == pytest.approx(true, rel=1e-7)
    assert r["stop"].startswith("grad_norm") and r["n_vg"] <= 30
    assert r["history"][0]["loss"] > 0.1 and r["loss"] < 1e-14
    nm = minimize(pr, "nelder-mead", max_iter=500)
    assert nm["params"]["emod"] == pytest.approx(true, rel=1e-5)
    assert nm["n_f"] > r["n_vg"]
    # Adam (lr 0.05 on the log scale) gets there too, slowly: one call per iteration
    ad = minimize(pr, "adam", learning_rate=0.05, max_iter=200)
    assert ad["params"]["emod"] == pytest.approx(true, rel=1e-3)
    assert ad["n_vg"] == ad["iterations"] + 1 > 10 * r["iterations"]


@pytest.mark.validation
def test_jacobian_flags_the_undetermined_combination(srt_tests):
    """Two parameters (E*, R̄_m) against one SRT target: J (1 x 2) has one singular value
    ~ |d r / d log p| and the second exactly 0; its right singular vector is the combination
    (E* R̄_m^-1/1.23 ...) the SRT cannot see, both parameters carry it. With E* alone the
    problem is determined (condition 1)."""
    pr = Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0)],
                 [Bounded("emod", 1e7, 1e11), Bounded("pb_rad_mid", 1e-4)], tests=srt_tests)
    p = {"emod": E0, "pb_rad_mid": RM0}
    ident = identifiability(pr, p)
    s = ident["singular_values"]
    assert len(s) == 2 and s[0] > 0.5 and s[1] < 1e-3 * s[0]
    assert ident["condition_number"] == float("inf")
    assert set(ident["undetermined_parameters"]) == {"emod", "pb_rad_mid"}
    # the null direction is orthogonal to the sensitivities: d F/d log E* = F (exactly)
    J = np.asarray(ident["jacobian"])
    assert J[0, 0] * 127.0 == pytest.approx(float(pr.report(p)[0][0]["value"]), rel=1e-8)
    one = identifiability(Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0)],
                                  [Bounded("emod", 1e7, 1e11)], tests=srt_tests), p)
    assert one["undetermined_parameters"] == [] and one["condition_number"] == pytest.approx(1.0)


def _write(path, text):
    with open(path, "w") as fh:
        fh.write(text)
    return str(path)


TINY = f"""
grid = {toml_string(GRID)}
path = "static"
[optimizer]
method = "lbfgs"
baseline = false
[[targets]]
test = "srt"
output = "force_at_1pct_N"
value = 127.0
[params.emod]
lo = 1e7
hi = 1e11
start = 4.2e8
"""


@pytest.mark.validation
def test_cli_writes_summary_toml_and_figure(tmp_path):
    """cmd_calibrate on a one-parameter SRT config: exit 0, summary.json with the answer and
    residual ~0, calibrated_grid.toml that load_grid_config loads with the calibrated E*
    (other values unchanged), and the figure."""
    from jaxdem.calibrate.cli import cmd_calibrate
    from jaxdem.grid import load_grid_config
    cfg = _write(tmp_path / "cal.toml", TINY)
    out = tmp_path / "out"
    rc = cmd_calibrate(argparse.Namespace(config=cfg, out=str(out), verify=False))
    assert rc == 0
    s = json.load(open(out / "summary.json"))
    e = s["answer"]["emod"]
    assert abs(s["targets"][0]["rel_residual"]) < 1e-7 and s["start"]["emod"] == 4.2e8
    assert s["value_and_grad_calls"] >= s["iterations"] > 0 and len(s["history"]) == s["iterations"] + 1
    g = load_grid_config(out / "calibrated_grid.toml", "srt")
    assert g.emod == pytest.approx(e, rel=1e-15) and g.pb_rad_mid == RM0
    assert not e == pytest.approx(E0, rel=1e-3)         # 127 N is not the config's 135.6 N
    assert os.path.getsize(out / "convergence.png") > 1000


def test_calibrated_toml_escapes_strings_and_keeps_variants(tmp_path):
    """A grid TOML whose variant overrides emod: the calibrated value replaces both; a string
    with quotes/backslashes survives the round trip."""
    import tomllib
    text = calibrated_grid_toml(GRID, {"emod": 1.23e9})
    raw = tomllib.loads(text)
    assert raw["grid"]["emod"] == 1.23e9 and raw["variants"]["asm"]["n_x"] == 7
    assert raw["tests"]["asm"]["asm_force"] == 5.9
    src = open(GRID).read().replace("[variants.c5]", '[variants.c5]\nemod = 1.0e8')
    p = _write(tmp_path / "g.toml", src)
    raw = tomllib.loads(calibrated_grid_toml(p, {"emod": 2.5e9}))
    assert raw["variants"]["c5"]["emod"] == 2.5e9
    s = 'a "q" \\ b\n\tc\x01'
    assert tomllib.loads(f"k = {toml_string(s)}")["k"] == s


@pytest.mark.parametrize("edit,field", [
    (("value = 127.0", 'value = "127"'), "targets[0].value"),
    (('output = "force_at_1pct_N"', 'output = "force"'), None),
    (("[params.emod]", "[params.emodd]"), None),
    (("hi = 1e11", "hi = 1e6"), "params.emod.hi"),
    (("start = 4.2e8", "start = 2e11"), "params.emod.start"),
    (('path = "static"', 'path = "quasi"'), "path"),
    (("[optimizer]", "[regularization]\nweight = -1.0\n[optimizer]"), "regularization.weight"),
    (("[optimizer]", "[regularization]\ncenter = \"config\"\n[optimizer]"), "regularization.weight"),
    (("[optimizer]", "[regularization]\nweight = 0.1\ncenter = \"middle\"\n[optimizer]"),
     "regularization.center"),
    (("[optimizer]", "[analysis]\nat_begin = true\n[optimizer]"), "analysis.at_begin"),
    (("[optimizer]", "[optimizer]\nbaseline_max_iter = 0"), "optimizer.baseline_max_iter"),
    (('method = "lbfgs"', 'method = "bfgs"'), "optimizer.method"),
    (("[optimizer]", "[optimizer]\nmax_iters = 3"), "optimizer.max_iters"),
])
def test_bad_config_is_a_config_error_naming_the_field(tmp_path, edit, field):
    """Each bad input raises ConfigError naming its field (output and parameter names are
    checked when the problem is built: targets[0].output, params.emodd)."""
    from jaxdem.calibrate.run import run_calibration
    text = TINY.replace(*edit)
    assert text != TINY
    cfg = _write(tmp_path / "bad.toml", text)
    with pytest.raises(ConfigError) as exc:
        run_calibration(load_calibration_config(cfg), str(tmp_path / "o"))
    want = field or ("targets[0].output" if "output" in edit[0] else "params.emodd")
    assert want in str(exc.value)


@pytest.mark.validation
def test_verify_reruns_the_target_test_dynamically(tmp_path, srt_tests):
    """--verify's verify_dynamic on a calibrated TOML: E* scaled so that the static SRT gives
    127 N (F is linear in E*); the dynamic SRT (run_grid_test, ~15 s) on the written TOML
    gives 127 N within 0.1 % (the static-dynamic agreement of test_statics; measured
    +0.03 %)."""
    from jaxdem.calibrate.run import verify_dynamic
    st = srt_tests["srt"]
    f0 = float(jax.jit(st)(st.values0)["force_at_1pct_N"])
    p = _write(tmp_path / "cal_grid.toml", calibrated_grid_toml(GRID, {"emod": E0 * 127.0 / f0}))
    rows = verify_dynamic(p, [Target("srt", "force_at_1pct_N", 127.0)], str(tmp_path / "v"))
    assert rows[0]["dynamic"] == pytest.approx(127.0, rel=1e-3)
    assert abs(f0 - 127.0) / 127.0 > 0.05          # the config's own 135.6 N would fail
    assert os.path.isfile(tmp_path / "v" / "verify_srt" / "summary.json")


def _optional_paths():
    """{path: whether this build has it} for the two paths beyond the linear static one."""
    import inspect
    from jaxdem.procedures.grid_tests import static as GS
    has = {"static-nonlinear": "nonlinear" in inspect.signature(GS.StaticGridTest).parameters}
    try:
        import jaxdem.procedures.grid_tests.dynamic  # noqa: F401
        has["dynamic"] = True
    except ImportError:
        has["dynamic"] = False
    return has


def test_path_selection_builds_the_named_model_or_names_the_path(srt_tests):
    """path = "static" builds grid_tests.StaticGridTest (linear); "static-nonlinear" and
    "dynamic" build StaticGridTest(nonlinear=True) / grid_tests.DynamicGridTest when this
    build has them (with the same parameter names and config values) and otherwise raise a
    ConfigError naming `path`; an unknown path is a ConfigError naming it."""
    from jaxdem.calibrate.core import make_test
    from jaxdem.procedures.grid_tests import static as GS
    st = srt_tests["srt"]
    assert isinstance(st, GS.StaticGridTest) and not getattr(st, "nonlinear", False)
    with pytest.raises(ConfigError, match="path"):
        Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0)], [Bounded("emod", 1e7, 1e11)],
                path="quasi")
    for path, present in _optional_paths().items():
        if present:
            obj = make_test(st.grid, "srt", st.tcfg, path)
            if path == "static-nonlinear":
                assert isinstance(obj, GS.StaticGridTest) and obj.nonlinear
            else:
                from jaxdem.procedures.grid_tests.dynamic import DynamicGridTest
                assert isinstance(obj, DynamicGridTest)
            assert {k: float(v) for k, v in obj.values0.items()} == \
                {k: float(v) for k, v in st.values0.items()}
        else:
            with pytest.raises(ConfigError, match=r"^path: '" + path):
                make_test(st.grid, "srt", st.tcfg, path)


@pytest.mark.slow
def test_nonlinear_and_dynamic_paths_give_the_linear_srt_force(srt_tests):
    """The SRT force at 1 % on the non-linear static and the dynamic paths (make_test, where
    this build has them) agrees with the linear static one within 1 % (the linear static
    and dynamic-driver forces differ by -0.017 %, benchmarks/results/statics.md; the
    geometric non-linearity of a 1 % pull is of that order). Slow: compiles a Newton solve
    and a checkpointed rollout: 241 s for both, measured on the shared 2-core machine at a
    load average of ~14)."""
    from jaxdem.calibrate.core import make_test
    st = srt_tests["srt"]
    f_lin = float(jax.jit(st)(st.values0)["force_at_1pct_N"])
    present = [p for p, ok in _optional_paths().items() if ok]
    if not present:
        pytest.skip("neither the non-linear static nor the dynamic path is in this build")
    for path in present:
        obj = make_test(st.grid, "srt", st.tcfg, path)
        f = float(jax.jit(obj)(obj.values0)["force_at_1pct_N"])
        assert f == pytest.approx(f_lin, rel=1e-2), path


@pytest.mark.validation
def test_regularization_fixes_the_null_direction_at_the_center(srt_tests):
    """One SRT target, two parameters (E*, R̄_m) and the prior w sum (log p - log c)^2 toward
    the config (c = 700 MPa, 1.0 mm; start 40 % off). At the minimum the gradient of the data
    term, 2 r (1 + r) E, balances the prior's, 2 w (log p - log c), so log p - log c is
    antiparallel to the SRT elasticities E = d log F / d log p (r > 0: the answer stays
    above 127 N): the cosine of their angle is -1 to 1e-6 (the optimiser stops at gradient
    norm 1e-10 against ~0.3 at the start), and the combination the SRT cannot see stays at
    the config's. The SRT residual is that of the 1-d fit with the prior: ~ r0 w / (|E|^2 +
    w) = 2.7e-4 for r0 = +6.8 % (the config's 135.6 N) and |E|^2 = 2.5: between 0 and 1e-3.
    Weight 0 gives the same loss as no regularization (to 1e-15)."""
    from jaxdem.calibrate.core import Regularization
    free = [Bounded("emod", 1e7, 1e11), Bounded("pb_rad_mid", 1e-4, 2.9e-3)]
    tg = [Target("srt", "force_at_1pct_N", 127.0)]
    start = {"emod": 4.2e8, "pb_rad_mid": 1.4e-3}
    pr = Problem(GRID, tg, free, start, tests=srt_tests, regularization=Regularization(1e-2))
    assert pr.center == {"emod": E0, "pb_rad_mid": RM0}
    r = minimize(pr, "lbfgs", gtol=1e-10, rtol=0.0, max_iter=200)
    assert r["stop"].startswith("grad_norm")
    p = r["params"]
    d = np.log([p["emod"] / E0, p["pb_rad_mid"] / RM0])
    e = np.asarray(identifiability(pr, p)["elasticities"])[0]
    assert d @ e / (np.linalg.norm(d) * np.linalg.norm(e)) == pytest.approx(-1.0, abs=1e-6)
    res = pr.report(p)[0][0]["rel_residual"]
    assert 0 < res < 1e-3
    z = jnp.asarray(pr.z0)
    p0 = Problem(GRID, tg, free, start, tests=srt_tests, regularization=Regularization(0.0))
    p1 = Problem(GRID, tg, free, start, tests=srt_tests)
    assert float(p0.value(z)) == pytest.approx(float(p1.value(z)), rel=1e-15)
    assert float(pr.value(z)) > float(p1.value(z))
    start_c = Problem(GRID, tg, free, start, tests=srt_tests,
                      regularization=Regularization(1e-2, "start"))
    assert start_c.center == start


@pytest.mark.validation
def test_parallel_targets_show_as_a_zero_angle_and_a_dead_ratio(srt_tests):
    """SRT force and SRT stiffness (= F / delta, the same output scaled) as two targets whose
    ratio is not the model's: their gradient directions are parallel (angle 0 to 1e-6 deg),
    the ratio's elasticities vanish (norm < 1e-10), so no parameter step can close the
    ratio's gap (min-norm step None) and the two singular values are one positive and one
    zero (< 1e-10 of the first). closing_steps for the force: E* alone by 127 / F (F is
    linear in E*: factor to 1e-12, the evaluated force residual < 1e-10), and the other
    target's predicted residual equals the evaluated one (to 1e-12)."""
    from jaxdem.calibrate.core import closing_steps
    free = [Bounded("emod", 1e7, 1e11), Bounded("pb_rad_mid", 1e-4, 2.9e-3)]
    pr = Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0),
                        Target("srt", "stiffness_N_per_m", 1.7e5)], free, tests=srt_tests)
    p = {"emod": E0, "pb_rad_mid": RM0}
    idn = identifiability(pr, p)
    (pair,) = idn["pairs"]
    assert pair["angle_deg"] < 1e-6 and pair["ratio_elasticity_norm"] < 1e-10
    assert pair["min_norm_log_step"] is None
    assert pair["target_ratio"] != pytest.approx(pair["model_ratio"], rel=1e-3)
    s = idn["singular_values"]
    assert s[0] > 0.5 and s[1] < 1e-10 * s[0]
    cl = closing_steps(pr, p, 0, idn, evaluate=True)
    f0 = pr.report(p)[0][0]["value"]
    st = next(x for x in cl["steps"] if x["param"] == "emod")
    assert st["reachable"] and st["factor"] == pytest.approx(127.0 / f0, rel=1e-12)
    ev = st["evaluated_rel_residuals"]
    assert abs(ev["srt.force_at_1pct_N"]) < 1e-10
    assert ev["srt.stiffness_N_per_m"] == pytest.approx(
        st["predicted_rel_residuals"]["srt.stiffness_N_per_m"], abs=1e-12)


@pytest.mark.validation
def test_lbfgs_needs_far_fewer_evaluations_than_nelder_mead_with_five_parameters(srt_tests):
    """All five PB parameters, the SRT target and the prior (weight 1e-2, toward the config),
    from E*, R̄_m 40 % off (ss20_pb_srt5.toml's problem): both reach the same minimum (losses
    within 1e-6 relative, the Nelder-Mead tolerance region), and L-BFGS's cost, its value-
    and-grad calls at a gradient call's cost of 4 forward calls (measured 1.9-3.8 on this
    problem, call_cost; 4 is the conservative side), is at least 4x below Nelder-Mead's
    forward calls (measured 11.1x and 14.4x in total with the measured ratio,
    benchmarks/results/calibrate.md)."""
    from jaxdem.calibrate.core import Regularization
    free = [Bounded("emod", 1e7, 1e11), Bounded("pb_rad_mid", 1e-4, 2.9e-3),
            Bounded("krat", 0.2, 20.0), Bounded("pb_rad_node", 1e-3, 5e-3),
            Bounded("pb_rmul_join", 0.2, 5.0)]
    pr = Problem(GRID, [Target("srt", "force_at_1pct_N", 127.0)], free,
                 {"emod": 4.2e8, "pb_rad_mid": 1.4e-3}, tests=srt_tests,
                 regularization=Regularization(1e-2))
    lb = minimize(pr, "lbfgs", gtol=1e-9, rtol=1e-13, max_iter=200)
    nm = minimize(pr, "nelder-mead", max_iter=20000)
    assert nm["loss"] == pytest.approx(lb["loss"], rel=1e-6)
    assert nm["n_f"] >= 4 * (4 * lb["n_vg"])


def test_compare_to_baseline_counts_to_the_common_goal():
    """compare_to_baseline on a made-up pair of histories: the goal is the lower final loss
    times (1 + 1e-6); each method's count is the first history entry within it (L-BFGS:
    forward calls + value-and-grad calls x the cost ratio); exact arithmetic."""
    from jaxdem.calibrate.run import compare_to_baseline
    s = dict(loss=1.0, forward_equivalents=30.0, optimizer_wall_s=2.0, call_cost=dict(ratio=3.0),
             history=[dict(loss=5.0, n_vg=1, n_f=0), dict(loss=1.0000001, n_vg=8, n_f=0),
                      dict(loss=1.0, n_vg=10, n_f=0)],
             baseline_nelder_mead=dict(loss=1.0000005, forward_calls=400, wall_s=10.0,
                                       history=[dict(loss=9.0, n_f=1), dict(loss=1.01, n_f=100),
                                                dict(loss=1.0000005, n_f=250)]))
    c = compare_to_baseline(s)
    assert c["loss_goal"] == pytest.approx(1.000001, rel=1e-15)
    assert c["gradient_forward_equivalents_to_goal"] == 24.0
    assert c["nm_forward_calls_to_goal"] == 250
    assert c["evaluation_ratio"] == pytest.approx(250 / 24.0)
    assert c["evaluation_ratio_total"] == pytest.approx(400 / 30.0) and c["wall_ratio"] == 5.0


def test_shipped_configs_load_with_their_paths_and_priors():
    """Every configs/calibrate/*.toml loads; the three-target configs name all three tests
    with the memo's values (docs/model.md §9.1: 127 N, 0.15 Nm/deg, 85.4 MPa; 1.05e5 N/m, 0.47
    Nm/deg, 62.3 MPa), a prior toward the config and the analysis at the start; a
    [regularization] / [analysis] / path given in a config comes back as given."""
    from jaxdem.calibrate.core import Regularization
    d = os.path.join(ROOT, "configs", "calibrate")
    cfgs = {n: load_calibration_config(os.path.join(d, n)) for n in sorted(os.listdir(d))
            if n.endswith(".toml")}
    assert {"ss20_pb_all.toml", "tx160_beam_all.toml", "ss20_pb_srt5.toml"} <= set(cfgs)
    want = {"ss20_pb_all.toml": [127.0, 0.15, 85.4e6], "tx160_beam_all.toml": [1.05e5, 0.47, 62.3e6]}
    for n, vals in want.items():
        c = cfgs[n]
        assert [t.test for t in c["targets"]] == ["srt", "asm", "mat"]
        assert [t.value for t in c["targets"]] == vals
        assert c["regularization"] == Regularization(1e-2, "config")
        assert c["analysis"]["at_start"] and c["path"] == "static"
    assert len(cfgs["ss20_pb_srt5.toml"]["free"]) == 5
    assert cfgs["ss20_pb.toml"]["regularization"] is None
