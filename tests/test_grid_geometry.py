"""Geogrid set generator: memo Eqs. (1)-(6) numbers, ball/bond counts, contact geometry,
beamed strings, triaxial lattice, exclusion region, input checks (docs/model.md §3.6, §4, §9)."""
import dataclasses
import math
import os
import tomllib

import numpy as np
import pytest

from jaxdem.grid import (BOND_BEAM, BOND_JOIN, BOND_JOIN_JOIN, BOND_NODE_C1, BOND_RIB, CORE, JOIN,
                         MID, NODE, STRING, TIP, GridSetConfig, beam_string, eq6, eq6_coeffs,
                         generate_grid_set, join_geometry, load_grid_config, pb_half_rib,
                         solve_alpha)
from jaxdem.validation import ConfigError

MM = 1e-3
CONFIGS = os.path.join(os.path.dirname(__file__), "..", "configs", "grids")

# Table 5 (SI)
PB = dict(kind=0, D_n=4.0 * MM, l_r=39.0 * MM, kappa_r=0.9, n_c=7, pb_rad_node=2.9 * MM,
          pb_rad_mid=1.0 * MM, pb_rmul_join=1.0, damp=0.7, density=950.0, emod=7e8, krat=2.0,
          gs_emod=5e8, gs_krat=2.0, gs_fric=0.5)
AG = dict(PB, n_g=3, s_z=60.0 * MM, n_x=3, n_y=3, c=(-39 * MM, -39 * MM, -60 * MM), tips=0)
C5 = dict(PB, n_g=1, n_x=6, n_y=6, c=(-97.5 * MM, -97.5 * MM, 0.0), tips=0, lat_extent=1)
# Tables 2 and 3 (SI)
SS20B = dict(kind=1, D_n=4.0 * MM, l_r=39.0 * MM, D_m=2.5 * MM, b_n=5 * MM, b_m=2 * MM, h_n=3.5 * MM,
             h_m=3.5 * MM, n_x=3, n_y=1, tips=1, damp=0.7, density=950.0, young=1.2e9, poisson=0.42,
             gs_emod=5e8, gs_krat=2.0, gs_fric=0.5)
TX160 = dict(SS20B, kind=2, l_r=47.0 * MM, b_n=8 * MM, b_m=4 * MM, h_n=1.4 * MM, h_m=1.4 * MM)


def _gaps(gs):
    b = gs.bonds
    d = np.linalg.norm(gs.position[b[:, 1]] - gs.position[b[:, 0]], axis=1)
    return d - gs.radius[b[:, 0]] - gs.radius[b[:, 1]]


@pytest.fixture(scope="module")
def ag():
    return generate_grid_set(GridSetConfig(**AG))


# --- Eqs. (1)-(6): the §3.6 table --------------------------------------------------------------

def test_alpha_and_half_rib_table():
    assert solve_alpha(4.0, 39.0, 0.9, 7) == pytest.approx(0.8751949, abs=5e-8)
    assert solve_alpha(4.0 * MM, 39.0 * MM, 0.9, 7) == pytest.approx(0.8751949, abs=5e-8)  # dimensionless
    h = pb_half_rib(4.0, 39.0, 0.9, 7)
    np.testing.assert_allclose(h["D_c"], [3.6000, 3.1507, 2.7575, 2.4133, 2.1121, 1.8485, 1.6178],
                               atol=5e-5)
    np.testing.assert_allclose(h["s_c"], [3.8000, 7.1754, 10.1294, 12.7148, 14.9776, 16.9579, 18.6911],
                               atol=5e-5)
    np.testing.assert_allclose(h["D_m"], [3.3604, 2.9410, 2.5740, 2.2527, 1.9716, 1.7255, 1.5101],
                               atol=5e-5)
    np.testing.assert_allclose(h["s_m"], [5.6000, 8.7507, 11.5082, 13.9215, 16.0336, 17.8822, 19.5000],
                               atol=5e-5)
    # Eq. (1): node radius plus the core-ball string fills the half rib exactly
    assert 2.0 + h["D_c"].sum() == pytest.approx(19.5, abs=1e-12)


