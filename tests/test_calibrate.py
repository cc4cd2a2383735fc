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

from calibrate.core import Problem, Target, identifiability, minimize   # noqa: E402
from calibrate.run import calibrated_grid_toml, load_calibration_config  # noqa: E402
from jaxdem.config import toml_string  # noqa: E402
from calibrate.transforms import Bounded                                 # noqa: E402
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


def test_cli_writes_summary_toml_and_figure(tmp_path):
    """cmd_calibrate on a one-parameter SRT config: exit 0, summary.json with the answer and
    residual ~0, calibrated_grid.toml that load_grid_config loads with the calibrated E*
    (other values unchanged), and the figure."""
    from calibrate.cli import cmd_calibrate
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
    (('path = "static"', 'path = "dynamic"'), "path"),
    (('method = "lbfgs"', 'method = "bfgs"'), "optimizer.method"),
    (("[optimizer]", "[optimizer]\nmax_iters = 3"), "optimizer.max_iters"),
])
def test_bad_config_is_a_config_error_naming_the_field(tmp_path, edit, field):
    """Each bad input raises ConfigError naming its field (output and parameter names are
    checked when the problem is built: targets[0].output, params.emodd)."""
    from calibrate.run import run_calibration
    text = TINY.replace(*edit)
    assert text != TINY
    cfg = _write(tmp_path / "bad.toml", text)
    with pytest.raises(ConfigError) as exc:
        run_calibration(load_calibration_config(cfg), str(tmp_path / "o"))
    want = field or ("targets[0].output" if "output" in edit[0] else "params.emodd")
    assert want in str(exc.value)


def test_verify_reruns_the_target_test_dynamically(tmp_path, srt_tests):
    """--verify's verify_dynamic on a calibrated TOML: E* scaled so that the static SRT gives
    127 N (F is linear in E*); the dynamic SRT (run_grid_test, ~15 s) on the written TOML
    gives 127 N within 0.1 % (the static-dynamic agreement of test_statics; measured
    +0.03 %)."""
    from calibrate.run import verify_dynamic
    st = srt_tests["srt"]
    f0 = float(jax.jit(st)(st.values0)["force_at_1pct_N"])
    p = _write(tmp_path / "cal_grid.toml", calibrated_grid_toml(GRID, {"emod": E0 * 127.0 / f0}))
    rows = verify_dynamic(p, [Target("srt", "force_at_1pct_N", 127.0)], str(tmp_path / "v"))
    assert rows[0]["dynamic"] == pytest.approx(127.0, rel=1e-3)
    assert abs(f0 - 127.0) / 127.0 > 0.05          # the config's own 135.6 N would fail
    assert os.path.isfile(tmp_path / "v" / "verify_srt" / "summary.json")
