"""The compiled chunk loop with and without the fast CPU compile options, in one script run.

    python benchmarks/kernel_speed.py [--sizes 500 5000] [--steps 500] [--repeats 5]

Scene: the dense Hertz-Mindlin packing of benchmarks/throughput.py (the 500-grain packing
tiled to N, no walls, mu 0.4, fixed dt 1e-6 s, no damping). For each N and precision (a
subprocess each, since float64 is a process setting) the chunk runner that `Simulation`
uses (`jaxdem.simulate._compiled`) compiled with `simulate.FAST_CPU_OPTIONS` (an opt-in:
jaxdem/simulate.py says why it is not the default) and with XLA's defaults (the default)
run the same `--steps` steps from the same
state, alternately, `--repeats` times; the best time of each is kept (a shared machine's
load only slows repeats down). Also reported: the largest position difference between the
two end states (float64: 0 means bit-identical) and the compile times.
Writes benchmarks/results/kernel_speed.{json,md}.
"""
import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_common import run_header, run_meta, write_report, RESULTS  # noqa: E402


def worker(n, precision, steps, repeats):
    import jax
    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import throughput as T
    from jaxdem.bodies import make_spheres
    from jaxdem.contacts import hill_params
    from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
    from jaxdem import simulate as S
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    x, r, lo, hi = T.scene_arrays(n)
    bodies = make_spheres(x, r, density=T.DENSITY, young=T.YOUNG, poisson=T.POISSON,
                          damping=0.0, dtype=dtype)
    scene = Scene((PairInteraction("gg", "hill"),), tuple(lo), tuple(hi), skin=T.SKIN,
                  timestep=TimestepPolicy("fixed"), local_damping=False)
    system = make_system(scene, bodies, walls=None, params=(hill_params(fric=T.FRIC, dtype=dtype),),
                         dt=T.DT)
    sim = S.Simulation(scene, system, chunk=steps)
    s0 = sim.systems
    tuned, *_ = S._compiled(scene, None, steps, False)
    runs = dict(options=jax.jit(tuned.__wrapped__, compiler_options=S.FAST_CPU_OPTIONS),
                xla_defaults=jax.jit(tuned.__wrapped__))
    nsteps = jnp.asarray(steps, jnp.int32)
    out, compile_s, ends = {}, {}, {}
    for k, f in runs.items():
        t = time.perf_counter()
        res = f(s0, nsteps)
        jax.block_until_ready(res)
        compile_s[k] = time.perf_counter() - t
        ends[k] = res
    done = {k: int(ends[k][0]) for k in runs}
    best = {k: float("inf") for k in runs}
    for _ in range(repeats):
        for k, f in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(f(s0, nsteps))
            best[k] = min(best[k], time.perf_counter() - t)
    dx = float(jnp.max(jnp.abs(ends["options"][1].bodies.position
                               - ends["xla_defaults"][1].bodies.position)))
    out = dict(n=n, precision=precision, steps=steps, steps_done=done, repeats=repeats,
               best_s=best, first_call_s=compile_s, ratio=best["xla_defaults"] / best["options"],
               particle_steps_per_s={k: n * done[k] / v for k, v in best.items()},
               max_abs_dx_m=dx, options=S.FAST_CPU_OPTIONS,
               loadavg=os.getloadavg()[0])
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 5000])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", nargs=2, metavar=("N", "PRECISION"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(int(args.worker[0]), args.worker[1], args.steps, args.repeats)
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    rows = []
    for n in args.sizes:
        for prec in ("float64", "float32"):
            p = subprocess.run([sys.executable, __file__, "--worker", str(n), prec, "--steps",
                                str(args.steps), "--repeats", str(args.repeats)],
                               capture_output=True, text=True, check=True,
                               env=dict(os.environ, PYTHONPATH=os.path.dirname(HERE)))
            rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(rows[-1], flush=True)
    meta = run_meta(t0, load0)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "kernel_speed.json"), "w") as fh:
        json.dump(dict(meta=meta, rows=rows, command=" ".join(sys.argv[1:])), fh, indent=1)
    L = ["# The chunk loop with and without the fast CPU compile options", "", run_header(meta), "",
         f"`python benchmarks/kernel_speed.py {' '.join(sys.argv[1:])}`: the dense Hertz-Mindlin "
         "packing of throughput.py, the chunk runner `Simulation` uses, compiled with the opt-in "
         "`simulate.FAST_CPU_OPTIONS` and with XLA's defaults (jaxdem's default), "
         f"{rows[0]['steps']} steps from one state, alternately, best of "
         f"{rows[0]['repeats']}. Options: `{rows[0]['options']}`.", "",
         "| N | precision | with options (s) | XLA defaults (s) | speed-up | particle-steps/s with options | "
         "max abs(dx) between the two (m) | first call with / without (s) |",
         "|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        L.append(f"| {r['n']} | {r['precision']} | {r['best_s']['options']:.4f} | "
                 f"{r['best_s']['xla_defaults']:.4f} | {r['ratio']:.2f} | "
                 f"{r['particle_steps_per_s']['options']:.3g} | {r['max_abs_dx_m']:.2g} | "
                 f"{r['first_call_s']['options']:.1f} / {r['first_call_s']['xla_defaults']:.1f} |")
    write_report("kernel_speed.md", L)


if __name__ == "__main__":
    main()
