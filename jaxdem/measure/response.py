r"""Post-processing of triaxial-test curves: resilient modulus, dilation onset, geogrid gain.

Definitions follow docs/model.md §7 (triaxial test, resilient modulus, dilation) and the memo
figures cited there (Fig. 2 for M_R, Fig. 42 for dilation onset, Fig. 47 for the gain factor).
The gain factor is computed in jaxdem.measure.gain and the helpers every analysis shares in
jaxdem.measure.results; their public names are importable from here too.

Sign convention: every input and output here is COMPRESSION-POSITIVE (geomechanics):

* axial strain ``eps_a > 0`` when the specimen is shortened,
* volumetric strain ``eps_v > 0`` when it contracts,
* deviator ``sigma_d = sigma_axial - sigma_radial > 0`` in compression.

The simulator's wall strains and stresses (docs/model.md §7, §6.3) are TENSION-positive, so the
caller negates them before calling these functions. SI units: stresses and moduli in Pa,
strains dimensionless, porosity a fraction in [0, 1).

Everything here is plain numpy on the host (inputs are 1-D arrays of records); nothing is
traced or compiled. Results are small frozen dataclasses whose ``to_dict()`` gives plain
Python floats, ints, strings and lists, ready for ``json.dumps`` as strict JSON (a nan or
inf becomes None: json.dump would write the non-JSON tokens NaN / Infinity).

Unavailable quantities have one representation, here and in the triaxial analysis built on
these results: a quantity the data cannot give (too few points, a branch that does not
unload or recover, ...) has the value None (nan in a dataclass field) and a sibling entry
``<name>_unavailable`` holding the reason, one line of text; an available quantity has no
such entry. `mark_unavailable` writes it, `unavailable_reasons` collects it.
"""
from __future__ import annotations

import dataclasses

import numpy as np

# the shared helpers and the gain factor live in sibling modules; re-exported here
from jaxdem.measure.gain import GainFactor, gain_factor, gain_factor_curve  # noqa: F401
from jaxdem.measure.results import (_ToDict, _linfit, _pair, _series,  # noqa: F401
                                    json_safe, mark_unavailable, unavailable_reasons)
from jaxdem.validation import ConfigError, check_int, check_range

__all__ = ["ResilientModulus", "DilationOnset", "GainFactor", "resilient_modulus",
           "dilation_onset", "gain_factor", "gain_factor_curve", "cycle_branches",
           "to_zero_deviator", "mark_unavailable", "unavailable_reasons", "json_safe"]


# --------------------------------------------------------------------------- resilient modulus

@dataclasses.dataclass(frozen=True)
class ResilientModulus(_ToDict):
    """M_R of one unload branch (Pa). `by_fraction` maps the unloaded fraction f of the deviator
    range to the secant from the peak to where that fraction has been removed (Pa); in
    `to_dict()` its keys become strings (as JSON would make them). Strains are
    compression-positive; `recoverable_strain` = peak_strain - end_strain > 0. n_points:
    the points of the branch. unavailable: {field: reason} of the fields that are nan
    (`to_dict()` gives them as None with a `<field>_unavailable` entry)."""
    secant: float
    slope: float
    slope_stderr: float
    r2: float
    by_fraction: dict
    peak_stress: float
    end_stress: float
    peak_strain: float
    end_strain: float
    recoverable_strain: float
    n_points: int = 0
    unavailable: dict = dataclasses.field(default_factory=dict)


