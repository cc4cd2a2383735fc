"""Grid-set parameters (memo Table 1, docs/model.md §9.2) and their TOML loader.

SI units throughout: lengths in m, density in kg/m3, moduli in Pa. The memo tables
quote mm, MPa and GPa; the files in configs/grids/ are already converted.
Parameters marked NA in Table 1 (no default) are None here and are required only by
the grid kinds that use them.
"""
from __future__ import annotations

import dataclasses

from jaxdem import validation as V

# grid-type code C_g (`gd_beamed`)
PB_BIAXIAL = 0
BEAM_BIAXIAL = 1
BEAM_TRIAXIAL = 2
KIND_NAMES = {PB_BIAXIAL: "biaxial parallel-bonded", BEAM_BIAXIAL: "biaxial beamed",
              BEAM_TRIAXIAL: "triaxial beamed"}


@dataclasses.dataclass(frozen=True)
class GridSetConfig:
    """One grid set: n_g identical flat grids in the xy-plane, spaced s_z along z.

    Field names follow Table 1; the FISH name is in each comment. Memo defaults are
    kept; NA parameters default to None and must be given where the kind needs them.
    """
    # grid-set group
    n_g: int = 1                      # gd_ng, number of grids, [1, inf)
    s_z: float = 0.0                  # gd_sz, grid spacing in z [m]; > 0 (and >= D_n) if n_g > 1
    n_x: int = 1                      # gd_nx, cross elements (nodes) in x, [1, inf)
    n_y: int = 1                      # gd_ny, cross elements (nodes) in y, [1, inf)
    c: tuple = (0.0, 0.0, 0.0)        # gd_c, node-ball centre of the bottom-back-left cross element [m]
    tips: int = 0                     # gd_tips C_t: 0 remove grid tips, 1 keep
    kind: int = 0                     # gd_beamed C_g: 0 biaxial PB, 1 biaxial beamed, 2 triaxial beamed
    D_n: float | None = None          # gd_Dn, node-ball diameter [m]
    l_r: float | None = None          # gd_lr, rib length (node-to-node) [m]
    kappa_r: float = 0.9              # gd_Drat, D_c^(1)/D_n, (0, 1)            (C_g = 0)
    n_c: int = 7                      # gd_nc, core balls per half rib           (C_g = 0)
    D_m: float | None = None          # gd_Dm, mid-rib (string) ball diameter [m] (C_g != 0)
    pb_rad_node: float | None = None  # gd_pbRadNd, R̄_n [m]                     (C_g = 0)
    pb_rad_mid: float | None = None   # gd_pbRadMid, R̄_m <= R̄_n [m]            (C_g = 0)
    pb_rmul_join: float = 1.0         # gd_pbRmulJn, λ̄_j                        (C_g = 0)
    b_n: float | None = None          # gd_XCbNd, rib width (in xy) at node [m]  (C_g != 0)
    h_n: float | None = None          # gd_XChNd, rib height (along z) at node [m]
    b_m: float | None = None          # gd_XCbMid, width at mid rib, <= b_n [m]
    h_m: float | None = None          # gd_XChMid, height at mid rib, <= h_n [m]
    lat_extent: int = 0               # gd_latExtent C_e: 0 exclusion region limited laterally, 1 unlimited
    # material group
    damp: float = 0.0                 # gd_dampFac α_g, [0, 0.7]
    density: float | None = None      # gd_density ρ_g [kg/m3]; ball density, overlap not corrected
    emod: float = 0.0                 # gd_emod E*_g [Pa], parallel-bond effective modulus (C_g = 0)
    krat: float = 0.0                 # gd_krat κ*_g, parallel-bond stiffness ratio      (C_g = 0)
    young: float = 0.0                # gd_E E_g [Pa], beam Young's modulus              (C_g != 0)
    poisson: float = 0.0              # gd_nu ν_g, (-1, 0.5]                              (C_g != 0)
    gs_emod: float = 0.0              # gd_gsemod E*_gs [Pa], grid-surface linear contacts
    gs_krat: float = 0.0              # gd_gskrat κ*_gs
    gs_fric: float = 0.0              # gd_gsfric μ_gs

    def __post_init__(self):
        def put(name, value):         # normalise types on a frozen instance
            object.__setattr__(self, name, value)

        def need(name):
            v = getattr(self, name)
            if v is None:
                raise V.ConfigError(f"{name} is required for grid kind C_g={self.kind} "
                                    f"({KIND_NAMES[self.kind]}); Table 1 gives no default")
            return v

        def flt(name, check, *args, why=None, **kw):
            v = getattr(self, name)
            if v is not None:
                put(name, float(_why(why, check, name, v, *args, **kw)))

        put("kind", int(V.check_choice("kind", self.kind, tuple(KIND_NAMES))))
        put("tips", int(V.check_choice("tips", self.tips, (0, 1))))
        put("lat_extent", int(V.check_choice("lat_extent", self.lat_extent, (0, 1))))
        put("n_g", V.check_int("n_g", self.n_g, lo=1))
        put("n_x", V.check_int("n_x", self.n_x, lo=1))
        put("n_y", V.check_int("n_y", self.n_y, lo=1))
        # n_c = 1: Eq. (1) would fix l_r, and Eq. (4) needs D_m^(n_c-1)
        put("n_c", _why("Eqs. (1)-(4) need two or more core balls", V.check_int, "n_c", self.n_c, lo=2))
        c = V.check_shape("c", V.check_finite("c", self.c), (3,))
        put("c", tuple(float(x) for x in c))

        # optional-with-default and NA scalars: range-checked whenever given
        flt("D_n", V.check_positive)
        flt("l_r", V.check_positive)
        flt("kappa_r", V.check_range, 0.0, 1.0, True, True)
        flt("D_m", V.check_positive)
        flt("pb_rad_node", V.check_positive)
        flt("pb_rmul_join", V.check_positive)
        flt("b_n", V.check_positive)
        flt("h_n", V.check_positive)
        flt("damp", V.check_range, 0.0, 0.7)
        flt("density", V.check_positive)
        for name in ("emod", "krat", "young", "gs_emod", "gs_krat", "gs_fric"):
            flt(name, V.check_nonnegative)
        flt("poisson", V.check_poisson)
        flt("s_z", V.check_nonnegative)
        # mid-rib values bounded by the node values (Table 1); unbounded above if the node value is absent
        flt("pb_rad_mid", V.check_range, 0.0, self.pb_rad_node, True, False, why="0 < R̄_m <= pb_rad_node")
        flt("b_m", V.check_range, 0.0, self.b_n, True, False, why="0 < b_m <= b_n")
        flt("h_m", V.check_range, 0.0, self.h_n, True, False, why="0 < h_m <= h_n")

        D_n = need("D_n")
        l_r = need("l_r")
        need("density")
        if self.n_g > 1:
            # neighbouring grids would interpenetrate below one node diameter
            _why(f"n_g = {self.n_g} grids need s_z >= D_n", V.check_range, "s_z", self.s_z, lo=D_n)
        if self.kind == PB_BIAXIAL:
            need("pb_rad_node")
            need("pb_rad_mid")
            # Eq. (2) has a root α > 0 only if the half rib is longer than node + first core ball
            _why("l_r > D_n (1 + 2 kappa_r), Eq. (2)", V.check_range, "l_r", l_r,
                 lo=D_n * (1.0 + 2.0 * self.kappa_r), lo_open=True)
        else:
            for name in ("D_m", "b_n", "h_n", "b_m", "h_m"):
                need(name)
            # the mid-rib ball must lie outside the node ball
            _why("l_r > D_n", V.check_range, "l_r", l_r, lo=D_n, lo_open=True)

    @classmethod
    def from_dict(cls, d):
        """Build from a flat mapping (TOML table); unknown keys raise ConfigError."""
        return V.dataclass_from_dict(cls, d, "grid-set")

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


