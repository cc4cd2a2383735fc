"""Running a scene: compiled chunks of steps, with neighbor maintenance between chunks.

`Simulation` is the host-side driver: it owns the jax-md lists, runs `lax.while_loop`
chunks of a vmapped step (a single specimen is a batch of one), stops a chunk early when
any member needs a new pair list or became unstable, rebuilds (reallocating on overflow),
and raises `InstabilityError` with the step and the body. Between chunks it calls the
run's callbacks (jaxdem.callbacks: progress display, writers), never inside the compiled
step. `rollout` is the pure, differentiable path: a `lax.scan` over a fixed pair list.

The module is longer than 400 lines because the driver's state machine (pair lists per
interaction, near-wall lists, chunk cuts, rebuilds and reallocation, restarts and guards) is
one piece: split, its parts would pass the same half-dozen fields back and forth; `rollout`
stays beside it since both start from the same compiled step and guard.
"""
from __future__ import annotations

import copy
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.bodies.spheres import GRAIN
from jaxdem.dynamics.integrate import advance_motion
from jaxdem.bodies.walls import min_wall_gap, wall_offsets, wall_travel
from jaxdem.dynamics.step import (OK, STATUS_TEXT, TOO_FAST, make_step, move_walls, restart,
                                  stability_status, velocity_kick)
from jaxdem.contacts.geometry import PairHistory
from jaxdem.contacts.hill import WET
from jaxdem.neighbors.pairs import PairFinder, PairList, remap_history
from jaxdem.scene import interaction_cutoff


class ConvergenceError(RuntimeError):
    """A run_until criterion was not met within its step limit (the state is kept)."""


class InstabilityError(RuntimeError):
    def __init__(self, kind, code, step, body, member):
        self.kind, self.code, self.step, self.body, self.member = kind, code, step, body, member
        where = f" (batch member {member})" if member is not None else ""
        super().__init__(f"instability at step {step}{where}: {kind}; body {body}")


def guard_ok(scene, system):
    """True while the next step keeps every body within skin/2 of where the lists were built
    and, where a near-wall list is kept, every wall within skin/2 of where it stood then."""
    b, *_ = advance_motion(system.bodies, system.dt, scene.damping_mode,
                           velocity_kick(scene, system), system.stiffness)
    disp2 = jnp.max(jnp.sum((b.position - system.x_ref) ** 2, -1))
    ok = disp2 <= (0.5 * scene.skin) ** 2
    if system.wall_near.shape[-1]:
        ok &= wall_travel(move_walls(system.walls, system.dt), system.wall_ref) <= 0.5 * scene.skin
    return ok


# A body joins the near-wall list within this many skins of a wall: the timestep counts walls
# within one skin (contacts reach full stiffness on their first step), and until the next
# rebuild the body and the wall each move by at most half a skin (guard_ok).
WALL_MARGIN = 2.0


@partial(jax.jit, static_argnums=(4,))
@partial(jax.vmap, in_axes=(0, 0, 0, None, None))
def _find_near_walls(x, r, walls, margin, capacity):
    """Bodies with a wall gap below `margin` in `capacity` slots (empty slots N), their
    count, and where the walls stand (per batch member). Only positions, radii and walls go
    in, so a pair list changing size does not recompile it."""
    near = min_wall_gap(x, r, walls) < margin
    idx = jnp.nonzero(near, size=capacity, fill_value=near.shape[0])[0]
    return idx.astype(jnp.int32), jnp.sum(near), wall_offsets(walls)


# XLA options of the compiled chunk loop (none by default). FAST_CPU_OPTIONS makes the loop
# 1.1-1.6x faster on the CPU (benchmarks/kernel_speed.py), but with it a sum over a pair
# list depends on where the list's empty and out-of-reach slots sit, so a member's numbers
# change at round-off with the timing of its list rebuilds (in a batch: with the other
# members), which a servo-controlled triaxial test amplifies (5e-5 in eps_a over a 0.5 %
# cycle of a 50-grain specimen). XLA's defaults keep every member of a batch bit-identical
# to its solo run. Opt in with `simulate.CPU_LOOP_OPTIONS.update(FAST_CPU_OPTIONS)` before
# the first Simulation.
FAST_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
CPU_LOOP_OPTIONS = {}


