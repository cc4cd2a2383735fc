"""Calibration of grid parameters against test targets.

    Target(test, output, value, weight)      one target: output `output` of test `test`
    Regularization(weight, center)           an optional prior on the log-parameters:
                                             weight * sum_j (log p_j - log c_j)^2, c = the
                                             grid config's values ("config") or the start
    Problem(grid_path, targets, free, start, path=, regularization=)
                                             the loss sum_k w_k ((y_k(p) - t_k) / t_k)^2 (+ the
                                             prior) of the free parameters (transforms.Bounded),
                                             each test built once on the chosen path (PATHS:
                                             "static" = grid_statics.StaticGridTest, linear;
                                             "static-nonlinear" = StaticGridTest(nonlinear=True);
                                             "dynamic" = grid_dynamic.DynamicGridTest), one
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

Default optimiser: L-BFGS. The problem is a small (1-6 variables), smooth least-squares fit
whose variables are on a log scale (transforms), so a quasi-Newton method with a line search
converges superlinearly in a few tens of value-and-grad calls, each a linear static solve and
its adjoint; Adam needs a learning rate and hundreds of steps for the same accuracy, and
Nelder-Mead several times the evaluations (it has no gradient). `lbfgs`: optax's L-BFGS
direction (optax.scale_by_lbfgs, two-loop recursion, memory 10) with a host-side Armijo
backtracking line search from the unit step on the one jitted value_and_grad, so the physics
is compiled once per Problem and every line-search trial is a counted call. `lbfgs-optax`:
optax.lbfgs with its zoom (strong Wolfe) line search inside one jitted step: the same
iterates to within a call or two, but tracing the line search costs ~20 s of compilation per
problem (measured on the SS20 SRT: 22 s against 0.8 s for the whole `lbfgs` run).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.validation import ConfigError

from jaxdem.calibrate.transforms import Bounded

METHODS = ("lbfgs", "lbfgs-optax", "adam", "nelder-mead")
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
    grid_statics.OUTPUTS[test], obj.values0, obj.law. "static-nonlinear" needs
    StaticGridTest's `nonlinear` argument and "dynamic" the module
    jaxdem.procedures.grid_dynamic; a build without them raises a ConfigError naming `path`."""
    import inspect
    from jaxdem.procedures import grid_statics as GS
    if path not in PATHS:
        raise ConfigError(f"path must be one of {', '.join(PATHS)}; got {path!r}")
    if path == "static":
        return GS.StaticGridTest(grid, test, tcfg)
    if path == "static-nonlinear":
        if "nonlinear" not in inspect.signature(GS.StaticGridTest).parameters:
            raise ConfigError("path: 'static-nonlinear' needs grid_statics.StaticGridTest("
                              "..., nonlinear=True), which this build does not have; use "
                              "path = \"static\"")
        return GS.StaticGridTest(grid, test, tcfg, nonlinear=True)
    try:
        from jaxdem.procedures.grid_dynamic import DynamicGridTest
    except ImportError as exc:
        raise ConfigError("path: 'dynamic' needs jaxdem.procedures.grid_dynamic."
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
        from jaxdem.procedures import grid_statics as GS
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


def identifiability(problem, params, rel=1e-3):
    """The Jacobian J = d r / d log p at `params`, its singular values (padded with zeros to
    the number of parameters: more parameters than targets leave exact null directions), the
    right singular vectors, the condition number s_max / s_min, and the undetermined
    directions: right singular vectors whose singular value is below rel * s_max, with the
    parameters that carry >= 10 % of such a direction (by squared component).

    Also the elasticities E_kj = d log y_k / d log p_j = J_kj / (1 + r_k), and per pair of
    targets (a, b) (`pairs`): the angle between their gradient directions E_a, E_b (0 deg:
    parallel, the two outputs move together whatever the parameters do), the model's and the
    targets' ratio y_a / y_b, the ratio's elasticities E_a - E_b with their norm, and the
    smallest change of log p that closes the ratio's gap to first order, gap E / |E|^2 (gap
    = log(target ratio / model ratio)), with the largest factor it asks of one parameter.
    Targets whose ratio barely responds (|E_a - E_b| small against the gap) cannot both be
    met with parameters near `params`, whatever the optimiser."""
    J = problem.jacobian(params)
    rows, _ = problem.report(params)
    r = np.array([row["rel_residual"] for row in rows])
    E = J / (1.0 + r)[:, None]
    n = J.shape[1]
    _, s, vt = np.linalg.svd(J, full_matrices=True)
    s = np.concatenate([s, np.zeros(n - len(s))])
    smax = float(s[0]) if len(s) else 0.0
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    und, names = [], set()
    for i in range(n):
        if s[i] < rel * smax or smax == 0:
            v = vt[i]
            und.append(dict(singular_value=float(s[i]),
                            direction={k: float(v[j]) for j, k in enumerate(problem.names)}))
            names.update(k for j, k in enumerate(problem.names) if v[j] ** 2 >= 0.1)
    pairs = []
    keys = [t.key for t in problem.targets]
    for a in range(len(rows)):
        for b in range(a + 1, len(rows)):
            ea, eb = E[a], E[b]
            na, nb = np.linalg.norm(ea), np.linalg.norm(eb)
            cosang = float(np.clip(ea @ eb / (na * nb), -1.0, 1.0)) if na * nb > 0 else float("nan")
            g = ea - eb
            gn = float(np.linalg.norm(g))
            model = rows[a]["value"] / rows[b]["value"]
            target = rows[a]["target"] / rows[b]["target"]
            gap = math.log(target / model)
            pair = dict(targets=[keys[a], keys[b]], angle_deg=math.degrees(math.acos(cosang)),
                        model_ratio=model, target_ratio=target, log_gap=gap,
                        ratio_elasticities={k: float(g[j]) for j, k in enumerate(problem.names)},
                        ratio_elasticity_norm=gn, min_norm_log_step=None,
                        min_norm_log_step_norm=None, largest_factor=None)
            if gn > 1e-12:                  # a ratio the parameters do not move: no step
                step = gap * g / gn**2
                jmax = int(np.argmax(np.abs(step)))
                pair.update(min_norm_log_step={k: float(step[j]) for j, k in enumerate(problem.names)},
                            min_norm_log_step_norm=float(np.linalg.norm(step)),
                            largest_factor={problem.names[jmax]: float(np.exp(step[jmax]))})
            pairs.append(pair)
    return dict(jacobian=J.tolist(), rows=keys,
                columns=[f"log {k}" for k in problem.names], singular_values=s.tolist(),
                right_singular_vectors=vt.tolist(), condition_number=cond,
                threshold_rel=rel, undetermined_directions=und,
                undetermined_parameters=[k for k in problem.names if k in names],
                rel_residuals=r.tolist(), elasticities=E.tolist(), pairs=pairs)


def closing_steps(problem, params, k, ident=None, evaluate=False, max_factor=10.0):
    """What closing target k's residual with one free parameter at a time does, from the
    elasticities at `params` (identifiability's, or `ident` if given): for each parameter j,
    the first-order change d log p_j = -log(1 + r_k) / E_kj (its factor exp(d)), and every
    target's predicted residual after it, (1 + r_i) exp(E_ij d) - 1. Parameters whose factor
    is beyond max_factor (either way), or outside their bounds, are listed with
    `reachable` False. evaluate: also the residuals of the problem's model at the changed
    parameter (one forward solve of every test per reachable parameter; `evaluated`)."""
    ident = identifiability(problem, params) if ident is None else ident
    E = np.asarray(ident["elasticities"])
    r = np.asarray(ident["rel_residuals"])
    keys = ident["rows"]
    out = []
    for j, b in enumerate(problem.free):
        name = b.name
        e = E[k, j]
        row = dict(param=name, elasticity=float(e))
        if abs(e) < 1e-12:
            out.append(dict(row, reachable=False, log_step=None, factor=None))
            continue
        d = -math.log1p(r[k]) / e
        new = params[name] * math.exp(d)
        ok = (abs(d) <= math.log(max_factor) and new > b.lo and (b.hi is None or new < b.hi))
        pred = {keys[i]: float((1 + r[i]) * math.exp(E[i, j] * d) - 1) for i in range(len(keys))}
        row.update(log_step=float(d), factor=float(math.exp(d)), value=float(new),
                   reachable=bool(ok), predicted_rel_residuals=pred)
        if evaluate and ok:
            rows, _ = problem.report(dict(params, **{name: new}))
            row["evaluated_rel_residuals"] = {f"{q['test']}.{q['output']}": q["rel_residual"]
                                              for q in rows}
        out.append(row)
    return dict(target=keys[k], rel_residual=float(r[k]), steps=out)


def call_cost(problem, z, min_repeats=1, max_repeats=20, budget_s=2.0):
    """Warm wall times of one forward loss call (problem.value) and one value-and-grad call
    (problem.value_grad_residuals) at z, each the best of min_repeats to max_repeats warm
    calls (repeated while their total stays under budget_s), after one compiling call each;
    and their ratio: the cost of one gradient call in forward-equivalents. It also compiles
    both, so optimiser runs after it are timed without compilation. The calls are counted by
    the problem like any other (minimize counts its own calls only)."""
    z = jnp.asarray(z, jnp.float64)
    best = {}
    for name, fn in (("forward_s", problem.value), ("value_and_grad_s", problem.value_grad_residuals)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(z))
        best[name.replace("_s", "_first_call_s")] = time.perf_counter() - t0
        ts = []
        while len(ts) < min_repeats or (len(ts) < max_repeats and sum(ts) < budget_s):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(z))
            ts.append(time.perf_counter() - t0)
        best[name] = min(ts)
        best[name.replace("_s", "_repeats")] = len(ts)
    best["ratio"] = best["value_and_grad_s"] / best["forward_s"]
    return best


