"""Run hooks: host functions called between the compiled chunks of a run.

A callback is any callable `cb(event)`; its optional attribute `every` says when it is
called during the time loop:

* an int N > 0: at every step that is a multiple of N (the run cuts its chunks there;
  the compiled step never sees a callback, and cutting a `lax.while_loop` chunk short
  changes no number: the same steps run, the lists are rebuilt at the same steps),
* None: at every chunk boundary (a progress display, which throttles itself),
* 0: never during the loop.

Every callback is also called when a phase of a procedure ends (`event.kind == "phase"`)
and when the run ends (`"end"`); `close()`, where a callback has it, is called last, also
when the run fails. Callbacks read the state (`event.sim.systems`) and must not change it.

`Hooks` holds the callbacks of one run: `Simulation.run(..., callbacks=[...])` makes one,
and a procedure (genesis, triaxial, grid tests) makes one for its whole run and hands it
to each `Simulation.run`, so a display or a writer lives across chunks and phases.
`Progress` is the progress display every long command uses.
"""
from __future__ import annotations

import contextlib
import dataclasses
import sys
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class Event:
    """What a callback is told. kind: "steps" | "phase" | "end"; sim: the Simulation
    (scene, systems with a leading member axis); step, time: the most advanced member's
    step count and simulated time (s); phase: the procedure's phase (the one that ended,
    for kind "phase"); fraction: of the run done, where known; status: a one-line state
    summary from the procedure; label: the run's name."""
    kind: str
    sim: object
    step: int
    time: float
    phase: str | None = None
    fraction: float | None = None
    status: str | None = None
    label: str | None = None


def _step_time(sim):
    s = sim.systems
    return int(np.asarray(s.step).max()), float(np.asarray(s.time).max())


class Hooks:
    """The callbacks of one run and what they are told besides the state: the label, the
    current phase, a status line and the fraction done (set by the procedure)."""

    def __init__(self, callbacks=(), label=None):
        self.callbacks = [c for c in (callbacks or ()) if c is not None]
        self.label, self.phase, self.status, self.fraction = label, None, None, None
        self._next = {}          # id(callback) -> the next step it is due at

    @property
    def shows_status(self):
        """Whether a callback displays the status line (else the procedure stays silent)."""
        return any(getattr(c, "shows_status", False) for c in self.callbacks)

    def add(self, cb):
        self.callbacks.append(cb)

    def _every(self):
        return [(c, int(c.every)) for c in self.callbacks if getattr(c, "every", None)]

    def room(self, sim):
        """Steps until the next multiple-of-N callback is due (None: none is)."""
        every = self._every()
        if not every:
            return None
        step = _step_time(sim)[0]
        return min(n - step % n for _, n in every)

    def _event(self, kind, sim, phase=None):
        step, t = _step_time(sim)
        return Event(kind, sim, step, t, self.phase if phase is None else phase,
                     self.fraction, self.status, self.label)

    def steps(self, sim):
        """After a chunk: the callbacks that are due."""
        if not self.callbacks:
            return
        ev = self._event("steps", sim)
        for c in self.callbacks:
            every = getattr(c, "every", None)
            if every is None:
                c(ev)
            elif every and ev.step >= self._next.get(id(c), 0) and ev.step % every == 0:
                c(ev)
                self._next[id(c)] = ev.step + 1

    def phase_done(self, sim, name):
        ev = self._event("phase", sim, name)
        for c in self.callbacks:
            c(ev)

    def end(self, sim):
        ev = self._event("end", sim)
        for c in self.callbacks:
            c(ev)

    def close(self):
        for c in self.callbacks:
            if hasattr(c, "close"):
                c.close()


def as_hooks(callbacks=None, progress=False, label=None):
    """(hooks, own): the Hooks to use and whether this caller owns them (then it reports
    the end and closes them). A Hooks passed in belongs to the caller that made it."""
    if isinstance(callbacks, Hooks):
        return callbacks, False
    hooks = Hooks(callbacks, label)
    if progress and not hooks.shows_status:
        hooks.add(Progress())
    return hooks, True


@contextlib.contextmanager
def run_hooks(callbacks=None, progress=False, label=None, sim=None):
    """The Hooks of one run as a context: yields (hooks, own). A caller that owns them
    (as_hooks) reports the end when the block finishes normally, to `sim()` (the Simulation
    current then), and closes them however the block ends."""
    hooks, own = as_hooks(callbacks, progress, label)
    try:
        yield hooks, own
        if own:
            hooks.end(sim())
    finally:
        if own:
            hooks.close()


def _terminal(stream):
    """A terminal with a width (a pseudo-terminal without one gets plain lines: a bar
    fitted to zero columns shows nothing)."""
    import os
    try:
        return bool(stream.isatty()) and os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, OSError, ValueError):
        return False


class Progress:
    """The progress display: a tqdm bar on a terminal (one per phase, left on screen when
    the phase ends), plain lines when the stream is not a terminal (a log file, CI), at
    most one every `interval` seconds plus one at each phase end and at the end.

    Shows the label and phase, the step, the steps per second, the fraction done (where
    the run knows it) and the procedure's status line."""
    every = None
    shows_status = True

    def __init__(self, stream=None, interval=None, tty=None):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = _terminal(self.stream) if tty is None else bool(tty)
        self.interval = interval if interval is not None else (0.5 if self.tty else 10.0)
        self.bar, self.key, self.last, self.shut = None, None, 0.0, None

    def _open(self, ev):
        self.key, self.t0, self.step0, self.last = (ev.label, ev.phase), time.time(), ev.step, 0.0
        if self.tty:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=None, desc=self._desc(ev), file=self.stream, leave=True,
                            dynamic_ncols=True, bar_format=self._format(None))

    @staticmethod
    def _format(total):
        if total is None:
            return "{desc}: {elapsed}{postfix}"
        return "{desc}: {percentage:3.0f}%|{bar:20}| {elapsed}<{remaining}{postfix}"

    @staticmethod
    def _desc(ev):
        return " ".join(str(p) for p in (ev.label, ev.phase) if p) or "run"

    def _text(self, ev):
        el = time.time() - self.t0
        parts = [f"step {ev.step}"]
        if el > 1.0 and ev.step > self.step0:
            parts.append(f"{(ev.step - self.step0) / el:.0f} steps/s")
        if ev.status:
            parts.append(ev.status)
        return ", ".join(parts)

    def __call__(self, ev):
        if ev.kind == "end" and self.shut == (ev.label, ev.phase, ev.step):
            return              # the last phase's end, already shown
        if (ev.label, ev.phase) != self.key:
            self.close()
            self._open(ev)
        final = ev.kind in ("phase", "end")
        now = time.time()
        if not final and now - self.last < self.interval:
            return
        self.last = now
        if self.tty:
            if ev.fraction is not None and self.bar.total is None:
                self.bar.total = 1000
                self.bar.bar_format = self._format(1000)
            if ev.fraction is not None:
                self.bar.n = int(round(1000 * min(max(ev.fraction, 0.0), 1.0)))
            self.bar.set_postfix_str(self._text(ev), refresh=False)
            self.bar.refresh()
        else:
            pct = f" {100 * ev.fraction:5.1f} %," if ev.fraction is not None else ""
            print(f"{self._desc(ev)}:{pct} {self._text(ev)} ({now - self.t0:.0f} s)"
                  + (" done" if final else ""), file=self.stream, flush=True)
        if final:
            self.close()
            self.shut = (ev.label, ev.phase, ev.step)

    def close(self):
        if self.bar is not None:
            self.bar.close()
        self.bar, self.key = None, None
