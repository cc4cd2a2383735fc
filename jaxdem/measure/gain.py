"""Geogrid gain factor MR(grid)/MR(no grid) at equal porosity [docs/model.md §7, memo Fig. 47].

Each set of (porosity, M_R) points is fitted (a line, a constant) and the two fits are
compared at one porosity (`gain_factor`) or along a range of them (`gain_factor_curve`).
Plain numpy on the host, SI units (M_R in Pa, porosity a fraction in [0, 1)); results as in
jaxdem.measure.response (frozen dataclasses, `to_dict()` strict JSON).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxdem.measure.results import _ToDict, _linfit, _pair, _series
from jaxdem.validation import ConfigError, check_range

# Slack on "is `at` inside a set's porosity range": only absorbs rounding of a midpoint.
_RANGE_TOL = 1e-12


# --------------------------------------------------------------------------- gain factor

@dataclasses.dataclass(frozen=True)
class GainFactor(_ToDict):
    """Geogrid gain factor MR(grid)/MR(no grid) at porosity `at` [memo Fig. 47]. mr_grid and
    mr_nogrid are the fitted MR (Pa) there; method = (grid, no-grid) fit kinds; extrapolated
    when `at` lies outside either set's porosity range."""
    at: float
    mr_grid: float
    mr_nogrid: float
    ratio: float
    method: tuple
    extrapolated: bool


@dataclasses.dataclass(frozen=True)
class _Fit:
    """MR(n) = mr_mean + b (n - n_mean); b = 0 for a constant."""
    n_mean: float
    mr_mean: float
    b: float
    method: str
    lo: float
    hi: float

    def __call__(self, n):
        return self.mr_mean + self.b * (np.asarray(n, float) - self.n_mean)


def _fit_set(pname, porosity, mname, mr):
    n, m = _pair(pname, porosity, mname, mr, 1)
    check_range(pname, n, lo=0.0, hi=1.0, hi_open=True)
    check_range(mname, m, lo=0.0, lo_open=True)
    lo, hi = float(n.min()), float(n.max())
    if n.size == 1:
        return _Fit(lo, float(m[0]), 0.0, "single point", lo, hi)
    if hi == lo:
        # Repeats at one porosity carry no slope information: take their mean as constant.
        return _Fit(lo, float(m.mean()), 0.0, "mean", lo, hi)
    b, _, _, nm, mm = _linfit(n, m)
    return _Fit(nm, mm, b, "linear fit", lo, hi)


def _fits(porosity_grid, mr_grid, porosity_nogrid, mr_nogrid):
    return (_fit_set("porosity_grid", porosity_grid, "mr_grid", mr_grid),
            _fit_set("porosity_nogrid", porosity_nogrid, "mr_nogrid", mr_nogrid))


def _ratio(fg, fn, at):
    mg, mn = fg(at), fn(at)
    if np.any(mn <= 0):
        bad = np.atleast_1d(at)[np.argmax(np.atleast_1d(mn) <= 0)]
        raise ConfigError(f"mr_nogrid: the {fn.method} gives MR <= 0 at porosity {float(bad)!r}; "
                          f"the ratio is meaningless there")
    return mg, mn, mg / mn


def gain_factor(porosity_grid, mr_grid, porosity_nogrid, mr_nogrid, at=None) -> GainFactor:
    """Geogrid gain factor MR(grid)/MR(no grid) at EQUAL porosity [docs/model.md §7, memo Fig. 47].

    Each set is (porosity, MR in Pa) points of equal length, >= 1. A set of >= 2 points is fitted
    MR = a + b n by least squares ('linear fit'); one point is a constant MR ('single point');
    several points all at one porosity are a constant at their mean ('mean'). Comparing at
    equal porosity matters because MR rises steeply as porosity falls, so a raw ratio mixes
    the grid effect with packing differences.

    at: porosity to compare at. Default: the midpoint of the overlap of the two porosity
    ranges; if they do not overlap, the mean of all porosities (extrapolated=True).
    extrapolated is also True when `at` lies outside either set's range (by > 1e-12).
    """
    fg, fn = _fits(porosity_grid, mr_grid, porosity_nogrid, mr_nogrid)
    lo, hi = max(fg.lo, fn.lo), min(fg.hi, fn.hi)
    if at is None:
        if lo <= hi:
            at = 0.5 * (lo + hi)
        else:
            allp = np.concatenate([np.atleast_1d(np.asarray(porosity_grid, float)),
                                   np.atleast_1d(np.asarray(porosity_nogrid, float))])
            at = float(allp.mean())
    else:
        at = float(check_range("at", at, lo=0.0, hi=1.0, hi_open=True))
    extrapolated = bool(lo > hi or any(at < f.lo - _RANGE_TOL or at > f.hi + _RANGE_TOL
                                       for f in (fg, fn)))
    mg, mn, r = _ratio(fg, fn, at)
    return GainFactor(at=float(at), mr_grid=float(mg), mr_nogrid=float(mn), ratio=float(r),
                      method=(fg.method, fn.method), extrapolated=extrapolated)


def gain_factor_curve(porosity_grid, mr_grid, porosity_nogrid, mr_nogrid, porosities):
    """MR(grid)/MR(no grid) at each of `porosities` (1-D array), with the fits of `gain_factor`."""
    fg, fn = _fits(porosity_grid, mr_grid, porosity_nogrid, mr_nogrid)
    p = _series("porosities", porosities, 1)
    check_range("porosities", p, lo=0.0, hi=1.0, hi_open=True)
    return _ratio(fg, fn, p)[2]
