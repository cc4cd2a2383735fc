"""Triaxial test of a genesis material: wetting, seating, strain-controlled load-unload stages
[docs/model.md §7; SRC ct.fis `ctSeatingPhase, ctLoadingPhase, _ctPerformStage`; memo §3].

Procedure, per specimen (a batch of specimens runs as one vmapped program):
1. wet (only if the suction psi > 0): every grain pair within the gap g_m becomes a wet
   bridge (`make_wet`); contacts formed later stay dry; bridges rupture beyond g_r.
2. seat: every servo at the confinement P_c until each is within eps_P of P_c and the
   average ratio is below `seat_aratio`; then the strains are zeroed.
3. stages: the axial platens are strain-controlled (`dynamics/controllers/platens.py`) at
   the strain rate, each stage ending on its target axial strain; the lateral walls (or the
   cylinder) stay under servo at P_c. A load-unload cycle at strain c is the two stages (-c, +c).

Confinement, suction, strain rate and cycle strain are traced per member (`TestMember`), so
an ensemble over them is one compiled program. Wall-based quantities come from the walls
(current areas and lengths); measurement-based ones from the three spheres of the material
(stress: Love formula; strain: least-squares displacement gradient of the grains whose
centre lay in the sphere at the start of loading [PROP: equal to the integrated symmetric
velocity gradient of docs/model.md §6.3 to first order in strain, i.e. within 1 % at 1 %]).
Records are tension positive (as docs/model.md §0); the response analysis and the summary use
compression-positive strains and stresses (geomechanics convention).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from functools import lru_cache
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.contacts.hill import WET
from jaxdem.bodies.vessel import (BOX, direction_lengths, n_directions, stress_invariants,
                                  vessel_kind, vessel_volume, wall_stress)
from jaxdem.dynamics.controllers import control_strain, servo_error, strain_landed
from jaxdem.dynamics.forces import contact_forces
from jaxdem.dynamics.step import average_ratio
from jaxdem.dynamics.timestep import scale_group_mass
from jaxdem.measure import measure_regions, vessel_regions
from jaxdem.measure.response import (cycle_branches, dilation_onset, resilient_modulus,
                                     to_zero_deviator)
from jaxdem.procedures.driver import PhaseDriver
from jaxdem.procedures.moisture import check_wet, make_wet
from jaxdem.procedures import quasistatic as QS
from jaxdem.simulate import ConvergenceError, Simulation, batched_criterion


class TriaxialError(ConvergenceError):
    """A triaxial phase did not converge within n_lim; `.path` is the saved state."""

    def __init__(self, msg, path=None):
        super().__init__(msg + (f"; state saved to {path}" if path else ""))
        self.path = path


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


def axial_direction(walls) -> int:
    """The servo direction of the specimen axis: z of the box (2), z of the cylinder (1)."""
    return n_directions(walls) - 1


# -- pure per-member state changes --------------------------------------------------------

def scale_grid_mass(s, factor):
    """[PROP] the grid balls' mass and inertia times `factor` (the grains keep theirs)."""
    from jaxdem.bodies import GRID
    return scale_group_mass(s, GRID, factor)


def _seat(s, pc, rate, factor):
    """All servos on at P_c, no strain control; the servo speed limit from the platen speed."""
    c, p = s.control["servo"], s.control["platens"]
    v_lim = factor * 0.5 * rate * jnp.max(p.length0)
    c = c.replace(target=jnp.full_like(c.target, pc), active=jnp.ones_like(c.active),
                  gain=jnp.zeros_like(c.gain), v_lim=v_lim.astype(c.v_lim.dtype))
    p = p.replace(strain_on=jnp.zeros_like(p.strain_on), rate=rate.astype(p.rate.dtype))
    return s.replace(control={**s.control, "servo": c, "platens": p})


def _zero_strains(s):
    """Reference lengths = the current ones (docs/model.md §7: strains zeroed before loading)."""
    p = s.control["platens"]
    p = p.replace(length0=direction_lengths(s.walls).astype(p.length0.dtype))
    return s.replace(control={**s.control, "platens": p})


def _load(s, schedule, tol, axis):
    """Strains zeroed; the axial platens strain-controlled through the schedule of target
    strains (tension +), landing within tol; the lateral servos stay on at P_c."""
    s = _zero_strains(s)
    c, p = s.control["servo"], s.control["platens"]
    on = jnp.arange(c.active.shape[0]) == axis
    dt = p.strain_target.dtype
    p = p.replace(strain_on=on, schedule=schedule.astype(dt),
                  stage=jnp.zeros_like(p.stage), step_stage=jnp.zeros_like(p.stage),
                  strain_target=jnp.where(on, schedule[0], 0.0).astype(dt),
                  strain_tol=tol.astype(p.strain_tol.dtype))
    return s.replace(control={**s.control, "servo": c.replace(active=~on), "platens": p})


