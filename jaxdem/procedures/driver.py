"""The host loop shared by the lab procedures (genesis, the triaxial test).

A procedure is a sequence of phases. Each phase is entered once (a pure change of every
member's state), then runs compiled chunks of steps until its criterion holds for every
member, tested on the host between chunks and only after at least one chunk (as PFC's
`solve` cycles before it tests). Between chunks the driver records, writes checkpoints and
calls the run's callbacks (jaxdem.callbacks: the progress display, writers), also at each
phase end and at the end; a phase still unconverged after n_lim steps saves the state and
raises.
Subclasses say what the phases are and do; the loop, the records and their storage are here.

Failures keep what was done. Every checkpoint is written atomically (the previous one stays
until the new one is complete). A body that goes unstable (NaN, energy blow-up, too fast)
saves the failed state to `fail_path` and raises `InstabilityError` with `.path` and
`.checkpoint` set. Ctrl-C (SIGINT) is taken at the next chunk boundary, where the state is
whole: the driver writes its checkpoint there and raises `Interrupted`, from which the same
command with `--resume` continues exactly (a second Ctrl-C stops at once, keeping the last
checkpoint).
"""
from __future__ import annotations

import abc
import contextlib
import json
import os
import signal
import threading
import time

import numpy as np

from jaxdem.callbacks import Hooks, run_hooks
from jaxdem.simulate import InstabilityError


class Interrupted(KeyboardInterrupt):
    """Ctrl-C taken at a chunk boundary; `.path` holds the state saved there (or None)."""

    def __init__(self, step, path=None):
        self.step, self.path = step, path
        super().__init__(f"interrupted at step {step}" + (f"; state saved to {path}" if path else ""))


@contextlib.contextmanager
def deferred_sigint():
    """While inside, the first SIGINT only sets the flag `flag["hit"]` (the loop stops at its
    next safe point); a second one raises KeyboardInterrupt at once. Outside the main thread
    (no signal handling there) the flag never rises."""
    flag = {"hit": False}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    old = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if flag["hit"]:
            raise KeyboardInterrupt
        flag["hit"] = True

    signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)


