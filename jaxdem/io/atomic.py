"""Atomic output: every file a run writes appears whole or not at all.

A writer works on a temporary name in the destination's folder; only when it has finished
and the data is on disk (fsync) is the file renamed over the destination (`os.replace`,
atomic on POSIX within one file system). A failed write (disk full, an exception, a signal)
leaves the previous file untouched and removes the partial one, so a checkpoint is never
replaced by a broken one and a leftover partial file cannot break a later run.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile


def _fsync_path(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder):
    try:
        _fsync_path(folder)
    except OSError:          # some file systems do not fsync directories
        pass


@contextlib.contextmanager
def atomic_path(path):
    """Yield a fresh temporary path beside `path` (not yet created); on a clean exit it is
    fsynced and renamed to `path`, on any exception removed."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=folder)
    os.close(fd)
    os.remove(tmp)           # writers create it themselves (h5py cannot open an empty file)
    try:
        yield tmp
        _fsync_path(tmp)
        os.replace(tmp, path)
        _fsync_dir(folder)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def write_json(path, obj, **kw):
    """json.dump to `path`, atomically (indent 2 unless given)."""
    kw.setdefault("indent", 2)
    with atomic_path(path) as tmp:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, **kw)
    return path


def save_figure(fig, path, **kw):
    """fig.savefig to `path`, atomically (the format from the extension)."""
    fmt = os.path.splitext(path)[1].lstrip(".") or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **kw)
    return path


def finish_figure(fig, path, dpi=120):
    """A finished figure: laid out, saved atomically to `path`, closed. Returns the path."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    save_figure(fig, path, dpi=dpi)
    plt.close(fig)
    return path


def check_writable(folder):
    """Make `folder` and prove a file can be written there, before any work is done.
    Returns the folder; raises ConfigError naming it and the reason."""
    from jaxdem.validation import ConfigError
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise ConfigError(f"--out {folder}: cannot write there ({exc.strerror or exc})") from None
    return folder
