"""Controllers applied after every step of a scene that lists them (`Scene.controls`): the
protocol in base.py, one module per controller, the names in registry.py."""
from jaxdem.dynamics.controllers.base import Controller
from jaxdem.dynamics.controllers.platens import control_strain, strain_landed
from jaxdem.dynamics.controllers.registry import (CONTROLLERS, apply_controls, controller,
                                                  init_controls)
from jaxdem.dynamics.controllers.servo import servo_error

__all__ = ["CONTROLLERS", "Controller", "apply_controls", "control_strain", "controller",
           "init_controls", "servo_error", "strain_landed"]
