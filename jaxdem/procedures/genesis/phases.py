"""The genesis phases and their driver: the phase criteria, the phase entry and exit
actions (pure, per member), GenesisError, and `Genesis`, the PhaseDriver that runs a batch
of members through calm, relax, confine, (embed,) finalize with checkpoints and resume."""
from __future__ import annotations

import dataclasses
import json
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.bodies import GRAIN, GRID
from jaxdem.dynamics.controllers import servo_error
from jaxdem.dynamics.step import average_ratio
from jaxdem.dynamics.timestep import scale_group_mass
from jaxdem.procedures.driver import PhaseDriver
from jaxdem.procedures.genesis.config import (GRAIN_PAIRS, MaterialConfig, Member, default_member,
                                              material_fingerprint, material_to_dict)
from jaxdem.procedures.genesis.report import (_monitor, escaped_grains, max_overlap_ratio,
                                              remove_bodies, wall_mean_pressure)
from jaxdem.procedures.genesis.specimen import build, material_regions, member_system
from jaxdem.scene import with_params
from jaxdem.simulate import ConvergenceError, Simulation, batched_criterion

PHASES = ("calm", "relax", "confine", "embed", "finalize")
# list headroom: the packing densifies from the cloud to the final state, and every growth of
# a list changes array shapes (a recompile). jax-md's candidate buffers cost only at
# rebuilds, so they get ample room; our compacted pair list costs every step, so less.
CAPACITY, PAIR_CAPACITY = 4.0, 2.0


class GenesisError(ConvergenceError):
    """A genesis phase did not converge within n_lim steps; `path` holds the saved state."""

    def __init__(self, msg, path=None):
        self.path = path
        super().__init__(msg + (f"; state saved to {path}" if path else ""))


# -- criteria (pure System -> bool; cached so each compiles once) ---------------------------

@lru_cache(maxsize=None)
def criterion(phase, overlap_ratio, relax_pressure, tol_pressure, aratio):
    if phase == "calm":
        return lambda s: max_overlap_ratio(s) <= overlap_ratio
    if phase == "relax":
        return lambda s: ((jnp.abs(wall_mean_pressure(s))
                           <= relax_pressure * s.control["servo"].target[0])
                          | (average_ratio(s) <= aratio))
    if phase in ("confine", "embed"):
        return lambda s: (servo_error(s) <= tol_pressure) & (average_ratio(s) <= aratio)
    return lambda s: average_ratio(s) <= aratio


CRITERION_TEXT = {
    "calm": "max overlap ratio <= {overlap_ratio}",
    "relax": "|wall mean stress| <= {relax_pressure} P_m or aratio <= {aratio}",
    "confine": "every servo within {tol_pressure} of P_m and aratio <= {aratio}",
    "embed": "every servo within {tol_pressure} of P_m and aratio <= {aratio} (grid free)",
    "finalize": "aratio <= {aratio}",
}


def _criterion_for(cfg, phase):
    p = cfg.packing
    return criterion(phase, p.overlap_ratio, p.relax_pressure, p.tol_pressure, p.aratio)


# -- phase entry actions (pure, per member) -----------------------------------------------

def _set_fric(s, mu):
    return with_params(s, GRAIN_PAIRS, fric=mu)


def _set_control(s, name, state):
    return s.replace(control={**s.control, name: state})


def _calm(s, every):
    return _set_control(s, "calm", s.control["calm"].replace(every=every.astype(jnp.int32)))


def _calm_off(s):
    c = s.control["calm"]
    return _set_control(s, "calm", c.replace(every=jnp.zeros_like(c.every)))


def _servo(s, on):
    c = s.control["servo"]
    c = c.replace(active=jnp.broadcast_to(on, c.active.shape), gain=jnp.zeros_like(c.gain))
    w = s.walls
    if not on:   # servo off: the walls stop where they are
        w = w.replace(velocity=jnp.zeros_like(w.velocity),
                      radial_velocity=jnp.zeros_like(w.radial_velocity))
    return s.replace(control={**s.control, "servo": c}, walls=w)


def _free_grid(s):
    b = s.bodies
    grid = (b.group == GRID)[:, None]
    return s.replace(bodies=b.replace(fixed=jnp.where(grid, False, b.fixed)))


