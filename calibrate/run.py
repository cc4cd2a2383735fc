"""`jaxdem calibrate CONFIG --out DIR`: the calibration TOML, the run and its outputs.

CONFIG (strict: every problem one ConfigError naming its dotted field):

    grid = "../grids/ss20_pb.toml"   # the grid TOML (relative to CONFIG)
    path = "static"                  # the model the loss is built on (core.make_test):
                                     #   "static"           linear static solves (default)
                                     #   "static-nonlinear" geometrically non-linear static
                                     #                      solves (StaticGridTest nonlinear=True)
                                     #   "dynamic"          the damped dynamic test,
                                     #                      differentiated through its rollout
                                     #                      (grid_tests.DynamicGridTest)
                                     # a path this build lacks is a ConfigError naming `path`
    [optimizer]                      # all optional
    method = "lbfgs"                 # lbfgs (default) | lbfgs-optax | adam | nelder-mead
    max_iter = 100
    rtol = 1e-12                     # relative loss change
    gtol = 1e-8                      # gradient norm (unconstrained variables)
    ftol = 0.0                       # absolute loss
    learning_rate = 0.05             # adam
    memory_size = 10                 # lbfgs
    baseline = true                  # also Nelder-Mead from the same start (forward calls)
    baseline_max_iter = 2000         # its iteration limit
    [regularization]                 # optional: a prior on the log-parameters (core.Regularization)
    weight = 1e-2                    # loss += weight * sum_j (log p_j - log c_j)^2
    center = "config"                # c: the grid config's values (default) | "start"
    [analysis]                       # optional
    at_start = false                 # also the Jacobian analysis and, per target, the
                                     # one-parameter closing steps at the start (core.closing_steps)
    [[targets]]
    test = "srt"                     # srt | mat | asm
    output = "force_at_1pct_N"       # an output of the static test (grid_tests.OUTPUTS)
    value = 127.0
    weight = 1.0                     # optional
    [params.emod]                    # one table per free parameter
    lo = 1e7                         # required
    hi = 1e11                        # optional (absent: log map, lo > 0)
    start = 4.2e8                    # optional (absent: the grid config's value)

Outputs in DIR (atomic): summary.json, calibrated_grid.toml (the grid TOML with the calibrated
values, for `jaxdem grid-test`), convergence.png. summary.json has the answer, each target's
residual at the start and the answer, the iterations, value-and-grad and forward calls, the
measured cost of one value-and-grad call in forward calls (`call_cost`) and the total in
forward-equivalents, the Jacobian analysis at the answer (`identifiability`: singular values,
elasticities, and per pair of targets the angle between their gradient directions and the
sensitivity of their ratio), and, with at_start, the same at the start
(`identifiability_start`) with the one-parameter closing steps of each target (`closing_start`).
"""
from __future__ import annotations

import os
import time

import numpy as np

from jaxdem import config as C
from jaxdem.calibrate.core import (METHODS, PATHS, Problem, Regularization, Target,
                                   call_cost, closing_steps, identifiability, minimize)
from jaxdem.calibrate.transforms import Bounded
from jaxdem.validation import ConfigError

OPT_SCHEMA = dict(method=str, max_iter=int, rtol=float, gtol=float, ftol=float,
                  learning_rate=float, memory_size=int, baseline=bool, baseline_max_iter=int)
OPT_DEFAULTS = dict(method="lbfgs", max_iter=100, rtol=1e-12, gtol=1e-8, ftol=0.0,
                    learning_rate=0.05, memory_size=10, baseline=True, baseline_max_iter=2000)
TOP = ("grid", "path", "optimizer", "regularization", "analysis", "targets", "params")


