"""What does scaling the grid-ball masses do to the AG_SS20 triaxial test?

    python benchmarks/triaxial_grid_mass.py [--scales 1 100] [--material runs/ag_all/materials/ag_ss20/material.h5]
        [--reference runs/ag_all/AG_SS20_dry/summary.json]

The free grid's balls (1.7e-6 kg against ~4e-3 kg grains) set the AG_SS20 timestep, about
15x below the grains'. In a quasi-static test the grid's inertia should not matter, so its
masses may be scaled up [PROP, test.grid_density_scale]. This runs the AG_SS20 dry test
(configs/triaxial/ag_ss20_dry.toml) on one material at each scale, one after the other, and
reports MR, the deviator at 1 %, dilation onset, steps and run time. `--reference` takes the
unscaled row from a finished run of the same test on the same material (the study's
AG_SS20_dry) instead of running it again. Writes
benchmarks/results/triaxial_grid_mass.md.
"""
import argparse
import dataclasses
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, fmt, run_header, run_meta, specimen, write_report  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 100.0])
    ap.add_argument("--reference", default=None, help="summary.json of the unscaled test")
    ap.add_argument("--material", default=os.path.join(ROOT, "runs", "ag_all", "materials", "ag_ss20",
                                                       "material.h5"))
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    cfg = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", "ag_ss20_dry.toml"))
    scene, systems, mcfg, regions = specimen(args.material)
    rows = []
    if args.reference:
        import json
        with open(args.reference) as fh:
            ref = json.load(fh)
        r = dict(ref["result"], scale=1.0, wall_s=ref["test_time_s"])
        rows.append(r)
    for f in args.scales:
        if args.reference and f == 1.0:
            continue
        t1 = time.perf_counter()
        test = dataclasses.replace(cfg.test, grid_density_scale=f)
        tri = T.Triaxial(test, scene, systems, progress=False, regions=regions).run()
        r = T.analyse(tri.trace(), tri.records())
        r["scale"], r["wall_s"] = f, time.perf_counter() - t1
        rows.append(r)
        print(f, r["resilient_modulus_Pa"] / 1e6, r["wall_s"], flush=True)
    meta = run_meta(t0, load0)
    base = rows[0]
    lines = ["# AG_SS20 dry triaxial test with scaled grid-ball masses", "", run_header(meta), "",
             f"`python benchmarks/triaxial_grid_mass.py --scales {' '.join(f'{f:g}' for f in args.scales)}` "
             f"on `{os.path.relpath(args.material, ROOT)}`; 1 MPa, cycle at 1 %, 0.5 /s. Changes are "
             "relative to the first row" + (f" (taken from `{os.path.relpath(args.reference, ROOT)}`, "
             "the same test on the same material)" if args.reference else "") + ".", "",
             "| grid mass scale | MR secant (MPa) | change | MR slope (MPa) | σ_d at 1 % (MPa) | "
             "dilation onset (%) | steps | wall time (s) |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['scale']:g} | {r['resilient_modulus_Pa'] / 1e6:.1f} | "
                     f"{(r['resilient_modulus_Pa'] / base['resilient_modulus_Pa'] - 1) * 100:+.2f} % | "
                     f"{fmt(r['resilient_modulus_slope_Pa'], 1e-6, 1)} | {r['deviator_at_peak_Pa'] / 1e6:.4f} | "
                     f"{fmt(r['dilation_onset_strain'], 100, 3)} | {r['steps']} | {r['wall_s']:.0f} |")
    write_report("triaxial_grid_mass.md", lines)


if __name__ == "__main__":
    sys.exit(main())