def _scaled_grid(s, factor):
    """Grid masses x factor while the free grid packs (docs/model.md §5.3); 1 leaves s as is."""
    return s if factor == 1.0 else scale_group_mass(s, GRID, factor)


def _still_grains(s):
    b = s.bodies
    grain = (b.group == GRAIN)[:, None]
    return s.replace(bodies=b.replace(velocity=jnp.where(grain, 0.0, b.velocity),
                                      omega=jnp.where(grain, 0.0, b.omega)))


def enter_phase(sim, cfg, phase, members):
    """Apply the entry action of a phase to every member."""
    dtype = sim.systems.dt.dtype
    n = len(members)
    scale = cfg.packing.grid_density_scale
    if phase == "calm":
        every = jnp.full((n,), cfg.packing.calm_every, jnp.int32)
        sim.apply(lambda s, k: _calm(_set_fric(s, jnp.zeros((), dtype)), k), every)
    elif phase == "relax":
        sim.apply(_calm_off)
    elif phase == "confine":
        mu = jnp.asarray([m.fric_ca for m in members], dtype)
        sim.apply(lambda s, mu: _servo(_set_fric(s, mu), True), mu)
    elif phase == "embed":
        sim.apply(lambda s: _servo(_scaled_grid(_free_grid(s), scale), True))
    elif phase == "finalize":
        mu = jnp.full((n,), cfg.grains.fric, dtype)
        # the material keeps real grid masses: undo the embed phase's scaling
        sim.apply(lambda s, mu: _still_grains(_servo(_set_fric(_scaled_grid(s, 1.0 / scale), mu),
                                                     False)), mu)


def leave_phase(sim, phase):
    if phase in ("confine", "embed"):
        sim.apply(lambda s: _servo(s, False))