class PhaseDriver(abc.ABC):
    """The phase loop of a lab procedure. Subclasses set `self.sim`, `self.checkpoint`,
    `self.checkpoint_every`, the attributes `phases` (phase names in order) and `n_lim`
    (steps a phase may take), call `_start_phases()`, and implement the abstract methods
    below. Optional hooks with a default: `_advance(n)`, `_leave(name)`, `_after(name)`,
    `_limit(name)`, `_accept(name, row)`, `_members_done(name, done, ok)`. `_say` reports
    through `_show(text)`, which the progress display shows (nothing without one)."""

    @abc.abstractmethod
    def _enter(self, name):
        """Enter phase `name` once: a pure change of every member's state."""

    @abc.abstractmethod
    def _criterion(self, name):
        """A host function giving one bool per member (the phase is done when all are
        True), or None for a phase with nothing to run."""

    @abc.abstractmethod
    def _chunk(self, name):
        """Steps to run between two tests of the criterion."""

    @abc.abstractmethod
    def _record(self):
        """One row of the phase's history (a dict of per-member arrays), on the host."""

    @abc.abstractmethod
    def _say(self, row, name, force):
        """Report the row (through `_show`); force: the phase has just ended."""

    @abc.abstractmethod
    def _failure(self, name, row, path):
        """The exception to raise when phase `name` did not converge (state saved at path)."""

    @abc.abstractmethod
    def save(self, path):
        """Write the whole procedure state (a checkpoint) to path, atomically."""

    def _start_phases(self):
        """The loop's own state, at the first phase with nothing recorded."""
        self.history, self.phase_log, self._unconverged = [], [], []
        self.phase, self.entered, self.phase_start = 0, False, 0
        # list counters of earlier Simulations (a resumed process, a rebuilt one) and the
        # run time of earlier processes: a resumed run reports the whole run's numbers
        self._prior = dict(rebuilds=0, reallocations=0)
        self._rebuilds0, self.earlier_s, self.resumed_from = 0, 0.0, None
        self.t0 = time.time()
        self.hooks = Hooks()

    def counters(self):
        """Pair-list rebuilds and reallocations of the whole run (every process, every
        Simulation it used)."""
        return {k: v + getattr(self.sim, k) for k, v in self._prior.items()}

    def _retire_sim(self):
        """Call before replacing `self.sim`: its counts stay in the run's totals."""
        self._prior = self.counters()

    def elapsed(self):
        """Seconds of driver run time, earlier processes included."""
        return self.earlier_s + time.time() - self.t0

    @property
    def _step(self):
        """The most advanced member's step count (host)."""
        return int(np.asarray(self.sim.systems.step).max())

    def _advance(self, n):
        self.sim.run(n, callbacks=self.hooks)

    @property
    def label(self):
        """The run's name, as the progress display shows it."""
        return getattr(self, "name", None) or getattr(getattr(self, "cfg", None), "name", None)

    def _show(self, text, fraction=None):
        """A status line (and the fraction of the run done, where known) for the display."""
        self.hooks.status = text
        if fraction is not None:
            self.hooks.fraction = fraction

    def _due(self, force=False, every=3.0):
        """Whether a status line is due: progress on, and `every` s since the last one (or
        forced, at a phase end)."""
        if not getattr(self, "progress", False):
            return False
        now = time.time()
        if not force and now - getattr(self, "_last", 0.0) < every:
            return False
        self._last = now
        return True

    def _leave(self, name):
        pass

    def records(self):
        """The records taken between chunks: dict of arrays (records, members, ...)."""
        if not self.history:
            return {}
        return {k: np.stack([h[k] for h in self.history]) for k in self.history[0]}

    @staticmethod
    def _load_group(path, group):
        """A flat group of arrays from an HDF5 file ({} if absent)."""
        import h5py
        with h5py.File(path, "r") as f:
            return {k: f[group][k][()] for k in f[group]} if group in f else {}

    def _load_history(self, path, group="history"):
        """The records of a checkpoint, as the list `records()` stacks."""
        rec = self._load_group(path, group)
        if not rec:
            return []
        n = len(next(iter(rec.values())))
        return [{k: v[i] for k, v in rec.items()} for i in range(n)]

    def _restore_position(self, attrs):
        self.phase, self.entered = int(attrs["phase"]), bool(attrs["entered"])
        self.phase_start = int(attrs["phase_start"])
        self.phase_log = json.loads(attrs["phase_log"])
        saved = json.loads(attrs.get("counters", "{}"))
        self._prior = {k: int(saved.get(k, 0)) - getattr(self.sim, k) for k in self._prior}
        self._rebuilds0 = int(attrs.get("rebuilds0", 0))
        self.earlier_s = float(attrs.get("elapsed_s", 0.0))
        self.resumed_from = self._step

    def _position(self):
        return dict(phase=self.phase, entered=self.entered, phase_start=self.phase_start,
                    phase_log=self.phase_log, counters=self.counters(),
                    rebuilds0=self._rebuilds0, elapsed_s=self.elapsed())

    def _save_to(self, path):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.save(path)

    def run(self, fail_path=None, until=None, max_steps=None, callbacks=None):
        """Run the phases in order. `until` (a phase name) stops once that phase is done;
        `max_steps` stops after that many steps in this call (an interruption: the state is
        then whole, and `save` + a resumed driver continue exactly). callbacks: host
        functions called between chunks, at each phase end and at the end
        (jaxdem.callbacks); a driver made with progress=True adds the progress display."""
        try:
            with run_hooks(list(callbacks or ()), getattr(self, "progress", False), self.label,
                           sim=lambda: self.sim) as (self.hooks, _):
                with deferred_sigint() as flag:
                    return self._run(flag, fail_path, until, max_steps)
        finally:
            self.hooks = Hooks()

    def _run(self, flag, fail_path, until, max_steps):
        last_ckpt = start = self._step
        while self.phase < len(self.phases):
            if until is not None and self.phase > self.phases.index(until):
                break
            name = self.phases[self.phase]
            self.hooks.phase, self.hooks.status, self.hooks.fraction = name, None, None
            if not self.entered:
                self._enter(name)
                self.entered = True
                self.phase_start = self._step
            check = self._criterion(name)
            while check is not None:
                taken = self._step - self.phase_start
                done = np.asarray(check()) if taken > 0 else None
                ok = done is not None and bool(np.all(done))
                if not ok and max_steps is not None and self._step - start >= max_steps:
                    return self          # interrupted: the resumed run takes this record
                if flag["hit"] and not ok:   # Ctrl-C: the same safe point as max_steps
                    path = self.checkpoint or fail_path
                    if path:
                        self._save_to(path)
                    raise Interrupted(self._step, path)
                row = self._record()
                self._say(row, name, force=ok)
                if done is not None:
                    self._members_done(name, done, ok)
                if ok:
                    break
                if taken >= self._limit(name):
                    if self._accept(name, row):      # ends unconverged by design; logged
                        self._unconverged.append(dict(phase=name, step=self._step,
                                                      aratio=float(np.max(row["aratio"]))))
                        break
                    if fail_path:
                        self._save_to(fail_path)
                    raise self._failure(name, row, fail_path)
                try:
                    self._advance(min(self._chunk(name), self.n_lim - taken))
                except InstabilityError as exc:
                    exc.path = None
                    if fail_path:
                        self._save_to(fail_path)
                        exc.path = fail_path
                    exc.checkpoint = (self.checkpoint if self.checkpoint
                                      and os.path.exists(self.checkpoint) else None)
                    raise
                if (self.checkpoint and self.checkpoint_every
                        and self._step - last_ckpt >= self.checkpoint_every):
                    self.save(self.checkpoint)
                    last_ckpt = self._step
            self._leave(name)
            total = self.counters()["rebuilds"]
            self.phase_log.append(dict(phase=name, start=self.phase_start, end=self._step,
                                       wall_s=self.elapsed(), rebuilds=total - self._rebuilds0))
            self._rebuilds0 = total
            self._after(name)
            self.hooks.phase_done(self.sim, name)
            self.phase += 1
            self.entered = False
            if self.checkpoint:
                self.save(self.checkpoint)
        return self

    def _after(self, name):
        pass

    def _members_done(self, name, done, ok):
        """After each test of the criterion (done: one bool per member; ok: all done) and its
        record: where members move on one by one (the triaxial seat), they do so here. The
        criterion itself stays pure, so an interrupted run that tests it again on resume
        takes the same decisions."""

    def _limit(self, name):
        """Steps after which the phase is judged (failure unless `_accept`)."""
        return self.n_lim

    def _accept(self, name, row):
        """Whether a phase that reached its limit may end unconverged (default: never)."""
        return False
