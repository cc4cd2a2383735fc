"""Calibration of grid parameters against test targets.

    Target(test, output, value, weight)      one target: output `output` of test `test`
    Regularization(weight, center)           an optional prior on the log-parameters:
                                             weight * sum_j (log p_j - log c_j)^2, c = the
                                             grid config's values ("config") or the start
    Problem(grid_path, targets, free, start, path=, regularization=)
                                             the loss sum_k w_k ((y_k(p) - t_k) / t_k)^2 (+ the
                                             prior) of the free parameters (transforms.Bounded),
                                             each test built once on the chosen path (PATHS:
                                             "static" = grid_tests.static.StaticGridTest, linear;
                                             "static-nonlinear" = StaticGridTest(nonlinear=True);
                                             "dynamic" = grid_tests.dynamic.DynamicGridTest), one
                                             jitted value_and_grad of the whole loss
    minimize(problem, method=...)            L-BFGS (default) / Adam (optax) / Nelder-Mead
                                             (scipy, gradient-free baseline); history + stop
    call_cost(problem, z)                    warm wall time of one forward loss call and of one
                                             value-and-grad call: the forward-equivalent cost
                                             of a gradient call
    identifiability(problem, params)         Jacobian of the relative residuals wrt log p, its
                                             singular values / right singular vectors, the
                                             elasticities d log y / d log p and, per pair of
                                             targets, the angle between their gradient
                                             directions and the sensitivity of their ratio
    closing_steps(problem, params, k)        per free parameter: the change that alone closes
                                             target k's residual, and what it does to the others

minimize and call_cost are defined in jaxdem.calibrate.optimize (whose docstring explains
the choice of optimiser: L-BFGS by default), identifiability and closing_steps in
jaxdem.calibrate.identify; this module holds the targets and the loss, and re-exports them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.validation import ConfigError

from jaxdem.calibrate.identify import closing_steps, identifiability  # noqa: F401
from jaxdem.calibrate.optimize import METHODS, call_cost, minimize  # noqa: F401
from jaxdem.calibrate.transforms import Bounded

PATHS = ("static", "static-nonlinear", "dynamic")
CENTERS = ("config", "start")


@dataclass(frozen=True)
class Target:
    test: str
    output: str
    value: float
    weight: float = 1.0

    @property
    def key(self):
        return f"{self.test}.{self.output}"


@dataclass(frozen=True)
class Regularization:
    """A weighted prior on the log-parameters: weight * sum_j (log p_j - log c_j)^2 added to
    the loss, c_j the grid config's value of parameter j (center "config") or its start value
    ("start"). It fixes the directions the targets do not determine (a zero or tiny singular
    value of the Jacobian) at the centre, instead of leaving them to the optimiser's path:
    weight 1e-2 makes a 10 % move of one parameter (0.095 in log) cost as much as a 0.95 %
    residual of one unit-weight target."""
    weight: float
    center: str = "config"

    def __post_init__(self):
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ConfigError(f"regularization.weight must be finite and >= 0; got {self.weight}")
        if self.center not in CENTERS:
            raise ConfigError(f"regularization.center must be one of {', '.join(CENTERS)}; "
                              f"got {self.center!r}")


def make_test(grid, test, tcfg, path="static"):
    """The test object of `path` (PATHS) for `test` on `grid`: obj(values) -> the outputs of
    grid_tests.static.OUTPUTS[test], obj.values0, obj.law. "static-nonlinear" needs
    StaticGridTest's `nonlinear` argument and "dynamic" the module
    jaxdem.procedures.grid_tests.dynamic; a build without them raises a ConfigError naming `path`."""
    import inspect
    from jaxdem.procedures.grid_tests import static as GS
    if path not in PATHS:
        raise ConfigError(f"path must be one of {', '.join(PATHS)}; got {path!r}")
    if path == "static":
        return GS.StaticGridTest(grid, test, tcfg)
    if path == "static-nonlinear":
        if "nonlinear" not in inspect.signature(GS.StaticGridTest).parameters:
            raise ConfigError("path: 'static-nonlinear' needs grid_tests.static.StaticGridTest("
                              "..., nonlinear=True), which this build does not have; use "
                              "path = \"static\"")
        return GS.StaticGridTest(grid, test, tcfg, nonlinear=True)
    try:
        from jaxdem.procedures.grid_tests.dynamic import DynamicGridTest
    except ImportError as exc:
        raise ConfigError("path: 'dynamic' needs jaxdem.procedures.grid_tests.dynamic."
                          f"DynamicGridTest, which this build does not have ({exc}); use "
                          "path = \"static\"") from None
    return DynamicGridTest(grid, test, tcfg)


class Problem:
    """The weighted relative-error loss of `targets` over the free parameters `free` (a list
    of Bounded) of the grid TOML `grid_path`; the other parameters keep the config's values.
    start: {name: value} (absent names: the config's value). path: one of PATHS (make_test).
    regularization: None or a Regularization (the prior is part of the loss; the residuals,
    reports and the Jacobian are the targets' alone). tests: optional {test: test object}
    already built (reused, e.g. by the tests)."""

    def __init__(self, grid_path, targets, free, start=None, tests=None, path="static",
                 regularization=None):
        from jaxdem.grid import generate_grid_set
        from jaxdem.procedures.grid_tests import static as GS
        from jaxdem.procedures import grid_tests as GT
        if not jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", True)
        if path not in PATHS:
            raise ConfigError(f"path must be one of {', '.join(PATHS)}; got {path!r}")
        self.path, self.regularization = path, regularization
        if not targets:
            raise ConfigError("targets: at least one target is needed")
        if not free:
            raise ConfigError("params: at least one free parameter is needed")
        self.grid_path, self.targets, self.free = grid_path, list(targets), list(free)
        self.tests = dict(tests or {})
        for i, t in enumerate(self.targets):
            if t.test not in GT.TESTS:
                raise ConfigError(f"targets[{i}].test: {t.test!r} is not one of {', '.join(GT.TESTS)}")
            if t.output not in GS.OUTPUTS[t.test]:
                raise ConfigError(f"targets[{i}].output: {t.output!r} is not an output of "
                                  f"{t.test}; valid: {', '.join(GS.OUTPUTS[t.test])}")
            if not (math.isfinite(t.value) and t.value != 0):
                raise ConfigError(f"targets[{i}].value must be finite and non-zero; got {t.value}")
            if not (math.isfinite(t.weight) and t.weight > 0):
                raise ConfigError(f"targets[{i}].weight must be finite and > 0; got {t.weight}")
            if t.test not in self.tests:
                grid_cfg, tcfg = GT.load_test_setup(grid_path, t.test)
                self.tests[t.test] = make_test(generate_grid_set(grid_cfg), t.test, tcfg, path)
        any_test = next(iter(self.tests.values()))
        valid = GT.PARAM_NAMES[any_test.law]
        for b in self.free:
            if b.name not in valid:
                raise ConfigError(f"params.{b.name}: not a parameter of this grid "
                                  f"({any_test.law}); valid: {', '.join(valid)}")
        self.names = [b.name for b in self.free]
        self.config_values = {k: float(v) for k, v in any_test.values0.items()}
        start = dict(start or {})
        for k in start:
            if k not in self.names:
                raise ConfigError(f"start: {k!r} is not a free parameter ({', '.join(self.names)})")
        self.start = {k: float(start.get(k, self.config_values[k])) for k in self.names}
        self.z0 = np.array([b.to_free(self.start[b.name]) for b in self.free])
        reg = regularization
        centre = self.start if (reg is not None and reg.center == "start") else self.config_values
        self.center = {k: float(centre[k]) for k in self.names}
        self._log_c = jnp.log(jnp.asarray([self.center[k] for k in self.names]))
        self._reg_w = 0.0 if reg is None else float(reg.weight)
        self.weights = jnp.asarray([t.weight for t in self.targets])
        self.t = jnp.asarray([t.value for t in self.targets])
        self.n_vg = 0          # value-and-grad calls (a host callback in the loss)
        self.n_f = 0           # forward-only loss calls

        def count_vg():
            self.n_vg += 1

        def count_f():
            self.n_f += 1

        def loss_vg(z):
            jax.debug.callback(count_vg)
            return self.loss_of_z(z)

        def loss_f(z):
            jax.debug.callback(count_f)
            return self.loss_of_z(z)

        def loss_aux(z):
            jax.debug.callback(count_vg)
            p = self.params_of_z(z)
            r = self.residuals_of_params(p)
            return jnp.sum(self.weights * r**2) + self.prior_of_params(p), r

        self.loss_vg_fn = loss_vg                       # for optax's line search (value_fn)
        # z -> ((loss, relative residuals), d loss / d z): the one compiled physics
        self.value_grad_residuals = jax.jit(jax.value_and_grad(loss_aux, has_aux=True))
        self.value = jax.jit(loss_f)
        self._outputs = jax.jit(self.outputs_of_params)
        self._jac = jax.jit(jax.jacrev(self._residuals_of_logp))

    def value_and_grad(self, z):
        """z -> (loss, d loss / d z)."""
        (v, _), g = self.value_grad_residuals(z)
        return v, g

    # -- the maps ---------------------------------------------------------------------------
    def params_of_z(self, z):
        return {b.name: b.to_param(z[i]) for i, b in enumerate(self.free)}

    def z_of_params(self, params):
        return np.array([b.to_free(params[b.name]) for b in self.free])

    def _values(self, test, params):
        st = self.tests[test]
        return {k: (params[k] if k in params else v) for k, v in st.values0.items()}

    def outputs_of_params(self, params):
        """{test: the StaticGridTest outputs} at the free parameters `params`."""
        return {test: st(self._values(test, params)) for test, st in self.tests.items()}

    def residuals_of_params(self, params):
        out = self.outputs_of_params(params)
        y = jnp.stack([out[t.test][t.output] for t in self.targets])
        return (y - self.t) / self.t

    def _residuals_of_logp(self, logp):
        return self.residuals_of_params({k: jnp.exp(logp[i]) for i, k in enumerate(self.names)})

    def prior_of_params(self, params):
        """The regularization term weight * sum_j (log p_j - log c_j)^2 (0 without one)."""
        if self._reg_w == 0.0:
            return jnp.asarray(0.0)
        logp = jnp.log(jnp.stack([params[k] for k in self.names]))
        return self._reg_w * jnp.sum((logp - self._log_c) ** 2)

    def loss_of_z(self, z):
        p = self.params_of_z(z)
        r = self.residuals_of_params(p)
        return jnp.sum(self.weights * r**2) + self.prior_of_params(p)

    # -- host-side reports -----------------------------------------------------------------
    def params_dict(self, z):
        return {k: float(v) for k, v in self.params_of_z(jnp.asarray(z)).items()}

    def report(self, params):
        """Per-target value, target, relative residual and the CG check at `params`."""
        out = self._outputs({k: jnp.asarray(v) for k, v in params.items()})
        rows = []
        for t in self.targets:
            y = float(out[t.test][t.output])
            rows.append(dict(test=t.test, output=t.output, target=t.value, weight=t.weight,
                             value=y, rel_residual=(y - t.value) / t.value))
        conv = {test: dict(converged=bool(o.get("converged", True)),
                           cg_residual=float(o.get("residual", float("nan"))))
                for test, o in out.items()}
        return rows, conv

    def jacobian(self, params):
        """d r_k / d log p_j (targets x free parameters) at `params`."""
        logp = jnp.log(jnp.asarray([params[k] for k in self.names]))
        return np.asarray(self._jac(logp))
