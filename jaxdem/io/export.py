"""Saved states back as (scene, systems), for exporting them to a writer's format.

Reads a material (genesis' material.h5), a genesis checkpoint, a triaxial result
(results.h5) or checkpoint through the procedures' own loaders; a triaxial file needs the
material it was made from (by default material/material.h5 beside it, where run_triaxial
puts a genesis it ran).
"""
from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp

from jaxdem.io.hdf5 import StateFileError, load_attrs, load_tree

KINDS = ("material", "genesis-checkpoint", "triaxial-results", "triaxial-checkpoint")


def _stack(tree, n):
    return jax.tree_util.tree_map(lambda a: jnp.stack([a] * n), tree)


def saved_precision(path) -> str:
    """'float64' or 'float32': the precision of the state saved in `path` (a state is
    loaded in its own precision, so x64 must be set before anything is built)."""
    import h5py
    from jaxdem.io.hdf5 import open_h5

    def size(name, obj):            # the first floating-point array's item size
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f":
            return obj.dtype.itemsize
        return None

    with open_h5(path, "system") as f:
        item = f["system"].visititems(size)
    return "float32" if item == 4 else "float64"


def load_saved(path, material=None):
    """(scene, systems with a leading member axis, kind) of a saved state file."""
    attrs = load_attrs(path, "system", kind=KINDS)
    kind = attrs["kind"]
    if kind == "material":
        from jaxdem.procedures.genesis import load_material
        scene, system, _, _ = load_material(path)
        return scene, _stack(system, 1), kind
    if kind == "genesis-checkpoint":
        from jaxdem.procedures import genesis as G
        raw = json.loads(attrs["config_json"])
        cfg = G.material_from_dict(raw, os.path.dirname(os.path.abspath(path)), attrs["config_toml"])
        members = [G.Member(**m) for m in json.loads(attrs["members"])]
        scene, template, _, _ = G.build(cfg, members)
        return scene, load_tree(path, template, "system", kind=kind), kind
    # a triaxial test: the material's scene, made wet where a member has suction
    from jaxdem.procedures.genesis import load_material
    from jaxdem.procedures.triaxial import scene_for_test
    mat = material or os.path.join(os.path.dirname(os.path.abspath(path)), "material", "material.h5")
    if not os.path.exists(mat):
        raise StateFileError(f"{path}: a triaxial file; the material it was made from is not "
                             f"at {mat}: name it with --material")
    members = (json.loads(attrs["summary"])["members"] if kind == "triaxial-results"
               else json.loads(attrs["members"]))
    scene, system, _, _ = load_material(mat)
    scene = scene_for_test(scene, any(m["suction"] > 0 for m in members))
    return scene, load_tree(path, _stack(system, len(members)), "system", kind=kind), kind


def export(path, out_dir, writer="vtk", material=None, members=None):
    """Write the state saved in `path` as one frame per member (members: indices, default
    all) into out_dir (member k of several in out_dir/member_k). Returns the folders."""
    from jaxdem.io.writers import make_writer, member_system
    scene, systems, _ = load_saved(path, material)
    n = int(systems.dt.shape[0])
    members = range(n) if members is None else members
    dirs = []
    for k in members:
        if not 0 <= k < n:
            from jaxdem.validation import ConfigError
            raise ConfigError(f"member {k}: the file holds members 0 to {n - 1}")
        d = out_dir if n == 1 else os.path.join(out_dir, f"member_{k}")
        w = make_writer(writer, d)
        w.write(scene, member_system(systems, k))
        w.close()
        dirs.append(d)
    return dirs
