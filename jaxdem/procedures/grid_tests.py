"""Grid calibration tests (memo §2.2-2.4, docs/model.md §8): SRT, ASM and MAT on the grid alone.

Each builds a grid-only scene: the grid's bonds (parallel bond or beam) are the only
interaction, so no grain, wall or unbonded-contact kernel is traced. The grid parameters
that a calibration changes (E*, kappa*, bond radii; E, nu, b, h) are traced leaves of the
system's bond parameters.

* SRT: {3,1} cross elements with tips kept. The junctions at both ends of the two ribs
  along x are clamped (node, join balls and the half ribs that are not under test): the left
  clamp is fixed, the right one moves at a constant velocity along +x. Force = minus the sum
  of the x out-of-balance forces on the moving balls; strain = displacement / (2 l_r).
* ASM: the boundary of the grid is clamped; the ball nearest radius r on each half rib of the
  central junction carries a force F normal to its rib (in-plane, counter-clockwise), kept in
  its initial global direction. Run to static equilibrium; theta = atan(dy / r) from the ball
  on the +x rib; k_t = M / theta with M = n_ribs r F.
* MAT: left edge fixed, right edge moved along +x; k = F / delta, E' = k L / (D_n W) with L
  the distance between the clamps and W the clamped width plus half an aperture on each side.
"""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import GRID, make_spheres
from jaxdem.contacts.bonds import BeamParams, ParallelBondParams
from jaxdem.dynamics.step import average_ratio
from jaxdem.grid import (CORE, JOIN, MID, NODE, PB_BIAXIAL, STRING, TIP, GridSet, beam_section,
                         generate_grid_set, load_grid_config, pb_bond_radius)
from jaxdem.scene import BondInteraction, Scene, TimestepPolicy, make_system
from jaxdem.callbacks import Hooks
from jaxdem.simulate import ConvergenceError, Simulation

RIB_ROLES = (CORE, MID, TIP, STRING)


class GridTestError(ConvergenceError):
    """A grid test did not reach its strain or equilibrium within max_steps; `.sim` holds
    the state, `.path` where run_grid_test saved it."""

    def __init__(self, msg, sim=None, path=None):
        self.sim, self.path = sim, path
        super().__init__(msg + (f"; state saved to {path}" if path else ""))
TESTS = ("srt", "asm", "mat")


@dataclasses.dataclass(frozen=True)
class GridTestConfig:
    """Loading of the calibration tests (SI). Defaults: memo values where it gives them.

    velocity: clamp speed for SRT/MAT (m/s) [PROP: quasi-static, checked by halving it];
    max_strain: SRT/MAT extension reached (the memo reads the force at 1 %);
    asm_force: F per loaded rib (N); asm_radius: target radius of the loaded balls (m);
    equilibrium: average-ratio limit for ASM; beam_length: 'centre' (centre distance) or
    'radii' (R1 + R2) [PROP, docs/model.md §4]; samples: points on the recorded curve;
    memo_output, memo_value: the memo's value of one of the test's outputs (MEMO_OUTPUTS,
    SI units), marked on the test's figure ('' / 0: none).
    """
    velocity: float = 0.1
    max_strain: float = 0.012
    asm_force: float = 5.9
    asm_radius: float = 0.0127
    equilibrium: float = 1e-5
    max_steps: int = 2_000_000
    beam_length: str = "centre"
    samples: int = 48
    precision: str = "float64"
    memo_output: str = ""
    memo_value: float = 0.0

    def __post_init__(self):
        V.check_positive("velocity", self.velocity)
        V.check_range("max_strain", self.max_strain, 0.0, 0.2, lo_open=True)
        V.check_positive("asm_force", self.asm_force)
        V.check_positive("asm_radius", self.asm_radius)
        V.check_range("equilibrium", self.equilibrium, 0.0, 1.0, True, True)
        V.check_int("max_steps", self.max_steps, lo=1)
        V.check_choice("beam_length", self.beam_length, ("centre", "radii"))
        V.check_int("samples", self.samples, lo=4)
        V.check_choice("precision", self.precision, ("float32", "float64"))
        if self.memo_output:
            V.check_positive("memo_value", self.memo_value)


# the outputs of each test a memo target may name (GridTestConfig.memo_output)
MEMO_OUTPUTS = {"srt": ("force_at_1pct_N", "stiffness_N_per_m"),
                "mat": ("force_at_1pct_N", "stiffness_N_per_m", "effective_modulus_Pa"),
                "asm": ("stiffness_Nm_per_deg", "rotation_deg")}