def loop_compiler_options():
    """The compiler options of the time loop on the default backend (None: XLA's own)."""
    return dict(CPU_LOOP_OPTIONS) if CPU_LOOP_OPTIONS and jax.default_backend() == "cpu" else None


@lru_cache(maxsize=None)
def _compiled(scene, record_fn, chunk, batched=True):
    """The chunk runner. Systems are stored with a leading batch axis; a single specimen
    (batched=False) runs the plain step, since a vmap over one member still costs ~25 %."""
    step = make_step(scene)
    status = partial(stability_status, scene)
    guard = partial(guard_ok, scene)
    if batched:
        step, status, guard = jax.vmap(step), jax.vmap(status), jax.vmap(guard)
        record = jax.vmap(record_fn) if record_fn is not None else None
    else:
        record = record_fn

    @partial(jax.jit, compiler_options=loop_compiler_options())
    def run(systems, n):
        if not batched:
            systems = jax.tree_util.tree_map(lambda a: a[0], systems)
        buf = None
        if record is not None:
            shapes = jax.eval_shape(record, systems)
            buf = jax.tree_util.tree_map(lambda s: jnp.zeros((chunk,) + s.shape, s.dtype), shapes)
        code0 = jnp.zeros(systems.dt.shape, jnp.int32)
        body0 = jnp.full(systems.dt.shape, -1, jnp.int32)

        def cond(c):
            i, s, code, _, _ = c
            return (i < n) & jnp.all(code == OK) & jnp.all(guard(s))

        def body(c):
            i, s, _, _, buf = c
            s, crossed = step(s)
            code, bd = status(s, crossed)
            if buf is not None:
                rec = record(s)
                buf = jax.tree_util.tree_map(lambda b, r: b.at[i].set(r), buf, rec)
            return i + 1, s, code, bd, buf

        i, s, code, bd, buf = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), systems,
                                                               code0, body0, buf))
        ok = guard(s)
        if not batched:
            s, code, bd, ok = jax.tree_util.tree_map(lambda a: a[None], (s, code, bd, ok))
            if buf is not None:
                buf = jax.tree_util.tree_map(lambda a: a[:, None], buf)
        return i, s, code, bd, ok, buf

    restart_all = jax.jit(jax.vmap(partial(restart, scene)))
    init = lambda s: restart_all(s, jnp.ones(s.dt.shape, bool))
    again = lambda s: restart_all(s, jnp.zeros(s.dt.shape, bool))
    return run, init, again


@lru_cache(maxsize=None)
def batched_criterion(fn):
    """fn(System) -> bool, compiled once per function for a batch of systems."""
    return jax.jit(jax.vmap(fn))


@lru_cache(maxsize=None)
def _remapper(n_bodies):
    return jax.jit(jax.vmap(partial(remap_history, n_bodies=n_bodies)))


_FINDERS = {}


def _finder(lo, hi, cut, skin, group, groups, multiplier, exclude, n, pair_multiplier=None):
    """A PairFinder for these settings, its compiled rebuild shared with earlier Simulations
    of the same scene (building one costs seconds of compilation); the capacity is own."""
    key = (tuple(lo), tuple(hi), cut, skin, None if group is None else group.tobytes(),
           tuple(groups), multiplier, None if exclude is None else exclude.tobytes(), n,
           pair_multiplier)
    if key not in _FINDERS:
        _FINDERS[key] = PairFinder(lo, hi, cut, skin, group, groups, multiplier, exclude=exclude,
                                   n_bodies=n, pair_multiplier=pair_multiplier)
    f = copy.copy(_FINDERS[key])
    f.capacity = None
    return f


def _batched(tree, batched):
    return tree if batched else jax.tree_util.tree_map(lambda a: a[None], tree)


