"""The ensemble config: its TOML schema, read strictly (jaxdem.config), and the members it
names, every value checked (ranges as the base configs check them) before anything compiles.

    [ensemble]
    name = "fig47_small"
    material = "material.toml"           # the material TOML of the members with grid = false
    grid_material = "grid_material.toml" # optional: the material TOML of grid = true members
    test = "test.toml"                   # a triaxial TOML: its [triaxial.test] is the loading
                                         # (its own `material` is not used)
    target_porosity = 0.40               # optional: porosity of the gain factor

    [ensemble.vary]                      # a product of lists, in this key order ...
    fric_ca = [0.0, 0.3]
    grid = [false, true]

    [[ensemble.members]]                 # ... or rows (not both)
    fric_ca = 0.0
    grid = true

Varied inputs: seed, fric_ca, pressure (genesis: `Member`), confinement, suction,
strain_rate, cycle_strain (the test: `TestMember`) and grid (which material). An input a
member does not set takes its base config's value (the material's [packing], the test's
[triaxial.test]).
"""
from __future__ import annotations

import dataclasses
import itertools
import os
from typing import Optional, Tuple

from jaxdem import validation as V

GENESIS_INPUTS = ("seed", "fric_ca", "pressure")
TEST_INPUTS = ("confinement", "suction", "strain_rate", "cycle_strain")
INPUTS = GENESIS_INPUTS + TEST_INPUTS + ("grid",)
TYPES = dict(seed=int, fric_ca=float, pressure=float, confinement=float, suction=float,
             strain_rate=float, cycle_strain=float, grid=bool)


@dataclasses.dataclass(frozen=True)
class MemberSpec:
    """One ensemble member's inputs, every one resolved (none left to a default)."""
    seed: int
    fric_ca: float
    pressure: float
    confinement: float
    suction: float
    strain_rate: float
    cycle_strain: float
    grid: bool

    def genesis(self):
        from jaxdem.procedures.genesis import Member
        return Member(self.seed, self.fric_ca, self.pressure)

    def test(self):
        from jaxdem.procedures.triaxial import TestMember
        return TestMember(self.confinement, self.suction, self.strain_rate, self.cycle_strain)


@dataclasses.dataclass(frozen=True)
class EnsembleConfig:
    name: str
    material: str                    # absolute paths once loaded
    test: str
    grid_material: Optional[str] = None
    target_porosity: Optional[float] = None
    vary: Optional[dict] = None      # as given (for the record)
    members: Tuple[MemberSpec, ...] = ()
    base_dir: str = "."

    def material_for(self, spec: MemberSpec) -> str:
        return self.grid_material if spec.grid else self.material


def _check_value(name, key, v, stages):
    """The base configs' range of input `key` (a ConfigError naming `name`)."""
    if key == "seed":
        V.check_int(name, v, lo=0)
    elif key == "fric_ca":
        V.check_nonnegative(name, v)
    elif key in ("pressure", "confinement", "strain_rate"):
        V.check_range(name, v, lo=0.0, lo_open=True)
    elif key == "suction":
        V.check_nonnegative(name, v)
    elif key == "cycle_strain":
        V.check_range(name, v, 0.0, 0.2, lo_open=True)
        from jaxdem.procedures import quasistatic as QS
        try:
            QS.check_strain_targets(stages, v)
        except V.ConfigError as exc:
            raise V.ConfigError(f"{name}: with the test's stages {list(stages)}: {exc}") from None


def _rows(table, prefix, p):
    """[(dotted path of the row, {input: value})] from [ensemble.vary] or [[ensemble.members]]."""
    from typing import Tuple as T
    from jaxdem import config as C
    vary, rows = table.get("vary"), table.get("members")
    if vary is not None and rows is not None:
        p.add(f"{C.join(prefix, 'vary')}: give the members either as [ensemble.vary] (a product "
              "of lists) or as [[ensemble.members]] rows, not both")
        return []
    if vary is None and rows is None:
        return [(C.join(prefix, "members") + "[0]", {})]       # one member: the base configs
    if vary is not None:
        path = C.join(prefix, "vary")
        got = C.from_schema(vary, path, {k: T[TYPES[k], ...] for k in INPUTS}, p)
        if got is None:
            return []
        for k, v in got.items():
            if not v:
                p.add(f"{C.join(path, k)}: list one or more values")
        keys = [k for k in got]
        out = []
        for combo in itertools.product(*[list(enumerate(got[k])) for k in keys]):
            out.append(({k: f"{C.join(path, k)}[{i}]" for k, (i, _) in zip(keys, combo)},
                        {k: v for k, (_, v) in zip(keys, combo)}))
        return out
    path = C.join(prefix, "members")
    if not isinstance(rows, list) or not rows:
        p.add(f"{path}: need one or more [[ensemble.members]] tables; got {C.describe(rows)}")
        return []
    out = []
    for i, row in enumerate(rows):
        got = C.from_schema(row, f"{path}[{i}]", TYPES, p)
        if got is not None:
            out.append(({k: f"{path}[{i}].{k}" for k in got}, got))
    return out


