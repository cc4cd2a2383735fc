"""Triaxial post-processing (docs/model.md §7): resilient modulus, dilation onset, gain factor.

Pure numpy, no JAX compilation. All curves are compression-positive, as the module expects.
"""
import json

import numpy as np
import pytest

from jaxdem.measure.response import (cycle_branches, dilation_onset, gain_factor,
                                     gain_factor_curve, resilient_modulus, to_zero_deviator)
from jaxdem.validation import ConfigError

MR_AG = 239e6  # AG dry, no grid target (docs/model.md §7), Pa


def linear_unload(n=50, mr=MR_AG, s_peak=1.5e6, s_end=0.2e6, e_peak=0.01):
    s = np.linspace(s_peak, s_end, n)
    return e_peak - (s_peak - s) / mr, s


# --------------------------------------------------------------------------- resilient modulus

def test_linear_unload_secant_slope_fractions():
    e, s = linear_unload()
    r = resilient_modulus(e, s)
    # 1e-12 relative: strains ~1e-2 carry ~1e-18 rounding, the 5e-3 strain range then ~1e-15
    # relative; 1e-12 leaves room for the fit's sums without hiding a wrong formula.
    assert r.secant == pytest.approx(MR_AG, rel=1e-12)
    assert r.slope == pytest.approx(MR_AG, rel=1e-12)
    assert r.r2 == pytest.approx(1.0, abs=1e-12)
    # Exact line: residuals are rounding only, so the stderr is tiny next to the slope.
    assert r.slope_stderr < 1e-9 * MR_AG
    assert sorted(r.by_fraction) == [0.1, 0.25, 0.5, 1.0]
    for f, mr in r.by_fraction.items():
        assert mr == pytest.approx(MR_AG, rel=1e-12), f  # same rounding argument as above
    assert r.by_fraction[1.0] == r.secant  # f = 1 is the secant by definition: exact
    assert r.peak_stress == s[0] and r.end_stress == s[-1]
    assert r.peak_strain == e[0] and r.end_strain == e[-1]
    assert r.recoverable_strain == pytest.approx((1.5e6 - 0.2e6) / MR_AG, rel=1e-12)


def test_fraction_crossing_is_interpolated_not_quantised():
    # Only 3 records; f = 0.1 falls inside the first segment. Quantising to a record would give
    # the secant to record 1 (f = 0.5), still MR_AG on a line: so use a kinked branch where the
    # first segment is stiffer, and the f = 0.1 secant is the first segment's stiffness exactly.
    s = np.array([1.0e6, 0.5e6, 0.0])
    e = np.array([0.010, 0.010 - 0.5e6 / 400e6, 0.010 - 0.5e6 / 400e6 - 0.5e6 / 100e6])
    r = resilient_modulus(e, s, fractions=(0.1, 0.5, 0.75, 1.0))
    # Interpolation on a piecewise-linear branch is exact up to rounding (~1e-16).
    assert r.by_fraction[0.1] == pytest.approx(400e6, rel=1e-12)
    assert r.by_fraction[0.5] == pytest.approx(400e6, rel=1e-12)
    # f = 0.75: drop 0.75e6 at strain 0.5e6/400e6 + 0.25e6/100e6 from the peak.
    assert r.by_fraction[0.75] == pytest.approx(0.75e6 / (0.5e6 / 400e6 + 0.25e6 / 100e6),
                                                rel=1e-12)
    assert r.by_fraction[1.0] == r.secant == pytest.approx(1e6 / (0.5e6 / 400e6 + 0.5e6 / 100e6),
                                                            rel=1e-12)