def load_calibration_config(path):
    """The checked calibration config as a dict: grid (absolute path), path, optimizer (with
    defaults), targets (list of Target), free (list of Bounded), start ({name: value})."""
    raw = C.read_toml(path)
    p = C.Problems(path)
    for k, v in raw.items():
        if k not in TOP:
            p.add(C.unknown(k, v, k, TOP, ""))
    grid = raw.get("grid")
    if grid is None:
        p.add("grid is required (the grid TOML to calibrate)")
    elif not isinstance(grid, str):
        p.add(f"grid must be a path (text); got {C.describe(grid)}")
    else:
        grid = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path)), grid))
        if not os.path.isfile(grid):
            p.add(f"grid: file not found: {grid}")
    mode = raw.get("path", "static")
    if mode not in PATHS:
        p.add(f"path must be one of {', '.join(repr(x) for x in PATHS)}; got {C.describe(mode)}")
    reg = None
    rg = C.from_schema(raw.get("regularization", {}), "regularization",
                       dict(weight=float, center=str), p)
    if "regularization" in raw and rg is not None:
        if "weight" not in rg:
            p.add("regularization.weight is required (the prior's weight, >= 0)")
        else:
            with p.collect():
                reg = Regularization(rg["weight"], rg.get("center", "config"))
    an = C.from_schema(raw.get("analysis", {}), "analysis", dict(at_start=bool), p) or {}
    opt = dict(OPT_DEFAULTS)
    o = C.from_schema(raw.get("optimizer", {}), "optimizer", OPT_SCHEMA, p)
    if o:
        opt.update(o)
        if opt["method"] not in METHODS:
            p.add(f"optimizer.method: {opt['method']!r} is not one of {', '.join(METHODS)}")
        if opt["max_iter"] < 1:
            p.add(f"optimizer.max_iter must be >= 1; got {opt['max_iter']}")
        for k in ("rtol", "gtol", "ftol"):
            if not opt[k] >= 0:
                p.add(f"optimizer.{k} must be >= 0; got {opt[k]}")
        if opt["baseline_max_iter"] < 1:
            p.add(f"optimizer.baseline_max_iter must be >= 1; got {opt['baseline_max_iter']}")
        if not opt["learning_rate"] > 0:
            p.add(f"optimizer.learning_rate must be > 0; got {opt['learning_rate']}")
    targets = []
    tl = raw.get("targets")
    if not isinstance(tl, list) or not tl:
        p.add("targets is required: one or more [[targets]] tables (test, output, value, weight)")
        tl = []
    for i, t in enumerate(tl):
        d = C.from_schema(t, f"targets[{i}]", dict(test=str, output=str, value=float,
                                                  weight=float), p,
                          required=("test", "output", "value"))
        if d:
            targets.append(Target(d["test"], d["output"], d["value"], d.get("weight", 1.0)))
    free, start = [], {}
    pt = raw.get("params")
    if not isinstance(pt, dict) or not pt:
        p.add("params is required: one [params.NAME] table (lo, hi, start) per free parameter")
        pt = {}
    for name, t in pt.items():
        d = C.from_schema(t, f"params.{name}", dict(lo=float, hi=float, start=float), p,
                          required=("lo",))
        if d:
            with p.collect():
                try:
                    b = Bounded(name, d["lo"], d.get("hi"))
                except ConfigError as exc:
                    raise ConfigError(f"params.{exc}") from None
                free.append(b)
                if "start" in d:
                    start[name] = d["start"]
                    try:
                        b.to_free(d["start"])
                    except ConfigError as exc:
                        raise ConfigError(f"params.{name}.start: {exc}") from None
    p.raise_if_any()
    return dict(source=os.path.abspath(path), grid=grid, path=mode, optimizer=opt,
                regularization=reg, analysis=dict(at_start=bool(an.get("at_start", False))),
                targets=targets, free=free, start=start)


# -- the calibrated grid TOML ----------------------------------------------------------------

def calibrated_grid_toml(grid_path, params, source=""):
    """The text of the grid TOML with `params` replacing its values in [grid] and in every
    [variants.*] table that overrides them."""
    raw = C.read_toml(grid_path)
    for k, v in params.items():
        raw.setdefault("grid", {})[k] = float(v)
        for var in raw.get("variants", {}).values():
            if isinstance(var, dict) and k in var:
                var[k] = float(v)
    one = lambda x: " ".join(str(x).splitlines())          # a comment is one line
    head = (f"# Calibrated by `jaxdem calibrate {one(source)}` from {one(grid_path)}:\n# "
            + ", ".join(f"{k} = {v:.9g}" for k, v in params.items()))
    return C.dumps_toml(raw, head)


