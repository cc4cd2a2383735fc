"""HDF5 files name each array by its path in the state, carry SI units where the field's
unit is known, read back by name without a template, and files of the unnamed leaf_k
layout still load through the typed loader (or are refused with the command that makes
them again)."""
import h5py
import jax
import numpy as np
import pytest

from jaxdem.io.hdf5 import (StateFileError, load_tree, read_named, read_units, save_records,
                            save_tree, tree_names, unit_of)

from helpers import packing


@pytest.fixture(scope="module")
def system():
    return packing(n=20, porosity=0.8, shrink=1.02, seed=4, dt=1e-6)[1]


def _save_old_layout(path, tree, group="system", attrs=None):
    """A group as the earlier save_tree wrote it: leaf_0000, ... in flattening order."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    with h5py.File(path, "w") as f:
        g = f.create_group(group)
        g.attrs["treedef"] = str(treedef)
        g.attrs["n_leaves"] = len(leaves)
        for k, a in enumerate(leaves):
            g.create_dataset(f"leaf_{k:04d}", data=np.asarray(a))
        for key, val in (attrs or {}).items():
            g.attrs[key] = val


def test_system_round_trip_by_name(system, tmp_path):
    path = tmp_path / "state.h5"
    save_tree(path, system, "system", attrs=dict(kind="material"), mode="w")
    back = load_tree(path, system, "system", kind="material")
    a, ta = jax.tree_util.tree_flatten(system)
    b, tb = jax.tree_util.tree_flatten(back)
    assert ta == tb
    for x, y in zip(a, b):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    named = read_named(path)
    assert not any("leaf_" in k for k in named)
    names, leaves, _ = tree_names(system)
    assert set(named) == {f"system/{k}" for k in names}
    for k, leaf in zip(names, leaves):
        np.testing.assert_array_equal(named[f"system/{k}"], np.asarray(leaf))
    np.testing.assert_array_equal(named["system/bodies/position"], np.asarray(system.bodies.position))
    np.testing.assert_array_equal(named["system/walls/normal"], np.asarray(system.walls.normal))
    assert named["system/dt"] == np.asarray(system.dt)
    assert any(k.startswith("system/pairs/") and k.endswith("/history/shear") for k in named)
    assert set(read_named(path, "system")) == set(named)


def test_units_are_attributes_and_unknown_ones_are_absent(system, tmp_path):
    path = tmp_path / "state.h5"
    save_tree(path, system, "system", mode="w")
    save_records(path, dict(sigma_d=np.zeros(3), time=np.zeros(3), step=np.zeros(3, int),
                            aratio=np.zeros(3)))
    units = read_units(path)
    names = set(read_named(path))

    def matching(suffix):
        got = [k for k in names if k.endswith(suffix)]
        assert got, suffix
        return got
    expect = {"system/bodies/position": "m", "system/bodies/velocity": "m/s",
              "system/bodies/omega": "rad/s", "system/bodies/radius": "m",
              "system/bodies/young": "Pa", "system/bodies/mass": "kg",
              "system/bodies/force": "N", "system/bodies/moment": "N m", "system/dt": "s",
              "system/time": "s", "system/walls/plane_force": "N",
              "system/energy/kinetic": "J", "system/energy/damping": "J",
              "system/strain": "J", "system/load": "N", "/history/shear": "N",
              "/suction": "Pa", "history/sigma_d": "Pa", "history/time": "s"}
    for suffix, unit in expect.items():
        for name in matching(suffix):
            assert units.get(name) == unit, name
    with h5py.File(path, "r") as f:
        assert f["system/bodies/position"].attrs["units"] == "m"
    # counts, flags, indices, factors and mixed-unit arrays carry no unit
    for suffix in ("system/step", "system/bodies/group", "system/bodies/fixed",
                   "system/bodies/damping", "system/bodies/prescribed", "system/stiffness",
                   "/idx", "/history/moisture", "/fric", "history/step", "history/aratio"):
        for name in matching(suffix):
            assert name not in units, name
    # the same field name with another meaning elsewhere in the tree
    assert unit_of("system/bond_params/rib/shear") == "Pa"
    assert unit_of("system/bonds/rib/state/mb") == "N m"
    assert unit_of("system/pairs/grain-grain/history/shear") == "N"
    assert unit_of("history/shear") is None and unit_of("history/strain") is None


def test_old_layout_loads_with_the_typed_loader_and_is_refused_by_name(system, tmp_path):
    path = tmp_path / "old.h5"
    _save_old_layout(path, system, attrs=dict(kind="material"))
    back = load_tree(path, system, "system", kind="material")
    for x, y in zip(jax.tree_util.tree_leaves(system), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(StateFileError, match=r"unnamed layout.*jaxdem genesis"):
        read_named(path)


def test_a_file_of_another_layout_names_the_command_that_remakes_it(system, tmp_path):
    old = tmp_path / "old.h5"
    _save_old_layout(old, {"x": np.zeros(2)}, attrs=dict(kind="triaxial-results"))
    with pytest.raises(StateFileError, match=r"another state layout.*jaxdem triaxial"):
        load_tree(old, system, "system")
    new = tmp_path / "new.h5"
    save_tree(new, {"bodies": system.bodies}, "system", mode="w", attrs=dict(kind="material"))
    with pytest.raises(StateFileError, match=r"another state layout.*jaxdem genesis"):
        load_tree(new, system, "system")