def test_full_fraction_is_end_record_even_with_undershoot():
    # Noise can take sigma_d below the end stress before the end; f = 1 is still the memo's
    # full-unload secant to the last record, not the first crossing of the end stress.
    s = np.array([1.0e6, 0.6e6, 0.15e6, 0.1e6, 0.2e6])
    e = np.array([0.010, 0.009, 0.008, 0.007, 0.006])
    r = resilient_modulus(e, s, fractions=(0.5, 1.0))
    assert r.by_fraction[1.0] == r.secant == pytest.approx(0.8e6 / 0.004, rel=1e-12)
    # f = 0.5 (target 0.6e6) is hit exactly at record 1: 0.4e6 / 0.001.
    assert r.by_fraction[0.5] == pytest.approx(0.4e6 / 0.001, rel=1e-12)


def quadratic_unload(k0=600e6, c=4e10, drop=1.2e6, s_peak=1.5e6, e_peak=0.01):
    """sigma_d drop D(u) = k0 u - c u^2 with u = recovered strain: tangent k0 - 2 c u falls along
    the unload, i.e. stiffer at the start as DEM unloads are (docs/model.md §7)."""
    assert k0 * k0 - 4 * c * drop > 0  # the full drop is reached before the tangent vanishes

    def u_at(d):  # analytic inverse of D(u), smaller root
        return (k0 - np.sqrt(k0 * k0 - 4 * c * d)) / (2 * c)

    return u_at, (lambda u: s_peak - (k0 * u - c * u * u)), e_peak


def test_curved_unload_fractions_analytic():
    fractions = (0.1, 0.25, 0.5, 0.75, 1.0)
    drop = 1.2e6
    u_at, sig, e_peak = quadratic_unload(drop=drop)
    u_end = u_at(drop)
    # Records on a coarse grid PLUS the analytic crossings, so each crossing lies on a record
    # and the linear interpolation is exact there (only rounding remains).
    u = np.unique(np.concatenate([np.linspace(0, u_end, 7), [u_at(f * drop) for f in fractions]]))
    r = resilient_modulus(e_peak - u, sig(u), fractions=fractions)
    mr = [r.by_fraction[f] for f in fractions]
    for f, m in zip(fractions, mr):
        # 1e-9: the crossing is on a record up to rounding of sig(u) (~1e-16 relative); the
        # u_at formula loses a few digits to cancellation (k0 - sqrt(...)), still << 1e-9.
        assert m == pytest.approx(f * drop / u_at(f * drop), rel=1e-9), f
    assert np.all(np.diff(mr) < 0)  # secant softens as more of the load is removed
    assert mr[-1] == r.secant
    # Tangent at the peak is k0; the secant after 10 % must be close to it and above the slope.
    assert r.by_fraction[0.1] > r.slope > r.secant


def test_curved_unload_dense_sampling():
    k0, c, drop = 600e6, 4e10, 1.2e6
    u_at, sig, e_peak = quadratic_unload(k0=k0, c=c, drop=drop)
    u = np.linspace(0, u_at(drop), 2001)
    h = u[1] - u[0]
    r = resilient_modulus(e_peak - u, sig(u), fractions=(0.1, 0.5))
    for f in (0.1, 0.5):
        uf = u_at(f * drop)
        # A chord of c u^2 over a step h is off by at most c h^2 / 4 in stress; divided by the
        # local tangent k0 - 2 c u it is a strain error, relative to the crossing strain uf.
        # (~1.3e-7 at f = 0.1.) 1.5x that bound; a quantised crossing would be off by ~h/uf ~ 1e-2.
        bound = c * h * h / 4 / (k0 - 2 * c * uf) / uf
        assert r.by_fraction[f] == pytest.approx(f * drop / uf, rel=1.5 * bound)


def test_slope_with_noise_within_three_stderr():
    rng = np.random.default_rng(1234)
    e, s = linear_unload(n=80)
    noisy = s + rng.normal(0.0, 2e4, s.size)  # 2e4 Pa noise on a 1.3e6 Pa unload
    r = resilient_modulus(e, noisy)
    # 3 standard errors: a correct fit fails this with probability ~0.3 %; the seed is fixed.
    assert abs(r.slope - MR_AG) < 3 * r.slope_stderr
    assert 0 < r.slope_stderr < 0.05 * MR_AG  # noise is small, the error must be too
    assert 0.9 < r.r2 < 1.0


