"""The triaxial test's configuration: the loading (`TestConfig`), a case (`TriaxialConfig`:
a material and its test, read strictly from TOML by `triaxial_from_dict` and
`load_triaxial_config`) and the traced inputs of one specimen (`TestMember`)."""
from __future__ import annotations

import dataclasses
import os
from typing import Tuple

from jaxdem import validation as V
from jaxdem.procedures import quasistatic as QS


@dataclasses.dataclass(frozen=True)
class TestConfig:
    """The test of docs/model.md §7 (SI). confinement P_c (Pa); suction psi (Pa, 0 = dry) on the
    pairs within wet_gap g_m (m) at the start; strain_rate (1/s): each platen moves at
    1/2 rate H0; cycle_strain c and stages (multipliers of c, negative = compression; the
    default (-1, 1) is one load-unload cycle); tol_pressure eps_P and seat_aratio end the
    seating; seat_n_lim [PROP]: after that many seating steps with every servo within
    eps_P, the test goes on even if the average ratio is still above seat_aratio (wet grid
    specimens stall at 1e-5..1e-4 from intermittent events; the summary reports it);
    tol_strain (fraction of a stage increment) ends a stage; n_lim steps per phase; record_every steps between records; v_lim_factor: the lateral servo's speed
    limit in units of the platen speed [SRC fistPkg: 20]. grid_density_scale [PROP]: the
    grid balls' masses (and inertias) are multiplied by this for the test (1 = real; the
    free grid's light balls set a timestep ~15x below the grains'; benchmarks/
    triaxial_grid_mass.py measures what the scaling does to MR)."""
    confinement: float = 1e6
    suction: float = 0.0
    wet_gap: float = 3e-3
    strain_rate: float = 0.5
    cycle_strain: float = 0.01
    stages: Tuple[float, ...] = (-1.0, 1.0)
    tol_pressure: float = 1e-2
    seat_aratio: float = 1e-5
    seat_n_lim: int = 50_000
    tol_strain: float = 1e-4
    n_lim: int = 2_000_000
    record_every: int = 50
    check_every: int = 500
    v_lim_factor: float = 20.0
    grid_density_scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "stages", tuple(float(s) for s in self.stages))
        V.check_range("test.confinement", self.confinement, lo=0.0, lo_open=True)
        V.check_nonnegative("test.suction", self.suction)
        V.check_nonnegative("test.wet_gap", self.wet_gap)
        V.check_range("test.strain_rate", self.strain_rate, lo=0.0, lo_open=True)
        V.check_range("test.cycle_strain", self.cycle_strain, 0.0, 0.2, lo_open=True)
        if not self.stages or any(s == 0 for s in self.stages):
            raise V.ConfigError(f"test.stages: need one or more non-zero strain multipliers; got {self.stages}")
        QS.check_strain_targets(self.stages, self.cycle_strain)    # |cumulative target| <= 0.2
        V.check_range("test.tol_pressure", self.tol_pressure, 0.0, 1.0, True, True)
        V.check_range("test.seat_aratio", self.seat_aratio, 0.0, 1.0, True, True)
        V.check_range("test.tol_strain", self.tol_strain, 0.0, 0.5, True, True)
        V.check_int("test.n_lim", self.n_lim, lo=1)
        V.check_int("test.seat_n_lim", self.seat_n_lim, lo=1)
        V.check_int("test.record_every", self.record_every, lo=1)
        V.check_int("test.check_every", self.check_every, lo=1)
        V.check_range("test.v_lim_factor", self.v_lim_factor, lo=0.0, lo_open=True)
        V.check_range("test.grid_density_scale", self.grid_density_scale, lo=1.0)


@dataclasses.dataclass(frozen=True)
class TriaxialConfig:
    """name; material: a material config (TOML, genesis runs first) or a saved material
    (.h5), relative to the config's folder; test: TestConfig."""
    name: str
    material: str
    test: TestConfig = TestConfig()
    source: str = ""
    base_dir: str = "."

    @property
    def material_path(self):
        return os.path.normpath(os.path.join(self.base_dir, self.material))


def triaxial_from_dict(raw, base_dir=".", source="") -> TriaxialConfig:
    """A triaxial config from a TOML document ({"triaxial": {...}}) or its [triaxial] table,
    strictly (jaxdem.config): unknown tables/keys, wrong types (NaN/inf in stages too) and
    bad values are one ConfigError listing them all."""
    from jaxdem import config as C
    p = C.Problems()
    keys = [f.name for f in dataclasses.fields(TriaxialConfig)]
    t, prefix = C.section(raw, "triaxial", p, valid=keys)
    cfg = C.from_table(TriaxialConfig, t, prefix, p, given=dict(source=source, base_dir=base_dir))
    p.raise_if_any()
    return cfg


def load_triaxial_config(path) -> TriaxialConfig:
    """triaxial_from_dict of a TOML file whose material (relative to the file) must exist;
    every problem is one ConfigError naming the file."""
    from jaxdem import config as C
    raw, text = C.read_toml_text(path)
    base = os.path.dirname(os.path.abspath(path))
    p = C.Problems(path)
    cfg = None
    with p.collect():
        cfg = triaxial_from_dict(raw, base, text)
    t, prefix = C.section(raw, "triaxial", C.Problems())
    mat = t.get("material") if isinstance(t, dict) else None
    if isinstance(mat, str):
        mpath = os.path.normpath(os.path.join(base, mat))
        if not os.path.exists(mpath):
            p.add(f"{C.join(prefix, 'material')}: {mpath} does not exist")
    p.raise_if_any()
    return cfg


@dataclasses.dataclass(frozen=True)
class TestMember:
    """The traced inputs of one specimen's test."""
    confinement: float
    suction: float
    strain_rate: float
    cycle_strain: float


def default_test_member(t: TestConfig) -> TestMember:
    return TestMember(t.confinement, t.suction, t.strain_rate, t.cycle_strain)
