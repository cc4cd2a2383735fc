"""HDF5 storage of pytrees (states, materials, histories) with h5py.

A pytree is stored as one dataset per leaf under `group/leaf_k`, and its structure is
rebuilt from a template of the same type on load (load_tree(path, like=...)), so loading
is bit-for-bit: the arrays are written in their own dtype. Whole files are written through
`jaxdem.io.atomic.atomic_path` by their callers, so they appear complete or not at all.

Reading a file that is missing, not HDF5, truncated, of another kind or of another state
layout raises `StateFileError` (a ConfigError: bad input, exit code 2) naming the file and
what is wrong, never a raw h5py / KeyError message.
"""
from __future__ import annotations

import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.validation import ConfigError


class StateFileError(ConfigError):
    """A saved state / material / checkpoint file cannot be used."""


def open_h5(path, group=None, kind=None):
    """An h5py.File opened for reading, checked: it exists, is HDF5 and readable, holds
    `group`, and (kind: a str or tuple of str) its group's `kind` attribute is one of them."""
    import os
    if not os.path.exists(path):
        raise StateFileError(f"{path}: file not found")
    if os.path.isdir(path):
        raise StateFileError(f"{path}: is a folder, not an HDF5 file")
    if not h5py.is_hdf5(path):
        raise StateFileError(f"{path}: not an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise StateFileError(f"{path}: unreadable HDF5 file (truncated or corrupt: {exc})") from None
    if group is not None and group not in f:
        f.close()
        raise StateFileError(f"{path}: holds no '{group}' group (not a jaxdem state file)")
    if kind is not None:
        kinds = (kind,) if isinstance(kind, str) else tuple(kind)
        got = f[group].attrs.get("kind", "")
        if got not in kinds:
            f.close()
            raise StateFileError(f"{path}: is a {got or 'file without a kind'}, expected "
                                 f"{' or '.join(kinds)}")
    return f


def save_tree(path, tree, group="state", attrs=None, mode="a"):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    with h5py.File(path, mode) as f:
        if group in f:
            del f[group]
        g = f.create_group(group)
        g.attrs["treedef"] = str(treedef)
        g.attrs["n_leaves"] = len(leaves)
        for k, a in enumerate(leaves):
            g.create_dataset(f"leaf_{k:04d}", data=np.asarray(a))
        for key, val in (attrs or {}).items():
            g.attrs[key] = json.dumps(val) if isinstance(val, (dict, list, tuple)) else val


def load_tree(path, like, group="state", kind=None):
    """Load arrays saved by save_tree into the structure of `like`; every leaf must have the
    template's rank and dtype (another scene layout or precision is refused; the sizes are
    the file's own)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    with open_h5(path, group, kind) as f:
        g = f[group]
        n = int(g.attrs.get("n_leaves", -1))
        if n != len(leaves):
            raise StateFileError(f"{path}:{group} holds {n} arrays, the template has {len(leaves)}: "
                                 "it was written with another state layout (an older jaxdem or "
                                 "another scene); regenerate it")
        new = []
        try:
            for k, ref in enumerate(leaves):
                d = g[f"leaf_{k:04d}"]
                # sizes may differ (bodies deleted in genesis, pair lists saved at their own
                # capacity); the rank and the dtype may not
                want = np.ndim(ref), np.dtype(getattr(ref, "dtype", np.asarray(ref).dtype))
                if d.ndim != want[0] or d.dtype != want[1]:
                    raise StateFileError(
                        f"{path}:{group} array {k} is {d.dtype} of rank {d.ndim}, this run "
                        f"expects {want[1]} of rank {want[0]}: the file was made for another "
                        "scene or precision")
                new.append(jnp.asarray(d[()]))
        except (OSError, KeyError) as exc:
            raise StateFileError(f"{path}:{group}: unreadable ({exc}); the file is truncated "
                                 "or corrupt") from None
    return jax.tree_util.tree_unflatten(treedef, new)


def load_attrs(path, group="state", kind=None):
    with open_h5(path, group, kind) as f:
        return dict(f[group].attrs)


def save_records(path, records, group="history", mode="a"):
    """Nested dict / pytree of arrays -> one dataset per leaf path."""
    flat = jax.tree_util.tree_flatten_with_path(records)[0]
    with h5py.File(path, mode) as f:
        if group in f:
            del f[group]
        g = f.create_group(group)
        for keypath, a in flat:
            name = "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k))))
                            for k in keypath)
            g.create_dataset(name or "value", data=np.asarray(a))
