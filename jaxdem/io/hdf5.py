"""HDF5 storage of pytrees (states, materials, histories) with h5py.

A pytree is stored as one dataset per leaf, named by its path in the tree
(`system/bodies/position`, `system/pairs/grain-grain/history/shear`), with its SI unit as the
dataset's `units` attribute where the field's unit is known (UNITS; no attribute
otherwise), so a file can be read without jaxdem: `read_named(path)` gives every array by
name. The typed loaders rebuild the structure from a template of the same type
(load_tree(path, like=...)) and are bit-for-bit: the arrays are written in their own dtype.
Files of the earlier layout (datasets `leaf_0000`, ... in flattening order) still load
through the typed loaders. Whole files are written through `jaxdem.io.atomic.atomic_path`
by their callers, so they appear complete or not at all.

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


# the layout of a group written by save_tree (absent: datasets leaf_0000, ... by index)
LAYOUT = "named-1"

# SI unit of a field by its name and, where the name alone is ambiguous, the names of its
# containers ("pairs/history/shear": a `shear` inside `history` inside `pairs`, whatever
# the list index or interaction name between them); the entry naming the most containers
# wins. Fields whose unit depends on the component (stiffness, prescribed) and counts,
# flags, indices and factors are left out: no attribute rather than a wrong one.
UNITS = {
    # bodies (Spheres) and the System
    "position": "m", "velocity": "m/s", "omega": "rad/s", "radius": "m", "mass": "kg",
    "inertia": "kg m^2", "young": "Pa", "poisson": "1", "applied_force": "N",
    "applied_moment": "N m", "force": "N", "moment": "N m", "x_ref": "m",
    # generic names: only as fields of a System (saved in the group 'system')
    "system/load": "N", "system/strain": "J", "bond_strain": "J", "gravity": "m/s^2",
    "dt": "s", "dt_prev": "s", "time": "s",
    **{f"energy/{k}": "J" for k in ("kinetic", "strain", "slip", "damping", "boundary",
                                    "moisture", "initial", "exchanged")},
    # walls
    "point": "m", "center": "m", "half_u": "m", "half_v": "m", "half_height": "m",
    "cyl_velocity": "m/s", "radial_velocity": "m/s", "plane_emod": "Pa", "cyl_emod": "Pa",
    "plane_force": "N", "cyl_force": "N", "cyl_radial": "N", "plane_kn": "N/m",
    "cyl_kn": "N/m",
    # contact and bond state and parameters
    "pairs/history/shear": "N", "plane_history/shear": "N", "cyl_history/shear": "N",
    "params/emod": "Pa", "params/suction": "Pa",
    "bonds/state/fn": "N", "bonds/state/fs": "N", "bonds/state/mt": "N m",
    "bonds/state/mb": "N m",
    "bond_params/emod": "Pa", "bond_params/tensile": "Pa", "bond_params/shear": "Pa",
    "bond_params/width": "m", "bond_params/height": "m", "bond_params/length": "m",
    # controllers (System.control[name], jaxdem/dynamics/controllers)
    "control/servo/target": "Pa", "control/servo/gain": "m/(s Pa)",
    "control/servo/v_lim": "m/s", "control/platens/length0": "m", "control/platens/rate": "1/s",
    "control/plate/target": "N", "control/plate/v_lim": "m/s",
    # records (history, trace) and the triaxial reference positions
    "sigma_a": "Pa", "sigma_r": "Pa", "sigma_d": "Pa", "meas_stress": "Pa",
    "pressure": "Pa", "wall_pressure": "Pa", "measured_pressure": "Pa", "volume": "m^3",
    "kinetic": "J", "grid_strain": "J", "max_force": "N", "porosity": "1", "eps_a": "1",
    "eps_r": "1", "eps_v": "1", "meas_strain": "1", "x0/value": "m",
}


def _by_field(table):
    """{field name: [(key parts, unit)]}: the entries that can match a dataset of that name."""
    out = {}
    for key, unit in table.items():
        parts = tuple(key.split("/"))
        out.setdefault(parts[-1], []).append((parts, unit))
    return out


_UNITS_BY_FIELD = _by_field(UNITS)


def _contains_in_order(parts, wanted):
    it = iter(parts)
    return all(w in it for w in wanted)


def unit_of(name):
    """The SI unit of the dataset at `name` (its path in the file), or None if unknown."""
    parts = [p for p in str(name).strip("/").split("/") if p]
    if not parts:
        return None
    best, unit = 0, None
    for key, u in _UNITS_BY_FIELD.get(parts[-1], ()):
        if len(key) > best and _contains_in_order(parts[:-1], key[:-1]):
            best, unit = len(key), u
    return unit


def _key(k):
    for attr in ("name", "key", "idx"):       # GetAttrKey, DictKey / FlattenedIndexKey, SequenceKey
        if hasattr(k, attr):
            return str(getattr(k, attr)).replace("/", "_")
    return str(k).replace("/", "_")


def tree_names(tree):
    """(names, leaves, treedef): the path of each leaf, '/'-joined ('value' for a bare array)."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    names = ["/".join(_key(k) for k in kp) or "value" for kp, _ in flat]
    if len(set(names)) != len(names):
        raise ValueError(f"pytree leaves with the same path name: {names}")
    return names, [a for _, a in flat], treedef