def load_test_setup(path, test):
    """(GridSetConfig, GridTestConfig) for `test` from a grid TOML: the variant named like
    the test when the file has one, and the [tests.<test>] table (or [tests]) for loading."""
    V.check_choice("test", test, TESTS)
    from jaxdem import config as C
    raw = C.read_toml(path)
    p = C.Problems(path)
    variants = raw.get("variants", {})
    variant = test if isinstance(variants, dict) and test in variants else None
    grid_cfg = None
    with p.collect():                      # the grid part: the whole file, every variant
        grid_cfg = load_grid_config(path, variant)
    # [tests]: keys common to every test and a [tests.<test>] table per test; all three
    # tests' set-ups are checked, whichever is loaded
    tests = raw.get("tests", {})
    if not isinstance(tests, dict):
        p.add(f"tests must be a table ([tests]); got {C.describe(tests)}")
        tests = {}
    fields = [f.name for f in dataclasses.fields(GridTestConfig)]
    common = {}
    for k, v in tests.items():
        if k in TESTS:
            if not isinstance(v, dict):
                p.add(f"tests.{k} must be a table ([tests.{k}]); got {C.describe(v)}")
        elif k in fields:
            common[k] = v
        else:
            p.add(C.unknown(f"tests.{k}", v, k, fields + list(TESTS), "tests"))
    out = {}
    owns = {t: tests.get(t) if isinstance(tests.get(t), dict) else {} for t in TESTS}
    # a common key that every test's own table overrides is checked on its own (else a bad
    # value there would pass unseen)
    shadowed = {k: v for k, v in common.items() if all(k in owns[t] for t in TESTS)}
    if shadowed:
        C.from_table(GridTestConfig, shadowed, "tests", p, where={k: f"tests.{k}" for k in shadowed})
    for t in TESTS:
        own = owns[t]
        where = {**{k: f"tests.{k}" for k in common}, **{k: f"tests.{t}.{k}" for k in own}}
        out[t] = C.from_table(GridTestConfig, {**common, **own}, f"tests.{t}", p, where=where)
        memo = getattr(out[t], "memo_output", "")
        if memo and memo not in MEMO_OUTPUTS[t]:
            p.add(f"{where.get('memo_output', f'tests.{t}.memo_output')}: '{memo}' is not an "
                  f"output of the {t.upper()}; choose one of {', '.join(MEMO_OUTPUTS[t])}")
    p.raise_if_any()
    return grid_cfg, out[test]


# -- scene --------------------------------------------------------------------------------

# the calibration parameters of each bond law, by name (GridSetConfig fields)
PARAM_NAMES = {"pbond": ("emod", "krat", "pb_rad_node", "pb_rad_mid", "pb_rmul_join"),
               "beam": ("young", "poisson", "b_n", "b_m", "h_n", "h_m")}


def grid_param_values(grid: GridSet, dtype=jnp.float64):
    """The calibration parameters of a grid as a dict by name (PARAM_NAMES), from its config."""
    law = "pbond" if grid.config.kind == PB_BIAXIAL else "beam"
    return {k: jnp.asarray(getattr(grid.config, k), dtype) for k in PARAM_NAMES[law]}