def test_slope_stderr_is_calibrated():
    # Over many seeds the true slope lies within 1 stderr about 68 % of the time (t with 18
    # dof: 67 %). 400 trials: binomial sd 2.4 %, so [0.58, 0.76] is > 3 sd either side; a stderr
    # off by sqrt(2) would give ~52 % or ~84 % and fail.
    rng = np.random.default_rng(7)
    e, s = linear_unload(n=20)
    hits = 0
    for _ in range(400):
        r = resilient_modulus(e, s + rng.normal(0.0, 5e4, s.size), fractions=(1.0,))
        hits += abs(r.slope - MR_AG) < r.slope_stderr
    assert 0.58 < hits / 400 < 0.76


def test_resilient_modulus_to_dict_json_roundtrip():
    e, s = linear_unload()
    d = resilient_modulus(e, s).to_dict()
    # plain types only, string keys for by_fraction; strict JSON (no NaN token)
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert set(d["by_fraction"]) == {"0.1", "0.25", "0.5", "1.0"}
    assert d["n_points"] == 50 and not any(k.endswith("_unavailable") for k in d)
    assert all(type(v) is float for k, v in d.items() if k not in ("by_fraction", "n_points"))


def test_two_point_branch_gives_the_secant_and_marks_the_fits_unavailable():
    """Peak and one end point (e.g. the peak record and the interpolated zero-deviator
    crossing of a coarsely recorded unload): the memo secant needs only the two ends, so it
    is exact (1e-12: one division of rounded inputs); the slope fit, its stderr and r2 need
    3 points and the f < 1 chords would only repeat the secant, so they are nan and, in
    to_dict(), None with a reason."""
    r = resilient_modulus([0.010, 0.010 - 0.5e6 / 400e6], [0.5e6, 0.0])
    assert r.secant == pytest.approx(400e6, rel=1e-12) and r.n_points == 2
    assert r.by_fraction[1.0] == r.secant
    assert np.isnan(r.slope) and np.isnan(r.slope_stderr) and np.isnan(r.r2)
    assert all(np.isnan(r.by_fraction[f]) for f in (0.1, 0.25, 0.5))
    d = r.to_dict()
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    for k in ("slope", "slope_stderr", "r2"):
        assert d[k] is None and "3 points" in d[f"{k}_unavailable"]
    assert d["by_fraction"]["0.1"] is None and d["by_fraction"]["1.0"] == d["secant"]
    assert "by_fraction_unavailable" in d and "secant_unavailable" not in d
    # The record right after the peak is already in extension: peak + interpolated crossing
    # (halfway, at 0.0095) are the 2 points, and the secant is 5e5 / 5e-4 (rounding: 1e-12).
    e, q = to_zero_deviator(np.r_[0.010, 0.009, 0.008], np.r_[5e5, -5e5, -1e6])
    assert e.size == 2 and q[-1] == 0.0
    assert resilient_modulus(e, q).secant == pytest.approx(1e9, rel=1e-12)


def test_resilient_modulus_errors_name_argument():
    e, s = linear_unload(n=10)
    with pytest.raises(ConfigError, match="eps_a and sigma_d must have the same length"):
        resilient_modulus(e, s[:-1])
    with pytest.raises(ConfigError, match="eps_a needs at least 2"):
        resilient_modulus(e[:1], s[:1])
    bad = s.copy()
    bad[4] = np.nan
    with pytest.raises(ConfigError, match=r"sigma_d must be finite.*index 4"):
        resilient_modulus(e, bad)
    bad = e.copy()
    bad[2] = np.inf
    with pytest.raises(ConfigError, match="eps_a must be finite"):
        resilient_modulus(bad, s)
    with pytest.raises(ConfigError, match="eps_a must be a 1-D"):
        resilient_modulus(np.stack([e, e]), np.stack([s, s]))
    # Loading branch (or tension-positive data) passed as an unload:
    with pytest.raises(ConfigError, match="sigma_d does not unload"):
        resilient_modulus(e[::-1], s[::-1])
    with pytest.raises(ConfigError, match="eps_a does not change"):
        resilient_modulus(np.r_[0.01, 0.009, 0.01], np.r_[1e6, 0.5e6, 0.0])
    # The deviator falls while the strain still grows (a lagging strain measurement): the
    # modulus would be negative, so it is refused, not returned as |.|.
    with pytest.raises(ConfigError, match="eps_a does not recover"):
        resilient_modulus(np.r_[0.010, 0.0102, 0.0103], np.r_[1e6, 0.5e6, 0.0])
    with pytest.raises(ConfigError, match="fractions"):
        resilient_modulus(e, s, fractions=(0.0, 0.5))
    with pytest.raises(ConfigError, match="fractions"):
        resilient_modulus(e, s, fractions=(1.5,))


