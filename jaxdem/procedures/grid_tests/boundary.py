"""Clamps and loads of the calibration tests: junction and edge clamps, the SRT / MAT / ASM
set-ups (srt_setup, mat_setup, asm_setup), test_boundary (shared by the static and the dynamic
forms) and boundary_arrays (its masks as a grid scene's per-ball arrays)."""
from __future__ import annotations

import numpy as np

from jaxdem import validation as V
from jaxdem.grid import CORE, JOIN, MID, NODE, STRING, TIP, GridSet
from jaxdem.procedures.grid_tests.config import GridTestConfig

RIB_ROLES = (CORE, MID, TIP, STRING)


def _nodes(grid):
    return np.nonzero(grid.role == NODE)[0]


def junction_clamp(grid: GridSet, node: int, free_towards=()):
    """Balls of the cross element of `node`, except the rib balls of its half ribs pointing
    at the nodes in `free_towards` (those ribs are under test)."""
    x = grid.position
    mine = grid.node_of == node
    for other in free_towards:
        axis = x[other] - x[node]
        axis /= np.linalg.norm(axis)
        rel = x - x[node]
        along = rel @ axis
        perp = np.linalg.norm(rel - along[:, None] * axis, axis=1)
        on_rib = np.isin(grid.role, RIB_ROLES) & (along > 0) & (perp < 0.5 * grid.config.D_n)
        mine &= ~on_rib
    return mine


def edge_clamp(grid: GridSet, side: str):
    """Balls on or beyond one edge line of the node lattice (boundary ribs, outer tips),
    plus the node and join balls of the nodes on that edge."""
    x = grid.position
    nodes = _nodes(grid)
    tol = 0.5 * grid.config.D_n
    ax = 0 if side in ("left", "right") else 1
    lo, hi = x[nodes, ax].min(), x[nodes, ax].max()
    if side in ("left", "bottom"):
        beyond = x[:, ax] <= lo + tol
        edge_nodes = nodes[x[nodes, ax] <= lo + tol]
    else:
        beyond = x[:, ax] >= hi - tol
        edge_nodes = nodes[x[nodes, ax] >= hi - tol]
    junction = np.isin(grid.node_of, edge_nodes) & np.isin(grid.role, (NODE, JOIN))
    return beyond | junction


def _moving(mask, v):
    n = mask.shape[0]
    fixed = np.zeros((n, 6), bool)
    fixed[mask] = True
    presc = np.zeros((n, 6))
    presc[mask, 0] = v
    return fixed, presc


def srt_setup(grid: GridSet):
    """SRT clamps and gauge: (fixed mask (M,), moving mask (M,), gauge length 2 l_r)."""
    cfg = grid.config
    if cfg.n_x != 3 or cfg.n_y != 1 or cfg.n_g != 1:
        raise V.ConfigError("SRT needs a single {3,1} grid (n_x = 3, n_y = 1, n_g = 1); got "
                            f"{{{cfg.n_x},{cfg.n_y}}} x {cfg.n_g}")
    a, mid, b = grid.node_index(0, 0), grid.node_index(1, 0), grid.node_index(2, 0)
    gauge = float(np.linalg.norm(grid.position[b] - grid.position[a]))
    return junction_clamp(grid, a, (mid,)), junction_clamp(grid, b, (mid,)), gauge


def mat_setup(grid: GridSet):
    """MAT clamps and sizes: (left mask, right mask, clamp distance L, effective width W)."""
    cfg = grid.config
    left, right = edge_clamp(grid, "left"), edge_clamp(grid, "right")
    nodes = _nodes(grid)
    xs, ys = grid.position[nodes, 0], grid.position[nodes, 1]
    length = float(xs.max() - xs.min())
    rows = np.unique(np.round(ys, 9))
    pitch = float(np.min(np.diff(rows))) if len(rows) > 1 else cfg.l_r
    width = float(ys.max() - ys.min()) + pitch        # + half an aperture on each side
    return left, right, length, width


