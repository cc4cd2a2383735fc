"""Geogrid set generator (host side, numpy): ball sizes/positions and bond list.

Implements memo Eqs. (1)-(6) for the biaxial parallel-bonded SS20 grid (docs/model.md §3.6)
and the equal-overlap ball strings of the beamed SS20/TX160 grids (§4). SI units (m). The
closed-form pieces of those equations are in jaxdem.grid.closed_form; this module lays
out the lattice and assembles the balls and bonds.

Layout. Biaxial kinds: nodes at c + (i l_r, j l_r, k s_z), i < n_x, j < n_y, k < n_g,
half ribs at 0°, 90°, 180°, 270°. Triaxial (C_g = 2) [PROP layout]: n_y rows of n_x
nodes, row j at y = j l_r √3/2, shifted by +l_r/2 in x on odd rows, ribs at 0°, 60°,
120° (six half ribs per node); a {7,9} set is 7 nodes per row (6 pitches) by 9 rows,
i.e. 5 nodes up each vertical column, the memo's "six pitches by five nodes".
With tips removed (C_t = 0) only ribs between two nodes exist; with C_t = 1 every node
carries all its half ribs, the outer ones ending at the tip ball at s = l_r/2.

Ball order: per grid, the node balls (row by row), then each rib's string, then the join
balls; grid k repeats grid 0 shifted by k s_z in z.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxdem import validation as V
# the closed-form pieces (Eqs. 2-6), also re-exported here for jaxdem.grid.geometry's callers
from jaxdem.grid.closed_form import (beam_section, beam_string, eq6, eq6_coeffs,  # noqa: F401
                                     join_geometry, pb_bond_radius, pb_half_rib, solve_alpha)
from jaxdem.grid.config import BEAM_TRIAXIAL, PB_BIAXIAL, GridSetConfig

# ball roles
NODE, CORE, MID, TIP, JOIN, STRING = range(6)
ROLE_NAMES = {NODE: "node", CORE: "core", MID: "mid", TIP: "tip", JOIN: "join", STRING: "string"}
# TIP is the ball at s = l_r/2 for every kind (PB tip-rib ball; beamed mid-rib ball)

# bond kinds
BOND_RIB, BOND_NODE_C1, BOND_JOIN, BOND_JOIN_JOIN, BOND_BEAM = range(5)
BOND_KIND_NAMES = {BOND_RIB: "rib", BOND_NODE_C1: "node-c1", BOND_JOIN: "join",
                   BOND_JOIN_JOIN: "join-join", BOND_BEAM: "beam"}


# ---------------------------------------------------------------------------
# the grid set

@dataclasses.dataclass(frozen=True)
class GridSet:
    """Balls and bonds of a grid set (numpy, read-only arrays, SI units).

    position (M,3), radius (M,), role (M,) [ROLE_NAMES], grid (M,) grid index k,
    node_of (M,) ball index of the node ball of the cross element a ball belongs to
    (a node ball points at itself; −1 for the tip balls shared by two nodes).
    bonds (B,2) i < j, bond_kind (B,) [BOND_KIND_NAMES], bond_s (B,) distance of the
    contact point x_c = x1 + (R1 + g/2) n from the nearer node centre along the rib (NaN
    for join bonds), pb_radius (B,) [Eq. 6 at bond_s; λ̄_j D_j/2 for join bonds; NaN for
    beamed], beam_b, beam_h (B,) [Eq. 6 with b, h; NaN for PB], bond_axis (B,3) unit
    in-plane rib direction signed from ball i towards ball j (join-join: the unit vector
    i → j, which lies in the plane).
    """
    position: np.ndarray
    radius: np.ndarray
    role: np.ndarray
    grid: np.ndarray
    node_of: np.ndarray
    bonds: np.ndarray
    bond_kind: np.ndarray
    bond_s: np.ndarray
    pb_radius: np.ndarray
    beam_b: np.ndarray
    beam_h: np.ndarray
    bond_axis: np.ndarray
    config: GridSetConfig

    @property
    def n_balls(self) -> int:
        return int(self.radius.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bonds.shape[0])

    @property
    def grid_z(self) -> np.ndarray:
        """z of each grid plane: c_z + k s_z."""
        return self.config.c[2] + self.config.s_z * np.arange(self.config.n_g)

    @property
    def mass(self) -> np.ndarray:
        """Ball mass 4/3 π R³ ρ_g (Table 1: overlap between grid balls not corrected)."""
        return 4.0 / 3.0 * np.pi * self.radius ** 3 * self.config.density

    def footprint(self):
        """(lo (2,), hi (2,)) in-plane rectangle that just contains every ball of a grid.

        All grids of a set share it. It touches the outer node, join or tip balls.
        """
        x0 = self.position[self.grid == 0, :2]
        r0 = self.radius[self.grid == 0, None]
        return (x0 - r0).min(axis=0), (x0 + r0).max(axis=0)

    def exclusion_contains(self, x, r) -> np.ndarray:
        """True where a sphere (x (K,3), r (K,)) intrudes into the exclusion region.

        Per grid the region is the slab |z − z_k| <= D_n/2, limited laterally to the
        footprint() rectangle when C_e = 0 and unlimited when C_e = 1. A sphere intrudes
        when its distance to the region is <= r (touching counts as intruding).
        """
        x = V.check_finite("x", x)
        if x.ndim != 2 or x.shape[1] != 3:
            raise V.ConfigError(f"x must have shape (K, 3); got {x.shape}")
        r = V.check_nonnegative("r", np.broadcast_to(np.asarray(r, float), x.shape[:1]))
        half = 0.5 * self.config.D_n
        dz = np.abs(x[:, None, 2] - self.grid_z[None, :]) - half          # (K, n_g)
        d2 = np.maximum(dz, 0.0) ** 2
        if self.config.lat_extent == 0:
            lo, hi = self.footprint()
            dxy = np.maximum(np.maximum(lo - x[:, :2], x[:, :2] - hi), 0.0)
            d2 = d2 + np.sum(dxy ** 2, axis=1)[:, None]
        return np.any(d2 <= r[:, None] ** 2, axis=1)

    def bounds(self):
        """(lo (3,), hi (3,)) of all balls including their radii."""
        return ((self.position - self.radius[:, None]).min(axis=0),
                (self.position + self.radius[:, None]).max(axis=0))

    def node_index(self, i, j, k=0) -> int:
        """Ball index of node (i, j) of grid k (lattice indices as in the module doc)."""
        cfg = self.config
        if not (0 <= i < cfg.n_x and 0 <= j < cfg.n_y and 0 <= k < cfg.n_g):
            raise V.ConfigError(f"node ({i}, {j}, grid {k}) outside the {{{cfg.n_x},{cfg.n_y}}} "
                                f"x {cfg.n_g} grid set")
        return k * (self.n_balls // cfg.n_g) + j * cfg.n_x + i


class _Builder:
    """Accumulates one grid (in-plane, relative to c) as flat python lists."""

    def __init__(self):
        self.pos, self.rad, self.role, self.node_of = [], [], [], []
        self.bi, self.bj, self.kind, self.s, self.axis = [], [], [], [], []

    def ball(self, xy, radius, role, node):
        self.pos.append(xy)
        self.rad.append(radius)
        self.role.append(role)
        self.node_of.append(node)
        return len(self.rad) - 1

    def bond(self, i, j, kind, s, axis):
        self.bi.append(i)
        self.bj.append(j)
        self.kind.append(kind)
        self.s.append(s)
        self.axis.append(axis)


def _directions(cfg):
    n = 6 if cfg.kind == BEAM_TRIAXIAL else 4
    ang = 2.0 * np.pi * np.arange(n) / n
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _lattice(cfg):
    """Node in-plane offsets from c and the neighbour of each node along each direction."""
    nx, ny, l = cfg.n_x, cfg.n_y, cfg.l_r
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))        # row-major: index j*nx + i
    i, j = i.ravel(), j.ravel()
    if cfg.kind == BEAM_TRIAXIAL:
        xy = np.stack([l * (i + 0.5 * (j % 2)), l * math.sqrt(3.0) / 2.0 * j], axis=1)
        odd = j % 2
        # (di, dj) for 0°, 60°, 120°, 180°, 240°, 300°; the row shift makes di depend on parity
        steps = [(1, 0), (odd, 1), (odd - 1, 1), (-1, 0), (odd - 1, -1), (odd, -1)]
    else:
        xy = np.stack([l * i, l * j], axis=1).astype(float)
        steps = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    nbr = np.full((nx * ny, len(steps)), -1)
    for d, (di, dj) in enumerate(steps):
        ii, jj = i + di, j + dj
        ok = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
        nbr[ok, d] = (jj * nx + ii)[ok]
    return xy, nbr


def _string_profile(cfg):
    """1D profile of one half rib beyond the node: (s, radius, role) arrays, tip last."""
    if cfg.kind == PB_BIAXIAL:
        h = pb_half_rib(cfg.D_n, cfg.l_r, cfg.kappa_r, cfg.n_c)
        n = cfg.n_c
        s = np.empty(2 * n)
        d = np.empty(2 * n)
        s[0::2], d[0::2] = h["s_c"], h["D_c"]             # c1, m1, c2, ..., c_nc, tip
        s[1::2], d[1::2] = h["s_m"], h["D_m"]
        role = np.tile([CORE, MID], n)
        s[-1] = 0.5 * cfg.l_r                             # s_m^(n_c) = l_r/2 up to round-off
        role[-1] = TIP
        return s, 0.5 * d, role
    _, _, s = beam_string(cfg.D_n, cfg.l_r, cfg.D_m)
    role = np.full(s.shape, STRING)
    role[-1] = TIP
    return s, np.full(s.shape, 0.5 * cfg.D_m), role


def _string_bonds(b, ids, s, rad, axis, pb, l_r):
    """Bonds along one string of ball ids (node first), s increasing.

    PB: each ball bonds to the next two, the node ball only to c1 (it does not reach m1);
    a node ball at the far end likewise bonds only to c1'. Beamed: consecutive balls.
    """
    last = len(ids) - 1
    far_node = b.role[ids[last]] == NODE
    for p in range(last):
        for q in ((p + 1, p + 2) if pb else (p + 1,)):
            if q > last or (pb and q == p + 2 and (p == 0 or (far_node and q == last))):
                continue
            g = (s[q] - s[p]) - rad[p] - rad[q]
            sc = s[p] + rad[p] + 0.5 * g                  # contact point, from the node at ids[0]
            sc = min(sc, l_r - sc)                         # from the nearer node (mirror about mid rib)
            if not pb:
                kind = BOND_BEAM
            elif p == 0 or (far_node and q == last):
                kind = BOND_NODE_C1
            else:
                kind = BOND_RIB
            b.bond(ids[p], ids[q], kind, sc, axis)


def _build_grid(cfg):
    b = _Builder()
    xy, nbr = _lattice(cfg)
    dirs = _directions(cfg)
    nd = len(dirs)
    pb = cfg.kind == PB_BIAXIAL
    prof_s, prof_r, prof_role = _string_profile(cfg)
    nodes = [b.ball(p, 0.5 * cfg.D_n, NODE, n) for n, p in enumerate(xy)]
    # first two rib balls (c1, m1) of each existing half rib, for the join bonds
    first_two = {}
    for n in range(len(nodes)):
        for d in range(nd):
            m = nbr[n, d]
            u = dirs[d]
            if m >= 0 and d < nd // 2:
                # internal rib n -> m: half rib, shared tip, mirrored half rib
                near = [b.ball(xy[n] + s * u, r, ro, n)
                        for s, r, ro in zip(prof_s[:-1], prof_r[:-1], prof_role[:-1])]
                tip = b.ball(xy[n] + prof_s[-1] * u, prof_r[-1], TIP, -1)
                far = [b.ball(xy[n] + (cfg.l_r - s) * u, r, ro, m)
                       for s, r, ro in zip(prof_s[-2::-1], prof_r[-2::-1], prof_role[-2::-1])]
                ids = [n] + near + [tip] + far + [m]
                s_line = np.concatenate([[0.0], prof_s, cfg.l_r - prof_s[-2::-1], [cfg.l_r]])
                r_line = np.concatenate([[0.5 * cfg.D_n], prof_r, prof_r[-2::-1], [0.5 * cfg.D_n]])
                _string_bonds(b, ids, s_line, r_line, u, pb, cfg.l_r)
                first_two[n, d] = near[:2]
                first_two[m, (d + nd // 2) % nd] = far[::-1][:2]
            elif m < 0 and cfg.tips == 1:
                # protruding half rib out to the tip ball at l_r/2
                ids = [n] + [b.ball(xy[n] + s * u, r, ro, n)
                             for s, r, ro in zip(prof_s, prof_r, prof_role)]
                _string_bonds(b, ids, np.concatenate([[0.0], prof_s]),
                              np.concatenate([[0.5 * cfg.D_n], prof_r]), u, pb, cfg.l_r)
                first_two[n, d] = ids[1:3]
    if pb:
        _add_join_balls(b, cfg, xy, dirs, first_two)
    return b


def _add_join_balls(b, cfg, xy, dirs, first_two):
    """Join balls [Eq. 5]: two per half rib at ±β; bonds to node, c1, m1 and across quadrants."""
    jg = join_geometry(cfg.D_n)
    rj = 0.5 * jg["D_j"]
    nd = len(dirs)
    for n in range(len(xy)):
        side = {}
        for d in range(nd):
            if (n, d) not in first_two:
                continue
            u = dirs[d]
            for sgn in (+1, -1):                           # +1: counter-clockwise side
                ang = math.atan2(u[1], u[0]) + sgn * jg["beta"]
                p = xy[n] + jg["radius"] * np.array([math.cos(ang), math.sin(ang)])
                j = b.ball(p, rj, JOIN, n)
                side[d, sgn] = j
                for k in [n] + list(first_two[n, d]):
                    b.bond(j, k, BOND_JOIN, np.nan, u)
        for d in range(nd):
            e = (d + 1) % nd                               # the half rib 90° counter-clockwise
            if (n, d) in first_two and (n, e) in first_two:
                i, j = side[d, +1], side[e, -1]
                b.bond(i, j, BOND_JOIN_JOIN, np.nan, None)


def generate_grid_set(cfg: GridSetConfig) -> GridSet:
    """Build the balls and bonds of the grid set described by cfg [§3.6, §4]."""
    if not isinstance(cfg, GridSetConfig):
        raise V.ConfigError(f"cfg must be a GridSetConfig; got {type(cfg).__name__}")
    b = _build_grid(cfg)
    m = len(b.rad)
    xy = np.asarray(b.pos, float).reshape(m, 2)
    c = np.asarray(cfg.c, float)
    k = np.arange(cfg.n_g)
    pos = np.concatenate([np.column_stack([xy, np.zeros(m)]) + c + [0.0, 0.0, kk * cfg.s_z]
                          for kk in k])
    off = np.repeat(k * m, len(b.bi))
    bi = np.tile(np.asarray(b.bi, int), cfg.n_g) + off
    bj = np.tile(np.asarray(b.bj, int), cfg.n_g) + off
    node_of = np.asarray(b.node_of, int)
    node_of = np.concatenate([np.where(node_of >= 0, node_of + kk * m, -1) for kk in k])
    radius = np.tile(np.asarray(b.rad, float), cfg.n_g)
    bonds = np.stack([np.minimum(bi, bj), np.maximum(bi, bj)], axis=1).reshape(-1, 2)
    kind = np.tile(np.asarray(b.kind, int), cfg.n_g)
    s = np.tile(np.asarray(b.s, float), cfg.n_g)

    # in-plane axis, signed from ball i towards ball j; join-join bonds use i -> j itself
    dx = pos[bonds[:, 1]] - pos[bonds[:, 0]]
    axis = np.array([[np.nan] * 2 if a is None else a for a in b.axis], float).reshape(-1, 2)
    axis = np.tile(axis, (cfg.n_g, 1))
    free = np.isnan(axis[:, 0])
    axis[free] = dx[free, :2] / np.linalg.norm(dx[free, :2], axis=1, keepdims=True)
    axis *= np.where(np.sum(axis * dx[:, :2], axis=1) < 0.0, -1.0, 1.0)[:, None]
    axis = np.column_stack([axis, np.zeros(len(axis))])

    nan = np.full(len(kind), np.nan)
    if cfg.kind == PB_BIAXIAL:
        pbr = pb_bond_radius(s, cfg.D_n, cfg.l_r, cfg.pb_rad_node, cfg.pb_rad_mid, cfg.pb_rmul_join)
        bb, bh = nan, nan.copy()
    else:
        pbr = nan
        bb, bh = beam_section(s, cfg.D_n, cfg.l_r, cfg.b_n, cfg.b_m, cfg.h_n, cfg.h_m)

    arrays = dict(position=pos, radius=radius, role=np.tile(np.asarray(b.role, int), cfg.n_g),
                  grid=np.repeat(k, m), node_of=node_of, bonds=bonds, bond_kind=kind, bond_s=s,
                  pb_radius=pbr, beam_b=bb, beam_h=bh, bond_axis=axis)
    for a in arrays.values():
        a.flags.writeable = False
    return GridSet(config=cfg, **arrays)