def test_join_geometry_and_pb_radius_profile():
    j = join_geometry(4.0)
    assert j["D_j"] == 2.0
    assert math.degrees(j["phi"]) == pytest.approx(19.471, abs=5e-4)
    assert math.degrees(j["beta"]) == pytest.approx(25.529, abs=5e-4)
    a, b = eq6_coeffs(2.9, 1.0, 4.0, 39.0)
    assert b == pytest.approx(-0.060841, abs=5e-7)
    assert a == pytest.approx(3.27524, abs=5e-5)
    np.testing.assert_allclose(eq6([2.0, 10.0, 19.5], 2.9, 1.0, 4.0, 39.0), [2.90, 1.78, 1.00], atol=5e-3)
    # mirrored about mid rib, clamped to the node value inside the node ball
    assert eq6(29.0, 2.9, 1.0, 4.0, 39.0) == pytest.approx(eq6(10.0, 2.9, 1.0, 4.0, 39.0), rel=1e-14)
    assert eq6(0.5, 2.9, 1.0, 4.0, 39.0) == pytest.approx(2.9, rel=1e-14)


# --- counts ---------------------------------------------------------------------------------------

def test_ag_grid_set_counts(ag):
    assert ag.n_balls == 1143                          # memo "1143 grid balls"
    assert ag.n_bonds == 2388                          # memo "2388 internal grid contacts"
    per = np.bincount(ag.role, minlength=6) // 3
    assert (per[NODE], per[JOIN], per[TIP]) == (9, 48, 12)
    assert per[CORE] == 12 * 14 and per[MID] == 12 * 12
    kinds = np.bincount(ag.bond_kind, minlength=5) // 3
    assert kinds[BOND_JOIN] == 3 * 48 and kinds[BOND_JOIN_JOIN] == 16
    assert kinds[BOND_RIB] + kinds[BOND_NODE_C1] == 53 * 12 and kinds[BOND_NODE_C1] == 2 * 12
    np.testing.assert_allclose(ag.grid_z, [-0.06, 0.0, 0.06], atol=1e-15)


def test_c5_grid_counts():
    gs = generate_grid_set(GridSetConfig(**C5))
    assert (gs.n_balls, gs.n_bonds) == (1896, 4000)


def test_tips_kept_counts():
    # {3,1}, C_t = 1: 2 internal ribs + 8 protruding half ribs (14 balls, 26 bonds each)
    gs = generate_grid_set(GridSetConfig(**dict(PB, n_x=3, n_y=1, tips=1)))
    assert gs.n_balls == 3 + 2 * 27 + 8 * 14 + 12 * 2
    assert gs.n_bonds == 2 * 53 + 8 * 26 + 24 * 3 + 3 * 4
    assert np.sum(gs.role == TIP) == 10


# --- contact geometry -----------------------------------------------------------------------------

def test_bond_list_is_clean(ag):
    b = ag.bonds
    assert b.dtype.kind == "i" and np.all(b[:, 0] < b[:, 1])
    assert b.min() >= 0 and b.max() < ag.n_balls
    assert len(np.unique(b, axis=0)) == len(b)
    assert np.all(ag.grid[b[:, 0]] == ag.grid[b[:, 1]])  # no bond between grids
    assert len(np.unique(b)) == ag.n_balls               # every ball is bonded


def test_rib_balls_touch_and_bonds_close(ag):
    g = _gaps(ag)
    r0, r1 = ag.role[ag.bonds[:, 0]], ag.role[ag.bonds[:, 1]]
    core_core = (r0 == CORE) & (r1 == CORE)
    mid_mid = np.isin(r0, (MID, TIP)) & np.isin(r1, (MID, TIP))
    assert core_core.sum() == 3 * 12 * 13 and mid_mid.sum() == 3 * 12 * 12
    assert np.all(np.abs(g[core_core]) <= 1e-12)         # consecutive core balls touch
    assert np.all(np.abs(g[mid_mid]) <= 1e-12)           # consecutive mid-rib balls touch
    assert np.all(np.abs(g[ag.bond_kind == BOND_NODE_C1]) <= 1e-12)
    assert np.all(np.abs(g[ag.bond_kind == BOND_JOIN_JOIN]) <= 1e-12)  # touch on the 45° bisector
    # join-m1 is the one bond across a gap (memo Eq. 5 places the join ball; it does not reach m1)
    join_m1 = (ag.bond_kind == BOND_JOIN) & ((r0 == MID) | (r1 == MID))
    assert join_m1.sum() == 3 * 48
    h, j = pb_half_rib(4.0, 39.0, 0.9, 7), join_geometry(4.0)
    gap = math.hypot(h["s_m"][0] - j["radius"] * math.cos(j["beta"]),
                     j["radius"] * math.sin(j["beta"])) - 0.5 * j["D_j"] - 0.5 * h["D_m"][0]
    np.testing.assert_allclose(g[join_m1], gap * MM, atol=1e-12)
    assert np.all(g[~join_m1] <= 1e-12)                  # every other bonded pair overlaps or touches