def asm_setup(grid: GridSet, radius, f_mag):
    """ASM clamp and loading: dict(clamp (M,) mask, loaded (K,) ball ids, arms (K,) their
    distance to the central node, applied (M,3) forces, right: the loaded ball on the +x rib,
    r: its arm, moment M = f_mag sum(arms))."""
    x = grid.position
    nodes = _nodes(grid)
    centre_xy = 0.5 * (x[nodes, :2].min(0) + x[nodes, :2].max(0))
    c = nodes[np.argmin(np.linalg.norm(x[nodes, :2] - centre_xy, axis=1))]
    clamp = edge_clamp(grid, "left") | edge_clamp(grid, "right") | edge_clamp(grid, "bottom") | \
        edge_clamp(grid, "top")
    # loaded balls: on each half rib of the central node, the rib ball nearest asm_radius
    rel = x - x[c]
    dist = np.linalg.norm(rel[:, :2], axis=1)
    rib = np.isin(grid.role, RIB_ROLES) & (grid.node_of == c)
    angles = np.round(np.degrees(np.arctan2(rel[:, 1], rel[:, 0])), 3)
    loaded, arms = [], []
    for ang in np.unique(angles[rib]):
        cand = np.nonzero(rib & (angles == ang))[0]
        k = cand[np.argmin(np.abs(dist[cand] - radius))]
        loaded.append(k)
        arms.append(dist[k])
    loaded = np.array(loaded)
    applied = np.zeros((len(x), 3))
    tangent = np.stack([-rel[loaded, 1], rel[loaded, 0]], 1) / dist[loaded, None]
    applied[loaded, :2] = f_mag * tangent
    right = loaded[np.argmax(rel[loaded, 0])]
    return dict(clamp=clamp, loaded=loaded, arms=np.array(arms), applied=applied,
                right=int(right), r=float(dist[right]), moment=float(f_mag * np.sum(arms)))


def test_boundary(grid: GridSet, test, tcfg: GridTestConfig):
    """The clamps and loads of one test, shared by the static and the differentiable dynamic
    forms (static.py, dynamic.py): dict(held (M,) mask of held balls, moving (M,) mask
    of the pulled clamp or None, gauge (m) or None, asm (asm_setup's dict) or None, info:
    the test's geometry as the summaries report it)."""
    if test in ("srt", "mat"):
        if test == "srt":
            held, moving, gauge = srt_setup(grid)
            info = dict(gauge_length_m=gauge)
        else:
            held, moving, gauge, width = mat_setup(grid)
            info = dict(clamp_distance_m=gauge, effective_width_m=width)
        return dict(held=held, moving=moving, gauge=gauge, asm=None, info=info)
    a = asm_setup(grid, tcfg.asm_radius, tcfg.asm_force)
    return dict(held=a["clamp"], moving=None, gauge=None, asm=a,
                info=dict(force_N=tcfg.asm_force, n_ribs=int(len(a["loaded"])),
                          radius_m=a["r"], moment_Nm=a["moment"]))


def boundary_arrays(grid: GridSet, test, tcfg: GridTestConfig, pull):
    """test_boundary(grid, test, tcfg) and its clamps and loads as the per-ball arrays of a
    grid scene: (bc, fixed (M, 6) bool: the held balls and the pulled clamp, prescribed
    (M, 6): pull(gauge) along x on the pulled clamp (SRT/MAT; zeros for the ASM), applied:
    the ASM's forces (M, 3), else None). pull: the clamp's x value (the dynamic form's
    velocity, the static form's displacement) from the test's gauge length."""
    bc = test_boundary(grid, test, tcfg)
    n = grid.n_balls
    fixed = np.zeros((n, 6), bool)
    prescribed = np.zeros((n, 6))
    applied = None
    if bc["moving"] is not None:
        fixed, prescribed = _moving(bc["moving"], pull(bc["gauge"]))
    else:
        applied = bc["asm"]["applied"]
    fixed[bc["held"]] = True
    return bc, fixed, prescribed, applied
