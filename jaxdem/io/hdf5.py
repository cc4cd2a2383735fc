"""HDF5 storage of pytrees (states, materials, histories) with h5py.

A pytree is stored as one dataset per leaf under `group/leaf_k`, and its structure is
rebuilt from a template of the same type on load (load_tree(path, like=...)), so loading
is bit-for-bit: the arrays are written in their own dtype.
"""
from __future__ import annotations

import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np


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


def load_tree(path, like, group="state"):
    """Load arrays saved by save_tree into the structure of `like`."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    with h5py.File(path, "r") as f:
        g = f[group]
        n = int(g.attrs["n_leaves"])
        if n != len(leaves):
            raise ValueError(f"{path}:{group} holds {n} arrays, the template has {len(leaves)}: "
                             "it was written with another state layout (an older jaxdem or "
                             "another scene); regenerate it")
        new = [jnp.asarray(g[f"leaf_{k:04d}"][()]) for k in range(n)]
    return jax.tree_util.tree_unflatten(treedef, new)


def load_attrs(path, group="state"):
    with h5py.File(path, "r") as f:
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