def load_ensemble_config(path) -> EnsembleConfig:
    """An ensemble TOML, strictly, with its material(s) and test config and every member's
    values checked; every problem (of this file or of the configs it names) is one
    ConfigError naming the dotted field and its valid range."""
    from jaxdem import config as C
    from jaxdem.procedures.genesis import load_material_config
    from jaxdem.procedures.triaxial import load_triaxial_config
    raw = C.read_toml(path)
    p = C.Problems(path)
    keys = ("name", "material", "grid_material", "test", "target_porosity", "vary", "members")
    t, prefix = C.section(raw, "ensemble", p, valid=keys)
    base = os.path.dirname(os.path.abspath(path))
    schema = dict(name=str, material=str, grid_material=str, test=str, target_porosity=float)
    head = {}
    for k, v in (t.items() if isinstance(t, dict) else ()):
        if k not in ("vary", "members"):             # each key on its own: every problem
            head.update(C.from_schema({k: v}, prefix, schema, p) or {})
    for k in ("material", "test"):
        if isinstance(t, dict) and k not in t:
            p.add(f"{C.join(prefix, k)} is required")
    if "target_porosity" in head:
        with p.collect():
            V.check_range(C.join(prefix, "target_porosity"), head["target_porosity"], 0.0, 1.0,
                          lo_open=True, hi_open=True)
    files, mats = {}, {}
    for k in ("material", "grid_material", "test"):
        if k in head:
            f = os.path.normpath(os.path.join(base, head[k]))
            if not os.path.exists(f):
                p.add(f"{C.join(prefix, k)}: {f} does not exist")
            else:
                files[k] = f
    for k in ("material", "grid_material"):
        if k in files:
            with p.collect():
                mats[k] = load_material_config(files[k])
    if "grid_material" in mats and mats["grid_material"].grid is None:
        p.add(f"{C.join(prefix, 'grid_material')}: {files['grid_material']} has no [material.grid]")
    if "material" in mats and mats["material"].grid is not None:
        p.add(f"{C.join(prefix, 'material')}: {files['material']} has a grid; the grid = true "
              "members take grid_material, the others this one")
    test = None
    if "test" in files:
        with p.collect():
            test = load_triaxial_config(files["test"]).test
    rows = _rows(t if isinstance(t, dict) else {}, prefix, p)
    members = []
    if test is not None and "material" in mats:
        base_pack = mats["material"].packing
        for where, row in rows:
            vals = dict(seed=base_pack.seed, fric_ca=base_pack.fric_ca, pressure=base_pack.pressure,
                        **{k: getattr(test, k) for k in TEST_INPUTS}, grid=False)
            vals.update(row)
            if vals["grid"]:
                if "grid_material" not in head:
                    p.add(f"{where.get('grid', prefix)}: a grid member needs "
                          f"{C.join(prefix, 'grid_material')} (a material TOML with a grid)")
                    continue
                if "grid_material" in mats:      # unset genesis inputs: the grid material's
                    gp = mats["grid_material"].packing
                    for k in GENESIS_INPUTS:
                        if k not in row:
                            vals[k] = getattr(gp, k)
            bad = False
            for k in INPUTS[:-1]:
                if k in row:
                    with p.collect():
                        try:
                            _check_value(where[k], k, vals[k], test.stages)
                        except V.ConfigError:
                            bad = True
                            raise
            if not bad:
                members.append(MemberSpec(**vals))
    p.raise_if_any()
    cfg = EnsembleConfig(name=head.get("name", os.path.splitext(os.path.basename(path))[0]),
                         material=files["material"], test=files["test"],
                         grid_material=files.get("grid_material"),
                         target_porosity=head.get("target_porosity"),
                         vary=t.get("vary"), members=tuple(members), base_dir=base)
    check_quasistatic(cfg)
    return cfg


def check_quasistatic(cfg: EnsembleConfig):
    """The triaxial test's refusals (jaxdem.procedures.quasistatic) for every member against
    its own material, before any genesis compiles."""
    import dataclasses as dc
    from jaxdem.procedures import quasistatic as QS
    from jaxdem.procedures.triaxial import load_triaxial_config
    tcfg = load_triaxial_config(cfg.test)
    for path in {cfg.material_for(m) for m in cfg.members}:
        own = [m.test() for m in cfg.members if cfg.material_for(m) == path]
        QS.check_triaxial_config(dc.replace(tcfg, material=path, base_dir="."), own)
