"""The differentiable dynamic grid tests against the driver, their gradients against finite
differences, and the cost and memory of a gradient.

    python benchmarks/grid_dynamic.py [--quick] [--full]

1. Agreement: grid_tests.run_grid_test (the driver: PFC local damping, automatic timestep,
   host loop) against procedures/grid_dynamic.DynamicGridTest (viscous damping in the frame
   of the pull's quasi-static velocity for SRT/MAT, zeta = ASM_ZETA for ASM, fixed dt, one
   pure scan) at the configs' loading: SRT and ASM on the three shipped grids, MAT on
   ss20_beam (--full: on all three).
2. Gradients through the whole test against central differences (--full adds the ASM of
   ss20_pb) (step 1e-5 of each value,
   float64) and their cost as a ratio to one forward evaluation of the same path (warm,
   compiled ahead): reverse mode with nested checkpointing and forward mode (one tangent
   per parameter, vmapped); the temporary memory of the compiled reverse pass (XLA memory
   analysis) with nested checkpointing against one checkpoint per step with the whole
   System carried (rollout's default), and of forward mode.
3. Local damping's derivative: forward mode through the full SRT with the driver's damping
   against central differences.
--quick: SRT only, on ss20_beam and ss20_pb. --cache FILE: each measured row is kept in a
JSON file and a row found there is not remeasured (a run cut short goes on where it stopped).
Writes benchmarks/results/grid_dynamic.md.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, cached as cached_row, central_difference, run_header, run_meta, write_report  # noqa: E402
from jaxdem.grid import generate_grid_set  # noqa: E402
from jaxdem.procedures.grid_tests import dynamic as GD  # noqa: E402
from jaxdem.procedures.grid_tests import static as GS  # noqa: E402
from jaxdem.procedures import grid_tests as GT  # noqa: E402
from jaxdem.simulate import free_compiled_if_crowded  # noqa: E402

GRIDS = ("ss20_pb", "ss20_beam", "tx160_beam")
KEY = {"srt": "force_at_1pct_N", "mat": "effective_modulus_Pa", "asm": "stiffness_Nm_per_deg"}
FD_STEP, FLOOR = 1e-5, 1e-6


def load(name, test):
    path = os.path.join(ROOT, "configs", "grids", name + ".toml")
    grid_cfg, tcfg = GT.load_test_setup(path, test)
    return path, generate_grid_set(grid_cfg), tcfg


def timed(fn, *a):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*a))
    return time.perf_counter() - t, out


def compiled(fn, arg):
    """(compile time, compiled executable)."""
    t = time.perf_counter()
    c = jax.jit(fn).lower(arg).compile() if not hasattr(fn, "lower") else fn.lower(arg).compile()
    return time.perf_counter() - t, c


def agreement(name, test):
    path, grid, tcfg = load(name, test)
    t = time.perf_counter()
    drv = GT.run_grid_test(path, test)
    t_drv = time.perf_counter() - t
    t = time.perf_counter()
    dt = GD.DynamicGridTest(grid, test, tcfg)
    t_setup = time.perf_counter() - t
    t_comp, fn = compiled(dt, dt.values0)
    t_run, out = timed(fn, dt.values0)
    row = dict(name=name, test=test, n_balls=grid.n_balls, t_drv=t_drv, steps_drv=drv["steps_total"],
               t_setup=t_setup, t_comp=t_comp, t_run=t_run, steps=dt.n_steps, dt=dt.dt,
               zeta=dt.zeta, frame=dt.frame, info=dt.info,
               out={k: float(v) for k, v in out.items()},
               drv={k: drv[k] for k in GS.OUTPUTS[test]})
    free_compiled_if_crowded()
    return row


def gradient(name, test, key, velocity=None):
    _, grid, tcfg = load(name, test)
    dt = GD.DynamicGridTest(grid, test, tcfg, velocity=velocity)
    v0 = dt.values0
    f = jax.jit(lambda v: dt(v)[key])
    c_f, fc = compiled(f, v0)
    t_f, val = timed(fc, v0)
    t_f2, _ = timed(fc, v0)
    t_f = min(t_f, t_f2)
    rev = dt.value_and_grad(key, "reverse")
    c_r, rc = compiled(rev, v0)
    t_r, (val_r, g_r) = timed(rc, v0)
    mem_r = rc.memory_analysis().temp_size_in_bytes
    fwd = dt.value_and_grad(key, "forward")
    c_w, wc = compiled(fwd, v0)
    t_w, (val_w, g_w) = timed(wc, v0)
    mem_w = wc.memory_analysis().temp_size_in_bytes
    # rollout's default: one checkpoint per step, the whole System carried (compiled only)
    plain = GD.DynamicGridTest(grid, test, tcfg, velocity=velocity, segments=None, hoist=False,
                               relax_steps=dt.n_steps if test == "asm" else None)
    mem_p = jax.jit(jax.grad(lambda v: plain(v)[key])).lower(v0).compile() \
        .memory_analysis().temp_size_in_bytes
    f0 = abs(float(val))
    errs = {}
    for k in v0:
        fd = central_difference(fc, v0, k, FD_STEP)
        scale = max(abs(fd), FLOOR * f0 / abs(float(v0[k])))
        errs[k] = dict(fd=fd, rev=float(g_r[k]), fwd=float(g_w[k]),
                       err_rev=abs(float(g_r[k]) - fd) / scale,
                       err_fwd=abs(float(g_w[k]) - fd) / scale,
                       elasticity=fd * float(v0[k]) / f0)
    row = dict(name=name, test=test, key=key, n_balls=grid.n_balls, steps=dt.n_steps,
               velocity=dt.velocity,
               n_params=len(v0), value=float(val), t_f=t_f, t_r=t_r, t_w=t_w, c_f=c_f, c_r=c_r,
               c_w=c_w, mem_r=mem_r, mem_w=mem_w, mem_p=mem_p, errs=errs,
               same=(float(val_r) == float(val), float(val_w) == float(val)))
    free_compiled_if_crowded()
    return row


def local_divergence(name="ss20_beam"):
    _, grid, tcfg = load(name, "srt")
    dt = GD.DynamicGridTest(grid, "srt", tcfg, damping="local")
    v0 = dt.values0
    f = jax.jit(lambda v: dt(v)["force_at_1pct_N"])
    val, tan = jax.jit(lambda v: jax.jvp(lambda e: f(dict(v, young=e)), (v["young"],),
                                         (jnp.ones_like(v["young"]),)))(v0)
    fds = {}
    for rel in (1e-5, 1e-7):
        fds[rel] = central_difference(f, v0, "young", rel)
    return dict(name=name, steps=dt.n_steps, value=float(val), jvp=float(tan), fd=fds,
                scale=float(val) / float(v0["young"]))


def report(args, t0, load0, agree, grads, local, reused=()):
    lines = ["# Differentiable dynamic grid tests: agreement, gradients, cost", "",
             run_header(run_meta(t0, load0)), "",
             f"`python benchmarks/grid_dynamic.py{' --quick' if args.quick else ''}"
             f"{' --full' if args.full else ''}`, float64, in one process, on CPU shared with "
             "other jobs (timings are wall-clock under that load)."
             + (f" Rows kept from an earlier run of this script (--cache, its own load and "
                f"commit): {', '.join(reused)}; the header's time and load are this run's."
                if reused else ""), ""]
    if agree:
        lines += ["## Agreement with the driver", "",
                  "Driver: grid_tests.run_grid_test (local damping alpha 0.7, automatic dt, "
                  "run time includes compilation). Dynamic: DynamicGridTest defaults (viscous; "
                  "SRT/MAT zeta 0.7 in the frame of the quasi-static pull, ASM zeta 0.01 for "
                  "a measured relaxation x 1.5; dt = 0.7 x the stiffness bound, fixed); "
                  "set-up includes the static frame solve (SRT/MAT) or the relaxation "
                  "measurement (ASM); run = one warm call.", "",
                  "| test | grid | balls | output | driver | dynamic | dynamic/driver - 1 | "
                  "steps (driver / dynamic) | driver (s) | set-up (s) | compile (s) | run (s) |",
                  "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in agree:
            for k in GS.OUTPUTS[r["test"]]:
                d, y = r["drv"][k], r["out"][k]
                lines.append(f"| {r['test'].upper()} | {r['name']} | {r['n_balls']} | {k} | {d:.6g} | "
                             f"{y:.6g} | {100 * (y / d - 1):+.3f} % | {r['steps_drv']} / {r['steps']} | "
                             f"{r['t_drv']:.1f} | {r['t_setup']:.1f} | {r['t_comp']:.1f} | "
                             f"{r['t_run']:.2f} |")
        asm = [r for r in agree if r["test"] == "asm"]
        if asm:
            lines += ["", "ASM out-of-balance left after the fixed relaxation (dynamic):", "",
                      "| grid | relaxation steps (measured to ratio < 1e-5, x 1.5) | "
                      "equilibrium_ratio | rotation_drift over the last tenth |",
                      "|---|---:|---:|---:|"]
            for r in asm:
                lines.append(f"| {r['name']} | {r['info'].get('relax_measured_steps')} -> "
                             f"{r['steps']} | {r['out']['equilibrium_ratio']:.2e} | "
                             f"{r['out']['rotation_drift']:.2e} |")
    if grads:
        lines += ["", "## Gradients through the whole test against central differences", "",
                  "At the config's clamp speed (0.1 m/s) except where the table says; ASM "
                  "over its whole fixed relaxation.", "",
                  f"Central differences with a step of {FD_STEP:g} x each value; error = |AD - FD| "
                  f"/ max(|FD|, {FLOOR:g} |F| / |x|) (a parameter the output hardly depends on "
                  "is compared at that sensitivity floor). Max over the parameters; the "
                  "elasticity x dF/dx / F of each is listed.", "",
                  "| test | grid | output | clamp speed (m/s) | steps | params | max error reverse "
                  "| max error forward | elasticities |", "|---|---|---|---:|---:|---:|---:|---:|---|"]
        for r in grads:
            e = r["errs"]
            el = ", ".join(f"{k} {v['elasticity']:+.3g}" for k, v in e.items())
            vel = "-" if r["test"] == "asm" else f"{r['velocity']:g}"
            lines.append(f"| {r['test'].upper()} | {r['name']} | {r['key']} | {vel} | {r['steps']} | "
                         f"{r['n_params']} | {max(v['err_rev'] for v in e.values()):.1e} | "
                         f"{max(v['err_fwd'] for v in e.values()):.1e} | {el} |")
        lines += ["", "## Cost and memory of a gradient", "",
                  "Warm times of compiled executables (compile times apart); ratio = gradient / "
                  "one forward evaluation of the same path. Reverse: jax.value_and_grad with "
                  "nested checkpointing (outer scan over samples, rollout segments='sqrt' and "
                  "hoisted invariant leaves). Forward: jax.jvp with one tangent per parameter "
                  "(vmapped, primal shared). Memory: XLA's temporary buffer size of the "
                  "compiled program.", "",
                  "| test | grid | balls | steps | params | forward (s) | reverse (s) | reverse / "
                  "forward | forward-mode (s) | forward-mode / forward | per parameter | temp "
                  "reverse nested (MB) | temp reverse per-step, whole System (MB) | temp "
                  "forward-mode (MB) | compile fwd / rev / fwd-mode (s) |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in grads:
            lines.append(f"| {r['test'].upper()} | {r['name']} | {r['n_balls']} | {r['steps']} | "
                         f"{r['n_params']} | {r['t_f']:.2f} | {r['t_r']:.2f} | "
                         f"{r['t_r'] / r['t_f']:.1f} | {r['t_w']:.2f} | {r['t_w'] / r['t_f']:.1f} | "
                         f"{r['t_w'] / r['t_f'] / r['n_params']:.2f} | {r['mem_r'] / 1e6:.1f} | "
                         f"{r['mem_p'] / 1e6:.0f} | {r['mem_w'] / 1e6:.1f} | "
                         f"{r['c_f']:.0f} / {r['c_r']:.0f} / {r['c_w']:.0f} |")
    if local:
        lines += ["", "## Local damping's derivative", "",
                  f"SRT on {local['name']} at the config's loading ({local['steps']} steps), the "
                  "driver's local damping on the same fixed-dt path: d F(1 %) / d E by forward "
                  "mode against central differences; a force proportional to E has "
                  f"dF/dE = F / E = {local['scale']:.4g} N/Pa.", "",
                  f"- F(1 %) = {local['value']:.6g} N; forward mode {local['jvp']:.4g}; central "
                  + "; ".join(f"difference (step {float(k):g} E) {v:.4g}"
                              for k, v in local["fd"].items())]
    return lines


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--cache", help="JSON file of measured rows, reused where present")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    if args.quick:
        agree_cases = [(g, "srt") for g in ("ss20_beam", "ss20_pb")]
        grad_cases = [("ss20_beam", "srt"), ("ss20_pb", "srt")]
    else:
        agree_cases = [(g, "srt") for g in GRIDS] + [(g, "asm") for g in GRIDS] + \
            [(g, "mat") for g in (GRIDS if args.full else ("ss20_beam",))]
        # MAT at 1 m/s (the loading complete, a tenth of the 67,000 steps at 0.1 m/s)
        grad_cases = [("ss20_beam", "srt"), ("ss20_pb", "srt"), ("ss20_beam", "asm"),
                      ("ss20_beam", "mat", 1.0), ("ss20_pb", "mat", 1.0)]
        if args.full:
            # ~65 min on a quiet 2-core CPU: 27,000 steps of 3,101 balls, each way
            grad_cases.append(("ss20_pb", "asm"))
    agree, grads, local = [], [], None
    # rows kept in the cache by earlier runs, named with the commit they were measured at
    stamps = {}
    if args.cache and os.path.exists(args.cache):
        with open(args.cache) as fh:
            stamps = {k: v.get("measured_at", "an earlier commit") for k, v in json.load(fh).items()}
    reused = [f"{k} ({v})" for k, v in stamps.items()]
    stamp = run_meta(t0, load0)["git_head"]

    def cached(cache, key, compute):
        return cached_row(cache, key, lambda: dict(compute(), measured_at=stamp))
    for name, test in agree_cases:
        agree.append(cached(args.cache, f"agree:{name}:{test}", lambda: agreement(name, test)))
        print(agree[-1], flush=True)
        write_report("grid_dynamic.md", report(args, t0, load0, agree, grads, local, reused))
    for name, test, *vel in grad_cases:
        grads.append(cached(args.cache, f"grad:{name}:{test}:{vel}",
                            lambda: gradient(name, test, KEY[test], *vel)))
        print(grads[-1], flush=True)
        write_report("grid_dynamic.md", report(args, t0, load0, agree, grads, local, reused))
    local = cached(args.cache, "local:ss20_beam", local_divergence)
    print(local, flush=True)
    write_report("grid_dynamic.md", report(args, t0, load0, agree, grads, local, reused))


if __name__ == "__main__":
    main()