# --------------------------------------------------------------------------- dilation onset

A, B = 0.2, 10.0  # eps_v = A e - B e^2, peak at A / (2 B) = 0.01, eps_v_max = 1e-3
E = np.linspace(0.0, 0.02, 200)
H = E[1] - E[0]


def test_dilation_onset_quadratic():
    r = dilation_onset(E, A * E - B * E**2)
    assert r.reached
    assert abs(r.strain - A / (2 * B)) < H  # the bound: one sample spacing
    # Stronger: a centred uniform average of a quadratic is the same quadratic shifted by
    # -B * var(window) (interior), and the 3-point parabola is exact, so only rounding remains.
    assert r.strain == pytest.approx(A / (2 * B), rel=1e-9)
    # Peak of the SMOOTHED curve: 5-point window has var = 2 h^2. Rounding-level agreement.
    assert r.eps_v_max == pytest.approx(A * A / (4 * B) - 2 * B * H * H, rel=1e-9)
    assert r.index in (99, 100)  # the two records bracketing 0.01
    d = r.to_dict()
    assert json.loads(json.dumps(d)) == d and type(d["index"]) is int


def test_dilation_onset_with_noise():
    rng = np.random.default_rng(42)
    # Noise sd 2e-7 (2e-4 of the 1e-3 peak), twice the curve's drop one spacing from the peak
    # (B h^2 = 1e-7), so single records near the top are reordered by noise. Over 500 seeds
    # the worst error was 1.06 spacings (this seed: 0.12), inside the 2-spacing bound.
    ev = A * E - B * E**2 + rng.normal(0.0, 2e-7, E.size)
    r = dilation_onset(E, ev)
    assert r.reached and abs(r.strain - A / (2 * B)) < 2 * H


def test_smoothing_suppresses_spurious_maximum():
    # Monotone contracting curve with a one-record spike mid-way: unsmoothed, the spike is
    # the maximum only if it exceeds the end value; make it do so with window=1, and check the
    # 5-point average (spike / 5) falls below the end value, so no false onset is reported.
    ev = 0.05 * E
    ev[100] = ev[-1] + 2e-4  # spike 2e-4 above the end; /5 = 4e-5 < the 1e-3 rise to the end
    assert dilation_onset(E, ev, window=1).reached
    assert not dilation_onset(E, ev, window=5).reached


def test_dilation_not_reached_and_immediate():
    r = dilation_onset(E, A * E - 0.1 * B * E**2)  # peak at 0.1 > 0.02: still contracting
    assert not r.reached and np.isnan(r.strain) and np.isnan(r.eps_v_max) and r.index is None
    d = r.to_dict()  # strict JSON: nan becomes None, with the reason beside it
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert d["strain"] is None and d["eps_v_max"] is None and d["reached"] is False
    assert "not reached" in d["strain_unavailable"]
    r = dilation_onset(E + 0.003, -A * E - B * E**2)  # dilates from the first record
    assert r.reached and r.strain == E[0] + 0.003 and r.index == 0