@lru_cache(maxsize=None)
def seat_criterion(tol_pressure, aratio):
    return lambda s: (servo_error(s) <= tol_pressure) & (average_ratio(s) <= aratio)


def finished(s):
    """The last stage of the schedule has landed."""
    p = s.control["platens"]
    return (p.stage == p.schedule.shape[0] - 1) & strain_landed(p, s.walls)


def record_stage(s):
    """The stage a record belongs to: the loading stage its step ran in, -1 before loading."""
    p = s.control["platens"]
    return jnp.where(jnp.any(p.strain_on), p.step_stage, -1)


def wall_response(s):
    """Wall-based (sigma_a, sigma_r, sigma_d, eps_a, eps_r, eps_v), tension positive
    (docs/model.md §7: eps_v = eps_a + 2 eps_r)."""
    sa, sr, _, sd = stress_invariants(wall_stress(s.walls))
    eps = control_strain(s)
    eps_a = eps[axial_direction(s.walls)]
    eps_r = 0.5 * (eps[0] + eps[1]) if vessel_kind(s.walls) == BOX else eps[0]
    return dict(sigma_a=sa, sigma_r=sr, sigma_d=sd, eps_a=eps_a, eps_r=eps_r,
                eps_v=eps_a + 2.0 * eps_r)


def trace_record(s):
    """The light per-step record (wall-based response; the peak of a cycle is a step)."""
    return dict(step=s.step, time=s.time, stage=record_stage(s), servo_error=servo_error(s),
                **wall_response(s))


# -- measurement --------------------------------------------------------------------------

def displacement_strain(x, x0, regions):
    """(K,3,3) small strain (tension +) of each region: the symmetric part of the least-
    squares displacement gradient of the bodies whose reference centre x0 lies inside."""
    d = jnp.linalg.norm(x0[None] - regions.center[:, None], axis=-1)
    w = (d < regions.radius[:, None]).astype(x.dtype)                 # (K,N)
    nw = jnp.maximum(jnp.sum(w, 1), 1.0)
    xm = jnp.einsum("kn,na->ka", w, x0) / nw[:, None]
    u = x - x0
    um = jnp.einsum("kn,na->ka", w, u) / nw[:, None]
    dx = x0[None] - xm[:, None]                                        # (K,N,3)
    du = u[None] - um[:, None]
    a = jnp.einsum("kn,kna,knb->kab", w, dx, dx)
    b = jnp.einsum("kn,kna,knb->kab", w, du, dx)
    grad = jnp.linalg.solve(a, jnp.swapaxes(b, -1, -2))               # (dx^T dx)^-1 dx^T du
    grad = jnp.swapaxes(grad, -1, -2)                                  # du_a / dx_b
    return 0.5 * (grad + jnp.swapaxes(grad, -1, -2))


@lru_cache(maxsize=None)
def _monitor(scene):
    def one(s, x0, regions):
        m = measure_regions(scene, s, regions)
        hill = contact_forces(scene, s)[0]
        wet = jnp.sum(hill.valid & (s.pairs[0].history.moisture == WET))
        fmax = jnp.max(jnp.where(hill.valid, jnp.linalg.norm(hill.force, axis=-1), 0.0))
        return dict(step=s.step, time=s.time, stage=record_stage(s), **wall_response(s),
                    volume=vessel_volume(s.walls), servo_error=servo_error(s),
                    aratio=average_ratio(s), meas_stress=jnp.mean(m.stress, 0),
                    meas_strain=jnp.mean(displacement_strain(s.bodies.position, x0, regions), 0),
                    porosity=jnp.mean(m.porosity), coordination=jnp.mean(m.coordination),
                    wet_bridges=wet, max_force=fmax, grid_strain=s.bond_strain,
                    kinetic=s.energy.kinetic, dt=s.dt)
    return jax.jit(jax.vmap(one))


# -- the driver ---------------------------------------------------------------------------

PHASES = ("wet", "seat", "load")