def _why(reason, check, *args, **kw):
    """Run a validation check and append the physical reason to its message."""
    try:
        return check(*args, **kw)
    except V.ConfigError as exc:
        if reason is None:
            raise
        raise V.ConfigError(f"{exc} ({reason})") from None


def load_grid_config(path, variant=None) -> GridSetConfig:
    """Read a grid-set TOML file (SI units).

    Layout: a `[grid]` table with the base set-up, and optional `[variants.NAME]`
    tables whose keys override the base (e.g. the SRT/ASM/MAT set-ups).

    Strict (jaxdem.config): the whole file is checked, every variant included; unknown
    tables and keys, wrong types and bad values are one ConfigError listing them all. A
    [tests] table (the calibration loading, procedures.grid_tests) is allowed and left to
    its loader.
    """
    import difflib
    from typing import Tuple as T
    from jaxdem import config as C
    raw = C.read_toml(path)
    p = C.Problems(path)
    types = {"c": T[float, float, float]}
    top = ("grid", "variants", "tests")
    if "grid" in raw:
        base, prefix = raw["grid"], "grid"
        for k, v in raw.items():
            if k not in top:
                p.add(C.unknown(k, v, k, top, ""))
        if not isinstance(base, dict):
            p.add(f"grid must be a table ([grid]); got {C.describe(base)}")
            base = {}
    else:                                  # a flat file: the top-level keys are the base set-up
        base, prefix = {k: v for k, v in raw.items() if k not in ("variants", "tests")}, ""
        names = [f.name for f in dataclasses.fields(GridSetConfig)]
        if not any(k in names for k in base) and difflib.get_close_matches(
                "grid", [k for k, v in base.items() if isinstance(v, dict)], n=1):  # [gird]
            p.add(C.missing_table("grid", base))
            p.raise_if_any()
    variants = raw.get("variants", {})
    if not isinstance(variants, dict):
        p.add(f"variants must be a table of [variants.NAME] tables; got {C.describe(variants)}")
        variants = {}
    where = {k: C.join(prefix, k) for k in base}
    out = {None: C.from_table(GridSetConfig, base, prefix, p, types=types, where=where)}
    for name, vt in variants.items():
        if not isinstance(vt, dict):
            p.add(f"variants.{name} must be a table ([variants.{name}]); got {C.describe(vt)}")
            continue
        w = dict(where, **{k: f"variants.{name}.{k}" for k in vt})
        out[name] = C.from_table(GridSetConfig, {**base, **vt}, f"variants.{name}", p,
                                 types=types, where=w)
    if variant is not None and variant not in variants:
        p.add(f"variant {variant!r} not in {path}{C.suggest(variant, variants)}; "
              f"available: {sorted(variants)}")
    p.raise_if_any()
    return out[variant]
