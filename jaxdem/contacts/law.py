"""The contact-law protocol: what the engine needs to know about a law, and nothing more.

A pair law (unbonded ball-ball contact) is one `PairLaw` record, a bond law one `BondLaw`
record; contacts/registry.py maps the name an interaction gives (`PairInteraction.law`,
`BondInteraction.law`) to it. The engine (scene.py, dynamics/forces.py) only calls the
record's fields, so a new law is its own module plus one registry line.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Tuple

import jax


@dataclasses.dataclass(frozen=True)
class PairLaw:
    """params: the law's parameter pytree class (System.params[name] holds one).
    check(params, where): raise ConfigError naming the field and its valid range when a
    (host) value is out of range; `where` prefixes the field names in the message.
    reads: the Spheres fields the law uses per body; the engine gathers them for both
    pieces of every pair slot as dicts {field: (P,) array}.
    evaluate(geom, history, body1, body2, params, dt, inter, near_gap, estimate) ->
    ContactResult: force on piece 2 of every slot (contacts/geometry.py conventions);
    `inter` is the static PairInteraction (its switches), near_gap the distance below
    which a pair counts for the timestep stiffness, estimate (static) whether the timestep
    is automatic.
    switches: the PairInteraction switches (e.g. 'wet', 'dashpot') the law implements."""
    params: type
    check: Callable
    reads: Tuple[str, ...]
    evaluate: Callable
    switches: Tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class BondLaw:
    """params, check, reads: as for PairLaw. stiffness(body1, body2, params) ->
    BondStiffness of every bond (the incremental kernel in contacts/bonds.py is shared).
    breaks(state, params) -> (B,) bool: the bonds broken after this increment; None: the
    law has no strength (a `breakable` interaction is refused)."""
    params: type
    check: Callable
    reads: Tuple[str, ...]
    stiffness: Callable
    breaks: Optional[Callable] = None


def gather(law, bodies, idx):
    """{field: bodies.field[idx]} for the fields the law reads."""
    return {f: getattr(bodies, f)[idx] for f in law.reads}


def check_fields(params, where, rules):
    """Run rules {field: check(name, value)} over a params record's fields (host values;
    skipped for traced ones, which are checked where they were made)."""
    for name, rule in rules.items():
        value = getattr(params, name)
        if isinstance(value, jax.core.Tracer):
            continue
        rule(f"{where}.{name}", value)