def resilient_modulus(eps_a, sigma_d, fractions=(0.1, 0.25, 0.5, 1.0)) -> ResilientModulus:
    """Resilient modulus of the UNLOAD branch of a load-unload cycle [docs/model.md §7, memo Fig. 2].

    eps_a, sigma_d: axial strain and deviator (Pa), compression-positive, in time order; the
    first record is the peak (end of loading, see `cycle_branches`), the last the end of
    unloading. At least 2 points: the secant is defined by the two ends alone.

    * secant = (sigma_d[0] - sigma_d[-1]) / (eps_a[0] - eps_a[-1]), the memo definition over
      the full unload; the strain must recover (eps_a[-1] < eps_a[0]), else the modulus would
      be negative or infinite (ConfigError);
    * slope, slope_stderr, r2: least-squares d sigma_d / d eps_a over the whole branch; a
      fit needs 3 points (2 fix the line exactly and leave no residual to estimate an error
      from), so with 2 they are nan, marked unavailable;
    * by_fraction[f]: secant from the peak to the first point where sigma_d has dropped by
      f (sigma_d[0] - sigma_d[-1]), the crossing linearly interpolated between records so it is
      not quantised by the sampling. docs/model.md §7 reports that DEM unloads are strongly
      curved (stiffer at first), so M_R depends on f. f = 1 is the end record, i.e. exactly
      `secant` (even if noise dips below the end stress earlier). nan (marked unavailable)
      where the crossing has no strain change from the peak (infinite secant), and for
      f < 1 on a 2-point branch (the chord would just repeat the secant: no curvature is
      resolved).
    """
    eps_a, sigma_d = _pair("eps_a", eps_a, "sigma_d", sigma_d, 2)
    fr = check_range("fractions", fractions, lo=0.0, hi=1.0, lo_open=True)
    fr = np.atleast_1d(fr)
    if fr.ndim != 1 or fr.size == 0:
        raise ConfigError(f"fractions must be a non-empty 1-D sequence; got shape {fr.shape}")

    s0, s1 = float(sigma_d[0]), float(sigma_d[-1])
    drop = s0 - s1
    if not drop > 0:
        raise ConfigError(
            f"sigma_d does not unload: sigma_d[-1] = {s1!r} >= sigma_d[0] = {s0!r}; pass the unload "
            f"branch in time order, compression-positive (peak first)")
    e0, e1 = float(eps_a[0]), float(eps_a[-1])
    rec = e0 - e1
    if rec == 0:
        raise ConfigError(f"eps_a does not change over the unload branch (eps_a[0] = eps_a[-1] = "
                          f"{e0!r}); the modulus is undefined")
    if rec < 0:
        raise ConfigError(
            f"eps_a does not recover over the unload branch: eps_a[-1] = {e1!r} > eps_a[0] = "
            f"{e0!r} (compression-positive), so the modulus would be negative; the strain was "
            f"still growing while the deviator fell")
    secant = drop / rec
    n = eps_a.size
    unavailable = {}
    if n >= 3:
        # rec > 0 means eps_a is not constant, so the fit's sxx > 0.
        slope, stderr, r2, _, _ = _linfit(eps_a, sigma_d)
    else:
        slope = stderr = r2 = float("nan")
        for k in ("slope", "slope_stderr", "r2"):
            unavailable[k] = (f"a least-squares fit needs at least 3 points; the branch has {n} "
                              f"(the secant alone is defined)")

    by_fraction = {}
    for f in fr:
        f = float(f)
        if f == 1.0:
            by_fraction[f] = secant
            continue
        if n < 3:
            by_fraction[f] = float("nan")
            unavailable["by_fraction"] = (f"f < 1 needs at least 3 points; with {n} the "
                                          f"interpolated chord would only repeat the secant")
            continue
        target = s0 - f * drop
        # First record at or below the target; it exists since sigma_d[-1] < target.
        i = int(np.argmax(sigma_d[1:] <= target)) + 1
        sa, sb = sigma_d[i - 1], sigma_d[i]
        # sa > target >= sb (i is the first crossing), so sa - sb > 0.
        t = (sa - target) / (sa - sb)
        e = eps_a[i - 1] + t * (eps_a[i] - eps_a[i - 1])
        de = abs(e0 - e)
        by_fraction[f] = f * drop / de if de > 0 else float("nan")
        if not de > 0:
            unavailable["by_fraction"] = (f"f = {f}: the crossing has no strain change from the "
                                          f"peak (infinite secant)")

    return ResilientModulus(secant=secant, slope=slope, slope_stderr=stderr, r2=r2,
                            by_fraction=by_fraction, peak_stress=s0, end_stress=s1,
                            peak_strain=e0, end_strain=e1, recoverable_strain=rec, n_points=n,
                            unavailable=unavailable)


# --------------------------------------------------------------------------- dilation onset

@dataclasses.dataclass(frozen=True)
class DilationOnset(_ToDict):
    """Axial strain where eps_v(eps_a) peaks (contractive -> dilative), compression-positive.
    eps_v_max is the peak of the SMOOTHED curve. reached=False (strain, eps_v_max nan, index
    None) when the curve still contracts at the end of loading; `unavailable` then gives the
    reason for each of them (see the module docstring). index: record of the smoothed
    maximum."""
    strain: float
    eps_v_max: float
    reached: bool
    index: int | None
    unavailable: dict = dataclasses.field(default_factory=dict)


def _moving_average(y, window):
    """Centred moving average over `window` records; near the ends the window is cut to the
    records that exist (so the ends are still averaged, over fewer points)."""
    h = window // 2
    c = np.concatenate([[0.0], np.cumsum(y)])
    idx = np.arange(y.size)
    lo = np.maximum(idx - h, 0)
    hi = np.minimum(idx + h + 1, y.size)
    return (c[hi] - c[lo]) / (hi - lo)