def bond_params(grid: GridSet, length_mode="centre", dtype=jnp.float64, values=None):
    """Traced bond parameters of a grid (ParallelBondParams or BeamParams).

    values: None, the generator's per-bond arrays (GridSet.pb_radius, beam_b, beam_h); or a
    dict of the calibration parameters by name (PARAM_NAMES; traced, e.g. under jax.grad):
    E*, kappa* (or E, nu) go in directly and the per-bond radii (sections) are the same Eq. (6)
    profile as the generator's, in jax.numpy, of R_n, R_m, lambda_j (b_n, b_m, h_n, h_m)."""
    cfg = grid.config
    a = lambda v: jnp.asarray(v, dtype)
    if values is not None:
        law = "pbond" if cfg.kind == PB_BIAXIAL else "beam"
        if set(values) != set(PARAM_NAMES[law]):
            raise V.ConfigError(f"bond_params: values must name exactly {PARAM_NAMES[law]}; got "
                                f"{sorted(values)}")
        values = {k: a(v) for k, v in values.items()}
    if cfg.kind == PB_BIAXIAL:
        if values is None:
            return "pbond", ParallelBondParams(a(cfg.emod), a(cfg.krat), a(grid.pb_radius))
        radius = pb_bond_radius(grid.bond_s, cfg.D_n, cfg.l_r, values["pb_rad_node"],
                                values["pb_rad_mid"], values["pb_rmul_join"], xp=jnp)
        return "pbond", ParallelBondParams(values["emod"], values["krat"], a(radius))
    i, j = grid.bonds[:, 0], grid.bonds[:, 1]
    if length_mode == "centre":
        length = np.linalg.norm(grid.position[j] - grid.position[i], axis=1)
    else:
        length = grid.radius[i] + grid.radius[j]
    if values is None:
        return "beam", BeamParams(a(cfg.young), a(cfg.poisson), a(grid.beam_b), a(grid.beam_h),
                                  a(length))
    b, h = beam_section(grid.bond_s, cfg.D_n, cfg.l_r, values["b_n"], values["b_m"],
                        values["h_n"], values["h_m"], xp=jnp)
    return "beam", BeamParams(values["young"], values["poisson"], b, h, a(length))


GRID_BONDS = "grid"    # the name of a grid's bond interaction


def grid_system(grid: GridSet, fixed, prescribed, applied_force=None, length_mode="centre",
                dtype=jnp.float64, margin=0.05):
    cfg = grid.config
    bodies = make_spheres(grid.position, grid.radius, density=cfg.density, group=GRID,
                          damping=cfg.damp, fixed=fixed, prescribed=prescribed,
                          velocity=np.asarray(prescribed)[:, :3], applied_force=applied_force,
                          dtype=dtype)
    law, params = bond_params(grid, length_mode, dtype)
    lo, hi = grid.bounds()
    scene = Scene((), tuple(lo - margin), tuple(hi + margin), skin=0.5 * cfg.D_n,
                  timestep=TimestepPolicy("auto", dt_max=1e-4), local_damping=cfg.damp > 0,
                  bonds=(BondInteraction(GRID_BONDS, law),))
    # 'half': the grid is at rest until its load / clamp motion starts at t = 0 (bit-exact)
    system = make_system(scene, bodies, bonds={GRID_BONDS: grid.bonds.T},
                         bond_params={GRID_BONDS: params},
                         velocity_time="half")
    return scene, system


# -- clamps -------------------------------------------------------------------------------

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


# -- the tests ----------------------------------------------------------------------------

def _tension_run(grid, tcfg, fixed_mask, moving_mask, gauge, dtype, hooks=None):
    """Pull `moving_mask` along +x at tcfg.velocity (fixed_mask held); return the curve.
    hooks: the run's callbacks (jaxdem.callbacks.Hooks), told the fraction of t_end done."""
    hooks = Hooks() if hooks is None else hooks
    fixed, presc = _moving(moving_mask, tcfg.velocity)
    fixed[fixed_mask] = True
    scene, system = grid_system(grid, fixed, presc, length_mode=tcfg.beam_length, dtype=dtype)
    sim = Simulation(scene, system, chunk=512)
    x0 = np.asarray(grid.position)[moving_mask, 0].mean()
    strains, forces = [0.0], [0.0]
    t_end = tcfg.max_strain * gauge / tcfg.velocity
    dt_sample = t_end / tcfg.samples
    steps = 0
    while float(sim.system.time) < t_end:
        t_next = min(float(sim.system.time) + dt_sample, t_end)
        while float(sim.system.time) < t_next - 1e-15:
            k = max(1, int(np.ceil((t_next - float(sim.system.time)) / float(sim.system.dt))))
            hooks.fraction = float(sim.system.time) / t_end
            sim.run(min(k, 4096), callbacks=hooks)
            steps += min(k, 4096)
            if steps > tcfg.max_steps:
                raise GridTestError(f"the test did not reach its strain {tcfg.max_strain} within "
                                    f"max_steps = {tcfg.max_steps}", sim)
        s = sim.system
        x = np.asarray(s.bodies.position)[moving_mask, 0].mean()
        f = -float(np.sum(np.asarray(s.bodies.force)[moving_mask, 0]))
        strains.append((x - x0) / gauge)
        forces.append(f)
    return np.array(strains), np.array(forces), sim


def _at_one_percent(strain, force):
    return float(np.interp(0.01, strain, force))


