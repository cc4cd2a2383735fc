"""Collecting the problems of one config file and wording their messages.

    Problems                           every problem of a file, raised at the end as one
                                       ConfigError listing them one per line
    join, suggest, unknown, missing_table, describe
                                       the dotted paths, close-match hints and value
                                       descriptions the messages are made of

Part of jaxdem.config (its docstring describes the whole loader).
"""
from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from contextlib import contextmanager

import numpy as np

from jaxdem.validation import ConfigError


# -- collecting problems ------------------------------------------------------------------

def _render(items, source):
    """(file, message) pairs as lines; a file other than `source` prefixes its messages."""
    return [f"{src}: {msg}" if src and src != source else msg for src, msg in items]


def _error(items, source=None) -> ConfigError:
    """One ConfigError for the (file, message) pairs `items` of the config file `source`."""
    items = list(items)
    lines = _render(items, source)
    if len(lines) == 1:
        msg = f"{source}: {lines[0]}" if source else lines[0]
    else:
        head = f"{len(lines)} configuration problems"
        msg = (f"{source}: {head}" if source else head) + ":\n" + "\n".join(f"  {p}" for p in lines)
    exc = ConfigError(msg)
    exc.problems = lines          # the messages, one per problem (without the file's own path)
    exc.source = source           # the file, or None
    exc.items = items             # (file, message) pairs
    return exc


class Problems:
    """Every problem found in one config (file `source`), raised at the end as one ConfigError
    whose message lists them one per line (`.problems`: the list, `.source`: the path)."""

    def __init__(self, source=None):
        self.source = None if source is None else os.fspath(source)
        self.items = []           # (file, message); file None: this config

    def add(self, msg, source=None):
        item = (None if source == self.source else source, str(msg))
        if item not in self.items:
            self.items.append(item)

    def absorb(self, exc: ConfigError):
        """Take over the problems of a ConfigError (those of another file keep its path)."""
        src = getattr(exc, "source", None)
        items = getattr(exc, "items", None) or [(None, str(exc))]
        for s, msg in items:
            self.add(msg, s or src)

    @contextmanager
    def collect(self):
        """Run a block; a ConfigError it raises is kept instead of propagating."""
        try:
            yield
        except ConfigError as exc:
            self.absorb(exc)

    @property
    def messages(self):
        return _render(self.items, self.source)

    def __len__(self):
        return len(self.items)

    def __bool__(self):
        return bool(self.items)

    def error(self) -> ConfigError:
        return _error(self.items, self.source)

    def raise_if_any(self):
        if self.items:
            raise self.error()


# -- names --------------------------------------------------------------------------------

def join(path, key):
    """The dotted path of `key` in the table at `path` ('' for the top level)."""
    return f"{path}.{key}" if path else str(key)


def suggest(name, valid):
    """' (did you mean 'x'?)' for the closest valid name, or ''."""
    m = difflib.get_close_matches(str(name), [str(v) for v in valid], n=1, cutoff=0.6)
    return f" (did you mean '{m[0]}'?)" if m else ""


def unknown(dotted, value, key, valid, table):
    """The message for an unknown key `key` (path `dotted`) of [table] whose keys are `valid`."""
    kind = f"unknown table [{dotted}]" if isinstance(value, Mapping) else f"unknown field {dotted}"
    where = f"[{table}]" if table else "the top level"
    return f"{kind}{suggest(key, valid)}; valid in {where}: {', '.join(sorted(map(str, valid)))}"


def missing_table(name, raw):
    """The message for a document without its [name] table (a misspelled header, mostly)."""
    close = difflib.get_close_matches(name, [str(k) for k in raw], n=1, cutoff=0.6)
    found = ", ".join(f"[{k}]" if isinstance(v, Mapping) else str(k) for k, v in raw.items())
    hint = f"; is [{close[0]}] a misspelling of [{name}]?" if close else ""
    return f"no [{name}] table{hint} (found: {found})"


def describe(v):
    """A value as a message shows it, with its TOML kind where that is the point."""
    if isinstance(v, (bool, np.bool_)):
        return f"{'true' if v else 'false'} (a boolean)"
    if isinstance(v, str):
        return f"{v!r} (text)"
    if isinstance(v, Mapping):
        return "a table"
    if isinstance(v, (list, tuple, np.ndarray)):
        r = repr(list(v) if isinstance(v, tuple) else v)
        return (r if len(r) <= 60 else r[:57] + "...") + " (a list)"
    return repr(v)
