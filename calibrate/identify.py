"""What the targets determine at given parameters: the Jacobian of the relative residuals
with respect to log p, its singular values and undetermined directions, the elasticities and
pairwise ratio sensitivities of the targets (`identifiability`), and the one-parameter steps
that close one target's residual (`closing_steps`).

Host-side numpy on a jaxdem.calibrate.core.Problem (its `jacobian` and `report`); also
importable from jaxdem.calibrate.core.
"""
from __future__ import annotations

import math

import numpy as np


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
