"""Fingerprints: what made a saved state, so that a resume or a reuse continues the same run.

A fingerprint is a JSON-able dict {"config": {...}, "code": {...}}. "config" holds the
values that define the run (a material's grains, grading, vessel, packing and grid set; a
test's loading; the ensemble members), never file paths or comments, so a moved or
reformatted config still matches. "code" holds the jaxdem version and a SHA-256 of its
source files (the git commit too where there is one, for information only). `compare`
lists every difference as a dotted field with both values; `require_same` refuses a
mismatch with those lines, unless forced (the caller then records the differences).
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
from functools import lru_cache

from jaxdem.validation import ConfigError

PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class MismatchError(ConfigError):
    """A saved state or result was made by another config or code version."""

    def __init__(self, msg, differences):
        self.differences = list(differences)
        super().__init__(msg)


@lru_cache(maxsize=None)
def code_version() -> dict:
    """{"version", "source_sha256", "git"}: the package version, a digest of every .py file
    of the jaxdem package (names and contents, in sorted order) and the commit if known."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            p = os.path.join(root, name)
            h.update(os.path.relpath(p, PACKAGE).encode())
            with open(p, "rb") as fh:
                h.update(fh.read())
    try:
        from importlib.metadata import version
        ver = version("jaxdem")
    except Exception:      # not installed (a bare checkout on sys.path)
        ver = "unknown"
    try:
        git = subprocess.run(["git", "-C", PACKAGE, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        git = ""
    return dict(version=ver, source_sha256=h.hexdigest(), git=git)


def make(config: dict) -> dict:
    """The fingerprint of a run defined by `config` (plain JSON-able values)."""
    return dict(config=json.loads(json.dumps(config)), code=code_version())


def _flatten(tree, prefix=""):
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: tree}


# compared for a resume / reuse; the commit is informational (a rebase changes it, not the code)
COMPARED = ("config", "code.version", "code.source_sha256")


def compare(saved, now) -> list:
    """Lines 'field: saved A, now B' for every compared field that differs."""
    if not saved:
        return ["fingerprint: none saved (the file predates fingerprints or was not made by "
                "this command)"]
    a, b = _flatten(saved), _flatten(now)
    keys = sorted(k for k in set(a) | set(b) if k.startswith(COMPARED))
    miss = "<absent>"
    return [f"{k}: saved {a.get(k, miss)!r}, now {b.get(k, miss)!r}"
            for k in keys if a.get(k, miss) != b.get(k, miss)]


def read(attrs) -> dict:
    """The fingerprint stored in an HDF5 group's attrs (or a summary dict), {} if none."""
    raw = attrs.get("fingerprint") if hasattr(attrs, "get") else None
    if raw is None:
        return {}
    return json.loads(raw) if isinstance(raw, (str, bytes)) else raw


def require_same(saved, now, what, force=False, hint="") -> list:
    """Refuse (MismatchError) when `saved` and `now` differ, unless force. Returns the
    differences (to record in the summary when forced)."""
    diffs = compare(saved, now)
    if diffs and not force:
        lines = "\n  ".join(diffs)
        raise MismatchError(f"{what} was made by another config or code version:\n  {lines}\n"
                            f"{hint or 'start over (--fresh, or another --out) or pass --force to use it anyway'}",
                            diffs)
    return diffs


def read_finished(path, now, what, force=False, hint=""):
    """(saved summary, differences) of a finished unit of work (a study's case, an
    ensemble's batch) whose summary.json is at `path`, checked against the fingerprint
    `now` as require_same does; None when there is no such file (not finished)."""
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        saved = json.load(fh)
    return saved, require_same(saved.get("fingerprint"), now, what, force, hint)
