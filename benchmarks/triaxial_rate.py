"""Is the triaxial test quasi-static? The AG dry test at several strain rates.

    python benchmarks/triaxial_rate.py [--rates 4 2 1 0.5] [--material runs/ag_all/materials/ag/material.h5]

Runs the test of configs/triaxial/ag_dry.toml (1 MPa, one cycle at 1 %) on one AG material
at each strain rate, one after the other (same compiled program), and reports MR (secant,
slope, measured), the deviator at 1 % and the inertia number I = rate d_mean sqrt(rho/P_c).
The issue's criterion: MR changes by less than 2 % when the rate is halved. Writes
benchmarks/results/triaxial_rate.md. The material is made (genesis) if the file is missing.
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
from bench_common import ROOT, fmt, run_header, run_meta, specimen, write_report  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402
from jaxdem.procedures.genesis import load_material_config, run_genesis  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rates", type=float, nargs="+", default=[4.0, 2.0, 1.0, 0.5])
    ap.add_argument("--material", default=os.path.join(ROOT, "runs", "ag_all", "materials", "ag",
                                                       "material.h5"))
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    cfg = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", "ag_dry.toml"))
    if not os.path.exists(args.material):
        run_genesis(load_material_config(cfg.material_path), os.path.dirname(args.material))
    scene, systems, mcfg, regions = specimen(args.material)
    d_mean = 0.5 * (mcfg.grading.d_lo + mcfg.grading.d_hi)
    rows = []
    for rate in args.rates:
        t1 = time.perf_counter()
        test = dataclasses.replace(cfg.test, strain_rate=rate)
        tri = T.Triaxial(test, scene, systems, progress=False, regions=regions).run()
        r = T.analyse(tri.trace(), tri.records())
        r["rate"], r["wall_s"] = rate, time.perf_counter() - t1
        r["inertia"] = rate * d_mean * np.sqrt(mcfg.grains.density / test.confinement)
        rows.append(r)
        print(rate, r["resilient_modulus_Pa"] / 1e6, r["wall_s"], flush=True)
    meta = run_meta(t0, load0)
    lines = ["# Quasi-static check of the triaxial test (AG dry, 1 MPa, cycle at 1 %)", "",
             run_header(meta), "",
             f"`python benchmarks/triaxial_rate.py --rates {' '.join(f'{r:g}' for r in args.rates)}` "
             f"on `{os.path.relpath(args.material, ROOT)}` (porosity {rows[0]['porosity']:.4f}). "
             "Each row is one test of the same specimen; change = relative to the row below "
             "(half the rate). Compression positive.", "",
             "| strain rate (1/s) | inertia number | MR secant (MPa) | change vs half rate | MR slope (MPa) "
             "| MR measured (MPa) | σ_d at 1 % (MPa) | max lateral servo error | steps | wall time (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k, r in enumerate(rows):
        nxt = rows[k + 1] if k + 1 < len(rows) and rows[k + 1]["rate"] == 0.5 * r["rate"] else None
        change = (f"{(r['resilient_modulus_Pa'] / nxt['resilient_modulus_Pa'] - 1) * 100:+.2f} %"
                  if nxt else "–")
        lines.append(f"| {r['rate']:g} | {r['inertia']:.2e} | {r['resilient_modulus_Pa'] / 1e6:.1f} | "
                     f"{change} | {fmt(r['resilient_modulus_slope_Pa'], 1e-6, 1)} | "
                     f"{fmt(r['resilient_modulus_measured_Pa'], 1e-6, 1)} | {r['deviator_at_peak_Pa'] / 1e6:.4f} | "
                     f"{r['max_servo_error_loading']:.4f} | {r['steps']} | {r['wall_s']:.0f} |")
    lines += ["", "Goal: MR changes by less than 2 % when the rate is halved."]
    write_report("triaxial_rate.md", lines)


if __name__ == "__main__":
    sys.exit(main())