class Triaxial(PhaseDriver):
    """Host driver of a triaxial test on a batch of specimens of one material.

    scene, systems: the material's scene (dry or wet as the test needs) and stacked
    member systems. Every step's wall-based response is kept (`trace()`); the full records
    with the measurement spheres are taken every `record_every` steps of loading (every
    `check_every` while seating). All stages run in the one 'load' phase, each member
    advancing through its own schedule on the device. `checkpoint`: an HDF5 path written at
    each phase change and every `checkpoint_every` steps; `restore(path)` continues from it."""

    def __init__(self, test: TestConfig, scene, systems, members=None, progress=True,
                 checkpoint=None, checkpoint_every=None, name="triaxial", capacity=4.0,
                 pair_capacity=1.25, regions=None):
        """regions: the measurement spheres (one Regions for every member), by default those
        of each specimen's vessel at the start of the test. pair_capacity: slots per pair
        of each compacted list (every slot costs a contact-law evaluation per step; a
        small-strain test changes its pairs little, and a list that outgrows it is grown,
        never truncated; benchmarks/triaxial_padding.py measures the choice)."""
        self.test, self.scene, self.name = test, scene, name
        self.members = [default_test_member(test)] if members is None else list(members)
        n = len(self.members)
        if systems.dt.shape[0] != n:
            raise V.ConfigError(f"triaxial: {systems.dt.shape[0]} systems for {n} members")
        for k, m in enumerate(self.members):
            V.check_range(f"member {k}: confinement", m.confinement, lo=0.0, lo_open=True)
            V.check_nonnegative(f"member {k}: suction", m.suction)
            V.check_range(f"member {k}: strain_rate", m.strain_rate, lo=0.0, lo_open=True)
            V.check_range(f"member {k}: cycle_strain", m.cycle_strain, 0.0, 0.2, lo_open=True)
        QS.check_triaxial(test, self.members, QS.grain_properties(systems))   # refusals only
        first = jax.tree_util.tree_map(lambda a: a[0], systems)
        if any(m.suction > 0 for m in self.members):
            check_wet(first, scene, max(m.suction for m in self.members), test.wet_gap)
        self.progress, self.checkpoint, self.checkpoint_every = progress, checkpoint, checkpoint_every
        batched = n > 1
        if test.grid_density_scale != 1.0:
            systems = scale_grid_mass(systems, test.grid_density_scale)
        state = systems if batched else jax.tree_util.tree_map(lambda a: a[0], systems)
        missing = [n for n in ("servo", "platens") if n not in scene.controls]
        if missing:
            raise V.ConfigError(f"scene.controls: a triaxial test needs the controllers "
                                f"{missing} (the scene lists {list(scene.controls)})")
        # a schedule of S stages: the platens' schedule leaf takes that shape from the start
        schedule = jnp.zeros(systems.control["platens"].schedule.shape[:1] + (len(test.stages),),
                             systems.dt.dtype)
        platens = state.control["platens"].replace(schedule=schedule if batched else schedule[0])
        state = state.replace(control={**state.control, "platens": platens})
        self.sim = Simulation(scene, state, batched=batched, record=trace_record,
                              chunk=max(test.check_every, test.record_every),
                              capacity_multiplier=capacity, pair_multiplier=pair_capacity,
                              relist=True)
        self.axis = axial_direction(first.walls)
        self.regions = self._regions() if regions is None else jax.tree_util.tree_map(
            lambda a: jnp.stack([a] * n), regions)
        self.x0 = self.sim.systems.bodies.position
        self.monitor = _monitor(scene)
        self.traces = []
        self._start_phases()

    phases = PHASES

    def _regions(self):
        """The spheres of each specimen's vessel at the start of the test."""
        from jaxdem.bodies.vessel import vessel_bounds
        regs = []
        for k in range(len(self.members)):
            w = jax.tree_util.tree_map(lambda a: a[k], self.sim.systems.walls)
            regs.append(vessel_regions(*vessel_bounds(w), dtype=self.sim.systems.dt.dtype))
        return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *regs)

    def _per_member(self, field):
        return jnp.asarray([getattr(m, field) for m in self.members], self.sim.systems.dt.dtype)

    def schedule(self):
        """(members, S) cumulative axial target strains (tension +) and (members,) landing
        tolerances: tol_strain of the smallest stage increment."""
        mult = np.cumsum(self.test.stages)
        c = np.asarray([m.cycle_strain for m in self.members])
        tol = self.test.tol_strain * np.min(np.abs(self.test.stages)) * c
        return mult[None, :] * c[:, None], tol

    def path_done(self, member=0):
        """Fraction of the loading schedule's strain path (sum of |stage increments|) done."""
        s = jax.tree_util.tree_map(lambda a: a[member], self.sim.systems)
        sched = np.asarray(s.control["platens"].schedule)
        steps = np.abs(np.diff(np.concatenate([[0.0], sched])))
        k = int(s.control["platens"].stage)
        eps = float(control_strain(s)[self.axis])
        start = 0.0 if k == 0 else sched[k - 1]
        part = min(abs(eps - start), steps[k])
        return float((steps[:k].sum() + part) / steps.sum())

    def _record(self):
        row = jax.tree_util.tree_map(np.asarray, self.monitor(self.sim.systems, self.x0, self.regions))
        row["phase"] = np.full(row["step"].shape, self.phase, np.int32)
        self.history.append(row)
        return row

    def trace(self):
        """The per-step wall-based response: dict of (steps, members)."""
        if not self.traces:
            return {}
        return {k: np.concatenate([t[k] for t in self.traces]) for k in self.traces[0]}

    def _advance(self, n):
        out = self.sim.run(n, callbacks=self.hooks)
        if out is not None:          # (steps, members) either way
            self.traces.append(out)

    def _say(self, row, name, force=False):
        if not self.progress:
            return
        now = time.time()
        if not force and now - getattr(self, "_last", 0.0) < 3.0:
            return
        self._last = now
        # loading: the fraction of member 0's strain path walked so far
        self._show(f"stage {int(row['stage'].min())}, eps_a {-row['eps_a'].mean() * 100:.4f} %, "
                   f"q {-row['sigma_d'].mean() / 1e3:.2f} kPa, "
                   f"P_r {-row['sigma_r'].mean() / 1e3:.2f} kPa, servo err {row['servo_error'].max():.3g}, "
                   f"aratio {row['aratio'].max():.3g}, wet {int(row['wet_bridges'].max())}, "
                   f"rebuilds {self.sim.rebuilds}", self.path_done() if name == "load" else None)

    def _enter(self, name):
        t = self.test
        if name == "wet":
            if any(m.suction > 0 for m in self.members):
                make_wet(self.sim, self._per_member("suction"), t.wet_gap)
        elif name == "seat":
            f = t.v_lim_factor
            self.sim.apply(lambda s, pc, r: _seat(s, pc, r, f), self._per_member("confinement"),
                           self._per_member("strain_rate"))
        else:
            sched, tol = self.schedule()
            dt = self.sim.systems.dt.dtype
            ax = self.axis
            self.sim.apply(lambda s, e, tl: _load(s, e, tl, ax), jnp.asarray(sched, dt),
                           jnp.asarray(tol, dt))
            self.x0 = self.sim.systems.bodies.position

    def _criterion(self, name):
        if name == "wet":
            return None
        crit = (batched_criterion(seat_criterion(self.test.tol_pressure, self.test.seat_aratio))
                if name == "seat" else batched_criterion(finished))
        return lambda: np.asarray(crit(self.sim.systems))

    fingerprint = None      # set by run_triaxial: what made this test (saved with its state)

    def save(self, path):
        """The whole driver state, atomically (the previous file stays until this is whole)."""
        from jaxdem.io.atomic import atomic_path
        from jaxdem.io.hdf5 import save_records, save_tree
        attrs = dict(kind="triaxial-checkpoint", members=[dataclasses.asdict(m) for m in self.members],
                     unconverged=self._unconverged, fingerprint=self.fingerprint or {},
                     **self._position())
        with atomic_path(path) as tmp:
            self.sim.save(tmp, attrs=attrs)
            save_tree(tmp, self.x0, "x0")
            if self.history:
                save_records(tmp, self.records())
            if self.traces:
                save_records(tmp, self.trace(), group="trace")

    def restore(self, path):
        """Continue from a checkpoint written by `save` (same test, scene and members)."""
        from jaxdem.io.hdf5 import load_attrs, load_tree
        # the saved pair lists and x_ref stay valid (the skin guard is relative to x_ref), and
        # keeping them, not a rebuilt list in another order, makes the resumed run bit-exact
        self.sim.adopt(load_tree(path, self.sim.systems, "system", kind="triaxial-checkpoint"))
        self.x0 = load_tree(path, self.x0, "x0")
        attrs = load_attrs(path, "system", kind="triaxial-checkpoint")
        self._restore_position(attrs)
        self._unconverged.extend(json.loads(attrs.get("unconverged", "[]")))
        self.history = self._load_history(path)
        trace = self._load_group(path, "trace")
        self.traces = [trace] if trace else []
        return self

    # -- the phases (driver.PhaseDriver runs them) -------------------------------------
    @property
    def n_lim(self):
        return self.test.n_lim

    def _chunk(self, name):
        return self.test.check_every if name == "seat" else self.test.record_every

    def _limit(self, name):
        return min(self.test.seat_n_lim, self.test.n_lim) if name == "seat" else self.test.n_lim

    def _accept(self, name, row):
        """Seating may end unconverged in the average ratio, never off the confinement."""
        ok = name == "seat" and bool(np.all(row["servo_error"] <= self.test.tol_pressure))
        if ok and self.progress:
            print(f"[{self.name}] seating: average ratio {np.max(row['aratio']):.3g} still above "
                  f"{self.test.seat_aratio} after {self.test.seat_n_lim} steps; loading anyway",
                  flush=True)
        return ok

    def _failure(self, name, row, path):
        return TriaxialError(f"triaxial phase '{name}' did not converge within n_lim = "
                             f"{self.test.n_lim} steps (servo error {row['servo_error'].max():.3g}, "
                             f"aratio {row['aratio'].max():.3g}, axial strain "
                             f"{-row['eps_a'].mean():.4g})", path)


