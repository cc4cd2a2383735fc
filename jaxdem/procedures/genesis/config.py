"""Genesis configuration: the material config (grains, vessel, packing) and its strict
reading from / writing to TOML-like mappings, the ensemble members, and the material's
fingerprint (what a checkpoint or a saved material must match)."""
from __future__ import annotations

import dataclasses
import os
from typing import Optional, Tuple

import numpy as np

from jaxdem import validation as V
from jaxdem.grid import load_grid_config
from jaxdem.procedures.grading import Grading
from jaxdem.procedures.packing import VesselShape

# the names of a material's pair interactions (keys of System.pairs and System.params)
GRAIN_PAIRS, GRID_PAIRS = "grain-grain", "grain-grid"


# -- configuration ------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class GrainConfig:
    """Hill material (memo Table 4, hill group; SI): density, Young's modulus, Poisson's ratio,
    final friction mu, local damping alpha, dashpot ratio alpha_h, suction psi (dry: 0)."""
    density: float = 2650.0
    young: float = 29e9
    poisson: float = 0.15
    fric: float = 0.4
    damping: float = 0.7
    damp_h: float = 0.0
    suction: float = 0.0

    def __post_init__(self):
        V.check_positive("grains.density", self.density)
        V.check_positive("grains.young", self.young)
        V.check_poisson("grains.poisson", self.poisson)
        V.check_nonnegative("grains.fric", self.fric)
        V.check_range("grains.damping", self.damping, 0.0, 1.0, hi_open=True)
        V.check_range("grains.damp_h", self.damp_h, 0.0, 1.0)
        V.check_nonnegative("grains.suction", self.suction)


@dataclasses.dataclass(frozen=True)
class VesselConfig:
    """kind 'polyaxial' (size = (x, y, z) extents) or 'cylindrical' (radius, height; axis z),
    centred on `center`; frictionless walls of effective modulus emod (Pa)."""
    kind: str = "polyaxial"
    size: Tuple[float, float, float] = (0.12, 0.12, 0.24)
    radius: float = 0.085
    height: float = 0.24
    center: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    emod: float = 5e8

    def __post_init__(self):
        V.check_choice("vessel.kind", self.kind, ("polyaxial", "cylindrical"))
        object.__setattr__(self, "size", tuple(float(v) for v in V.check_positive("vessel.size", self.size)))
        if len(self.size) != 3:
            raise V.ConfigError(f"vessel.size: need 3 extents (x, y, z); got {self.size}")
        object.__setattr__(self, "center", tuple(float(v) for v in V.check_finite("vessel.center", self.center)))
        V.check_positive("vessel.radius", self.radius)
        V.check_positive("vessel.height", self.height)
        V.check_positive("vessel.emod", self.emod)

    def shape(self) -> VesselShape:
        c = np.asarray(self.center)
        if self.kind == "polyaxial":
            half = 0.5 * np.asarray(self.size)
            return VesselShape("box", lo=c - half, hi=c + half)
        return VesselShape("cylinder", center=c, radius=self.radius, height=self.height)


@dataclasses.dataclass(frozen=True)
class PackingConfig:
    """Memo Table 4, packing group (SI): seed S_RN, material pressure P_m, servo tolerance
    eps_P, equilibrium limit eps_lim (average ratio), step limit n_lim per phase, cloud
    porosity n_c, packing friction mu_CA, servo velocity limit v_lim [fistPkg 1.0 m/s].
    PFC procedure constants [SRC ft.fis]: servo gain factor and refresh, calming interval,
    overlap ratio ending the calm phase, relax pressure ratio. check_every: steps between
    host checks. exclusion: 'drop' or 'resample' grains that intrude the grid region.
    grid_density_scale [PROP]: grid-ball mass factor while the freed grid packs (the embed
    phase; finalize restores the real masses, which the material keeps; 1 = real masses).
    regions: the measurement spheres are sized from the 'nominal' vessel of the config
    (docs/model.md §6.3: R_m = 48 mm for AG) or [PROP] from the 'current' specimen (the vessel
    as the walls now stand, the final one for the material). The AG vessel contracts from
    120 to ~105 mm, so nominal spheres reach to 5 mm of the walls; benchmarks/genesis_seeds.py
    compares the two."""
    seed: int = 10000
    pressure: float = 1e6
    tol_pressure: float = 1e-2
    aratio: float = 8e-3
    n_lim: int = 2_000_000
    cloud_porosity: float = 0.58
    fric_ca: float = 0.0
    v_lim: float = 1.0
    servo_alpha: float = 0.5
    gain_every: int = 25
    calm_every: int = 5
    overlap_ratio: float = 0.25
    relax_pressure: float = 1e-3
    check_every: int = 500
    exclusion: str = "drop"
    grid_density_scale: float = 1.0
    regions: str = "nominal"

    def __post_init__(self):
        V.check_int("packing.seed", self.seed, lo=0)
        V.check_range("packing.pressure", self.pressure, lo=0.0, lo_open=True)
        V.check_range("packing.tol_pressure", self.tol_pressure, 0.0, 1.0, True, True)
        V.check_range("packing.aratio", self.aratio, 0.0, 1.0, True, True)
        V.check_int("packing.n_lim", self.n_lim, lo=1)
        V.check_range("packing.cloud_porosity", self.cloud_porosity, 0.0, 1.0, True, True)
        V.check_nonnegative("packing.fric_ca", self.fric_ca)
        V.check_positive("packing.v_lim", self.v_lim)
        V.check_range("packing.servo_alpha", self.servo_alpha, 0.0, 1.0, lo_open=True)
        V.check_int("packing.gain_every", self.gain_every, lo=1)
        V.check_int("packing.calm_every", self.calm_every, lo=1)
        V.check_range("packing.overlap_ratio", self.overlap_ratio, 0.0, 1.0, lo_open=True)
        V.check_range("packing.relax_pressure", self.relax_pressure, 0.0, 1.0, True)
        V.check_int("packing.check_every", self.check_every, lo=1)
        V.check_choice("packing.exclusion", self.exclusion, ("drop", "resample"))
        V.check_range("packing.grid_density_scale", self.grid_density_scale, lo=1.0)
        V.check_choice("packing.regions", self.regions, ("current", "nominal"))