def test_dilation_errors_name_argument():
    ev = A * E - B * E**2
    with pytest.raises(ConfigError, match="eps_a and eps_v must have the same length"):
        dilation_onset(E, ev[:-1])
    with pytest.raises(ConfigError, match="eps_a needs at least 3"):
        dilation_onset(E[:2], ev[:2])
    with pytest.raises(ConfigError, match="eps_v needs at least 3"):
        dilation_onset(E[:3], ev[:2])
    with pytest.raises(ConfigError, match="eps_v must be finite"):
        dilation_onset(E, np.where(E > 0.01, np.nan, ev))
    with pytest.raises(ConfigError, match="eps_a must be strictly increasing"):
        dilation_onset(E[::-1], ev)
    with pytest.raises(ConfigError, match="window must be odd"):
        dilation_onset(E, ev, window=4)
    with pytest.raises(ConfigError, match="window"):
        dilation_onset(E, ev, window=0)


# --------------------------------------------------------------------------- gain factor

def mr_nogrid(n):
    return 900e6 - 1.7e9 * n  # Pa; MR falls with porosity (~250 MPa at 0.38)


def test_gain_factor_exact_lines():
    pg, pn = np.array([0.36, 0.38, 0.40]), np.array([0.37, 0.39, 0.42])
    args = (pg, 2 * mr_nogrid(pg), pn, mr_nogrid(pn))
    g = gain_factor(*args)
    assert g.at == pytest.approx(0.385, abs=1e-15)  # midpoint of the overlap [0.37, 0.40]
    # Both fits reproduce exact lines, so the ratio is 2 up to rounding: 1e-12.
    assert g.ratio == pytest.approx(2.0, rel=1e-12)
    assert g.mr_nogrid == pytest.approx(mr_nogrid(0.385), rel=1e-12)
    assert g.method == ("linear fit", "linear fit") and not g.extrapolated
    # Anywhere, including outside the data (extrapolation of exact lines is still exact).
    p = np.linspace(0.30, 0.45, 7)
    np.testing.assert_allclose(gain_factor_curve(*args, p), 2.0, rtol=1e-12)
    assert gain_factor(*args, at=0.44).ratio == pytest.approx(2.0, rel=1e-12)
    assert gain_factor(*args, at=0.44).extrapolated  # 0.44 > 0.40, the grid set's max
    assert not gain_factor(*args, at=0.40).extrapolated  # exactly on the edge: inside
    d = g.to_dict()
    assert json.loads(json.dumps(d)) == d and d["method"] == ["linear fit", "linear fit"]


def test_gain_factor_not_a_raw_ratio():
    # Grid and no-grid at different porosities: the raw mean-MR ratio mixes in packing, the
    # equal-porosity ratio does not. Same material line for both -> gain exactly 1.
    pg, pn = np.array([0.36, 0.37]), np.array([0.365, 0.40])
    g = gain_factor(pg, mr_nogrid(pg), pn, mr_nogrid(pn))
    assert g.ratio == pytest.approx(1.0, rel=1e-12)  # rounding only
    assert mr_nogrid(pg).mean() / mr_nogrid(pn).mean() > 1.05  # the raw ratio would be wrong


def test_gain_factor_single_points():
    g = gain_factor([0.38], [300e6], [0.39], [250e6])
    assert g.method == ("single point", "single point")
    assert g.extrapolated  # no overlap: compared at the mean porosity, outside both "ranges"
    assert g.at == pytest.approx(0.385, abs=1e-15)
    assert g.ratio == pytest.approx(1.2, rel=1e-15)  # constants: one division
    g = gain_factor([0.38], [300e6], [0.38], [250e6])  # equal porosity: a true comparison
    assert not g.extrapolated and g.at == 0.38
    # Mixed: a fitted grid line against one no-grid point.
    pg = np.array([0.37, 0.39])
    g = gain_factor(pg, 2 * mr_nogrid(pg), [0.38], [mr_nogrid(0.38)])
    assert g.method == ("linear fit", "single point") and not g.extrapolated
    assert g.ratio == pytest.approx(2.0, rel=1e-12)
    # Repeats at one porosity: constant at their mean.
    g = gain_factor([0.38, 0.38], [290e6, 310e6], [0.38], [250e6])
    assert g.method == ("mean", "single point") and g.ratio == pytest.approx(1.2, rel=1e-15)


