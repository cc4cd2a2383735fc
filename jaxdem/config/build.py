"""The strict build of config dataclasses (and plain mappings) from TOML tables.

    from_table(cls, table, path, problems=None, ...) -> cls
    from_schema(table, path, schema, problems, required=()) -> dict | None
    section(raw, name, problems) -> (table, prefix)
    load_file(path, build)

Each value is checked against its field's annotation before the dataclass's own checks
run; how those checks are made to report every bad field is told in jaxdem.config's
docstring.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import re
import types as _types
import typing
from collections.abc import Mapping
from functools import lru_cache
from typing import Any, Callable

import numpy as np

from jaxdem.config.problems import Problems, describe, join, missing_table, unknown
from jaxdem.config.toml_io import read_toml
from jaxdem.validation import ConfigError

_MISSING = object()


# -- documents ---------------------------------------------------------------------------

def load_file(path, build: Callable[[dict], Any]):
    """build(read_toml(path)), its ConfigErrors naming the file (e.g. CompressConfig.from_dict)."""
    raw = read_toml(path)
    p = Problems(path)
    with p.collect():
        return build(raw)
    p.raise_if_any()


def section(raw, name, problems: Problems, valid=()):
    """(table, prefix): the [name] table of a document and the prefix 'name' of its dotted
    paths, every other top-level key being reported; or, if the document has no [name]
    table, the mapping itself (a bare table, as Python callers pass it) with prefix ''.
    valid: the keys of the table, for suggesting [name.key] for a misplaced top-level one."""
    if not isinstance(raw, Mapping):
        problems.add(f"expected a table of settings; got {describe(raw)}")
        return {}, name
    if name not in raw:
        tables = [str(k) for k, v in raw.items() if isinstance(v, Mapping)]
        if (valid and not any(k in valid for k in raw)                 # not a bare table
                and difflib.get_close_matches(name, tables, n=1, cutoff=0.6)):
            problems.add(missing_table(name, raw))                     # but a misspelled [name]
            return {}, name
        return raw, ""
    for k, v in raw.items():
        if k == name:
            continue
        if k in valid:
            problems.add(f"unknown top-level {'table' if isinstance(v, Mapping) else 'field'} "
                         f"{k!r}: it belongs in the [{name}] table (as [{name}.{k}] or "
                         f"{name}.{k}); only [{name}] is read")
        else:
            problems.add(unknown(k, v, k, [name], ""))
    t = raw[name]
    if not isinstance(t, Mapping):
        problems.add(f"{name} must be a table ([{name}]); got {describe(t)}")
        return {}, name
    return t, name


# -- types --------------------------------------------------------------------------------

def _is_bool(v):
    return isinstance(v, (bool, np.bool_))


def _is_seq(v):
    return isinstance(v, (list, tuple, np.ndarray)) and not isinstance(v, str)


class _Bad(Exception):
    """One value does not fit its type (message without the field name)."""


def _coerce(value, tp, dotted, add):
    """value checked against annotation tp and normalised (lists become tuples, integral
    floats of int fields ints, ints of float fields floats); _MISSING after add(problem)."""
    try:
        return _convert(value, tp, dotted, add)
    except _Skip:
        return _MISSING
    except _Bad as exc:
        add(f"{dotted} {exc}")
        return _MISSING


def _convert(value, tp, dotted, add):
    if tp is Any or tp is object:
        return value
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, _types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _convert(value, rest[0], dotted, add)
        return value                                     # a real union: left to the dataclass
    if tp is bool:
        if not _is_bool(value):
            raise _Bad(f"must be true or false; got {describe(value)}")
        return bool(value)
    if tp is int:
        if _is_bool(value) or not isinstance(value, numbers.Real):
            raise _Bad(f"must be an integer; got {describe(value)}")
        if isinstance(value, numbers.Integral):
            return int(value)
        f = float(value)
        if not math.isfinite(f):
            raise _Bad(f"must be an integer; got {f!r}")
        if not f.is_integer():
            raise _Bad(f"must be an integer (a whole number); got {f!r}")
        return int(f)
    if tp is float:
        if _is_bool(value) or not isinstance(value, numbers.Real):
            raise _Bad(f"must be a number; got {describe(value)}")
        try:
            f = float(value)
        except OverflowError:
            raise _Bad(f"is too large; got {value!r}") from None
        if not math.isfinite(f):
            raise _Bad(f"must be finite (no NaN or inf); got {f!r}")
        return f
    if tp is str:
        if not isinstance(value, str):
            raise _Bad(f"must be text (a quoted string); got {describe(value)}")
        return value
    if tp is tuple or origin is tuple:
        if not _is_seq(value):
            raise _Bad(f"must be a list; got {describe(value)}")
        if not args:                                      # bare tuple: nested lists become tuples
            return _tuples(value) if isinstance(value, list) else value
        if len(args) == 2 and args[1] is Ellipsis:
            items = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise _Bad(f"must have {len(args)} entries; got {len(value)}: {describe(value)}")
            items = args
        out = [_coerce(v, t, f"{dotted}[{i}]", add) for i, (v, t) in enumerate(zip(value, items))]
        if any(o is _MISSING for o in out):
            raise _Skip
        return tuple(out)
    return value                                          # anything else: left to the dataclass


class _Skip(_Bad):
    """An element already reported its problem."""


def _tuples(v):
    return tuple(_tuples(x) if isinstance(x, list) else x for x in v)


@lru_cache(maxsize=None)
def _hints(cls):
    return typing.get_type_hints(cls)


# -- building -----------------------------------------------------------------------------

_LEAD = re.compile(r"^\s*([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)")


def _lead(msg, names):
    """(field, rest): the field a check's message starts with ('test.n_lim must ...' ->
    'n_lim'), or (None, msg)."""
    m = _LEAD.match(msg)
    if m and m.group(1).split(".")[-1] in names:
        return m.group(1).split(".")[-1], msg[m.end():]
    return None, msg


def from_schema(table, path, schema, problems: Problems, required=()):
    """A plain mapping checked against {key: type} (no dataclass): unknown keys, types and
    required keys reported; the coerced dict, or None when something was wrong."""
    start = len(problems)
    if not isinstance(table, Mapping):
        problems.add(f"{path} must be a table; got {describe(table)}")
        return None
    out = {}
    for k, v in table.items():
        if k not in schema:
            problems.add(unknown(join(path, k), v, k, schema, path))
            continue
        c = _coerce(v, schema[k], join(path, k), problems.add)
        if c is not _MISSING:
            out[k] = c
    for k in required:
        if k not in table:
            problems.add(f"{join(path, k)} is required")
    return out if len(problems) == start else None


def from_table(cls, table, path="", problems: Problems | None = None, *, types=None, skip=(),
               given=None, defaults=None, where=None):
    """Build the frozen config dataclass `cls` from `table`, a TOML table at the dotted
    `path` ('' for the top level), strictly.

    Fields whose type is a dataclass are built from their sub-table the same way (a missing
    one from an empty table). types: annotations that replace a field's ({'grading.bins':
    Tuple[Tuple[float, float, float], ...]}; dotted keys reach nested tables). skip: keys the
    caller reads itself (allowed, not passed). given: constructor arguments that do not come
    from the file (source, base_dir; not allowed as keys). defaults: values for missing keys
    (also for fields without a default). where: the dotted path to report for a key, where a
    table was merged from several (grid variants).

    With `problems` given, every problem is added there, and the instance is returned if it
    holds every value as given (an unknown key does not prevent that), else None: the
    caller raises at the end (problems.raise_if_any()). Without, any problem is raised
    as one ConfigError."""
    own = Problems() if problems is None else problems
    inst = _build(cls, table, path, own, dict(types or {}), tuple(skip), dict(given or {}),
                  dict(defaults or {}), dict(where or {}))
    if problems is None:
        own.raise_if_any()
    return inst


def _build(cls, table, path, own, types, skip, given, defaults, where):
    start = len(own)
    dotted = lambda k: where.get(k) or join(path, k)    # noqa: E731

    def named(f, msg, rest):
        """A check's message with its field's full dotted path (at the top level of a bare
        table the check's own name is kept: 'grading.d_lo must ...')."""
        return dotted(f) + rest if (path or f in where) else msg
    if not isinstance(table, Mapping):
        own.add(f"{path or 'the config'} must be a table; got {describe(table)}")
        return None
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    settable = [n for n in fields if n not in given]
    valid = list(settable) + list(skip)
    vals, failed = {}, set()
    for k, v in table.items():
        if k in skip:
            continue
        if k not in settable:
            own.add(unknown(dotted(k), v, k, valid, path))
            continue
        tp = types.get(k, hints.get(k, Any))
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            sub = {a.split(".", 1)[1]: b for a, b in types.items() if a.startswith(k + ".")}
            got = _nested(tp, v, dotted(k), own, sub)
        else:
            got = _coerce(v, tp, dotted(k), own.add)
        if got is _MISSING:
            failed.add(k)
        else:
            vals[k] = got
    for k in settable:
        if k in table or k in vals:
            continue
        f = fields[k]
        if k in defaults:
            vals[k] = defaults[k]
            continue
        tp = types.get(k, hints.get(k, Any))
        if isinstance(tp, type) and dataclasses.is_dataclass(tp) and _no_default(f):
            sub = {a.split(".", 1)[1]: b for a, b in types.items() if a.startswith(k + ".")}
            got = _nested(tp, {}, dotted(k), own, sub)
            if got is _MISSING:
                failed.add(k)
            else:
                vals[k] = got
        elif _no_default(f):
            own.add(f"{dotted(k)} is required")
            failed.add(k)
    # stand-ins for what failed: the default, or None where there is none
    kwargs = {k: (None if _no_default(fields[k]) else _default(fields[k])) for k in failed}
    kwargs.update(vals)
    kwargs.update(given)
    degraded = bool(failed)
    inst = None
    for _ in range(len(fields) + 1):
        try:
            inst = cls(**kwargs)
            break
        except ConfigError as exc:
            msg = str(exc)
            f, rest = _lead(msg, fields)
            if f is not None and f in vals:
                own.add(named(f, msg, rest))
                del vals[f]
                kwargs[f] = None if _no_default(fields[f]) else _default(fields[f])
                failed.add(f)
                degraded = True
                continue
            if f is not None and f in failed:
                break                          # follows from a problem already reported
            if f is not None and f not in given:
                own.add(named(f, msg, rest))   # a field left at its default (e.g. required)
            elif not degraded:
                own.add(f"{path}: {msg}" if path else msg)
            break
        except (TypeError, ValueError, OverflowError, AttributeError) as exc:
            if not degraded:
                own.add(f"{path or 'config'}: invalid value ({type(exc).__name__}: {exc})")
            break
    if inst is None and len(own) == start:
        own.add(f"{path or 'config'}: could not be built")
    return None if failed else inst            # None: some value could not be used as given


def _nested(tp, value, dotted, own, types):
    if not isinstance(value, Mapping):
        own.add(f"{dotted} must be a table ([{dotted}]); got {describe(value)}")
        return _MISSING
    got = _build(tp, value, dotted, own, types, (), {}, {}, {})
    return _MISSING if got is None else got


def _no_default(f):
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _default(f):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()