def _linear_stiffness(strain, force, gauge, lo=0.002, hi=0.01):
    sel = (strain >= lo) & (strain <= hi)
    k = np.polyfit(strain[sel] * gauge, force[sel], 1)[0]
    return float(k)


def srt_setup(grid: GridSet):
    """SRT clamps and gauge: (fixed mask (M,), moving mask (M,), gauge length 2 l_r)."""
    cfg = grid.config
    if cfg.n_x != 3 or cfg.n_y != 1 or cfg.n_g != 1:
        raise V.ConfigError("SRT needs a single {3,1} grid (n_x = 3, n_y = 1, n_g = 1); got "
                            f"{{{cfg.n_x},{cfg.n_y}}} x {cfg.n_g}")
    a, mid, b = grid.node_index(0, 0), grid.node_index(1, 0), grid.node_index(2, 0)
    gauge = float(np.linalg.norm(grid.position[b] - grid.position[a]))
    return junction_clamp(grid, a, (mid,)), junction_clamp(grid, b, (mid,)), gauge


def srt(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, hooks=None):
    fixed_mask, moving_mask, gauge = srt_setup(grid)
    strain, force, sim = _tension_run(grid, tcfg, fixed_mask, moving_mask, gauge, dtype, hooks)
    out = dict(test="srt", gauge_length_m=gauge, force_at_1pct_N=_at_one_percent(strain, force),
               stiffness_N_per_m=_linear_stiffness(strain, force, gauge),
               strain=strain.tolist(), force_N=force.tolist())
    return out, sim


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


