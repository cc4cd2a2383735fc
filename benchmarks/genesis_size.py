"""Does the measurement-sphere stress reach the wall stress in larger specimens?

    python benchmarks/genesis_size.py [--scales 1 1.5 2] [--seed 10000]

The AG material (configs/materials/ag.toml) in vessels scaled by s in every direction
(s = 1: 120 x 120 x 240 mm, ~550 grains; s = 2: ~4400 grains), same grading, pressure and
procedure. For each: the ratio of the measurement-sphere mean stress to the wall mean
stress (spheres from the nominal vessel, the default, and from the final specimen), the
porosity, and the mean stress by distance from the nearest wall in grain diameters. If the
excess of the spheres over the walls at s = 1 is a wall (boundary-layer) effect of a
specimen only 7 grains across, it shrinks as s grows. Writes
benchmarks/results/genesis_size.md.
"""
import argparse
import dataclasses
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import run_header, run_meta, write_report  # noqa: E402
from jaxdem.bodies.vessel import vessel_bounds  # noqa: E402
from jaxdem.measure import vessel_regions  # noqa: E402
from jaxdem.procedures.genesis import (Genesis, load_material_config, material_report,  # noqa: E402
                                       member_system)

HERE = os.path.dirname(os.path.abspath(__file__))
CFG = os.path.join(HERE, "..", "configs", "materials", "ag.toml")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.5, 2.0])
    ap.add_argument("--seed", type=int, default=10000)
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    base = load_material_config(CFG)
    rows = []
    for s in args.scales:
        t1 = time.perf_counter()
        v = dataclasses.replace(base.vessel, size=tuple(s * x for x in base.vessel.size))
        cfg = dataclasses.replace(base, vessel=v, packing=dataclasses.replace(base.packing, seed=args.seed))
        gen = Genesis(cfg, progress=False)
        gen.run()
        st = member_system(gen.sim.systems, 0)
        nominal = material_report(gen.scene, st, vessel_regions(*cfg.vessel.shape().bounds()))
        current = material_report(gen.scene, st, vessel_regions(*vessel_bounds(st.walls)))
        rows.append(dict(scale=s, grains=nominal["n_grains"], wall=nominal["wall_mean_stress_Pa"],
                         nominal=nominal["measured_mean_stress_Pa"], current=current["measured_mean_stress_Pa"],
                         por_n=nominal["porosity"], por_c=current["porosity"],
                         whole=nominal["vessel_average_mean_stress_Pa"], wall_s=time.perf_counter() - t1,
                         final=[float(x) for x in np.asarray(vessel_bounds(st.walls)[1] - vessel_bounds(st.walls)[0])]))
        r = rows[-1]
        print(s, r["grains"], r["nominal"] / r["wall"], r["current"] / r["wall"], r["wall_s"], flush=True)
    meta = run_meta(t0, load0)
    lines = ["# Measurement-sphere stress against specimen size (AG grading, 1 MPa)", "",
             run_header(meta), "",
             f"`python benchmarks/genesis_size.py --scales {' '.join(f'{s:g}' for s in args.scales)} "
             f"--seed {args.seed}`: the AG material in vessels scaled by s (s = 1 is the memo's "
             "120 x 120 x 240 mm). Ratios are mean stresses (trace/3), spheres over walls.", "",
             "| scale | grains | final vessel (mm) | grains across (final width / 17 mm) | "
             "spheres / wall (nominal spheres) | spheres / wall (final-specimen spheres) | "
             "whole-vessel Love / wall | porosity (nominal / final spheres) | run time (s) |",
             "|---:|---:|---|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        fin = " x ".join(f"{x * 1e3:.0f}" for x in r["final"])
        lines.append(f"| {r['scale']:g} | {r['grains']} | {fin} | {min(r['final']) / 0.017:.1f} | "
                     f"{r['nominal'] / r['wall']:.3f} | {r['current'] / r['wall']:.3f} | "
                     f"{r['whole'] / r['wall']:.4f} | {r['por_n']:.4f} / {r['por_c']:.4f} | {r['wall_s']:.0f} |")
    lines += ["", "memo (Fig. 37): the measured mean stress reaches the wall value (issue-4 goal: within 2 %)."]
    write_report("genesis_size.md", lines)


if __name__ == "__main__":
    sys.exit(main())
