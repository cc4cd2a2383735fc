"""Wetting (PFC hill `make_wet gap g_m`): every grain pair within the gap becomes wet."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.dynamics.forces import pair_geometry
from jaxdem.contacts.hill import DRY, WET, HillParams


def make_wet(sim, suction, gap, interaction=0):
    """Assign suction psi (Pa; a scalar or one value per batch member) to a Simulation's
    hill interaction and wet every pair within `gap` (m); contacts formed later stay dry.
    Checks on the host, finds the pairs within the gap (the contact list need not hold
    them) and rebuilds the list with them, so from then on it keeps every held bridge
    until it ruptures; then applies the pure `wet_contacts` to every batch member and
    re-evaluates the forces."""
    dtype = sim.systems.dt.dtype
    psi = jnp.broadcast_to(jnp.asarray(suction, dtype), sim.systems.dt.shape)
    first = jax.tree_util.tree_map(lambda a: a[0], sim.systems)
    check_wet(first, sim.scene, float(jnp.min(psi)), gap, interaction)   # every psi >= 0
    sim.rebuild(bridges={interaction: sim.pairs_within(interaction, gap)})
    sim.apply(lambda s, p: wet_contacts(s, p, gap, interaction), psi)


def check_wet(system, scene, suction, gap, interaction=0):
    """The scene's interaction must be declared wet (its kernel then traces the suction
    branch) and the wetting gap must lie below the rupture distance."""
    V.check_nonnegative("suction", suction)
    V.check_nonnegative("gap", gap)
    inter = scene.interactions[interaction]
    if not inter.wet:
        raise V.ConfigError(f"make_wet: interaction '{inter.name}' is not declared wet=True in the "
                            "scene, so its kernel has no suction branch")
    p = system.params[interaction]
    if not isinstance(p, HillParams):
        raise V.ConfigError("make_wet applies to hill interactions only")
    # the bodies this interaction joins (grains), not e.g. the much smaller grid balls
    mine = np.isin(np.asarray(system.bodies.group), inter.groups)
    reach = float(np.min(np.asarray(p.rupture))) * float(np.min(np.asarray(system.bodies.radius)[mine]))
    if gap > reach:
        raise V.ConfigError(f"gap {gap} m exceeds the rupture distance of the smallest grains "
                            f"({reach} m): wet bridges would rupture at once")


def wet_contacts(system, suction, gap, interaction=0):
    """Pure: suction on, moisture state WET for pairs with gap <= `gap`, DRY otherwise (all
    DRY at zero suction: a dry member of a batch holds no bridges)."""
    p = system.params[interaction]
    plist = system.pairs[interaction]
    g, _, _, valid = pair_geometry(plist, system.bodies)
    wet = valid & (g.gap <= gap) & (jnp.asarray(suction) > 0)
    h = plist.history.replace(moisture=jnp.where(wet, WET, DRY).astype(jnp.int32))
    pairs = list(system.pairs)
    pairs[interaction] = plist.replace(history=h)
    params = list(system.params)
    params[interaction] = p.replace(suction=jnp.asarray(suction, p.suction.dtype))
    return system.replace(pairs=tuple(pairs), params=tuple(params))