# -- analysis -----------------------------------------------------------------------------

def _member(tree, member):
    return {k: (np.asarray(v)[:, member] if np.ndim(v) > 1 else np.asarray(v)) for k, v in tree.items()}


def _increasing(x, *ys):
    """Keep the points where x strictly increases (steps that did not move are dropped)."""
    keep = np.concatenate([[True], np.diff(np.maximum.accumulate(x)) > 0]) & (x >= np.maximum.accumulate(x))
    return (x[keep],) + tuple(y[keep] for y in ys)


def analyse(trace, rec, member=0):
    """Response of one member (compression positive). Wall-based, from the per-step trace:
    resilient modulus (secant and slope over the unload branch from the peak to zero
    deviator; the secant also over the whole unload stage), deviator stress at the peak
    strain, dilation onset. Measurement-based MR from the records (spheres' stress, grains'
    displacement-gradient strain; the last loading record stands for the peak). Porosity and
    wet bridges from the first loading record. The first two stages form the cycle.

    Essential, so a ConfigError if they cannot be computed (without them the test has no
    result): the cycle split, porosity and confinement, the peak strain and deviator, and
    the wall-based MR secant (`resilient_modulus_Pa`, the headline number). Optional, so
    reported unavailable, never raised: the slope fit, the whole-stage secant, the
    measurement-based MR (from the coarser records, every record_every steps: its unload
    branch may reach zero deviator within a record or two) and the dilation onset (also when
    not reached). Unavailable means the value None and a `<key>_unavailable` entry with the
    reason (jaxdem.measure.response). The dict is strict JSON: no nan or inf."""
    from jaxdem.measure.response import json_safe, mark_unavailable
    tr, r = _member(trace, member), _member(rec, member)
    on = tr["stage"] >= 0
    load, unload = cycle_branches(tr["stage"][on])
    eps_a, q, eps_v = -tr["eps_a"][on], -tr["sigma_d"][on], -tr["eps_v"][on]
    try:
        mr = resilient_modulus(*to_zero_deviator(eps_a[unload], q[unload]))
    except V.ConfigError as exc:
        raise V.ConfigError(f"analyse (member {member}): the wall-based resilient modulus, the "
                            f"test's result, cannot be computed from the per-step trace: {exc}") from exc
    ron = r["stage"] >= 0
    first = np.nonzero(ron)[0][0]
    peak = np.nonzero(on)[0][load][-1]
    out = dict(
        porosity=float(r["porosity"][first]),
        confinement_Pa=float(-r["sigma_r"][first]),
        peak_axial_strain=float(eps_a[load][-1]),
        deviator_at_peak_Pa=float(q[load][-1]),
        lateral_stress_at_peak_Pa=float(-tr["sigma_r"][peak]),
        max_servo_error_loading=float(np.max(tr["servo_error"][on])),
        resilient_modulus_Pa=float(mr.secant), resilient_modulus_slope_Pa=float(mr.slope))
    if "slope" in mr.unavailable:
        mark_unavailable(out, "resilient_modulus_slope_Pa", mr.unavailable["slope"])
    out["resilient_modulus"] = mr.to_dict()

    def optional(keys, compute, what):
        """out[keys] = compute(), or each marked unavailable with the ConfigError's reason."""
        try:
            out.update(zip(keys, compute()))
        except V.ConfigError as exc:
            for k in keys:
                mark_unavailable(out, k, f"{what}: {exc}")

    optional(["resilient_modulus_whole_stage_Pa"],
             lambda: [resilient_modulus(eps_a[unload], q[unload]).secant],
             "wall-based unload stage")

    def measured():
        _, runload = cycle_branches(r["stage"][ron])
        ms, me = r["meas_stress"][ron], r["meas_strain"][ron]
        q_meas = -(ms[:, 2, 2] - 0.5 * (ms[:, 0, 0] + ms[:, 1, 1]))
        m = resilient_modulus(*to_zero_deviator(-me[runload, 2, 2], q_meas[runload]))
        return [m.secant, m.to_dict()]
    optional(["resilient_modulus_measured_Pa", "resilient_modulus_measured"], measured,
             "measurement-based unload branch of the records (peak record to zero deviator)")

    e_load, v_load = _increasing(eps_a[load], eps_v[load])
    window = max(5, 2 * (len(e_load) // 100) + 1)       # ~2 % of the branch, odd
    optional(["dilation"], lambda: [dilation_onset(e_load, v_load, window=window)],
             "wall-based loading branch")
    dil = out.pop("dilation")
    if dil is None:                      # could not be computed: both keys unavailable
        why = out.pop("dilation_unavailable")
        for k in ("dilation_onset_strain", "dilation_reached"):
            mark_unavailable(out, k, why)
    else:
        out["dilation_onset_strain"] = float(dil.strain)
        out["dilation_reached"] = bool(dil.reached)
        if not dil.reached:              # a result, not a failure; still no onset strain
            mark_unavailable(out, "dilation_onset_strain", dil.unavailable["strain"])
    out.update(
        volumetric_strain_at_peak=float(eps_v[load][-1]),
        wet_bridges_start=int(r["wet_bridges"][first]),
        wet_bridges_end=int(r["wet_bridges"][-1]),
        steps=int(tr["step"][-1]), loading_steps=int(on.sum()))
    for k, v in list(out.items()):      # strict JSON: a stray nan/inf is unavailable too
        if isinstance(v, float) and not np.isfinite(v):
            mark_unavailable(out, k, f"not finite ({v!r})")
    return json_safe(out)


# -- running a config ---------------------------------------------------------------------

def scene_for_test(scene, wet: bool):
    """The material's scene with the grain-grain hill law wet or dry (the suction branch is
    traced only when some member is wet)."""
    inter = list(scene.interactions)
    inter[0] = dataclasses.replace(inter[0], wet=bool(wet or inter[0].wet))
    return dataclasses.replace(scene, interactions=tuple(inter))


def is_material_file(path) -> bool:
    """A saved material (HDF5 content, whatever the file is called) rather than a material
    config (TOML). A file named like HDF5 (.h5, .hdf5) that is not HDF5 is a StateFileError,
    not a TOML to parse."""
    import h5py
    from jaxdem.io.hdf5 import StateFileError
    if os.path.isfile(path) and h5py.is_hdf5(path):
        return True
    if os.path.splitext(path)[1].lower() in (".h5", ".hdf5"):
        raise StateFileError(f"{path}: not an HDF5 file (a saved material is expected here)")
    return False


def material_precision(path) -> str:
    """'float32' or 'float64': the precision of a material config or of a saved material."""
    from jaxdem.procedures.genesis import load_material_config
    if is_material_file(path):
        from jaxdem.io.hdf5 import load_attrs
        raw = json.loads(load_attrs(path, "system", kind="material")["config_json"])
        return raw.get("material", raw).get("precision", "float64")
    return load_material_config(path).precision


def prepare_material(cfg: TriaxialConfig, mdir=None, progress=True, resume=False, remake=False,
                     force=False, callbacks=None):
    """(scene, system, material cfg, material summary): a saved material, or the genesis of
    a material config into the folder mdir. A material.h5 already there is reused when its
    fingerprint matches the config (a mismatch is refused, unless force), unless remake:
    then it is made again from the start."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs
    from jaxdem.procedures.genesis import (load_material, load_material_config,
                                           material_fingerprint, run_genesis)
    path = cfg.material_path
    if is_material_file(path):
        scene, system, mcfg, _ = load_material(path)
        return scene, system, mcfg, dict(material=path, fingerprint=fp.read(load_attrs(path, "system")))
    mcfg = load_material_config(path)
    if mdir is None:
        raise V.ConfigError("prepare_material: a material config needs an output folder")
    mat = os.path.join(mdir, "material.h5")
    if os.path.exists(mat) and not remake:
        attrs = load_attrs(mat, "system", kind="material")
        forced = fp.require_same(fp.read(attrs), material_fingerprint(mcfg),
                                 f"the material {mat}", force)
        if progress:
            print(f"[{cfg.name}] using the material in {mdir}", flush=True)
        try:
            with open(os.path.join(mdir, "summary.json")) as fh:
                msum = json.load(fh)
        except (OSError, ValueError):
            msum = dict(material=mat, report=json.loads(attrs["summary"]))
        msum["forced_mismatch"] = forced
    else:
        msum, _ = run_genesis(mcfg, mdir, progress=progress, resume=resume and not remake,
                              checkpoint_every=20000, force=force, callbacks=callbacks)
    scene, system, mcfg, _ = load_material(mat, mcfg)
    return scene, system, mcfg, msum


def case_fingerprint(cfg: TriaxialConfig, members, material_summary) -> dict:
    """What defines a test's results: its loading, members and the material's fingerprint."""
    from jaxdem.io import fingerprint as fp
    mat = (material_summary.get("fingerprint") or {}).get("config", {"file": cfg.material_path})
    test = {k: v for k, v in dataclasses.asdict(cfg.test).items() if k != "n_lim"}  # as genesis
    return fp.make(dict(test=test, name=cfg.name,
                        members=[dataclasses.asdict(m) for m in members], material=mat))


def expected_fingerprint(cfg: TriaxialConfig, members=None) -> dict:
    """The fingerprint a finished run of `cfg` carries, computed without running it (a study
    compares it with a case's saved summary)."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs
    from jaxdem.procedures.genesis import load_material_config, material_fingerprint
    members = [default_test_member(cfg.test)] if members is None else list(members)
    path = cfg.material_path
    mfp = (fp.read(load_attrs(path, "system", kind="material")) if is_material_file(path)
           else material_fingerprint(load_material_config(path)))
    return case_fingerprint(cfg, members, dict(fingerprint=mfp))


def run_triaxial(cfg: TriaxialConfig, out_dir, progress=True, resume=False, members=None,
                 checkpoint_every=20000, material_dir=None, remake_material=False, force=False,
                 callbacks=None):
    """Genesis (or a saved material), then the test: figures, results.h5 and summary.json
    in out_dir (summary.json last, atomically: its presence means the test finished). The
    genesis goes to material_dir (default out_dir/material), where a later test of the same
    material finds it (remake_material: made again all the same). Resumable: an
    interrupted run continues from out_dir/checkpoint.h5 (and the genesis from its own
    checkpoint), if both were made by the same config and code (force: anyway; the
    differences are recorded in the summary as `forced_mismatch`)."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.atomic import write_json
    from jaxdem.io.hdf5 import load_attrs
    t0 = time.time()
    os.makedirs(out_dir, exist_ok=True)
    mdir = material_dir or os.path.join(out_dir, "material")
    QS.check_triaxial_config(cfg, members)       # refuse a non-quasi-static test before genesis
    scene, system, mcfg, msum = prepare_material(cfg, mdir, progress, resume, remake_material,
                                                 force, callbacks)
    t_material = time.time() - t0
    members = [default_test_member(cfg.test)] if members is None else list(members)
    qs_warnings = QS.check_triaxial(cfg.test, members, QS.grain_properties(system), progress and cfg.name)
    wet = any(m.suction > 0 for m in members)
    scene = scene_for_test(scene, wet)
    systems = jax.tree_util.tree_map(lambda a: jnp.stack([a] * len(members)), system)
    ckpt = os.path.join(out_dir, "checkpoint.h5")
    from jaxdem.procedures.genesis import material_regions
    regions = material_regions(mcfg, system.walls)    # the spheres the material was measured with
    tri = Triaxial(cfg.test, scene, systems, members, progress=progress, checkpoint=ckpt,
                   checkpoint_every=checkpoint_every, name=cfg.name, regions=regions)
    tri.fingerprint = case_fingerprint(cfg, members, msum)
    forced = list(msum.get("forced_mismatch") or [])
    if resume and os.path.exists(ckpt):
        forced += fp.require_same(fp.read(load_attrs(ckpt, "system", kind="triaxial-checkpoint")),
                                  tri.fingerprint, f"the checkpoint {ckpt}", force,
                                  "start over (drop --resume, or --fresh for a study) or pass "
                                  "--force to continue it anyway")
        tri.restore(ckpt)
        if progress:
            print(f"[{cfg.name}] resuming {ckpt} at step {tri.resumed_from}", flush=True)
    tri.run(fail_path=os.path.join(out_dir, "failed_state.h5"), callbacks=callbacks)
    rec, trace = tri.records(), tri.trace()
    results = [analyse(trace, rec, k) for k in range(len(members))]
    summary = dict(name=cfg.name, material=mcfg.name, test=dataclasses.asdict(cfg.test),
                   members=[dataclasses.asdict(m) for m in members],
                   conventions="strains and stresses compression positive; SI units",
                   result=results[0] if len(results) == 1 else results,
                   material_summary=msum.get("report", msum), phases=tri.phase_log,
                   run_time_s=time.time() - t0, material_time_s=t_material,
                   genesis_run_time_s=msum.get("run_time_s"),
                   unconverged_phases=tri._unconverged,
                   test_time_s=time.time() - t0 - t_material, earlier_test_time_s=tri.earlier_s,
                   resumed_from_step=tri.resumed_from, **tri.counters(),
                   precision=mcfg.precision, fingerprint=tri.fingerprint, forced_mismatch=forced)
    summary["warnings"] = qs_warnings            # quasi-static checks (jaxdem.procedures.quasistatic)
    summary["figures"] = write_figures(trace, results, cfg.name, out_dir)
    save_results(os.path.join(out_dir, "results.h5"), tri, summary)
    write_json(os.path.join(out_dir, "summary.json"), summary)
    if os.path.exists(ckpt):
        os.remove(ckpt)
    return summary, tri


def save_results(path, tri: Triaxial, summary):
    """The per-step trace and the records (tension positive, (rows, members, ...)), the
    final state and the summary."""
    from jaxdem.io.atomic import atomic_path
    from jaxdem.io.hdf5 import save_records, save_tree
    with atomic_path(path) as tmp:
        save_tree(tmp, tri.sim.systems, "system", mode="w",
                  attrs=dict(kind="triaxial-results", summary=summary, scene=repr(tri.scene),
                             conventions="tension positive; SI"))
        save_records(tmp, tri.records())
        save_records(tmp, tri.trace(), group="trace")


def write_figures(trace, results, name, out_dir):
    """Deviator stress and volumetric strain vs axial strain (memo Figs. 41-42) and the
    unload branch with the resilient-modulus secant and slope (memo Fig. 43). A quantity
    `analyse` reports unavailable (None) is left out of the plot and named in its legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.io.atomic import save_figure
    stage = np.asarray(trace["stage"])[:, 0]
    s = stage >= 0
    ea = -np.asarray(trace["eps_a"])[s, 0] * 100
    q = -np.asarray(trace["sigma_d"])[s, 0] / 1e6
    ev = -np.asarray(trace["eps_v"])[s, 0] * 100
    r = results[0]
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].plot(ea, q, "k-")
    axes[0].set_xlabel("axial strain (%)")
    axes[0].set_ylabel("deviator stress (MPa)")
    axes[0].set_title(f"{name}: deviator stress (cf. memo Fig. 41)")
    axes[1].plot(ea, ev, "k-")
    if r.get("dilation_onset_strain") is not None:
        axes[1].axvline(r["dilation_onset_strain"] * 100, color="tab:red", ls="--", lw=0.8,
                        label=f"dilation onset {r['dilation_onset_strain'] * 100:.3f} %")
    else:
        axes[1].plot([], [], " ", label="dilation onset: "
                     + ("not reached" if r.get("dilation_reached") is False else "n/a"))
    axes[1].legend(fontsize=8)
    axes[1].set_xlabel("axial strain (%)")
    axes[1].set_ylabel("volumetric strain (%), contraction +")
    axes[1].set_title("volumetric strain (cf. memo Fig. 42)")
    fig.tight_layout()
    p = os.path.join(out_dir, "stress_strain.png")
    save_figure(fig, p, dpi=120)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    mr = r["resilient_modulus"]
    un = stage[s] == 1
    ax.plot(ea, q, color="0.7", lw=0.8)
    ax.plot(ea[un], q[un], "k-", lw=1.5, label="unload branch")
    x = np.array([mr["end_strain"], mr["peak_strain"]]) * 100
    ax.plot(x, [mr["end_stress"] / 1e6, mr["peak_stress"] / 1e6], "tab:red",
            label=f"secant MR = {mr['secant'] / 1e6:.0f} MPa")
    if mr.get("slope") is not None:
        ax.plot(x, (mr["peak_stress"] + (x / 100 - mr["peak_strain"]) * mr["slope"]) / 1e6,
                "tab:blue", ls="--", label=f"slope fit MR = {mr['slope'] / 1e6:.0f} MPa")
    else:
        ax.plot([], [], " ", label="slope fit MR: n/a")
    ax.set_xlabel("axial strain (%)")
    ax.set_ylabel("deviator stress (MPa)")
    ax.set_title(f"{name}: resilient modulus (cf. memo Fig. 43)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = os.path.join(out_dir, "resilient_modulus.png")
    save_figure(fig, p, dpi=120)
    plt.close(fig)
    paths.append(p)
    return paths
