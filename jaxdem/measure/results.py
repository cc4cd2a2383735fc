"""What the triaxial-curve analyses of jaxdem.measure share: checks of their 1-D record
series, the centred least-squares line, strict-JSON values and the unavailable-quantity
convention of their results (`mark_unavailable`, `unavailable_reasons`, `to_dict()`).

The conventions themselves (compression-positive inputs, None plus `<name>_unavailable`
for what the data cannot give) are described in jaxdem.measure.response's docstring.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxdem.validation import ConfigError, check_finite


# --------------------------------------------------------------------------- input checks

def _series(name, value, min_len):
    a = check_finite(name, value)
    if a.ndim != 1:
        raise ConfigError(f"{name} must be a 1-D array; got shape {a.shape}")
    if a.size < min_len:
        raise ConfigError(f"{name} needs at least {min_len} point(s); got {a.size}")
    return a


def _pair(name_x, x, name_y, y, min_len):
    x = _series(name_x, x, min_len)
    y = _series(name_y, y, min_len)
    if x.size != y.size:
        raise ConfigError(f"{name_x} and {name_y} must have the same length; "
                          f"got {x.size} and {y.size}")
    return x, y


def _plain(v):
    """Numpy scalars/arrays/tuples/dicts -> plain Python values for strict JSON; a non-finite
    float becomes None."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (tuple, list, np.ndarray)):
        return [_plain(x) for x in v]
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def json_safe(v):
    """`v` (dicts, lists, numpy values) as plain Python values for strict JSON: nan/inf -> None."""
    return _plain(v)


def mark_unavailable(d, name, reason):
    """Record in the dict `d` that quantity `name` is unavailable: d[name] = None and
    d[name + '_unavailable'] = the reason (whitespace collapsed to one line). Returns d."""
    d[name] = None
    d[f"{name}_unavailable"] = " ".join(str(reason).split())
    return d


def unavailable_reasons(d):
    """{name: reason} of the quantities a result dict marks unavailable (its top level)."""
    return {k[:-len("_unavailable")]: v for k, v in d.items()
            if k.endswith("_unavailable") and isinstance(v, str)}


class _ToDict:
    def to_dict(self):
        """Plain values; the `unavailable` field ({name: reason}), if any, becomes the
        `<name>_unavailable` entries (the values themselves are nan, i.e. None, already)."""
        d = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
             if f.name != "unavailable"}
        for name, reason in getattr(self, "unavailable", {}).items():
            d[f"{name}_unavailable"] = reason
        return d


# --------------------------------------------------------------------------- line fit

def _linfit(x, y):
    """Least-squares y = a + b x: (b, stderr of b, r2, mean x, mean y). Centred sums keep the
    fit accurate when x is a small strain range around a large offset."""
    xm, ym = x.mean(), y.mean()
    dx, dy = x - xm, y - ym
    sxx = float(dx @ dx)
    b = float(dx @ dy) / sxx
    res = dy - b * dx
    ss_res, ss_tot = float(res @ res), float(dy @ dy)
    n = x.size
    # n - 2 degrees of freedom: two parameters fitted. With 2 points the fit is exact.
    stderr = math.sqrt(ss_res / (n - 2) / sxx) if n > 2 else 0.0
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    return b, stderr, r2, xm, ym
