"""jaxdem: a differentiable discrete-element simulator in JAX for granular materials with
geogrid.

The names a user needs are importable from here; each is loaded on first use, so
`import jaxdem` stays cheap and a submodule import does not pull in the others.

Build and run a scene: Scene, PairInteraction, BondInteraction, TimestepPolicy, System,
make_system, with_params, hill_params, linear_params, init_controls, make_step,
Simulation, rollout, InstabilityError, ConfigError.
Lab procedures: generate_grid_set, run_grid_test, StaticGridTest, DynamicGridTest,
load_material_config, run_genesis, load_material, make_wet, run_triaxial, run_study,
resilient_modulus, gain_factor, solve_linear_static, solve_nonlinear_static.
Output: read_named, make_writer, Progress.
"""
from __future__ import annotations

import importlib

# public name -> module that defines it
_EXPORTS = {
    "Scene": "jaxdem.scene",
    "PairInteraction": "jaxdem.scene",
    "BondInteraction": "jaxdem.scene",
    "TimestepPolicy": "jaxdem.scene",
    "System": "jaxdem.scene",
    "make_system": "jaxdem.scene",
    "with_params": "jaxdem.scene",
    "hill_params": "jaxdem.contacts.hill",
    "linear_params": "jaxdem.contacts.linear",
    "init_controls": "jaxdem.dynamics.controllers.registry",
    "make_step": "jaxdem.dynamics.step",
    "Simulation": "jaxdem.simulate",
    "rollout": "jaxdem.simulate",
    "InstabilityError": "jaxdem.simulate",
    "ConfigError": "jaxdem.validation",
    "generate_grid_set": "jaxdem.grid.geometry",
    "run_grid_test": "jaxdem.procedures.grid_tests",
    "StaticGridTest": "jaxdem.procedures.grid_tests",
    "DynamicGridTest": "jaxdem.procedures.grid_tests",
    "load_material_config": "jaxdem.procedures.genesis",
    "run_genesis": "jaxdem.procedures.genesis",
    "load_material": "jaxdem.procedures.genesis",
    "make_wet": "jaxdem.procedures.moisture",
    "run_triaxial": "jaxdem.procedures.triaxial",
    "run_study": "jaxdem.procedures.study",
    "resilient_modulus": "jaxdem.measure.response",
    "gain_factor": "jaxdem.measure.gain",
    "solve_linear_static": "jaxdem.statics",
    "solve_nonlinear_static": "jaxdem.statics",
    "read_named": "jaxdem.io.hdf5",
    "make_writer": "jaxdem.io.writers",
    "Progress": "jaxdem.callbacks",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'jaxdem' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
