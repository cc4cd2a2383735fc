"""The host driver of the triaxial test: `Triaxial`, a PhaseDriver that runs the phases
`PHASES` (wet, seat, load) on a batch of specimens, and `TriaxialError`, its failure.

Each member seats and loads on its own schedule, as it would alone: it is tested at the
steps it would be tested at alone (seating every check_every steps from the start of the
seat, loading every record_every steps from its own start of loading), starts loading at
the first seat test it passes, and its end (`done_at`) is the first loading test at which
its last stage has landed. The batch steps on until every member is done; a member that
is done holds (platens at the last target, lateral servo on) and is not read after
`done_at`. The chunks end at every step where some member is due a test, so the batch's
records (the measurement spheres, every chunk) are denser than a member's alone; the
per-step trace, and so every wall-based result, is the member's own."""
from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.dynamics.controllers import control_strain
from jaxdem.measure import vessel_regions
from jaxdem.procedures.driver import PhaseDriver
from jaxdem.procedures.moisture import check_wet, make_wet
from jaxdem.procedures import quasistatic as QS
from jaxdem.procedures.triaxial.actions import (_load, _monitor, _seat, axial_direction, finished,
                                                scale_grid_mass, seat_criterion, trace_record)
from jaxdem.procedures.triaxial.config import TestConfig, default_test_member
from jaxdem.simulate import ConvergenceError, Simulation, batched_criterion


class TriaxialError(ConvergenceError):
    """A triaxial phase did not converge within n_lim; `.path` is the saved state."""

    def __init__(self, msg, path=None):
        super().__init__(msg + (f"; state saved to {path}" if path else ""))
        self.path = path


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
        # per member: the step of its start of loading and of its end (None: not yet), and
        # the driver step of its next test (the schedule above)
        self.loading_at, self.done_at = [None] * n, [None] * n
        self._next = np.zeros(n, np.int64)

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
        row["phase"] = np.where(self._flags(self.loading_at), PHASES.index("load"),
                                self.phase).astype(np.int32)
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
        if not self._due(force):
            return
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
            self._next[:] = self._step + t.check_every
        else:
            rest = ~self._flags(self.loading_at)
            if rest.any():
                self._start_loading(rest)

    @staticmethod
    def _flags(at):
        return np.asarray([a is not None for a in at])

    def _start_loading(self, mask):
        """The members in `mask` start loading now (each its own x0 and test schedule)."""
        sched, tol = self.schedule()
        dt = self.sim.systems.dt.dtype
        ax = self.axis
        self.sim.apply(lambda s, e, tl: _load(s, e, tl, ax), jnp.asarray(sched, dt),
                       jnp.asarray(tol, dt), where=mask)
        x = self.sim.systems.bodies.position
        self.x0 = jnp.where(jnp.asarray(mask)[:, None, None], x, self.x0)
        steps = np.asarray(self.sim.systems.step)
        for k in np.nonzero(mask)[0]:
            self.loading_at[k] = int(steps[k])
            self._next[k] = self._step + self.test.record_every

    def _criterion(self, name):
        """Per member: seated or loading (seat), done (load), from the tests due now. Pure:
        what it finds is acted on in `_members_done`."""
        if name == "wet":
            return None
        seated = batched_criterion(seat_criterion(self.test.tol_pressure, self.test.seat_aratio))
        ended = batched_criterion(finished)

        def check():
            due = self._next == self._step
            loading = self._flags(self.loading_at)
            fin = due & loading & np.asarray(ended(self.sim.systems))
            seat = due & ~loading
            if name == "seat":
                seat = seat & np.asarray(seated(self.sim.systems))
            else:
                seat = np.zeros_like(seat)
            self._hits = dict(seated=seat, finished=fin)
            if name == "seat":
                return loading | seat
            return self._flags(self.done_at) | fin
        return check

    def _members_done(self, name, done, ok):
        h, t = self._hits, self._step
        steps = np.asarray(self.sim.systems.step)
        for k in np.nonzero(h["finished"])[0]:
            if self.done_at[k] is None:
                self.done_at[k] = int(steps[k])
        due = self._next == t
        loading = self._flags(self.loading_at)
        self._next[due] = t + np.where(loading[due], self.test.record_every, self.test.check_every)
        newly = h["seated"] & ~loading
        if newly.any():
            self._start_loading(newly)
            if not ok:                 # its first loading record, as alone at its load start
                self._record()

    fingerprint = None      # set by run_triaxial: what made this test (saved with its state)

    def save(self, path):
        """The whole driver state, atomically (the previous file stays until this is whole)."""
        from jaxdem.io.atomic import atomic_path
        from jaxdem.io.hdf5 import save_records, save_tree
        attrs = dict(kind="triaxial-checkpoint", members=[dataclasses.asdict(m) for m in self.members],
                     unconverged=self._unconverged, fingerprint=self.fingerprint or {},
                     member_tests=dict(loading_at=self.loading_at, done_at=self.done_at,
                                       next=[int(v) for v in self._next]),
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
        tests = json.loads(attrs["member_tests"])
        self.loading_at, self.done_at = tests["loading_at"], tests["done_at"]
        self._next = np.asarray(tests["next"], np.int64)
        self.history = self._load_history(path)
        trace = self._load_group(path, "trace")
        self.traces = [trace] if trace else []
        return self

    # -- the phases (driver.PhaseDriver runs them) -------------------------------------
    @property
    def n_lim(self):
        return self.test.n_lim

    def _chunk(self, name):
        """To the next step where some member is due a test."""
        return max(int(self._next.min()) - self._step, 1)

    def _limit(self, name):
        """Seating is judged at the first of its tests at or after seat_n_lim, as alone."""
        if name != "seat":
            return self.test.n_lim
        lim, every = min(self.test.seat_n_lim, self.test.n_lim), self.test.check_every
        return -(-lim // every) * every

    def _accept(self, name, row):
        """Seating may end unconverged in the average ratio, never off the confinement (of
        the members still seating: the others are loading)."""
        seating = ~self._flags(self.loading_at)
        ok = name == "seat" and bool(np.all(row["servo_error"][seating] <= self.test.tol_pressure))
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