class Simulation:
    """Drive one System, or a batch with a leading axis (`batched=True`).

    record: optional pure function System -> pytree of arrays, stored every step and
    returned by `run` as numpy arrays with leading axes (steps, batch).
    """

    def __init__(self, scene, system, batched=False, record=None, chunk=256,
                 capacity_multiplier=1.5, pair_multiplier=None, relist=False, near_walls=True):
        """relist: a system that already ran (step > 0, with pair lists) keeps its lists and
        their capacity, so a resumed run continues bit-exactly; relist=True lays them out anew
        at this Simulation's capacity (a test starting from a material: else its first
        rebuild would change every list's size and compile the time loop a second time).
        near_walls: evaluate the walls against the bodies within reach of them only (kept
        with the pair lists); False: every body against every wall, each step."""
        self.scene, self.batched, self.record, self.chunk = scene, batched, record, int(chunk)
        self._run, self._init, self._refresh = _compiled(scene, record, self.chunk, batched)
        systems = _batched(system, batched)
        group = np.asarray(systems.bodies.group[0])
        bonded = [np.asarray(systems.bonds[b.name].idx[0]) for b in scene.bonds]
        bonded = np.concatenate(bonded, axis=1) if bonded else None
        # group pairs that bonds join: only lists that can hold such pairs need the exclusion
        # table (it costs a compare per candidate and partner in every rebuild)
        bonded_groups = (set() if bonded is None else
                         {tuple(sorted(p)) for p in zip(group[bonded[0]].tolist(), group[bonded[1]].tolist())})
        # one neighbour finder per pair interaction, by name (as System.pairs)
        self.finders, self._finder_args = {}, {}
        for inter in scene.interactions:
            cut = max(interaction_cutoff(inter, jax.tree_util.tree_map(lambda a: a[k], systems.bodies))
                      for k in range(systems.dt.shape[0]))
            self._finder_args[inter.name] = dict(
                lo=scene.domain_lo, hi=scene.domain_hi, cut=cut, group=group,
                groups=inter.groups, multiplier=capacity_multiplier, n=len(group),
                exclude=bonded if tuple(sorted(inter.groups)) in bonded_groups else None,
                pair_multiplier=pair_multiplier)
            self.finders[inter.name] = _finder(skin=scene.skin, **self._finder_args[inter.name])
        xs, rs = systems.bodies.position, systems.bodies.radius
        self.nbrs = {k: f.allocate(xs) for k, f in self.finders.items()}
        self.rebuilds, self.reallocations = 0, 0
        w = systems.walls
        self.wall_capacity = None if near_walls and (w.n_planes or w.n_cylinders) else 0   # 0: off
        resumed = int(systems.step[0]) > 0 and all(p.idx.shape[-1] for p in systems.pairs.values())
        if resumed and not relist:
            # a saved run (checkpoint, material): its lists and x_ref are still valid, and
            # keeping them (not a fresh list in another order) makes the resumed run bit-exact
            self.adopt(systems)
            return
        remap = _remapper(xs.shape[1])
        pairs = {}
        for k, f in self.finders.items():
            idx = f.compact(xs, rs, self.nbrs[k], grow=True, keep=self._bridges(k, systems))[0]
            old = systems.pairs[k]
            # keep any history the caller supplied
            pairs[k] = (remap(old, idx) if old.idx.shape[-1]
                        else PairList(idx, _blank_history(idx, xs.dtype)))
        systems = self._wall_list(systems.replace(pairs=pairs, x_ref=xs))
        self.systems = self._init(systems) if not int(systems.step[0]) else systems

    def adopt(self, systems):
        """Take over saved systems (a checkpoint) with their pair lists: later rebuilds keep
        each list's size, as the run that saved them did (list size = capacity)."""
        for k, f in self.finders.items():
            f.capacity = int(systems.pairs[k].idx.shape[-1])
        if self.wall_capacity != 0 and systems.wall_near.shape[-1]:
            self.wall_capacity = int(systems.wall_near.shape[-1])
        else:
            systems = self._wall_list(systems)      # none saved (a fresh one), or switched off
        self.systems = systems

    def _wall_list(self, systems):
        """Systems with a fresh near-wall list (every body within WALL_MARGIN skins of a
        wall) and the wall positions it was built at. The list keeps headroom and grows at
        least 2x when outgrown (a new size recompiles the time loop). It starts at no less
        than a quarter of the bodies: a packing that spreads out to its walls (a calming
        cloud) would otherwise outgrow it again and again."""
        if self.wall_capacity == 0:                 # off: every body against every wall
            return systems.replace(wall_near=systems.wall_near[..., :0])
        margin = WALL_MARGIN * self.scene.skin
        cap = self.wall_capacity or 8
        args = (systems.bodies.position, systems.bodies.radius, systems.walls, margin)
        idx, count, ref = _find_near_walls(*args, cap)
        need = int(np.asarray(count).max())
        if self.wall_capacity is None or need > cap:
            n = systems.bodies.position.shape[1]
            grown = max(int(np.ceil(need * 1.5)) + 16, 2 * cap if self.wall_capacity else n // 4)
            self.wall_capacity = min(grown, n)
            idx, count, ref = _find_near_walls(*args, self.wall_capacity)
        return systems.replace(wall_near=idx, wall_ref=ref)

    # -- neighbor maintenance -------------------------------------------------------------
    def _bridges(self, k, systems, extra=None):
        """Pairs that interaction k's (a name) next list must hold whatever their distance:
        on a wet interaction, every pair whose bridge holds (and `extra`, (B, 2, K)); else
        None."""
        if not {i.name: i for i in self.scene.interactions}[k].wet:
            return None
        plist = systems.pairs[k]
        n = systems.bodies.position.shape[1]
        wet = plist.history.moisture == WET
        held = jnp.where(wet[:, None, :], plist.idx, n)
        return held if extra is None else jnp.concatenate([held, extra.astype(jnp.int32)], -1)

    def pairs_within(self, k, gap):
        """(B, 2, P) pairs of interaction k (a name) whose gap is below `gap` now (a one-off search
        with the skin widened to the gap; empty slots N)."""
        f = _finder(skin=float(gap) + 1e-12, **self._finder_args[k])
        xs, rs = self.systems.bodies.position, self.systems.bodies.radius
        return f.compact(xs, rs, f.allocate(xs), grow=True)[0]

    def rebuild(self, bridges=None):
        """New pair lists at the current positions. bridges: {interaction: (B, 2, K) pairs}
        (by interaction name) that a wet interaction's list must hold from now on
        (make_wet)."""
        xs = self.systems.bodies.position
        remap = _remapper(xs.shape[1])
        pairs = {}
        rs = self.systems.bodies.radius
        for k, f in self.finders.items():
            new, overflow = f.rebuild(xs, self.nbrs[k])
            if overflow:        # jax-md's candidate buffer: reallocate it, never truncate
                new = f.allocate(xs)
                self.reallocations += 1
            self.nbrs[k] = new
            keep = self._bridges(k, self.systems, (bridges or {}).get(k))
            idx, overflow = f.compact(xs, rs, new, keep=keep)
            if overflow:        # our pair capacity: grow it
                idx, _ = f.compact(xs, rs, new, grow=True, keep=keep)
                self.reallocations += 1
            pairs[k] = remap(self.systems.pairs[k], idx)
        self.systems = self._wall_list(self.systems.replace(pairs=pairs, x_ref=xs))
        self.rebuilds += 1

    def apply(self, fn, *member_args, where=None):
        """Change the state with a pure function fn(System, *args) -> System, applied to every
        member (each `member_args` array has a leading batch axis; a single specimen's has
        length 1), then re-evaluate contact forces at the current positions. where: (B,)
        bools; the members where it is False keep their state exactly (None: all change)."""
        new = self._refresh(jax.vmap(fn)(self.systems, *member_args))
        if where is not None:
            m = jnp.asarray(where, bool)
            new = jax.tree_util.tree_map(
                lambda a, b: jnp.where(m.reshape(m.shape + (1,) * (a.ndim - 1)), a, b),
                new, self.systems)
        self.systems = new

    @property
    def system(self):
        if self.batched:
            return self.systems
        return jax.tree_util.tree_map(lambda a: a[0], self.systems)

    # -- time loop ------------------------------------------------------------------------
    def run(self, n_steps, progress=False, checkpoint=None, checkpoint_every=None,
            callbacks=None):
        """Advance n_steps. Returns the recorded pytree (numpy, (steps, batch, ...)) or None.
        checkpoint: an HDF5 path written every `checkpoint_every` steps and at the end.
        callbacks: host functions called between chunks (jaxdem.callbacks: a list, or the
        Hooks of a longer run that owns them); progress: add the progress display."""
        from jaxdem.callbacks import run_hooks
        with run_hooks(callbacks, progress, sim=lambda: self) as (hooks, own):
            return self._run_steps(n_steps, hooks, own, checkpoint, checkpoint_every)

    def _run_steps(self, n_steps, hooks, own, checkpoint, checkpoint_every):
        done, records = 0, []
        # False: a guard failing on the very first step rebuilds once before it counts as a
        # body too fast (the host may have moved walls or bodies since the last rebuild)
        fresh = False
        last_ckpt = 0
        while done < n_steps:
            n = min(self.chunk, n_steps - done)
            room = hooks.room(self)
            if room:                # end the chunk where a callback is due
                n = min(n, room)
            i, s, code, body, guard, buf = self._run(self.systems, jnp.asarray(n, jnp.int32))
            i = int(i)
            code = np.asarray(code)
            if buf is not None and i:
                # slice on the host: a device slice would compile once per length
                records.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[:i], buf))
            self.systems = s
            done += i
            if (code != OK).any():
                m = int(np.argmax(code != OK))
                raise InstabilityError(STATUS_TEXT[int(code[m])], int(code[m]),
                                       int(np.asarray(s.step)[m]), int(np.asarray(body)[m]),
                                       m if self.batched else None)
            if not np.asarray(guard).all():
                if i == 0 and fresh:
                    m = int(np.argmin(np.asarray(guard)))
                    v = np.linalg.norm(np.asarray(s.bodies.velocity[m]), axis=-1)
                    raise InstabilityError(STATUS_TEXT[TOO_FAST], TOO_FAST,
                                           int(np.asarray(s.step)[m]), int(np.argmax(v)),
                                           m if self.batched else None)
                self.rebuild()
                fresh = True
            else:
                fresh = i == 0
            if own:
                hooks.fraction = done / n_steps
            hooks.steps(self)
            if checkpoint and checkpoint_every and done - last_ckpt >= checkpoint_every:
                self._checkpoint(checkpoint)
                last_ckpt = done
        if checkpoint:
            self._checkpoint(checkpoint)
        if not records:
            return None
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a, 0), *records)

    def run_until(self, criterion, max_steps, every=500, name="criterion", progress=False,
                  callbacks=None):
        """Run chunks of `every` steps until the pure, scalar-valued `criterion(System)` holds
        for every member. Returns the steps taken; raises ConvergenceError after max_steps."""
        from jaxdem.callbacks import run_hooks
        check = batched_criterion(criterion)
        done = 0
        with run_hooks(callbacks, progress, sim=lambda: self) as (hooks, _):
            while not bool(np.all(np.asarray(check(self.systems)))):
                if done >= max_steps:
                    raise ConvergenceError(f"{name} not reached within {max_steps} steps")
                self.run(min(every, max_steps - done), callbacks=hooks)
                done += min(every, max_steps - done)
        return done

    def _checkpoint(self, path):
        from jaxdem.io.atomic import atomic_path
        with atomic_path(path) as tmp:
            self.save(tmp)

    def save(self, path, attrs=None):
        """The systems (with their pair lists) into `path` (HDF5, group 'system'). Callers
        that write a whole file do so through jaxdem.io.atomic.atomic_path."""
        from jaxdem.io.hdf5 import save_tree
        save_tree(path, self.systems, "system", attrs=dict(batched=self.batched, **(attrs or {})))


