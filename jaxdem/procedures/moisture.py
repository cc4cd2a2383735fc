"""Wetting (PFC hill `make_wet gap g_m`): every grain pair within the gap becomes wet."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.dynamics.forces import pair_geometry
from jaxdem.contacts.hill import DRY, WET, HillParams
from jaxdem.scene import with_params


def wet_interaction(scene, name=None):
    """The named interaction (None: the scene's only wet one)."""
    names = [i.name for i in scene.interactions]
    if name is None:
        wet = [i.name for i in scene.interactions if i.wet]
        if len(wet) != 1:
            raise V.ConfigError(f"make_wet: name the interaction to wet; the scene declares "
                                f"{len(wet)} wet interactions {wet} (of {names})")
        name = wet[0]
    V.check_choice("make_wet interaction", name, names)
    return scene.interactions[names.index(name)]


def make_wet(sim, suction, gap, interaction=None):
    """Assign suction psi (Pa; a scalar or one value per batch member) to a Simulation's
    hill interaction `interaction` (a name; None: the scene's only wet interaction) and wet
    every pair within `gap` (m); contacts formed later stay dry.
    Checks on the host, finds the pairs within the gap (the contact list need not hold
    them) and rebuilds the list with them, so from then on it keeps every held bridge
    until it ruptures; then applies the pure `wet_contacts` to every batch member and
    re-evaluates the forces."""
    dtype = sim.systems.dt.dtype
    psi = jnp.broadcast_to(jnp.asarray(suction, dtype), sim.systems.dt.shape)
    first = jax.tree_util.tree_map(lambda a: a[0], sim.systems)
    check_wet(first, sim.scene, float(jnp.min(psi)), gap, interaction)   # every psi >= 0
    inter = wet_interaction(sim.scene, interaction)
    sim.rebuild(bridges={inter.name: sim.pairs_within(inter.name, gap)})
    sim.apply(lambda s, p: wet_contacts(sim.scene, s, p, gap, inter.name), psi)


def check_wet(system, scene, suction, gap, interaction=None):
    """The scene's interaction must be declared wet (its kernel then traces the suction
    branch) and the wetting gap must lie below the rupture distance."""
    V.check_nonnegative("suction", suction)
    V.check_nonnegative("gap", gap)
    if interaction is None and not scene.wet:
        raise V.ConfigError(f"make_wet: interactions {[i.name for i in scene.interactions]} are "
                            "not declared wet=True in the scene, so no kernel has a suction branch")
    inter = wet_interaction(scene, interaction)
    if not inter.wet:
        raise V.ConfigError(f"make_wet: interaction '{inter.name}' is not declared wet=True in the "
                            "scene, so its kernel has no suction branch")
    p = system.params[inter.name]
    if not isinstance(p, HillParams):
        raise V.ConfigError("make_wet applies to hill interactions only")
    # the bodies this interaction joins (grains), not e.g. the much smaller grid balls
    mine = np.isin(np.asarray(system.bodies.group), inter.groups)
    reach = float(np.min(np.asarray(p.rupture))) * float(np.min(np.asarray(system.bodies.radius)[mine]))
    if gap > reach:
        raise V.ConfigError(f"gap {gap} m exceeds the rupture distance of the smallest grains "
                            f"({reach} m): wet bridges would rupture at once")


def wet_contacts(scene, system, suction, gap, interaction=None):
    """Pure: suction on, moisture state WET for pairs with gap <= `gap`, DRY otherwise (all
    DRY at zero suction: a dry member of a batch holds no bridges)."""
    inter = wet_interaction(scene, interaction)
    plist = system.pairs[inter.name]
    g, _, _, valid = pair_geometry(plist, system.bodies)
    wet = valid & (g.gap <= gap) & (jnp.asarray(suction) > 0)
    h = plist.history.replace(moisture=jnp.where(wet, WET, DRY).astype(jnp.int32))
    pairs = {**system.pairs, inter.name: plist.replace(history=h)}
    return with_params(system.replace(pairs=pairs), inter.name, suction=suction)