def test_gain_factor_non_overlapping_ranges():
    pg, pn = np.array([0.30, 0.32]), np.array([0.35, 0.37, 0.38])
    g = gain_factor(pg, 2 * mr_nogrid(pg), pn, mr_nogrid(pn))
    assert g.extrapolated
    assert g.at == pytest.approx(np.mean([0.30, 0.32, 0.35, 0.37, 0.38]), abs=1e-15)
    assert g.ratio == pytest.approx(2.0, rel=1e-12)


def test_gain_factor_errors_name_argument():
    pg = np.array([0.36, 0.38])
    with pytest.raises(ConfigError, match="porosity_grid and mr_grid must have the same length"):
        gain_factor(pg, [1e8], [0.38], [1e8])
    with pytest.raises(ConfigError, match="porosity_nogrid needs at least 1"):
        gain_factor(pg, [1e8, 2e8], [], [])
    with pytest.raises(ConfigError, match="mr_nogrid must be finite"):
        gain_factor(pg, [1e8, 2e8], [0.38], [np.nan])
    with pytest.raises(ConfigError, match="mr_grid must lie in"):
        gain_factor(pg, [1e8, -2e8], [0.38], [1e8])
    with pytest.raises(ConfigError, match="porosity_nogrid must lie in"):
        gain_factor(pg, [1e8, 2e8], [38.0], [1e8])
    with pytest.raises(ConfigError, match="at must lie in"):
        gain_factor(pg, [1e8, 2e8], [0.38], [1e8], at=1.2)
    with pytest.raises(ConfigError, match="porosities"):
        gain_factor_curve(pg, [1e8, 2e8], [0.38], [1e8], [np.inf])
    # A no-grid line extrapolated to MR <= 0: the ratio is meaningless there.
    with pytest.raises(ConfigError, match="mr_nogrid"):
        gain_factor(pg, [2e8, 1e8], pg, [2e8, 1e8], at=0.5)


# --------------------------------------------------------------------------- stage split

def test_cycle_branches():
    load, unload = cycle_branches(np.array([0, 0, 0, 1, 1, 1, 2]))
    idx = np.arange(7)
    assert list(idx[load]) == [0, 1, 2]
    assert list(idx[unload]) == [2, 3, 4, 5]  # starts at the peak (last loading record)
    # Seating records before loading are skipped; later cycles ignored.
    load, unload = cycle_branches([-1, -1, 0, 0, 1, 1, 2, 3])
    assert list(idx[load]) == [2, 3] and list(np.arange(8)[unload]) == [3, 4, 5]


def test_cycle_branches_feed_resilient_modulus():
    stage = np.r_[np.zeros(30, int), np.ones(20, int)]
    e_load = np.linspace(0, 0.01, 30)
    e = np.r_[e_load, 0.01 - np.linspace(0, 0.005, 21)[1:]]
    s = np.r_[1e8 * e_load, 1e6 - MR_AG * np.linspace(0, 0.005, 21)[1:]]
    _, unload = cycle_branches(stage)
    # With the peak included the full-unload secant is exact; without it, it would miss one step.
    assert resilient_modulus(e[unload], s[unload]).secant == pytest.approx(MR_AG, rel=1e-12)


def test_cycle_branches_errors():
    with pytest.raises(ConfigError, match="stage: no loading stage"):
        cycle_branches([1, 1, 2])
    with pytest.raises(ConfigError, match=r"stage: no unloading stage \(1\)"):
        cycle_branches([0, 0, 0])
    with pytest.raises(ConfigError, match=r"stage: no unloading stage.*stage 2 follows"):
        cycle_branches([0, 0, 2, 1])
    with pytest.raises(ConfigError, match="stage must hold integer"):
        cycle_branches([0, 0.5, 1])