# -- the run ---------------------------------------------------------------------------------

def run_calibration(cfg, out_dir, verify=False, progress=None, tests=None):
    """Calibrate (cfg from load_calibration_config), write summary.json, calibrated_grid.toml
    and convergence.png in out_dir; returns the summary dict. verify: rerun each target's
    test dynamically on the calibrated TOML (verify_dynamic; `dynamic_verify`). tests:
    optional {test: test object} already built for this grid and path (reused)."""
    from jaxdem.io.atomic import atomic_path, check_writable, write_json
    from jaxdem.grid import load_grid_config
    check_writable(out_dir)
    t0 = time.perf_counter()
    prob = Problem(cfg["grid"], cfg["targets"], cfg["free"], cfg["start"], tests=tests,
                   path=cfg["path"], regularization=cfg.get("regularization"))
    o = cfg["optimizer"]
    kw = dict(max_iter=o["max_iter"], rtol=o["rtol"], gtol=o["gtol"], ftol=o["ftol"],
              learning_rate=o["learning_rate"], memory_size=o["memory_size"])
    cost = call_cost(prob, prob.z0)         # compiles both calls: the optimisers run warm
    res = minimize(prob, o["method"], **kw)
    if progress:
        progress(f"{o['method']}: loss {res['loss']:.3e} after {res['iterations']} iterations "
                 f"({res['stop']})")
    fe = res["n_f"] + cost["ratio"] * res["n_vg"]
    rows0, _ = prob.report(prob.start)
    rows, conv = prob.report(res["params"])
    ident = identifiability(prob, res["params"])
    reg = cfg.get("regularization")
    summary = dict(config=cfg["source"], grid=cfg["grid"], path=cfg["path"], optimizer=o,
                   regularization=None if reg is None else dict(weight=reg.weight,
                                                                center=reg.center,
                                                                center_values=prob.center),
                   free={b.name: dict(lo=b.lo, hi=b.hi, map=b.kind) for b in cfg["free"]},
                   start=prob.start, config_values={k: prob.config_values[k] for k in prob.names},
                   answer=res["params"], loss_start=float(prob.value_and_grad(np.asarray(prob.z0))[0]),
                   loss=res["loss"], stop=res["stop"], iterations=res["iterations"],
                   value_and_grad_calls=res["n_vg"], forward_calls=res["n_f"],
                   call_cost=cost, forward_equivalents=fe,
                   optimizer_wall_s=res["wall_s"],
                   targets_start=rows0, targets=rows, cg=conv, identifiability=ident,
                   history=res["history"])
    if cfg.get("analysis", {}).get("at_start"):
        id0 = identifiability(prob, prob.start)
        summary["identifiability_start"] = id0
        summary["closing_start"] = [closing_steps(prob, prob.start, k, id0, evaluate=True)
                                    for k in range(len(prob.targets))]
    if o["baseline"] and o["method"] != "nelder-mead":
        nm = minimize(prob, "nelder-mead", max_iter=o["baseline_max_iter"], ftol=o["ftol"])
        nrows, _ = prob.report(nm["params"])
        summary["baseline_nelder_mead"] = dict(answer=nm["params"], loss=nm["loss"],
                                               iterations=nm["iterations"],
                                               forward_calls=nm["n_f"], stop=nm["stop"],
                                               wall_s=nm["wall_s"], targets=nrows,
                                               history=nm["history"])
        summary["comparison"] = compare_to_baseline(summary)
    text = calibrated_grid_toml(cfg["grid"], res["params"], cfg["source"])
    toml_path = os.path.join(out_dir, "calibrated_grid.toml")
    with atomic_path(toml_path) as tmp:
        with open(tmp, "w") as fh:
            fh.write(text)
    load_grid_config(toml_path)                     # it must load (raises ConfigError if not)
    summary["calibrated_grid_toml"] = toml_path
    summary["figure"] = write_figure(summary, os.path.join(out_dir, "convergence.png"))
    if verify:
        summary["dynamic_verify"] = verify_dynamic(toml_path, cfg["targets"], out_dir)
    summary["wall_s"] = time.perf_counter() - t0
    write_json(os.path.join(out_dir, "summary.json"), summary)
    return summary


