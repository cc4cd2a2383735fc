"""The optimisers of a jaxdem.calibrate.core.Problem: `minimize` (L-BFGS, Adam, Nelder-Mead)
and `call_cost` (the forward-equivalent cost of one value-and-grad call); also importable
from jaxdem.calibrate.core.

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

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.validation import ConfigError

METHODS = ("lbfgs", "lbfgs-optax", "adam", "nelder-mead")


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
