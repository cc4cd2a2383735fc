"""Writers: run hooks that save the state as frames for post-processing.

`WRITERS` maps a writer's name to its class; `make_writer(name, out_dir, every)` builds one.
A new writer is one module with a `Writer` subclass (its `frame(scene, system, step, time)`
writes one state) and one line here. A writer is a callback (jaxdem.callbacks): it writes a
frame every `every` steps (None: none during the loop), at the end of each phase and at the
end of the run, of batch member `member`.
"""
from __future__ import annotations

import importlib

import jax

# name -> "module:Class", imported when used (a writer's file format library is optional
# for the rest of jaxdem)
WRITERS = {
    "vtk": "jaxdem.io.vtk:VTKWriter",
}


def writer_class(name):
    if name not in WRITERS:
        from jaxdem.validation import ConfigError
        raise ConfigError(f"writer '{name}': unknown; known writers: {', '.join(sorted(WRITERS))}")
    module, cls = WRITERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_writer(name, out_dir, every=None, **kw):
    return writer_class(name)(out_dir, every=every, **kw)


def member_system(systems, k):
    return jax.tree_util.tree_map(lambda a: a[k], systems)


class Writer:
    """Base of the writers: decides when to write; subclasses say how (`frame`, `close`)."""

    def __init__(self, out_dir, every=None, member=0, phases=True):
        self.out_dir, self.member, self.phases = out_dir, int(member), phases
        self.every = int(every) if every else 0       # 0: not during the time loop

    def __call__(self, ev):
        if ev.kind == "phase" and not self.phases:
            return
        system = member_system(ev.sim.systems, self.member)
        self.frame(ev.sim.scene, system, ev.step, ev.time)

    def write(self, scene, system):
        """One frame of a single (unbatched) system, outside a run (an export)."""
        import numpy as np
        self.frame(scene, system, int(np.asarray(system.step)), float(np.asarray(system.time)))

    def frame(self, scene, system, step, time):
        raise NotImplementedError

    def close(self):
        pass