def _blank_history(idx, dtype):
    b, _, p = idx.shape
    return PairHistory(jnp.zeros((b, p, 3), dtype), jnp.zeros((b, p), jnp.int32))


def _invariant_leaves(fn, system):
    """Flags, one per leaf of `system`, True where fn(system)[0] returns that leaf unchanged
    (its jaxpr forwards the input variable to the output: masses, radii, bond lists and
    parameters, the clamp velocities ...)."""
    leaves, tree = jax.tree_util.tree_flatten(system)
    closed = jax.make_jaxpr(lambda *a: fn(jax.tree_util.tree_unflatten(tree, a)))(*leaves)
    outs = closed.jaxpr.outvars[:len(leaves)]
    return [o is i for o, i in zip(outs, closed.jaxpr.invars)]


def _sqrt_segments(n):
    """Segments for nested checkpointing of n steps: the divisor of n nearest sqrt(n) when
    one lies within a factor 2 of it (no shorter last segment, whose scan would compile
    separately), else round(sqrt(n))."""
    r = max(1.0, float(np.sqrt(n)))
    divs = [d for d in range(max(1, int(r / 2)), int(2 * r) + 1) if n % d == 0]
    return min(divs, key=lambda d: abs(d - r)) if divs else max(1, int(round(r)))


