"""The shipped calibrations (configs/calibrate/*.toml): iterations, value-and-grad and forward
calls, the measured cost of a value-and-grad call in forward calls, wall time, the residual
per target, the Jacobian analysis (singular values, the angle between two targets' gradient
directions, the sensitivity of their ratio), the one-parameter closing steps of the memo's
two misses of the 5 % goal at the uncalibrated grids, the Nelder-Mead baseline on the same
loss and start, and each answer's targets rerun with the dynamic driver (verify_dynamic).

    python benchmarks/calibrate.py [--only NAME ...] [--no-verify] [--render]

Writes benchmarks/results/calibrate.md and calibrate.json (the summaries, histories left
out). --only runs the named configs and renders the report from them and the configs kept
in calibrate.json from an earlier run (the report names them). --render runs nothing: it
writes calibrate.md again from calibrate.json."""
import argparse
import json
import math
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench_common import RESULTS, ROOT, run_header, run_meta, write_report  # noqa: E402

# (config, verify dynamically)
CONFIGS = [("ss20_pb_srt2.toml", False), ("ss20_pb_srt5.toml", False), ("ss20_pb.toml", True),
           ("tx160_beam.toml", True), ("ss20_pb_all.toml", True), ("tx160_beam_all.toml", True),
           ("ss20_pb_nl.toml", True)]
JSON = os.path.join(RESULTS, "calibrate.json")


def _slim(s):
    """A summary without its per-iteration histories (kept small in calibrate.json)."""
    s = dict(s)
    s.pop("history", None)
    if "baseline_nelder_mead" in s:
        s["baseline_nelder_mead"] = {k: v for k, v in s["baseline_nelder_mead"].items()
                                     if k != "history"}
    return s


def pct(x, digits=2):
    return "n/a" if x is None else f"{100 * x:+.{digits}f} %"


def short(key):
    return key.replace("force_at_1pct_N", "F(1%)").replace("stiffness_Nm_per_deg", "k_t") \
        .replace("stiffness_N_per_m", "k").replace("effective_modulus_Pa", "E'")