@dataclasses.dataclass(frozen=True)
class MaterialConfig:
    name: str
    grains: GrainConfig
    grading: Grading
    vessel: VesselConfig
    packing: PackingConfig
    grid: Optional[str] = None           # grid TOML path (absolute, or relative to the config)
    grid_variant: Optional[str] = None
    precision: str = "float64"
    skin: float = 0.0                    # neighbor skin (m); 0: a tenth of the smallest grain
    safety: float = 0.8                  # timestep safety factor [PROP, docs/model.md §5.2]
    source: str = ""                     # the TOML text the config came from
    base_dir: str = "."                  # where relative paths in it resolve

    def __post_init__(self):
        V.check_choice("precision", self.precision, ("float32", "float64"))
        V.check_nonnegative("skin", self.skin)
        V.check_range("safety", self.safety, 0.0, 1.0, lo_open=True)


def material_from_dict(raw, base_dir=".", source="") -> MaterialConfig:
    """A material from a TOML document ({"material": {...}}) or its [material] table, strictly
    (jaxdem.config): unknown tables and keys, wrong types and bad values anywhere in it, a
    missing or invalid grid file, are one ConfigError listing them all."""
    from typing import Tuple as T
    from jaxdem import config as C
    p = C.Problems()
    keys = [f.name for f in dataclasses.fields(MaterialConfig)]
    m, prefix = C.section(raw, "material", p, valid=keys)
    grid = m.get("grid") if isinstance(m, dict) else None
    grid_path = grid_variant = None
    gpath = C.join(prefix, "grid")
    if grid is not None:
        if not isinstance(grid, dict) or "config" not in grid:
            p.add(f"{gpath}: need a table with 'config' (grid TOML) and optional 'variant'; "
                  f"got {C.describe(grid)}")
        g = C.from_schema(grid, gpath, {"config": str, "variant": str}, p) if isinstance(grid, dict) else None
        if g is not None and "config" in g:
            grid_path = g["config"]
            if not os.path.isabs(grid_path):
                grid_path = os.path.normpath(os.path.join(base_dir, grid_path))
            grid_variant = g.get("variant")
            if not os.path.exists(grid_path):
                p.add(f"{gpath}.config: file not found: {grid_path}")
            else:
                with p.collect():                # the grid file and the variant must load too
                    load_grid_config(grid_path, grid_variant)
    cfg = C.from_table(MaterialConfig, m, prefix, p, skip=("grid",),
                       types={"grading.bins": T[T[float, float, float], ...]},
                       given=dict(grid=grid_path, grid_variant=grid_variant, source=source,
                                  base_dir=os.path.abspath(base_dir)))
    p.raise_if_any()
    return cfg


def load_material_config(path) -> MaterialConfig:
    """material_from_dict of a TOML file; every problem (file, syntax, tables, keys, values)
    is one ConfigError naming the file."""
    from jaxdem import config as C
    raw, text = C.read_toml_text(path)
    p = C.Problems(path)
    with p.collect():
        return material_from_dict(raw, os.path.dirname(os.path.abspath(path)), text)
    p.raise_if_any()


def material_to_dict(cfg: MaterialConfig) -> dict:
    """The config as a TOML-like mapping, from its fields (not the text it was read from), so
    a config changed in code (`with_packing`, `dataclasses.replace`) is stored as it ran;
    `material_from_dict` reads it back."""
    grading = {k: v for k, v in dataclasses.asdict(cfg.grading).items()
               if v is not None and not (k == "bins" and not v)}
    m = dict(name=cfg.name, precision=cfg.precision, skin=cfg.skin, safety=cfg.safety,
             grains=dataclasses.asdict(cfg.grains), grading=grading,
             vessel=dataclasses.asdict(cfg.vessel), packing=dataclasses.asdict(cfg.packing))
    if cfg.grid is not None:
        m["grid"] = dict(config=cfg.grid, **({"variant": cfg.grid_variant} if cfg.grid_variant else {}))
    return {"material": m}


def with_packing(cfg: MaterialConfig, **kw) -> MaterialConfig:
    return dataclasses.replace(cfg, packing=dataclasses.replace(cfg.packing, **kw))


# -- ensemble members ----------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Member:
    """What varies between ensemble members: seed, packing friction, material pressure."""
    seed: int
    fric_ca: float
    pressure: float


def default_member(cfg: MaterialConfig) -> Member:
    p = cfg.packing
    return Member(p.seed, p.fric_ca, p.pressure)


def material_fingerprint(cfg: MaterialConfig, members=None) -> dict:
    """The fingerprint (jaxdem.io.fingerprint) of a genesis: every value of the material
    config, the grid set's values in place of its file path, and the members."""
    from jaxdem.io import fingerprint as fp
    members = [default_member(cfg)] if members is None else members
    m = dict(material_to_dict(cfg)["material"])
    # n_lim only says when to give up: a run resumed with a larger one continues the same run
    m["packing"] = {k: v for k, v in m["packing"].items() if k != "n_lim"}
    if cfg.grid is not None:
        gcfg = load_grid_config(cfg.grid, cfg.grid_variant)
        m["grid"] = dict(variant=cfg.grid_variant, set=dataclasses.asdict(gcfg))
    return fp.make(dict(material=m, members=[dataclasses.asdict(k) for k in members]))
