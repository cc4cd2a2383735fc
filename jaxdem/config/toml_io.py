"""Reading TOML files (every failure a ConfigError naming the path) and writing TOML text.

    read_toml(path) -> dict, read_toml_text(path) -> (dict, str)
    toml_string(s), toml_value(v), dumps_toml(doc, header="")

Part of jaxdem.config (its docstring describes the whole loader).
"""
from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from typing import Tuple

from jaxdem.config.problems import _error


# -- reading ------------------------------------------------------------------------------

def read_toml_text(path) -> Tuple[dict, str]:
    """(tables, text) of a TOML file; every failure to read or parse it is a ConfigError that
    names the path (a syntax error keeps tomllib's '(at line L, column C)')."""
    p = os.fspath(path)

    def fail(why):
        raise _error([(None, why)], p) from None

    try:
        with open(p, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        fail("file not found")
    except IsADirectoryError:
        fail("is a directory, not a TOML file")
    except PermissionError:
        fail("permission denied")
    except OSError as exc:
        fail(f"cannot be read ({exc.strerror or exc})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        fail(f"not UTF-8 text (byte {data[exc.start]:#04x} at line {line}); save it as UTF-8")
    try:
        raw = tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        fail(f"TOML syntax error: {exc}")
    return raw, text


def read_toml(path) -> dict:
    """The tables of a TOML file (see read_toml_text)."""
    return read_toml_text(path)[0]


# -- writing ------------------------------------------------------------------------------

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k):
    return k if _BARE.match(k) else toml_string(k)


def toml_string(s):
    """A TOML basic string (quotes, backslashes and control characters escaped)."""
    out = []
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch in "\b\t\n\f\r":
            out.append({"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(v):
    """One TOML value: bool, int, float (nan and inf too), str, list, or an inline table."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def dumps_toml(doc, header=""):
    """A TOML document from nested dicts (tables recursively; dicts inside lists inline);
    read_toml of the text gives `doc` back."""
    lines = [header.rstrip("\n")] if header else []

    def table(d, prefix):
        scal = [(k, v) for k, v in d.items() if not isinstance(v, Mapping)]
        subs = [(k, v) for k, v in d.items() if isinstance(v, Mapping)]
        if prefix and (scal or not subs):
            lines.append("")
            lines.append(f"[{prefix}]")
        for k, v in scal:
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
        for k, v in subs:
            table(v, f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k))

    table(doc, "")
    return "\n".join(lines) + "\n"