def render(results, meta, reused):
    L = ["# Calibration (calibrate package)", "", run_header(meta), "",
         "`python benchmarks/calibrate.py`, float64. L-BFGS: optax's direction with a host "
         "Armijo line search on one jitted value-and-grad. Every optimiser runs warm: "
         "`call_cost` compiles the forward and the value-and-grad call first and times them "
         "(best of up to 20 warm calls within 2 s); a value-and-grad call counts as that "
         "measured ratio of forward calls (`fwd-eq.`). Identifiability: J = d r / d log p "
         "of the relative residuals r at the answer. The machine was shared with other "
         "jobs (see the load above): wall times are indicative, ratios of calls are not "
         "affected.", ""]
    if reused:
        L += [f"Kept from an earlier run of this script (calibrate.json): {', '.join(reused)}.", ""]
    L += ["## Runs", "",
          "| config | path | regularization | free: start -> answer | iterations | value-and-grad "
          "calls | forward calls | value-and-grad / forward (s / s) | fwd-eq. | L-BFGS s | "
          "residual per target at start -> answer | singular values (cond.) | stop |",
          "|---|---|---|---|---:|---:|---:|---|---:|---:|---|---|---|"]
    for name, s in results.items():
        free = "; ".join(f"{k}: {s['start'][k]:.4g} -> {v:.5g}" for k, v in s["answer"].items())
        res = "; ".join(f"{short(r['test'] + '.' + r['output'])} {pct(r0['rel_residual'])} -> "
                        f"{pct(r['rel_residual'], 3)}"
                        for r0, r in zip(s["targets_start"], s["targets"]))
        idn = s["identifiability"]
        sv = ", ".join(f"{x:.3g}" for x in idn["singular_values"])
        c = s["call_cost"]
        reg = s.get("regularization")
        reg = "none" if not reg else f"{reg['weight']:g} to {reg['center']}"
        L.append(f"| {name} | {s['path']} | {reg} | {free} | {s['iterations']} | "
                 f"{s['value_and_grad_calls']} | {s['forward_calls']} | {c['ratio']:.2f} "
                 f"({c['value_and_grad_s']:.3g} / {c['forward_s']:.3g}) | "
                 f"{s['forward_equivalents']:.0f} | {s['optimizer_wall_s']:.1f} | {res} | "
                 f"{sv} ({idn['condition_number']:.3g}) | {s['stop']} |")

    L += ["", "## Gradient-free baseline: L-BFGS against Nelder-Mead", "",
          "The same loss (the prior included) and start for both. Equal accuracy: the goal is "
          "the lower of the two final losses times (1 + 1e-6); 'to goal' is the cost until a "
          "method's loss first came within it (per iteration, so the count at the end of that "
          "iteration). L-BFGS in forward-equivalents (value-and-grad calls x the measured "
          "ratio). ss20_pb_srt2 / srt5: the SRT alone (5 ms a solve, so Nelder-Mead runs to "
          "convergence) with a prior toward the config's values, weight 1e-2, which fixes the "
          "directions one target leaves undetermined (1 of 2, 4 of 5); no parameter fixed. "
          "With SRT + ASM and two parameters (ss20_pb.toml, no prior) the baseline is not rerun "
          "here (each Nelder-Mead call is an ASM solve, ~230 of them); the report of git "
          "8a2437c measured 232 Nelder-Mead forward calls against 17 L-BFGS value-and-grad "
          "calls on it.", "",
          "| config | free | L-BFGS: value-and-grad calls (ratio) | L-BFGS fwd-eq. to goal / total "
          "| NM forward calls to goal / total | NM / L-BFGS evaluations to goal (total) | "
          "NM / L-BFGS wall time | final loss L-BFGS / NM |",
          "|---|---:|---|---|---|---|---:|---|"]
    for name, s in results.items():
        cmp_ = s.get("comparison")
        if not cmp_:
            continue
        f = lambda x: "never" if x is None else f"{x:.0f}"
        er = "n/a" if cmp_["evaluation_ratio"] is None else f"{cmp_['evaluation_ratio']:.1f}x"
        L.append(f"| {name} | {len(s['answer'])} | {s['value_and_grad_calls']} "
                 f"({cmp_['call_cost_ratio']:.2f}) | "
                 f"{f(cmp_['gradient_forward_equivalents_to_goal'])} / "
                 f"{cmp_['gradient_forward_equivalents_total']:.0f} | "
                 f"{f(cmp_['nm_forward_calls_to_goal'])} / {cmp_['nm_forward_calls_total']} | "
                 f"{er} ({cmp_['evaluation_ratio_total']:.1f}x) | {cmp_['wall_ratio']:.1f}x | "
                 f"{s['loss']:.6e} / {cmp_['nm_loss']:.6e} |")

    L += ["", "## Three targets per grid: what the Jacobian says", "",
          "Per pair of targets at the answer (and at the uncalibrated start): the angle "
          "between the two gradient directions (elasticities d log y / d log p), the model's "
          "ratio against the targets' ratio, the norm of the ratio's elasticities "
          "|d log(y_a / y_b) / d log p|, and the smallest log-parameter change that closes "
          "the ratio's gap to first order (its norm, and the largest factor it asks of one "
          "parameter).", "",
          "| config | at | pair | angle (deg) | model ratio (SI units) | target ratio | gap (log) | "
          "ratio sensitivity | min-norm step (log) | largest factor |", "|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for name, s in results.items():
        if "identifiability_start" not in s:
            continue
        for at, idn in (("start", s["identifiability_start"]), ("answer", s["identifiability"])):
            for p in idn["pairs"]:
                lf = p["largest_factor"]
                lf = "n/a" if lf is None else ", ".join(f"{k} x{v:.3g}" for k, v in lf.items())
                st = p["min_norm_log_step_norm"]
                L.append(f"| {name} | {at} | {short(p['targets'][0])} / {short(p['targets'][1])} | "
                         f"{p['angle_deg']:.2f} | {p['model_ratio']:.5g} | {p['target_ratio']:.5g} | "
                         f"{p['log_gap']:+.4f} | {p['ratio_elasticity_norm']:.3g} | "
                         f"{'n/a' if st is None else f'{st:.3g}'} | {lf} |")
    for name, s in results.items():
        if "identifiability_start" not in s:
            continue
        for p in s["identifiability"]["pairs"]:
            if p["angle_deg"] < 2.0 and abs(p["log_gap"]) > 0.01:
                step = ("no parameter step closes it (the ratio does not respond)"
                        if p["min_norm_log_step_norm"] is None else
                        "closing that to first order needs a log-parameter step of norm "
                        f"{p['min_norm_log_step_norm']:.3g} ("
                        + ", ".join(f"{k} x{v:.3g}" for k, v in p["largest_factor"].items()) + ")")
                L += ["", f"{name}: {short(p['targets'][0])} and {short(p['targets'][1])} cannot "
                      f"both be met near the answer: their gradient directions are "
                      f"{p['angle_deg']:.2f} deg apart, the model's ratio misses the targets' by "
                      f"{100 * (math.exp(-p['log_gap']) - 1):+.1f} %, and {step}; the loss's "
                      "weights split the miss between the two."]
    for name, s in results.items():
        if "identifiability_start" not in s:
            continue
        idn = s["identifiability_start"]
        L += ["", f"{name}: elasticities d log y / d log p at the start (rows: targets; singular "
              f"values of J there: {', '.join(f'{x:.3g}' for x in idn['singular_values'])})", "",
              "| target | " + " | ".join(c.replace("log ", "") for c in idn["columns"]) + " |",
              "|---|" + "---:|" * len(idn["columns"])]
        for key, row in zip(idn["rows"], idn["elasticities"]):
            L.append(f"| {short(key)} | " + " | ".join(f"{x:+.4f}" for x in row) + " |")

    L += ["", "## The memo's two misses of the 5 % goal", "",
          "At the uncalibrated grids (the configs' values; the start of the *_all configs), "
          "on the static path: each free parameter alone changed to close the target to first "
          "order (d log p = -log(1 + r) / E), and what that does to the other targets "
          "(first-order prediction; then the model evaluated at the changed parameter). "
          "'unreachable': a factor beyond 10x or outside the parameter's bounds.", ""]
    misses = [("ss20_pb_all.toml", "srt.force_at_1pct_N"), ("tx160_beam_all.toml", "asm.stiffness_Nm_per_deg")]
    for name, key in misses:
        s = results.get(name)
        if not s or "closing_start" not in s:
            continue
        cl = next(c for c in s["closing_start"] if c["target"] == key)
        others = [k for k in s["identifiability_start"]["rows"]]
        L += [f"{name}: {short(key)} at the start {pct(cl['rel_residual'])} (static path)", "",
              "| parameter | elasticity | factor | " + " | ".join(
                  f"{short(k)} predicted / evaluated" for k in others) + " |",
              "|---|---:|---:|" + "---|" * len(others)]
        for st in cl["steps"]:
            if st["factor"] is None or not st["reachable"]:
                fac = "unreachable" if st["factor"] is None else f"x{st['factor']:.3g} (unreachable)"
                L.append(f"| {st['param']} | {st['elasticity']:+.4f} | {fac} |" + " |" * len(others))
                continue
            ev = st.get("evaluated_rel_residuals", {})
            L.append(f"| {st['param']} | {st['elasticity']:+.4f} | x{st['factor']:.4f} | " + " | ".join(
                f"{pct(st['predicted_rel_residuals'][k])} / {pct(ev.get(k))}" for k in others) + " |")
        L.append("")

    L += ["## The answers rerun with the dynamic driver", "",
          "verify_dynamic: each target's test run by grid_tests.run_grid_test on the calibrated "
          "grid TOML, beside the calibrated static value.", "",
          "| config | target | value | static at the answer | dynamic | dynamic - target | within 2 % |",
          "|---|---|---:|---:|---:|---:|---|"]
    for name, s in results.items():
        for r, d in zip(s["targets"], s.get("dynamic_verify", [])):
            L.append(f"| {name} | {short(r['test'] + '.' + r['output'])} | {r['target']:.6g} | "
                     f"{r['value']:.6g} | {d['dynamic']:.6g} | {pct(d['rel_residual'])} | "
                     f"{'yes' if abs(d['rel_residual']) <= 0.02 else 'no'} |")
    return L


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--render", action="store_true")
    args = ap.parse_args()
    if args.render:
        d = json.load(open(JSON))
        write_report("calibrate.md", render(d["results"], d["meta"], d.get("reused", [])))
        return
    t_start, load_before = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxdem.io.atomic import write_json
    from jaxdem.calibrate.run import load_calibration_config, run_calibration
    kept = {}
    if args.only is not None and os.path.isfile(JSON):
        kept = json.load(open(JSON)).get("results", {})
    results, reused = {}, []
    for name, verify in CONFIGS:
        if args.only is not None and name not in args.only:
            if name in kept:
                results[name] = kept[name]
                reused.append(name)
            continue
        cfg = load_calibration_config(os.path.join(ROOT, "configs", "calibrate", name))
        with tempfile.TemporaryDirectory() as out:
            s = run_calibration(cfg, out, verify=verify and not args.no_verify,
                                progress=lambda m, n=name: print(f"{n}: {m}", flush=True))
        results[name] = _slim(s)
        print(f"{name}: done, {s['wall_s']:.0f} s", flush=True)
        write_json(JSON, dict(results={**kept, **results}))
        part = {n: results[n] for n, _ in CONFIGS if n in results}
        write_report("calibrate.md", render(part, run_meta(t_start, load_before), reused)
                     + ["", f"(Written after {name}; the run went on.)"])
    meta = run_meta(t_start, load_before)
    results = {n: results[n] for n, _ in CONFIGS if n in results}
    write_json(JSON, dict(meta=meta, results=results, reused=reused))
    write_report("calibrate.md", render(results, meta, reused))


if __name__ == "__main__":
    main()