class Genesis(PhaseDriver):
    """Host driver of one genesis (a batch of members). `run()` goes through the phases;
    `checkpoint` (an HDF5 path) is written every `checkpoint_every` steps and at each phase
    change; `Genesis.resume(path, cfg)` continues a checkpointed run."""

    def __init__(self, cfg: MaterialConfig, members=None, progress=True, checkpoint=None,
                 checkpoint_every=None, state=None):
        """state: an HDF5 checkpoint path whose System replaces the freshly built one."""
        self.cfg = cfg
        self.members = [default_member(cfg)] if members is None else list(members)
        self.progress, self.checkpoint, self.checkpoint_every = progress, checkpoint, checkpoint_every
        self.scene, systems, self.info, self.grid = build(cfg, self.members)
        if state is not None:          # a checkpoint (HDF5 path): its arrays, this structure
            from jaxdem.io.hdf5 import load_tree
            systems = load_tree(state, systems, "system")
        self.sim = _simulation(self.scene, systems, cfg)
        self.monitor = _monitor(self.scene)
        self.deleted = np.zeros(len(self.members), int)
        self.forced = []
        self._start_phases()

    @property
    def phases(self):
        return tuple(p for p in PHASES if p != "embed" or self.grid is not None)

    def member_regions(self, k=0):
        """The measurement spheres of member k (packing.regions)."""
        return material_regions(self.cfg, member_system(self.sim.systems, k).walls)

    @property
    def regions(self):
        return self.member_regions(0)

    def _record(self):
        regions = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
            self.member_regions(k) for k in range(len(self.members))])
        row = jax.tree_util.tree_map(np.asarray, self.monitor(self.sim.systems, regions))
        row["phase"] = np.full(row["step"].shape, self.phase, np.int32)
        self.history.append(row)
        return row

    def _say(self, row, name, force=False):
        if not self._due(force):
            return
        self._show(f"P_wall {row['wall_pressure'].mean() / 1e3:.2f} kPa, "
                   f"P_meas {row['measured_pressure'].mean() / 1e3:.2f} kPa, "
                   f"servo err {row['servo_error'].max():.3g}, aratio {row['aratio'].max():.3g}, "
                   f"n {row['porosity'].mean():.4f}, dt {row['dt'].min():.3g}, "
                   f"rebuilds {self.sim.rebuilds}, realloc {self.sim.reallocations}")

    def fingerprint(self):
        return material_fingerprint(self.cfg, self.members)

    def save(self, path):
        """The whole driver state (systems, records, phase position), atomically."""
        from jaxdem.io.atomic import atomic_path
        from jaxdem.io.hdf5 import save_records
        attrs = dict(kind="genesis-checkpoint", config_toml=self.cfg.source,
                     config_json=json.dumps(material_to_dict(self.cfg)), deleted=[int(v) for v in self.deleted],
                     members=[dataclasses.asdict(m) for m in self.members],
                     fingerprint=self.fingerprint(), **self._position())
        with atomic_path(path) as tmp:
            self.sim.save(tmp, attrs=attrs)
            if self.history:
                save_records(tmp, self.records())

    @classmethod
    def resume(cls, path, cfg: MaterialConfig, force=False, **kw):
        """Continue the checkpoint at `path` with `cfg`; a checkpoint made by another config
        or code version is refused (MismatchError naming the fields) unless force, and
        the differences are then kept in `.forced`."""
        from jaxdem.io import fingerprint as fp
        from jaxdem.io.hdf5 import load_attrs
        attrs = load_attrs(path, "system", kind="genesis-checkpoint")
        members = [Member(**m) for m in json.loads(attrs["members"])]
        forced = fp.require_same(fp.read(attrs), material_fingerprint(cfg, members),
                                 f"the checkpoint {path}", force,
                                 "start over (drop --resume, or another --out) or pass --force "
                                 "to continue it anyway")
        g = cls(cfg, members, state=path, **kw)
        g._restore_position(attrs)
        g.deleted = np.asarray(json.loads(attrs["deleted"]), int)
        g.history = g._load_history(path)
        g.forced = forced
        return g

    def _delete_escaped(self):
        """Memo §2.5 step 3: grains expelled through the walls while calming are deleted."""
        sys_ = self.sim.systems
        out = np.stack([escaped_grains(member_system(sys_, k)) for k in range(len(self.members))])
        counts = out.sum(axis=1)
        self.deleted = self.deleted + counts
        if not counts.any():
            return
        if len(set(counts.tolist())) > 1 or len(self.members) > 1:
            raise GenesisError(f"calm phase expelled {counts.tolist()} grains from the ensemble "
                               "members; deleting them would give members different sizes")
        if self.progress:
            print(f"[{self.cfg.name}] deleting {int(counts[0])} grains expelled while calming",
                  flush=True)
        new = remove_bodies(member_system(sys_, 0), ~out[0])
        self._retire_sim()
        self.sim = _simulation(self.scene, jax.tree_util.tree_map(lambda a: a[None], new), self.cfg)
        self.sim.apply(lambda s: s)          # forces without the deleted grains

    # -- the phases (driver.PhaseDriver runs them) -------------------------------------
    @property
    def n_lim(self):
        return self.cfg.packing.n_lim

    def _enter(self, name):
        enter_phase(self.sim, self.cfg, name, self.members)

    def _criterion(self, name):
        check = batched_criterion(_criterion_for(self.cfg, name))
        return lambda: np.asarray(check(self.sim.systems))

    def _chunk(self, name):
        return self.cfg.packing.check_every

    def _leave(self, name):
        leave_phase(self.sim, name)

    def _after(self, name):
        if name == "calm":
            self._delete_escaped()

    def _failure(self, name, row, path):
        p = self.cfg.packing
        text = CRITERION_TEXT[name].format(**dataclasses.asdict(p))
        return GenesisError(f"genesis phase '{name}' did not converge within n_lim = "
                            f"{p.n_lim} steps: criterion '{text}' failed (servo error "
                            f"{row['servo_error'].max():.3g}, aratio "
                            f"{row['aratio'].max():.3g}, overlap ratio "
                            f"{row['overlap_ratio'].max():.3g})", path)


def _simulation(scene, systems, cfg):
    """The driver for stacked member systems: a single member runs the plain (unvmapped)
    step, which is ~1.4x faster; `sim.systems` keeps the leading member axis either way."""
    batched = systems.dt.shape[0] > 1
    state = systems if batched else member_system(systems, 0)
    return Simulation(scene, state, batched=batched, chunk=cfg.packing.check_every,
                      capacity_multiplier=CAPACITY, pair_multiplier=PAIR_CAPACITY)