def minimize(problem, method="lbfgs", max_iter=100, rtol=1e-12, gtol=1e-8, ftol=0.0,
             learning_rate=0.05, memory_size=10, z0=None):
    """Minimise problem's loss from problem.z0 (or z0). Stops (first that holds): gradient
    norm (wrt the unconstrained variables) <= gtol; loss <= ftol; relative loss change
    |L_k - L_k-1| / L_k-1 <= rtol; max_iter iterations. Nelder-Mead: scipy's own rules with
    xatol = fatol = rtol-derived tolerances and maxiter. Returns a dict: z, params, loss,
    history (per iteration: loss, params, grad_norm, evaluations so far), stop, n_vg (value-
    and-grad calls) or n_f (forward calls), wall_s."""
    import optax
    if method not in METHODS:
        raise ConfigError(f"optimizer.method: {method!r} is not one of {', '.join(METHODS)}")
    z = jnp.asarray(problem.z0 if z0 is None else z0, jnp.float64)
    history, stop = [], "max_iter"
    n_vg0, n_f0 = problem.n_vg, problem.n_f
    t0 = time.perf_counter()

    def record(k, loss, zk, gnorm, res=None):
        history.append(dict(iter=k, loss=float(loss), params=problem.params_dict(zk),
                            rel_residuals=None if res is None else np.asarray(res).tolist(),
                            grad_norm=None if gnorm is None else float(gnorm),
                            n_vg=problem.n_vg - n_vg0, n_f=problem.n_f - n_f0))

    if method == "nelder-mead":
        from scipy.optimize import minimize as sp_min
        f = lambda x: float(problem.value(jnp.asarray(x)))
        it = [0]

        def cb(xk):
            it[0] += 1
            record(it[0], f_cache.get(tuple(xk), f(xk)), xk, None)

        f_cache = {}

        def fc(x):
            v = f(x)
            f_cache[tuple(x)] = v
            return v

        record(0, fc(np.asarray(z)), np.asarray(z), None)
        res = sp_min(fc, np.asarray(z), method="Nelder-Mead", callback=cb,
                     options=dict(maxiter=max_iter, xatol=1e-9, fatol=max(ftol, 1e-20),
                                  adaptive=False))
        zf = jnp.asarray(res.x)
        stop = "converged (scipy xatol/fatol)" if res.success else f"scipy: {res.message}"
        loss = float(res.fun)
    else:
        def vgf(z):                             # the physics, compiled once per Problem
            (v, r), g = problem.value_grad_residuals(z)
            cur[0] = r
            return v, g

        cur = [None]                            # the residuals of the last call
        if method == "lbfgs-optax":             # optax.lbfgs: zoom line search inside jit
            opt = optax.lbfgs(memory_size=memory_size)
            vg = optax.value_and_grad_from_state(problem.loss_vg_fn)

            @jax.jit
            def step(z, state):
                v, g = vg(z, state=state)
                u, state = opt.update(g, state, z, value=v, grad=g, value_fn=problem.loss_vg_fn)
                return optax.apply_updates(z, u), state, v, g
        elif method == "lbfgs":                 # optax's L-BFGS direction, host line search
            opt = optax.scale_by_lbfgs(memory_size=memory_size)
            direction = jax.jit(opt.update)
        else:
            opt = optax.adam(learning_rate)
            adam = jax.jit(opt.update)
        state = opt.init(z)
        prev = None
        zf, loss = z, None
        v, g = vgf(z)
        for k in range(max_iter + 1):
            if method == "lbfgs-optax":
                znew, nstate, v, g = step(z, state)
            v, gn = float(v), float(jnp.linalg.norm(g))
            record(k, v, z, gn, None if method == "lbfgs-optax" else cur[0])
            zf, loss = z, v
            if not math.isfinite(v):
                stop = "non-finite loss"
                break
            if gn <= gtol:
                stop = f"grad_norm <= gtol ({gtol:g})"
                break
            if v <= ftol:
                stop = f"loss <= ftol ({ftol:g})"
                break
            if prev is not None and abs(prev - v) <= rtol * prev:
                stop = f"relative loss change <= rtol ({rtol:g})"
                break
            if k == max_iter:
                break
            prev = v
            if method == "lbfgs-optax":
                z, state = znew, nstate
            elif method == "adam":
                u, state = adam(g, state, z)
                z = optax.apply_updates(z, u)
                v, g = vgf(z)
            else:
                r_prev = cur[0]
                z, v, g, state, ok = _lbfgs_step(vgf, direction, z, v, g, state, opt)
                if not ok:
                    cur[0] = r_prev
                    record(k + 1, v, z, float(jnp.linalg.norm(g)))
                    zf, loss, stop = z, v, "line search failed (no decrease along -grad)"
                    break
    return dict(method=method, z=np.asarray(zf).tolist(), params=problem.params_dict(zf),
                loss=float(loss), iterations=len(history) - 1, history=history, stop=stop,
                n_vg=problem.n_vg - n_vg0, n_f=problem.n_f - n_f0,
                wall_s=time.perf_counter() - t0)


def _lbfgs_step(vgf, direction, z, v, g, state, opt, c1=1e-4, shrink=0.5, max_trials=40):
    """One L-BFGS step: optax's two-loop direction d = -H g (scale_by_lbfgs, its memory
    updated with the last accepted step), then a backtracking Armijo line search from the
    unit step, each trial one (counted) call of the jitted value_and_grad; a non-descent
    direction, or a step without positive curvature (y.s <= 0, which Armijo alone does not
    exclude), restarts the memory (the next direction is the scaled -g). Returns (z, v, g, state, ok)."""
    u, nstate = direction(g, state, z)
    d = -u
    slope = float(jnp.vdot(g, d))
    if not slope < 0:
        nstate = opt.init(z)
        u, nstate = direction(g, nstate, z)
        d, slope = -u, float(jnp.vdot(g, -u))
    t = 1.0
    for _ in range(max_trials):
        zt = z + t * d
        vt, gt = vgf(zt)
        vt = float(vt)
        if math.isfinite(vt) and vt <= v + c1 * t * slope:
            if not float(jnp.vdot(gt - g, zt - z)) > 0:     # no curvature: restart the memory
                nstate = opt.init(zt)
            return zt, vt, gt, nstate, True
        t *= shrink
    return z, v, g, state, False