def test_pb_radii_and_axes(ag):
    k = ag.bond_kind
    assert np.all(np.isnan(ag.beam_b)) and np.all(np.isnan(ag.beam_h))
    np.testing.assert_allclose(ag.pb_radius[k == BOND_NODE_C1], 2.9 * MM, rtol=1e-12)
    np.testing.assert_allclose(ag.pb_radius[np.isin(k, (BOND_JOIN, BOND_JOIN_JOIN))], 1.0 * MM,
                               rtol=1e-12)
    rib = k == BOND_RIB
    assert np.all(ag.bond_s[rib] >= 2.0 * MM) and np.all(ag.bond_s[rib] <= 19.5 * MM + 1e-15)
    assert ag.pb_radius[rib].min() == pytest.approx(1.0 * MM, rel=1e-12)  # c7-c7' at the tip
    np.testing.assert_allclose(ag.pb_radius[rib],
                               eq6(ag.bond_s[rib], 2.9 * MM, 1.0 * MM, 4.0 * MM, 39.0 * MM), rtol=1e-14)
    # contact point x_c = x1 + (R1 + g/2) n, measured from the nearer node along the rib
    b = ag.bonds[rib]
    x0, x1 = ag.position[b[:, 0]], ag.position[b[:, 1]]
    dist = np.linalg.norm(x1 - x0, axis=1)
    n = (x1 - x0) / dist[:, None]
    xc = x0 + (ag.radius[b[:, 0]] + 0.5 * _gaps(ag)[rib])[:, None] * n
    node = np.where(ag.node_of[b[:, 0]] >= 0, ag.node_of[b[:, 0]], ag.node_of[b[:, 1]])
    s = np.linalg.norm(xc - ag.position[node], axis=1)
    np.testing.assert_allclose(s, ag.bond_s[rib], atol=1e-15)
    # axes: unit, in-plane, parallel to the rib for rib bonds, pointing i -> j
    ax = ag.bond_axis
    np.testing.assert_allclose(np.linalg.norm(ax, axis=1), 1.0, rtol=1e-14)
    assert np.all(ax[:, 2] == 0.0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", ax[rib], n), 1.0, rtol=1e-12)


def test_node_of_and_node_index(ag):
    assert np.all(ag.role[ag.node_of[ag.node_of >= 0]] == NODE)
    assert np.all(ag.node_of[ag.role == TIP] == -1)     # shared by two cross elements
    nodes = np.flatnonzero(ag.role == NODE)
    assert np.all(ag.node_of[nodes] == nodes)
    i = ag.node_index(2, 1, 2)
    np.testing.assert_allclose(ag.position[i], [0.039, 0.0, 0.06], atol=1e-15)
    # every ball but the shared tips lies within half a rib of its node
    own = ag.node_of >= 0
    d = np.linalg.norm(ag.position[own] - ag.position[ag.node_of[own]], axis=1)
    assert d.max() < 19.5 * MM
    with pytest.raises(ConfigError, match="outside"):
        ag.node_index(3, 0)


# --- beamed strings ---------------------------------------------------------------------------------

@pytest.mark.parametrize("l_r, D_m, n, delta", [(39.0, 2.5, 8, 0.15625), (39.0, 1.5, 13, 1.25 / 13),
                                                (47.0, 2.5, 10, 0.225)])
def test_beam_string_count_and_overlap(l_r, D_m, n, delta):
    N, d, s = beam_string(4.0, l_r, D_m)
    assert N == n and d == pytest.approx(delta, abs=1e-12)
    assert s[-1] == 0.5 * l_r
    gaps = np.diff(np.concatenate([[0.0], s])) - np.concatenate([[2.0 + D_m / 2], np.full(N - 1, D_m)])
    np.testing.assert_allclose(gaps, -delta, atol=1e-12)  # equal overlap on every contact


@pytest.mark.parametrize("cfg, n", [(SS20B, 8), (dict(SS20B, D_m=1.5 * MM), 13), (TX160, 10)])
def test_beamed_grid_strings(cfg, n):
    gs = generate_grid_set(GridSetConfig(**cfg))
    _, delta, _ = beam_string(cfg["D_n"], cfg["l_r"], cfg["D_m"])
    half_ribs = (4 if cfg["kind"] == 1 else 6) * 3
    assert np.sum(gs.role == TIP) == half_ribs - 2     # 2 internal ribs share their tips
    assert np.sum(gs.role == STRING) == half_ribs * (n - 1)
    assert np.all(gs.bond_kind == BOND_BEAM) and gs.n_bonds == half_ribs * n
    np.testing.assert_allclose(_gaps(gs), -delta, atol=1e-12)
    assert np.all(np.isnan(gs.pb_radius))
    assert np.all(gs.beam_b <= cfg["b_n"]) and np.all(gs.beam_b >= cfg["b_m"])
    np.testing.assert_allclose(gs.beam_h, cfg["h_n"], rtol=1e-14)   # h_n = h_m in both tables
    first = np.isin(gs.bonds, np.flatnonzero(gs.role == NODE)).any(axis=1)
    np.testing.assert_allclose(gs.beam_b[first], cfg["b_n"], rtol=1e-14)  # s < D_n/2: clamped
    # the rib axis is the centre-to-centre direction of every string bond
    dx = gs.position[gs.bonds[:, 1]] - gs.position[gs.bonds[:, 0]]
    np.testing.assert_allclose(gs.bond_axis, dx / np.linalg.norm(dx, axis=1, keepdims=True), atol=1e-12)


def test_triaxial_lattice():
    cfg = GridSetConfig(**dict(TX160, n_x=3, n_y=3, tips=0))
    gs = generate_grid_set(cfg)
    n = 10
    # rows of 3 nodes: 3 x 2 ribs along x, 2 x 5 ribs between rows
    assert np.sum(gs.role == TIP) == 16
    assert gs.n_balls == 9 + 16 * (2 * n - 1) and gs.n_bonds == 16 * 2 * n
    nodes = gs.position[gs.role == NODE]
    np.testing.assert_allclose(nodes[4, :2], [70.5 * MM, 47 * MM * math.sqrt(3) / 2], atol=1e-15)
    np.testing.assert_allclose(nodes[3, :2], [23.5 * MM, 47 * MM * math.sqrt(3) / 2], atol=1e-15)
    # each tip is the midpoint of two nodes one pitch apart, ribs at 0/60/120 degrees
    tips = gs.position[gs.role == TIP]
    d = np.linalg.norm(tips[:, None, :] - nodes[None, :, :], axis=2)
    near = np.sort(d, axis=1)[:, :2]
    np.testing.assert_allclose(near, 23.5 * MM, atol=1e-12)
    ang = np.degrees(np.arctan2(gs.bond_axis[:, 1], gs.bond_axis[:, 0])) % 180.0
    assert set(np.round(ang, 9)) == {0.0, 60.0, 120.0}
    # the memo's ASM set {7,9}: 5 nodes up each vertical column
    asm = generate_grid_set(GridSetConfig(**dict(TX160, n_x=7, n_y=9)))
    x = asm.position[asm.role == NODE, 0]
    assert np.sum(np.isclose(x, 0.0, atol=1e-12)) == 5


# --- exclusion region, bounds, mass ------------------------------------------------------------------

def test_exclusion_region(ag):
    lo, hi = ag.footprint()
    blo, bhi = ag.bounds()
    np.testing.assert_allclose(lo, blo[:2])
    np.testing.assert_allclose(hi, bhi[:2])
    # footprint touches the outer join balls: node ± D_n/2 ± their protrusion
    outer = 39 * MM + 3 * MM * math.sin(join_geometry(4 * MM)["beta"]) + 1 * MM
    np.testing.assert_allclose(hi, outer, rtol=1e-12)
    np.testing.assert_allclose(bhi[2], 0.06 + 2 * MM, rtol=1e-12)
    r = 5 * MM
    x = np.array([[0.0, 0.0, 0.0],                       # in the middle grid
                  [0.0, 0.0, 2 * MM + r - 1e-9],          # grazes the slab from above
                  [0.0, 0.0, 2 * MM + r + 1e-9],          # just clear
                  [0.0, 0.0, 0.03],                       # between grids
                  [hi[0] + r + 1e-9, 0.0, 0.06],          # beside the top grid
                  [hi[0] + 0.7 * r, hi[1] + 0.7 * r, 0.0],  # diagonal: 0.99 r from the corner
                  [hi[0] + 0.71 * r, hi[1] + 0.71 * r, 0.0]])
    assert ag.exclusion_contains(x, r).tolist() == [True, True, False, False, False, True, False]
    unlimited = generate_grid_set(GridSetConfig(**dict(AG, lat_extent=1)))
    assert unlimited.exclusion_contains(x, r).tolist() == [True, True, False, False, True, True, True]
    assert ag.exclusion_contains(np.array([[0.0, 0.0, -0.06]]), 0.0).tolist() == [True]
    with pytest.raises(ConfigError, match="r"):
        ag.exclusion_contains(x, -1.0)


def test_mass_uses_grid_density(ag):
    np.testing.assert_allclose(ag.mass, 950.0 * 4 / 3 * np.pi * ag.radius ** 3, rtol=1e-14)
    with pytest.raises(ValueError):
        ag.position[0, 0] = 1.0                          # read-only arrays


# --- input checks --------------------------------------------------------------------------------------

@pytest.mark.parametrize("base, change, field", [
    (AG, dict(pb_rad_mid=3.0 * MM), "pb_rad_mid"),
    (AG, dict(kappa_r=0.0), "kappa_r"),
    (AG, dict(kappa_r=1.0), "kappa_r"),
    (AG, dict(D_n=-4.0 * MM), "D_n"),
    (AG, dict(n_c=1), "n_c"),
    (AG, dict(n_x=0), "n_x"),
    (AG, dict(s_z=0.0), "s_z"),
    (AG, dict(s_z=3.0 * MM), "s_z"),
    (AG, dict(l_r=11.0 * MM), "l_r"),
    (AG, dict(damp=0.8), "damp"),
    (AG, dict(tips=2), "tips"),
    (AG, dict(kind=3), "kind"),
    (AG, dict(lat_extent=-1), "lat_extent"),
    (AG, dict(c=(0.0, 0.0)), "c"),
    (AG, dict(pb_rad_node=None), "pb_rad_node"),
    (AG, dict(density=0.0), "density"),
    (AG, dict(emod=-1.0), "emod"),
    (SS20B, dict(b_m=6.0 * MM), "b_m"),
    (SS20B, dict(h_m=4.0 * MM), "h_m"),
    (SS20B, dict(D_m=None), "D_m"),
    (SS20B, dict(poisson=0.6), "poisson"),
    (SS20B, dict(poisson=-1.0), "poisson"),
    (SS20B, dict(l_r=4.0 * MM), "l_r"),
])
def test_bad_input_names_the_field(base, change, field):
    with pytest.raises(ConfigError, match=field):
        GridSetConfig(**dict(base, **change))


def test_from_dict_and_solver_checks():
    with pytest.raises(ConfigError, match="bogus"):
        GridSetConfig.from_dict(dict(AG, bogus=1))
    cfg = GridSetConfig.from_dict(dict(AG, c=[-0.039, -0.039, -0.06], n_g=3.0))
    assert cfg.c == (-0.039, -0.039, -0.06) and type(cfg.n_g) is int
    with pytest.raises(ConfigError, match="l_r"):
        solve_alpha(4.0, 11.0, 0.9, 7)                   # Eq. (2) has no root
    with pytest.raises(ConfigError, match="kappa_r"):
        solve_alpha(4.0, 39.0, 1.2, 7)


def _same_config(a, b):
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    assert da.pop("c") == pytest.approx(db.pop("c"), abs=1e-15)
    assert da.keys() == db.keys()
    for k in da:
        assert da[k] == (db[k] if db[k] is None else pytest.approx(db[k], rel=1e-14)), k


def test_config_files():
    path = lambda name: os.path.join(CONFIGS, name)
    ag = generate_grid_set(load_grid_config(path("ss20_pb.toml")))
    assert (ag.n_balls, ag.n_bonds) == (1143, 2388)
    c5 = generate_grid_set(load_grid_config(path("ss20_pb.toml"), "c5"))
    assert (c5.n_balls, c5.n_bonds, c5.config.lat_extent) == (1896, 4000, 1)
    _same_config(load_grid_config(path("ss20_pb.toml")), GridSetConfig(**AG))
    _same_config(load_grid_config(path("ss20_pb.toml"), "c5"), GridSetConfig(**C5))
    _same_config(load_grid_config(path("ss20_beam.toml")), GridSetConfig(**SS20B))
    _same_config(load_grid_config(path("tx160_beam.toml")), GridSetConfig(**TX160))
    for name in ("ss20_pb.toml", "ss20_beam.toml", "tx160_beam.toml"):
        with open(path(name), "rb") as fh:
            variants = tomllib.load(fh).get("variants", {})
        for v in variants:
            gs = generate_grid_set(load_grid_config(path(name), v))
            assert np.all(_gaps(gs)[gs.bond_kind != BOND_JOIN] <= 1e-12)
    with pytest.raises(ConfigError, match="available"):
        load_grid_config(path("ss20_pb.toml"), "nope")