def mat(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, hooks=None):
    cfg = grid.config
    left, right, length, width = mat_setup(grid)
    strain, force, sim = _tension_run(grid, tcfg, left, right, length, dtype, hooks)
    k = _linear_stiffness(strain, force, length)
    out = dict(test="mat", clamp_distance_m=length, effective_width_m=width,
               stiffness_N_per_m=k, effective_modulus_Pa=k * length / (cfg.D_n * width),
               force_at_1pct_N=_at_one_percent(strain, force), strain=strain.tolist(),
               force_N=force.tolist())
    return out, sim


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
    forms (grid_statics, grid_dynamic): dict(held (M,) mask of held balls, moving (M,) mask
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


def asm(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, force=None, hooks=None):
    f_mag = tcfg.asm_force if force is None else force
    x = grid.position
    a = asm_setup(grid, tcfg.asm_radius, f_mag)
    clamp, loaded, applied = a["clamp"], a["loaded"], a["applied"]
    fixed = np.zeros((len(x), 6), bool)
    fixed[clamp] = True
    scene, system = grid_system(grid, fixed, np.zeros((len(x), 6)), applied,
                                length_mode=tcfg.beam_length, dtype=dtype)
    sim = Simulation(scene, system, chunk=512)
    try:
        steps = sim.run_until(lambda s: average_ratio(s) < tcfg.equilibrium, tcfg.max_steps,
                              every=4000, name=f"static equilibrium (average ratio < {tcfg.equilibrium})",
                              callbacks=Hooks() if hooks is None else hooks)
    except ConvergenceError as exc:
        raise GridTestError(str(exc), sim) from None
    right, r, moment = a["right"], a["r"], a["moment"]
    dy = float(np.asarray(sim.system.bodies.position)[right, 1] - x[right, 1])
    theta = float(np.degrees(np.arctan(dy / r)))
    out = dict(test="asm", force_N=f_mag, n_ribs=int(len(loaded)), radius_m=r,
               moment_Nm=moment, rotation_deg=theta, stiffness_Nm_per_deg=moment / theta,
               steps=int(steps), equilibrium_ratio=float(average_ratio(sim.system)))
    return out, sim


RUNNERS = dict(srt=srt, asm=asm, mat=mat)


def run_grid_test(path, test, out_dir=None, callbacks=None, **overrides):
    """Run one calibration test from a grid TOML; write summary.json and figures to out_dir.
    callbacks: host functions called between chunks and at the end (jaxdem.callbacks)."""
    grid_cfg, tcfg = load_test_setup(path, test)
    if overrides:
        tcfg = dataclasses.replace(tcfg, **overrides)
    from jaxdem.procedures import quasistatic as QS     # too fast to be quasi-static: warn/refuse
    qs_warnings = QS.check_grid_test(test, grid_cfg, tcfg, say=test.upper())
    dtype = jnp.float64 if tcfg.precision == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    t0 = time.time()
    if out_dir:                  # before the test: an unwritable folder must not lose a run
        from jaxdem.io.atomic import check_writable
        check_writable(out_dir)
    grid = generate_grid_set(grid_cfg)
    hooks = Hooks(callbacks, label=test.upper())
    try:
        out, sim = RUNNERS[test](grid, tcfg, dtype, hooks=hooks)
        hooks.end(sim)
    except GridTestError as exc:
        if not (out_dir and exc.sim is not None):
            raise
        from jaxdem.io.atomic import atomic_path
        path = os.path.join(out_dir, "failed_state.h5")
        with atomic_path(path) as tmp:
            exc.sim.save(tmp, attrs=dict(kind="grid-test-failed", test=test))
        raise GridTestError(str(exc), path=path) from None
    finally:
        hooks.close()
    out.update(config=str(path), grid_kind=int(grid_cfg.kind), n_balls=grid.n_balls,
               n_bonds=grid.n_bonds, beam_length=tcfg.beam_length, steps_total=int(sim.system.step),
               grid_strain_energy_J=float(sim.system.bond_strain), run_time_s=time.time() - t0,
               setup=dataclasses.asdict(tcfg))
    out["warnings"] = qs_warnings
    if out_dir:
        from jaxdem.io.atomic import write_json
        out["figures"] = write_figures(out, grid, sim, out_dir, tcfg)
        write_json(os.path.join(out_dir, "summary.json"), out)
    return out


def _mark_memo(ax, out, tcfg):
    """The memo's target on a force-extension curve: the force at 1 %, or the line of the
    target stiffness (an effective modulus drawn as the stiffness it gives, E' being
    proportional to the stiffness)."""
    if tcfg is None or not tcfg.memo_output:
        return
    key, value = tcfg.memo_output, tcfg.memo_value
    if key == "force_at_1pct_N":
        ax.plot([1.0], [value], "r*", ms=12, label=f"memo: {value:g} N at 1 %")
    else:
        k = value if key == "stiffness_N_per_m" else \
            value * out["stiffness_N_per_m"] / out["effective_modulus_Pa"]
        length = out.get("gauge_length_m", out.get("clamp_distance_m"))
        e = np.linspace(0.0, float(np.max(out["strain"])), 2)
        text = (f"k = {value:.4g} N/m" if key == "stiffness_N_per_m"
                else f"E' = {value / 1e6:.4g} MPa")
        ax.plot(100 * e, k * e * length, "r--", lw=1, label=f"memo: {text}")
    ax.legend(fontsize=8)


def write_figures(out, grid, sim, out_dir, tcfg=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    if out["test"] in ("srt", "mat"):
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(100 * np.asarray(out["strain"]), out["force_N"], "-o", ms=3, label="jaxdem")
        ax.axvline(1.0, color="0.7", lw=0.8)
        _mark_memo(ax, out, tcfg)
        ax.set_xlabel("extension (%)")
        ax.set_ylabel("force (N)")
        ax.set_title(f"{out['test'].upper()}: {out['force_at_1pct_N']:.1f} N at 1 %")
        paths.append(_save(fig, os.path.join(out_dir, f"{out['test']}_curve.png")))
    x0 = np.asarray(grid.position)
    x1 = np.asarray(sim.system.bodies.position)
    disp = np.linalg.norm(x1 - x0, axis=1)
    fig, ax = plt.subplots(figsize=(6, 5))
    sc = ax.scatter(x1[:, 0], x1[:, 1], s=(2e3 * np.asarray(grid.radius)) ** 2, c=disp * 1e3,
                    cmap="viridis")
    fig.colorbar(sc, ax=ax, label="displacement (mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    title = f"{out['test'].upper()}: deformed grid"
    if out["test"] == "asm":
        title += f", k_t {out['stiffness_Nm_per_deg']:.3g} Nm/deg"
        if tcfg is not None and tcfg.memo_output:
            title += f" (memo: {tcfg.memo_output} {tcfg.memo_value:g})"
    ax.set_title(title)
    paths.append(_save(fig, os.path.join(out_dir, f"{out['test']}_grid.png")))
    return paths


def _save(fig, path):
    import matplotlib.pyplot as plt

    from jaxdem.io.atomic import save_figure
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
