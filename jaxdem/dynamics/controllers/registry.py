"""The registered controllers, by the name a Scene lists in `Scene.controls`. They run in
this order after each step whatever the order of the list: the platens after the servo,
since they override it in the strain-controlled directions."""
from __future__ import annotations

from jaxdem import validation as V
from jaxdem.dynamics.controllers import calm, plate, platens, servo

CONTROLLERS = {
    "calm": calm.CONTROLLER,
    "servo": servo.CONTROLLER,
    "platens": platens.CONTROLLER,
    "plate": plate.CONTROLLER,
}


def controller(name):
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise V.ConfigError(f"controller {name!r}: not registered; choose from "
                            f"{sorted(CONTROLLERS)}") from None


def ordered(names):
    """The registered names of `names` in application order (unknown or repeated: ConfigError)."""
    names = tuple(names)
    for n in names:
        controller(n)
    if len(set(names)) != len(names):
        raise V.ConfigError(f"scene.controls: a controller listed twice in {names}")
    return tuple(n for n in CONTROLLERS if n in names)


def init_controls(walls, controls, dtype=None, **configs):
    """{name: controller.init(walls, dtype=dtype, **configs[name])} for each listed name:
    the System.control of a scene with `controls`. A config for a controller that is not
    listed is refused (it would be silently ignored)."""
    import jax.numpy as jnp
    controls = ordered(controls)
    extra = sorted(set(configs) - set(controls))
    if extra:
        raise V.ConfigError(f"controls: configuration for {extra}, which the scene does not "
                            f"list ({list(controls)})")
    dtype = jnp.float64 if dtype is None else dtype
    return {n: controller(n).init(walls, dtype=dtype, **configs.get(n, {})) for n in controls}


def apply_controls(scene, system):
    """Each controller of the scene on a System that has just completed a step; only these
    are traced."""
    import jax
    control = dict(system.control)
    for name in scene.controls:
        with jax.named_scope(f"control_{name}"):
            control[name], system = controller(name).apply(control[name], system)
    return system.replace(control=control)


def expelling(scene, system):
    """True while some listed controller lets grains leave through the walls."""
    import jax.numpy as jnp
    out = jnp.zeros((), bool)
    for name in scene.controls:
        c = controller(name)
        if c.expelling is not None:
            out = out | c.expelling(system.control[name])
    return out


def check_controls(scene, control, walls):
    """Host: System.control holds exactly the scene's controllers, each valid for `walls`."""
    have = () if control is None else tuple(control)
    if set(have) != set(scene.controls):
        raise V.ConfigError(f"control: the scene lists the controllers {list(scene.controls)}, "
                            f"the System's control holds {sorted(have)} (build it with "
                            "jaxdem.dynamics.controllers.init_controls)")
    for name in scene.controls:
        c = controller(name)
        if c.check is not None:
            c.check(control[name], walls)