def regenerate_hint(kind):
    """How to make a file of `kind` again (for a file in a layout this jaxdem cannot read)."""
    return {
        "material": "regenerate it with `jaxdem genesis MATERIAL.toml --out DIR` (its config "
                    "text is the file's `config_toml` attribute)",
        "triaxial-results": "regenerate it with `jaxdem triaxial CONFIG.toml --out DIR`",
        "genesis-checkpoint": "start the genesis again without --resume "
                              "(`jaxdem genesis MATERIAL.toml --out DIR`)",
        "triaxial-checkpoint": "start the test again without --resume "
                               "(`jaxdem triaxial CONFIG.toml --out DIR`)",
    }.get(kind, "regenerate it with the jaxdem command that made it (`jaxdem genesis`, "
                "`jaxdem triaxial`, `jaxdem compress` ... --out DIR)")


def _write(g, name, a):
    d = g.create_dataset(name, data=np.asarray(a))
    unit = unit_of(f"{g.name}/{name}")
    if unit is not None:
        d.attrs["units"] = unit
    return d


def save_tree(path, tree, group="state", attrs=None, mode="a"):
    names, leaves, treedef = tree_names(tree)
    with h5py.File(path, mode) as f:
        if group in f:
            del f[group]
        g = f.create_group(group)
        g.attrs["layout"] = LAYOUT
        g.attrs["treedef"] = str(treedef)
        g.attrs["n_leaves"] = len(leaves)
        for name, a in zip(names, leaves):
            _write(g, name, a)
        for key, val in (attrs or {}).items():
            g.attrs[key] = json.dumps(val) if isinstance(val, (dict, list, tuple)) else val


def load_tree(path, like, group="state", kind=None):
    """Load arrays saved by save_tree into the structure of `like`; every leaf must have the
    template's rank and dtype (another scene layout or precision is refused; the sizes are
    the file's own). Files of the unnamed leaf_k layout load by position."""
    names, leaves, treedef = tree_names(like)
    with open_h5(path, group, kind) as f:
        g = f[group]
        hint = regenerate_hint(g.attrs.get("kind", ""))
        named = g.attrs.get("layout", "") == LAYOUT
        n = int(g.attrs.get("n_leaves", -1))
        missing = [k for k in names if not isinstance(g.get(k), h5py.Dataset)] if named else []
        if n != len(leaves) or missing:
            what = ", ".join(
                ([f"holds {n} arrays, the template has {len(leaves)}"] if n != len(leaves) else [])
                + ([f"lacks {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}"]
                   if missing else []))
            raise StateFileError(f"{path}:{group} {what}: it was written with another state "
                                 f"layout (an older jaxdem or another scene); {hint}")
        new = []
        try:
            for k, (name, ref) in enumerate(zip(names, leaves)):
                d = g[name] if named else g[f"leaf_{k:04d}"]
                # sizes may differ (bodies deleted in genesis, pair lists saved at their own
                # capacity); the rank and the dtype may not
                want = np.ndim(ref), np.dtype(getattr(ref, "dtype", np.asarray(ref).dtype))
                if d.ndim != want[0] or d.dtype != want[1]:
                    raise StateFileError(
                        f"{path}:{group} array {name if named else k} is {d.dtype} of rank "
                        f"{d.ndim}, this run expects {want[1]} of rank {want[0]}: the file "
                        "was made for another scene or precision")
                new.append(jnp.asarray(d[()]))
        except (OSError, KeyError) as exc:
            raise StateFileError(f"{path}:{group}: unreadable ({exc}); the file is truncated "
                                 "or corrupt") from None
    return jax.tree_util.tree_unflatten(treedef, new)


def _visit(path, group, read):
    """{name: read(dataset)} of every dataset of the file (or under `group`), named by its
    path in the file, and the (group, kind) of the groups in the unnamed leaf_k layout."""
    out, old = {}, set()
    with open_h5(path, group) as f:
        root = f[group] if group else f

        def visit(_, obj):
            if isinstance(obj, h5py.Dataset):
                out[obj.name.strip("/")] = read(obj)
                parent = obj.parent
                if obj.name.rsplit("/", 1)[-1].startswith("leaf_") and "layout" not in parent.attrs:
                    old.add((parent.name.strip("/"), str(parent.attrs.get("kind", ""))))
        root.visititems(visit)
    return out, old


def read_named(path, group=None):
    """{name: array} of every dataset of a jaxdem HDF5 file (or under `group`), named by its
    path in the file (`system/bodies/position`, `history/sigma_d`). A file of the unnamed
    leaf_k layout is refused (StateFileError saying how to make it again): its arrays have
    no names; the typed loaders (load_material, ...) still read it."""
    out, old = _visit(path, group, lambda d: np.asarray(d[()]))
    if old:
        grp, kind = sorted(old)[0]
        raise StateFileError(f"{path}:{grp} is in the unnamed layout of an older jaxdem "
                             "(datasets leaf_0000, ...): its arrays carry no names; load it "
                             f"with the typed loader or {regenerate_hint(kind)}")
    return out


def read_units(path, group=None):
    """{name: unit} of the datasets of `path` (or under `group`) that carry a `units`
    attribute (the others' unit is unknown or they are counts, flags, indices)."""
    out, _ = _visit(path, group, lambda d: d.attrs.get("units"))
    return {k: str(u) for k, u in out.items() if u is not None}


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
            _write(g, "/".join(_key(k) for k in keypath) or "value", a)
