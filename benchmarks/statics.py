"""Linear and non-linear static solves of the grid calibration tests against the dynamic
driver.

    python benchmarks/statics.py [--quick] [--repeats 3] [--nonlinear]

For SRT, ASM and MAT on the three shipped grids (configs/grids/*.toml, beam length
'centre'): the dynamic test's value (grid_tests.run_grid_test, with its run time), the
linear static value (procedures/grid_tests/static.py), the static solve time (warm: the best of
--repeats calls after a compiling one), the value-and-gradient time (jax.value_and_grad of
the same output wrt every named parameter: cg's implicit adjoint) as a ratio to one static
solve, and the CG iterations. ASM is also run dynamically at a tenth of its force, where the
linear model should hold (the memo's force shows stress stiffening). --quick: SRT only.
--nonlinear adds the geometrically non-linear solve (statics.solve_nonlinear_static), see
benchmarks/statics_nonlinear.py: ASM at 5.9, 20 and 40 N (and the config's force) against
the dynamic test, SRT and MAT, value+gradient cost, the implicit gradient against central
differences of the static model (ASM) and of the dynamic driver (SRT, ASM).
Writes benchmarks/results/statics.md.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, run_header, run_meta, write_report  # noqa: E402
from jaxdem.grid import generate_grid_set  # noqa: E402
from jaxdem.procedures.grid_tests import static as GS  # noqa: E402
from jaxdem.procedures import grid_tests as GT  # noqa: E402
from jaxdem.simulate import free_compiled_if_crowded  # noqa: E402

GRIDS = ("ss20_pb", "ss20_beam", "tx160_beam")
# the output compared, and differentiated, per test
QTY = {"srt": ("force_at_1pct_N", "N", 1.0), "mat": ("effective_modulus_Pa", "MPa", 1e-6),
       "asm": ("stiffness_Nm_per_deg", "Nm/deg", 1.0)}


def best_time(fn, arg, repeats):
    jax.block_until_ready(fn(arg))                 # compile
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(arg))
        best = min(best, time.perf_counter() - t)
    return best, out


def run_case(name, test, repeats):
    path = os.path.join(ROOT, "configs", "grids", name + ".toml")
    grid_cfg, tcfg = GT.load_test_setup(path, test)
    grid = generate_grid_set(grid_cfg)
    key, _, _ = QTY[test]
    t = time.perf_counter()
    dyn = GT.run_grid_test(path, test)
    t_dyn = time.perf_counter() - t
    st = GS.StaticGridTest(grid, test, tcfg)
    t_solve, out = best_time(jax.jit(st), st.values0, repeats)
    t_grad, (val, grad) = best_time(st.value_and_grad(key), st.values0, repeats)
    iters, _ = st.iterations()
    row = dict(name=name, test=test, n_balls=grid.n_balls, n_free=len(st.free), key=key,
               dynamic=dyn[key], static=float(out[key]), residual=float(out["residual"]),
               converged=bool(out["converged"]), t_dyn=t_dyn, t_solve=t_solve, t_grad=t_grad,
               iters=iters, grad={k: float(v) for k, v in grad.items()})
    if test == "srt":
        row["dyn_secant"] = dyn["force_at_1pct_N"] / (0.01 * dyn["gauge_length_m"])
        row["dyn_fit"] = dyn["stiffness_N_per_m"]
        row["static_k"] = float(out["stiffness_N_per_m"])
    if test == "asm":
        small = GT.run_grid_test(path, test, asm_force=0.1 * tcfg.asm_force)
        row["dynamic_small"] = small[key]
        row["force"] = tcfg.asm_force
    free_compiled_if_crowded()
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--nonlinear", action="store_true")
    ap.add_argument("--rows", help="JSON file of the linear section's rows: read if it exists "
                    "(the linear cases are not rerun), else written")
    ap.add_argument("--cache", help="JSON file of the non-linear section's measured parts "
                    "(statics_nonlinear._cached): parts found there are not rerun")
    ap.add_argument("--parts", help="comma-separated non-linear parts to measure (asm, srt_mat, "
                    "cost, static_fd, dynamic_fd); default all")
    ap.add_argument("--nl-only", action="store_true",
                    help="measure the non-linear parts into --cache only (no report)")
    args = ap.parse_args()
    if args.nl_only:
        from statics_nonlinear import nonlinear_section
        nonlinear_section([], args.repeats, quick=args.quick, cache=args.cache,
                          parts=args.parts.split(",") if args.parts else None)
        return 0
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    rows = []
    reused = bool(args.rows and os.path.exists(args.rows))
    if reused:
        with open(args.rows) as fh:
            rows = json.load(fh)
    for test in () if rows else (("srt",) if args.quick else ("srt", "asm", "mat")):
        for name in GRIDS:
            rows.append(run_case(name, test, args.repeats))
            r = rows[-1]
            print(f"{test} {name}: dynamic {r['dynamic']:.6g} static {r['static']:.6g} "
                  f"({100 * (r['static'] / r['dynamic'] - 1):+.3f} %), solve {r['t_solve']:.3g} s, "
                  f"grad/solve {r['t_grad'] / r['t_solve']:.2f}, {r['iters']} CG iterations",
                  flush=True)
    if args.rows and not os.path.exists(args.rows):
        with open(args.rows, "w") as fh:
            json.dump(rows, fh)
    meta = run_meta(t0, load0)
    title = "Static grid tests (linear, non-linear)" if args.nonlinear else "Linear static grid tests"
    lines = [f"# {title} against the dynamic driver", "",
             run_header(meta), "",
             f"`python benchmarks/statics.py{' --quick' if args.quick else ''} --repeats "
             f"{args.repeats}{' --nonlinear' if args.nonlinear else ''}`, float64, in one process. Dynamic: grid_tests.run_grid_test "
             "(run time includes compilation). Static: procedures/grid_tests/static.py, CG tolerance "
             "1e-12 relative; solve and value+gradient times are the best of "
             f"{args.repeats} warm calls (compilation excluded); the gradient is wrt every named "
             "parameter (PB: E*, kappa*, R_n, R_m, lambda_j; beams: E, nu, b_n, b_m, h_n, h_m)."
             + (f" The rows of this table were read from `--rows` (measured by an earlier run "
                f"of this script with the same --repeats; the header's time and load are this "
                f"run's)." if reused else ""), "",
             "| test | grid | balls | free dofs | dynamic | static | static/dynamic - 1 | "
             "CG iterations | residual | static solve (s) | value+grad / solve | dynamic run (s) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        _, unit, sc = QTY[r["test"]]
        lines.append(f"| {r['test'].upper()} {r['key']} | {r['name']} | {r['n_balls']} | "
                     f"{r['n_free']} | {r['dynamic'] * sc:.5g} {unit} | {r['static'] * sc:.5g} "
                     f"{unit} | {100 * (r['static'] / r['dynamic'] - 1):+.3f} % | {r['iters']} | "
                     f"{r['residual']:.1e} | {r['t_solve']:.3g} | {r['t_grad'] / r['t_solve']:.2f} | "
                     f"{r['t_dyn']:.1f} |")
    srt = [r for r in rows if r["test"] == "srt"]
    lines += ["", "SRT stiffness: the static k = F(1 %) / delta against the dynamic secant "
              "F(1 %) / delta and the dynamic fitted slope over 0.2-1 % (the start of the pull "
              "adds an inertia / damping force offset that lowers the fitted slope).", "",
              "| grid | static k (N/m) | dynamic secant | rel. | dynamic fit | rel. |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in srt:
        lines.append(f"| {r['name']} | {r['static_k']:.6g} | {r['dyn_secant']:.6g} | "
                     f"{100 * (r['static_k'] / r['dyn_secant'] - 1):+.3f} % | {r['dyn_fit']:.6g} | "
                     f"{100 * (r['static_k'] / r['dyn_fit'] - 1):+.3f} % |")
    asm = [r for r in rows if r["test"] == "asm"]
    if asm:
        lines += ["", "ASM: the linear k_t has no force dependence; the dynamic k_t at the "
                  "config's force and at a tenth of it (stress stiffening is a geometric "
                  "non-linearity the linear model leaves out).", "",
                  "| grid | F (N) | static k_t | dynamic at F | rel. | dynamic at F/10 | rel. |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for r in asm:
            lines.append(f"| {r['name']} | {r['force']:g} | {r['static']:.5g} | {r['dynamic']:.5g} | "
                         f"{100 * (r['static'] / r['dynamic'] - 1):+.2f} % | {r['dynamic_small']:.5g} | "
                         f"{100 * (r['static'] / r['dynamic_small'] - 1):+.3f} % |")
    if args.nonlinear:
        from statics_nonlinear import nonlinear_section
        lines += [""] + nonlinear_section(rows, args.repeats, quick=args.quick, cache=args.cache,
                                          parts=args.parts.split(",") if args.parts else None)
        meta = run_meta(t0, load0)
        lines[2] = run_header(meta)
    write_report("statics.md", lines)


if __name__ == "__main__":
    sys.exit(main())