def dilation_onset(eps_a, eps_v, window=5) -> DilationOnset:
    """Dilation onset of the LOADING branch [docs/model.md §7, memo Fig. 42].

    eps_a (strictly increasing) and eps_v in time order, compression-positive, so contraction
    raises eps_v and the onset is the maximum of eps_v(eps_a), where d eps_v / d eps_a = 0.
    eps_v is first smoothed with a centred moving average of `window` (odd) records so sample
    noise does not create spurious extrema. An interior maximum is refined with the parabola
    through it and its two neighbours (exact for a locally quadratic curve). A maximum at the
    first record means the material dilates from the start: onset = eps_a[0]. A maximum at the
    last record means it is still contracting: reached=False.
    """
    eps_a, eps_v = _pair("eps_a", eps_a, "eps_v", eps_v, 3)
    window = check_int("window", window, lo=1)
    if window % 2 == 0:
        raise ConfigError(f"window must be odd so the moving average is centred; got {window}")
    if np.any(np.diff(eps_a) <= 0):
        k = int(np.argmax(np.diff(eps_a) <= 0))
        raise ConfigError(f"eps_a must be strictly increasing along the loading branch "
                          f"(compression-positive); eps_a[{k + 1}] = {eps_a[k + 1]!r} <= "
                          f"eps_a[{k}] = {eps_a[k]!r}")

    s = _moving_average(eps_v, window)
    k = int(np.argmax(s))
    n = s.size
    if k == n - 1:
        why = ("not reached: the smoothed eps_v(eps_a) still rises at the last loading record "
               "(the specimen contracts to the end of loading)")
        return DilationOnset(strain=float("nan"), eps_v_max=float("nan"), reached=False, index=None,
                             unavailable=dict(strain=why, eps_v_max=why, index=why))
    if k == 0:
        return DilationOnset(strain=float(eps_a[0]), eps_v_max=float(s[0]), reached=True, index=0)

    x0, x1, x2 = eps_a[k - 1:k + 2]
    y0, y1, y2 = s[k - 1:k + 2]
    # Vertex of the parabola through three points with unequal spacing, relative to x1.
    d0, d2 = x0 - x1, x2 - x1
    g0, g2 = y0 - y1, y2 - y1  # both <= 0 at a maximum
    den = d0 * d2 * (d0 - d2)
    a = (g0 * d2 - g2 * d0) / den  # curvature coefficient
    b = (g2 * d0 * d0 - g0 * d2 * d2) / den
    if a < 0:
        dx = -b / (2 * a)
        # A max of three points has its vertex between the outer two; clip for rounding.
        dx = min(max(dx, d0), d2)
        x, y = x1 + dx, y1 + b * dx + a * dx * dx
    else:  # collinear (flat) triple: no curvature to refine with
        x, y = x1, y1
    return DilationOnset(strain=float(x), eps_v_max=float(y), reached=True, index=k)


# --------------------------------------------------------------------------- stage split

def cycle_branches(stage):
    """(loading, unloading) slices of the first load-unload cycle from the per-record stage index
    (0 = loading, 1 = unloading, larger = later stages; records before the first 0, e.g. seating,
    are skipped). The unloading slice starts at the LAST loading record, the peak, so the unload
    branch passed to `resilient_modulus` begins at the peak."""
    st = _series("stage", stage, 1)
    if np.any(st != np.round(st)):
        k = int(np.argmax(st != np.round(st)))
        raise ConfigError(f"stage must hold integer stage indices; got {st[k]!r} at index {k}")
    st = st.astype(np.int64)
    zeros = np.flatnonzero(st == 0)
    if zeros.size == 0:
        raise ConfigError("stage: no loading stage (0) in the records")
    i0 = int(zeros[0])
    i1 = i0 + int(np.argmax(np.append(st[i0:], -1) != 0))  # end of the first run of 0
    if i1 >= st.size or st[i1] != 1:
        found = "records end" if i1 >= st.size else f"stage {int(st[i1])} follows"
        raise ConfigError(f"stage: no unloading stage (1) directly after the loading stage "
                          f"(records {i0}..{i1 - 1}); {found}")
    j1 = i1 + int(np.argmax(np.append(st[i1:], -1) != 1))  # end of the run of 1
    return slice(i0, i1), slice(i1 - 1, j1)


def to_zero_deviator(eps_a, sigma_d):
    """The unload branch up to where the deviator is fully removed: the records from the
    peak to the first one with sigma_d <= 0, the last replaced by the interpolated zero
    crossing. A strain-controlled unload stage back to the start strain overshoots into
    extension when the cycle left a permanent strain; that extension is reloading, not
    recovery, so M_R = sigma_d,cyclic / eps_recoverable (memo Fig. 2) stops at zero
    deviator. Branches that stay in compression are returned whole. The crossing counts as a
    point: a branch whose first record after the peak is already at or below zero gives 2
    points (peak, crossing), enough for the secant of `resilient_modulus`, not its slope fit."""
    eps_a, sigma_d = _pair("eps_a", eps_a, "sigma_d", sigma_d, 2)
    below = np.nonzero(sigma_d <= 0.0)[0]
    if below.size == 0 or below[0] == 0:
        return eps_a, sigma_d
    k = int(below[0])
    t = sigma_d[k - 1] / (sigma_d[k - 1] - sigma_d[k])
    e0 = eps_a[k - 1] + t * (eps_a[k] - eps_a[k - 1])
    return np.append(eps_a[:k], e0), np.append(sigma_d[:k], 0.0)
