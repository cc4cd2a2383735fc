"""The controller protocol: a control applied after every step of a scene that lists it
(`Scene.controls`), functional like an optax transform.

    state = controller.init(walls, dtype=..., **config)   # host: checks config, builds state
    state, system = controller.apply(state, system)        # traced, after each step

`init` validates its configuration on the host (a bad value names the field and its valid
range before anything compiles) and returns a `@pytree` of traced leaves, so each member of
a vmapped batch carries its own values and switches. `apply` is pure: it reads the System
that has just completed a step (forces, wall loads, dt_prev, step) and returns its new
state and the System with the walls / bodies it drives; any energy it removes or puts in
is booked in the System's `Energy` ledger so `Energy.balance()` stays closed. The state
lives in `System.control[name]`.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional


@dataclasses.dataclass(frozen=True)
class Controller:
    """init(walls, dtype=..., **config) -> state; apply(state, system) -> (state, system).
    check(state, walls): optional host check of a given state against the vessel (raises
    ConfigError). expelling(state) -> bool (traced): optional; True while the control lets
    grains leave through the walls, which the instability check then accepts."""
    init: Callable
    apply: Callable
    check: Optional[Callable] = None
    expelling: Optional[Callable] = None
