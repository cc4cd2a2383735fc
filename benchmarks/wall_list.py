"""What does the near-wall list save per step?

    python benchmarks/wall_list.py [--steps 3000] [--repeats 3] MATERIAL.h5 [MATERIAL.h5 ...]

The Simulation keeps a list of the bodies within reach of a wall (renewed with the pair
lists) and evaluates only those, rather than every body against every wall each step. This runs the same saved material from the same state for --steps steps both ways
(near_walls=True / False), alternating, --repeats times each after a warm-up run that
compiles, and reports the best time per step of each and their ratio, the list's size, and
how far the two end states drift apart (round-off: the wall forces are summed over fewer
rows). The material's servo walls are on whatever the saved state had (a finished genesis:
off, walls still). Writes benchmarks/results/wall_list.md.
"""
import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, run_header, run_meta, write_report  # noqa: E402
from jaxdem.procedures.genesis import load_material  # noqa: E402
from jaxdem.simulate import Simulation   # noqa: E402


def timed(sim0, steps):
    sim = Simulation(sim0.scene, sim0.system, chunk=500, near_walls=sim0.wall_capacity != 0)
    t = time.perf_counter()
    sim.run(steps)
    jax.block_until_ready(sim.systems.bodies.position)
    return time.perf_counter() - t, sim


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("materials", nargs="+")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    rows = []
    for path in args.materials:
        scene, system, cfg, _ = load_material(path)
        sims = {on: Simulation(scene, system, chunk=500, near_walls=on) for on in (True, False)}
        for on, sim in sims.items():
            timed(sim, 200)                          # compile
        best = {True: np.inf, False: np.inf}
        ends = {}
        for _ in range(args.repeats):
            for on, sim in sims.items():
                t, done = timed(sim, args.steps)
                best[on] = min(best[on], t)
                ends[on] = done
        drift = float(np.abs(np.asarray(ends[True].system.bodies.position)
                             - np.asarray(ends[False].system.bodies.position)).max())
        rows.append(dict(name=cfg.name, n=system.bodies.n, k=int(sims[True].system.wall_near.shape[-1]),
                         on=best[True] / args.steps * 1e3, off=best[False] / args.steps * 1e3,
                         drift=drift, rebuilds=(ends[True].rebuilds, ends[False].rebuilds)))
        print(rows[-1], flush=True)
    meta = run_meta(t0, load0)
    lines = ["# Near-wall list: walls evaluated against the bodies within reach only", "",
             run_header(meta), "",
             f"`python benchmarks/wall_list.py --steps {args.steps} --repeats {args.repeats} "
             + " ".join(os.path.relpath(p, ROOT) for p in args.materials) + "`: each material "
             f"from its saved state, {args.steps} steps with and without the list, best of "
             f"{args.repeats} alternating runs after a compiling warm-up, in one process.", "",
             "| material | bodies | list slots | ms/step, list | ms/step, every body | ratio | "
             "max position difference at the end (m) | rebuilds (list / every body) |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['name']} | {r['n']} | {r['k']} | {r['on']:.3f} | {r['off']:.3f} | "
                     f"{r['off'] / r['on']:.2f} | {r['drift']:.2g} | {r['rebuilds'][0]} / "
                     f"{r['rebuilds'][1]} |")
    write_report("wall_list.md", lines)


if __name__ == "__main__":
    sys.exit(main())
