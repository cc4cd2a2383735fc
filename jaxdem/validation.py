"""Input checks that run on the host, before anything is traced or compiled.

Every public constructor calls these, so a bad value fails with the field name
and its valid range instead of a NaN ten thousand steps later.
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Mapping

import numpy as np


class ConfigError(ValueError):
    """A user-supplied value is outside its valid range."""


def _arr(name, value):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: expected a number or array of numbers, got {value!r}") from exc
    return a


def _where(a, bad):
    if a.ndim == 0:
        return f"got {a.item()!r}"
    idx = np.argwhere(bad)[0]
    first = tuple(int(i) for i in idx)
    where = first[0] if len(first) == 1 else first
    return f"got {a[tuple(idx)]!r} at index {where} ({int(bad.sum())} bad of {a.size})"


def check_finite(name, value):
    a = _arr(name, value)
    bad = ~np.isfinite(a)
    if bad.any():
        raise ConfigError(f"{name} must be finite (no NaN or inf); {_where(a, bad)}")
    return a


def check_range(name, value, lo=None, hi=None, lo_open=False, hi_open=False):
    """Check lo <= value <= hi (or open bounds); None means unbounded."""
    a = check_finite(name, value)
    bad = np.zeros(a.shape, bool)
    if lo is not None:
        bad |= (a <= lo) if lo_open else (a < lo)
    if hi is not None:
        bad |= (a >= hi) if hi_open else (a > hi)
    if bad.any():
        left = "-inf" if lo is None else f"{lo}"
        right = "inf" if hi is None else f"{hi}"
        interval = ("(" if lo_open or lo is None else "[") + f"{left}, {right}" + (
            ")" if hi_open or hi is None else "]")
        raise ConfigError(f"{name} must lie in {interval}; {_where(a, bad)}")
    return a


def check_positive(name, value):
    return check_range(name, value, lo=0.0, lo_open=True)


def check_nonnegative(name, value):
    return check_range(name, value, lo=0.0)


def check_poisson(name, value):
    return check_range(name, value, lo=-1.0, hi=0.5, lo_open=True)


def check_int(name, value, lo=None, hi=None):
    """An integer (a float without fraction passes) in [lo, hi]; text, booleans, NaN/inf and
    fractions are ConfigErrors, never TypeError/ValueError/OverflowError."""
    if getattr(value, "ndim", None) == 0 and hasattr(value, "item"):
        value = value.item()                    # a 0-d numpy / jax array
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be an integer; got {value!r}")
    if not isinstance(value, numbers.Integral):
        f = float(value)
        if not math.isfinite(f) or not f.is_integer():
            raise ConfigError(f"{name} must be an integer; got {value!r}")
    v = int(value)
    try:
        check_range(name, v, lo, hi)
    except OverflowError:
        raise ConfigError(f"{name} is too large; got {v!r}") from None
    return v


def check_choice(name, value, choices):
    """value is one of choices, of the same kind (a boolean is not the integer 1, 1.0 may be)."""
    def same(c):
        if isinstance(value, (bool, np.bool_)) != isinstance(c, (bool, np.bool_)):
            return False
        if isinstance(c, str) != isinstance(value, str):
            return False
        try:
            return bool(value == c)
        except (TypeError, ValueError):         # arrays and other odd values
            return False
    if not any(same(c) for c in choices):
        raise ConfigError(f"{name} must be one of {sorted(map(str, choices))}; got {value!r}")
    return value


def check_shape(name, value, shape):
    a = np.asarray(value)
    if a.shape != tuple(shape):
        raise ConfigError(f"{name} must have shape {tuple(shape)}; got {a.shape}")
    return a


def dataclass_from_dict(cls, d, what="config", path=""):
    """cls(**d) for a frozen config dataclass: unknown keys raise ConfigError naming them
    (with a close match); then the strict build of jaxdem.config.from_table: wrong types
    (text, lists, booleans, NaN/inf, fractions for integers) and bad values are one
    ConfigError listing every problem (dotted under `path`, if given)."""
    import dataclasses
    import difflib
    from jaxdem.config import from_table
    if not isinstance(d, Mapping):
        raise ConfigError(f"{what}: expected a table of fields; got {d!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    bad = set(d) - names
    if bad:
        hint = [f"{b!r} -> {m[0]!r}" for b in sorted(bad)
                for m in [difflib.get_close_matches(b, sorted(names), n=1, cutoff=0.6)] if m]
        hint = f" (did you mean {', '.join(hint)}?)" if hint else ""
        raise ConfigError(f"unknown {what} fields {sorted(bad)}{hint}; valid: {sorted(names)}")
    return from_table(cls, d, path)
