"""Genesis materials on disk: `save_material` writes one member of a finished genesis as
HDF5 (bit-exact, with its config and fingerprint), `load_material` rebuilds its scene and
System from such a file."""
from __future__ import annotations

import dataclasses
import json
import tomllib
from typing import TYPE_CHECKING

import jax

from jaxdem.procedures.genesis.config import (MaterialConfig, Member, material_fingerprint,
                                              material_from_dict, material_to_dict)
from jaxdem.procedures.genesis.specimen import build, member_system

if TYPE_CHECKING:
    from jaxdem.procedures.genesis.phases import Genesis


# -- materials on disk --------------------------------------------------------------------

def save_material(path, gen: Genesis, member=0, summary=None):
    """Every body, bond, contact (with its shear and moisture history), the walls and servo
    state of one member, with the config text, as HDF5 (bit-exact)."""
    from jaxdem.io.hdf5 import save_records, save_tree
    from jaxdem.io.atomic import atomic_path
    s = member_system(gen.sim.systems, member)
    attrs = dict(kind="material", name=gen.cfg.name, config_toml=gen.cfg.source,
                 config_dir=gen.cfg.base_dir, config_json=json.dumps(material_to_dict(gen.cfg)),
                 member=dataclasses.asdict(gen.members[member]),
                 fingerprint=material_fingerprint(gen.cfg, [gen.members[member]]),
                 scene=repr(gen.scene), summary=summary or {})
    rec = gen.records()
    with atomic_path(path) as tmp:
        save_tree(tmp, s, "system", attrs=attrs, mode="w")
        if rec:
            save_records(tmp, jax.tree_util.tree_map(lambda a: a[:, member] if a.ndim > 1 else a, rec))


def load_material(path, cfg: MaterialConfig | None = None, base_dir=None):
    """(scene, system, cfg, grid) of a saved material. The config comes from the file
    unless given (relative grid paths resolve against base_dir, by default the folder of
    the config the material was made from)."""
    from jaxdem.io.hdf5 import load_attrs, load_tree
    attrs = load_attrs(path, "system", kind="material")
    if cfg is None:
        base_dir = base_dir or attrs.get("config_dir", ".")
        raw = (json.loads(attrs["config_json"]) if "config_json" in attrs
               else tomllib.loads(attrs["config_toml"]))
        cfg = material_from_dict(raw, base_dir, attrs["config_toml"])
    member = Member(**json.loads(attrs["member"]))
    scene, template, _, grid = build(cfg, [member])
    system = load_tree(path, member_system(template, 0), "system")
    return scene, system, cfg, grid