def rollout(scene, system, n_steps, checkpoint_steps=True, segments=None, guard=True,
            hoist=False):
    """Pure n-step trajectory on the system's current pair lists (no rebuilds): jit-, vmap-
    and grad-able. Returns (system, guard_ok): guard_ok False means a body moved more than
    skin/2 and the fixed list may have missed a contact.

    checkpoint_steps: each step is rematerialised in reverse mode (the scan stores one
    System per step, not every intermediate of the step).
    segments: None, one scan over the n steps; an int S (or "sqrt": S near sqrt(n), a
    divisor of n where one is near),
    nested checkpointing: an outer scan over S checkpointed segments of n // S steps (the
    remainder runs as a last, shorter segment), so reverse mode stores S + n / S Systems
    instead of n, at the price of running each segment forward twice.
    guard: evaluate guard_ok every step; False skips it (a scene without pair interactions
    or walls, e.g. a grid alone, has no contact a fixed list could miss) and returns True.
    hoist: the leaves a step leaves unchanged (found from its jaxpr) are closed over
    instead of carried, so the scans carry, store and (in reverse mode) accumulate
    cotangents for the changing state only."""
    step = make_step(scene)

    def full_body(s, _):
        ok = guard_ok(scene, s) if guard else jnp.ones((), bool)
        s, _ = step(s)
        return s, ok

    leaves, tree = jax.tree_util.tree_flatten(system)
    keep = _invariant_leaves(lambda s: full_body(s, None), system) if hoist else [False] * len(leaves)
    moving = [k for k, c in enumerate(keep) if not c]

    def merge(dyn):
        full = list(leaves)
        for k, a in zip(moving, dyn):
            full[k] = a
        return jax.tree_util.tree_unflatten(tree, full)

    def body(dyn, _):
        s, ok = full_body(merge(dyn), None)
        out = jax.tree_util.tree_leaves(s)
        return [out[k] for k in moving], ok

    if checkpoint_steps:
        body = jax.checkpoint(body)
    dyn0 = [leaves[k] for k in moving]
    if segments is None:
        dyn, ok = jax.lax.scan(body, dyn0, None, length=n_steps)
        return merge(dyn), jnp.all(ok)
    n_seg = _sqrt_segments(n_steps) if segments == "sqrt" else int(segments)
    n_seg = min(max(n_seg, 1), max(n_steps, 1))
    inner, rest = divmod(n_steps, n_seg)

    def segment(length):
        @jax.checkpoint
        def run(d, _):
            d, ok = jax.lax.scan(body, d, None, length=length)
            return d, jnp.all(ok)
        return run

    dyn, ok = jax.lax.scan(segment(inner), dyn0, None, length=n_seg)
    ok = jnp.all(ok)
    if rest:
        dyn, ok_rest = segment(rest)(dyn, None)
        ok = ok & ok_rest
    return merge(dyn), ok


