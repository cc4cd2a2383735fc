"""The host loop shared by the lab procedures (genesis, the triaxial test).

A procedure is a sequence of phases. Each phase is entered once (a pure change of every
member's state), then runs compiled chunks of steps until its criterion holds for every
member, tested on the host between chunks and only after at least one chunk (as PFC's
`solve` cycles before it tests). Between chunks the driver records, prints progress and
writes checkpoints; a phase still unconverged after n_lim steps saves the state and raises.
Subclasses say what the phases are and do; the loop, the records and their storage are here.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np


class PhaseDriver:
    """Subclasses set `self.sim`, `self.checkpoint`, `self.checkpoint_every`, call
    `_start_phases()`, and define
    `phases`, `_enter(name)`, `_criterion(name)` (a host function giving one bool per member,
    or None for a phase with nothing to run), `_chunk(name)`, `n_lim`, `_record()`,
    `_say(row, name, force)`, `_failure(name, row, path)` (the exception to raise) and
    `save(path)`. Optional hooks: `_advance(n)`, `_leave(name)`."""

    def _start_phases(self):
        """The loop's own state, at the first phase with nothing recorded."""
        self.history, self.phase_log, self._unconverged = [], [], []
        self.phase, self.entered, self.phase_start = 0, False, 0
        self._rebuilds0 = 0
        self.t0 = time.time()

    @property
    def _step(self):
        """The most advanced member's step count (host)."""
        return int(np.asarray(self.sim.systems.step).max())

    def _advance(self, n):
        self.sim.run(n)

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

    def _position(self):
        return dict(phase=self.phase, entered=self.entered, phase_start=self.phase_start,
                    phase_log=self.phase_log)

    def run(self, fail_path=None, until=None, max_steps=None):
        """Run the phases in order. `until` (a phase name) stops once that phase is done;
        `max_steps` stops after that many steps in this call (an interruption: the state is
        then whole, and `save` + a resumed driver continue exactly)."""
        last_ckpt = start = self._step
        while self.phase < len(self.phases):
            if until is not None and self.phase > self.phases.index(until):
                break
            name = self.phases[self.phase]
            if not self.entered:
                self._enter(name)
                self.entered = True
                self.phase_start = self._step
            check = self._criterion(name)
            while check is not None:
                taken = self._step - self.phase_start
                ok = taken > 0 and bool(np.all(check()))
                if not ok and max_steps is not None and self._step - start >= max_steps:
                    return self          # interrupted: the resumed run takes this record
                row = self._record()
                self._say(row, name, force=ok)
                if ok:
                    break
                if taken >= self._limit(name):
                    if self._accept(name, row):      # ends unconverged by design; logged
                        self._unconverged.append(dict(phase=name, step=self._step,
                                                      aratio=float(np.max(row["aratio"]))))
                        break
                    if fail_path:
                        os.makedirs(os.path.dirname(os.path.abspath(fail_path)), exist_ok=True)
                        self.save(fail_path)
                    raise self._failure(name, row, fail_path)
                self._advance(min(self._chunk(name), self.n_lim - taken))
                if (self.checkpoint and self.checkpoint_every
                        and self._step - last_ckpt >= self.checkpoint_every):
                    self.save(self.checkpoint)
                    last_ckpt = self._step
            self._leave(name)
            self.phase_log.append(dict(phase=name, start=self.phase_start, end=self._step,
                                       wall_s=time.time() - self.t0,
                                       rebuilds=self.sim.rebuilds - self._rebuilds0))
            self._rebuilds0 = self.sim.rebuilds
            self._after(name)
            self.phase += 1
            self.entered = False
            if self.checkpoint:
                self.save(self.checkpoint)
        return self

    def _after(self, name):
        pass

    def _limit(self, name):
        """Steps after which the phase is judged (failure unless `_accept`)."""
        return self.n_lim

    def _accept(self, name, row):
        """Whether a phase that reached its limit may end unconverged (default: never)."""
        return False