def compare_to_baseline(summary, rel=1e-6):
    """The gradient method against the Nelder-Mead baseline of the same summary, at equal
    accuracy: the goal is the lower of the two final losses times (1 + rel); for each, the
    cost until its loss first came within the goal (None if it never did), read from the
    per-iteration histories (so a count at the end of that iteration): Nelder-Mead in
    forward calls, the gradient method in forward-equivalents (forward calls + value-and-
    grad calls x the measured call_cost ratio); their ratio, the same for the totals, and
    the wall-time ratio of the two optimiser runs (both warm: call_cost compiled the calls)."""
    nm = summary["baseline_nelder_mead"]
    ratio = summary["call_cost"]["ratio"]
    goal = min(summary["loss"], nm["loss"]) * (1 + rel)
    fe = lambda e: e["n_f"] + ratio * e["n_vg"]
    nm_to = next((e["n_f"] for e in nm["history"] if e["loss"] <= goal), None)
    gr_to = next((fe(e) for e in summary["history"] if e["loss"] <= goal), None)
    tot = summary["forward_equivalents"]
    return dict(loss_goal=goal, rel=rel, nm_forward_calls_to_goal=nm_to,
                gradient_forward_equivalents_to_goal=gr_to,
                nm_forward_calls_total=nm["forward_calls"], nm_loss=nm["loss"],
                gradient_forward_equivalents_total=tot, call_cost_ratio=ratio,
                evaluation_ratio=None if nm_to is None or gr_to is None else nm_to / gr_to,
                evaluation_ratio_total=nm["forward_calls"] / tot,
                wall_ratio=nm["wall_s"] / summary["optimizer_wall_s"])


def verify_dynamic(toml_path, targets, out_dir):
    """Each target's test run dynamically (grid_tests.run_grid_test) on the calibrated TOML."""
    from jaxdem.procedures.grid_tests import run_grid_test
    done, rows = {}, []
    for t in targets:
        if t.test not in done:
            done[t.test] = run_grid_test(toml_path, t.test, os.path.join(out_dir, "verify_" + t.test))
        y = float(done[t.test][t.output])
        rows.append(dict(test=t.test, output=t.output, target=t.value, dynamic=y,
                         rel_residual=(y - t.value) / t.value))
    return rows


def write_figure(summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from jaxdem.io.atomic import finish_figure
    h = summary["history"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.semilogy([e["iter"] for e in h], [max(e["loss"], 1e-300) for e in h], "-o", ms=3,
                label=summary["optimizer"]["method"])
    nm = summary.get("baseline_nelder_mead")
    if nm:
        a1.semilogy([e["iter"] for e in nm["history"]],
                    [max(e["loss"], 1e-300) for e in nm["history"]], "-", label="nelder-mead")
    a1.set_xlabel("iteration")
    a1.set_ylabel("loss")
    a1.legend()
    a1.set_title("convergence")
    names = [f"{r['test']}.{r['output']}" for r in summary["targets"]]
    it = [e["iter"] for e in h if e.get("rel_residuals") is not None]
    res = np.array([e["rel_residuals"] for e in h if e.get("rel_residuals") is not None])
    for k, name in enumerate(names):
        if len(it):
            a2.semilogy(it, np.maximum(np.abs(res[:, k]), 1e-300), "-o", ms=3,
                        label=f"{name} (start {100 * summary['targets_start'][k]['rel_residual']:+.1f} %)")
    a2.set_xlabel("iteration")
    a2.set_ylabel("|relative residual|  |y - t| / t")
    a2.legend(fontsize=8)
    a2.set_title("targets")
    return finish_figure(fig, path, dpi=110)