def prepare(scene, system, capacity_multiplier=1.5):
    """Build pair lists and initial forces for a single system (for rollout)."""
    return Simulation(scene, system, capacity_multiplier=capacity_multiplier).system


def free_compiled():
    """Drop every compiled executable jax holds (the next call of a jitted function compiles
    again) and collect them, which unmaps their code."""
    import gc
    jax.clear_caches()
    gc.collect()


def free_compiled_if_crowded(fraction=0.5):
    """jax.clear_caches() when this process holds more than `fraction` of the kernel's memory
    maps (vm.max_map_count, 65530 on our machines). Every compiled executable keeps its code
    mapped and every scene shape compiles its own, so a process that runs many specimens (each
    seed sizes its lists differently) runs out: LLVM "Cannot allocate memory", then a
    segfault (a benchmark at its ninth specimen; the test suite before tests/conftest.py
    cleared after each module). Drivers call it between cases; the next call of a cleared
    function compiles again. Returns the map count (None where there is no /proc)."""
    try:
        with open("/proc/sys/vm/max_map_count") as fh:
            limit = int(fh.read())
        with open("/proc/self/maps") as fh:
            maps = sum(1 for _ in fh)
    except OSError:                 # not Linux: nothing to measure
        return None
    if maps > fraction * limit:
        free_compiled()
        with open("/proc/self/maps") as fh:
            maps = sum(1 for _ in fh)
    return maps
