"""The geogrid gain factor of the AG example at equal porosity (the method of memo Fig. 47).

    python benchmarks/gain_factor_ag.py [--fric-ca 0 0.2 0.4] [--out runs/gain_ag]

The packing friction mu_CA sets the porosity. For each mu_CA this makes the AG and the
AG_SS20 material and runs the dry AG test on each (1 MPa, one cycle at 1 %, the configs in
configs/triaxial/). That gives MR-porosity points with and without grid, and
`jaxdem.measure.response.gain_factor` fits a line through each set and takes the ratio at
equal porosity. Materials and tests are reused when their folders already hold them.
Writes benchmarks/results/gain_factor_ag.md.
"""
import argparse
import dataclasses
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, run_header, run_meta, write_report  # noqa: E402
from jaxdem.measure.response import gain_factor, gain_factor_curve  # noqa: E402
from jaxdem.procedures.genesis import load_material_config, run_genesis, with_packing  # noqa: E402
from jaxdem.procedures.triaxial import load_triaxial_config, run_triaxial  # noqa: E402


def case(name, fric_ca, out):
    """(porosity, MR, genesis s, test s) of one material at mu_CA, tested dry."""
    tcfg = load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", f"{name}_dry.toml"))
    mdir = os.path.join(out, f"{name}_mu{fric_ca:g}", "material")
    tdir = os.path.join(out, f"{name}_mu{fric_ca:g}", "test")
    if not os.path.exists(os.path.join(mdir, "material.h5")):
        mcfg = with_packing(load_material_config(tcfg.material_path), fric_ca=fric_ca)
        run_genesis(mcfg, mdir, progress=False, checkpoint_every=20000, resume=True)
    if not os.path.exists(os.path.join(tdir, "summary.json")):
        t = dataclasses.replace(tcfg, name=f"{name}_mu{fric_ca:g}",
                                material=os.path.abspath(os.path.join(mdir, "material.h5")), base_dir=".")
        run_triaxial(t, tdir, progress=False, resume=True)
    with open(os.path.join(mdir, "summary.json")) as fh:
        g = json.load(fh)
    with open(os.path.join(tdir, "summary.json")) as fh:
        s = json.load(fh)
    r = s["result"]
    return dict(porosity=r["porosity"], mr=r["resilient_modulus_Pa"],
                slope=r["resilient_modulus_slope_Pa"], q=r["deviator_at_peak_Pa"],
                genesis_s=g["run_time_s"], test_s=s["test_time_s"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fric-ca", type=float, nargs="+", default=[0.0, 0.2, 0.4])
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "gain_ag"))
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    rows = {n: [case(n, mu, args.out) for mu in args.fric_ca] for n in ("ag", "ag_ss20")}
    for n, rs in rows.items():
        for mu, r in zip(args.fric_ca, rs):
            print(n, mu, r, flush=True)
    col = lambda n, k: np.array([r[k] for r in rows[n]])
    ng, nn = col("ag_ss20", "porosity"), col("ag", "porosity")
    gf = gain_factor(ng, col("ag_ss20", "mr"), nn, col("ag", "mr"))
    gs = gain_factor(ng, col("ag_ss20", "slope"), nn, col("ag", "slope"))
    lo, hi = max(ng.min(), nn.min()), min(ng.max(), nn.max())
    grid = np.linspace(lo, hi, 3) if hi > lo else np.array([gf.at])
    curve = gain_factor_curve(ng, col("ag_ss20", "mr"), nn, col("ag", "mr"), grid)
    curve_s = gain_factor_curve(ng, col("ag_ss20", "slope"), nn, col("ag", "slope"), grid)
    meta = run_meta(t0, load0)
    lines = ["# Gain factor of the AG example at equal porosity (memo Fig. 47 method)", "",
             run_header(meta), "",
             f"`python benchmarks/gain_factor_ag.py --fric-ca {' '.join(f'{m:g}' for m in args.fric_ca)}`:"
             " AG and AG_SS20 packed with each μ_CA, each tested dry (1 MPa, cycle at 1 %, 0.5 /s; "
             "AG_SS20 tests with grid masses ×100). MR is the wall-based secant to zero deviator.", "",
             "| μ_CA | AG porosity | AG MR secant / slope (MPa) | AG σ_d at 1 % (MPa) | AG_SS20 porosity | "
             "AG_SS20 MR secant / slope (MPa) | AG_SS20 σ_d at 1 % (MPa) | genesis AG / AG_SS20 (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for mu, a, b in zip(args.fric_ca, rows["ag"], rows["ag_ss20"]):
        lines.append(f"| {mu:g} | {a['porosity']:.4f} | {a['mr'] / 1e6:.1f} / {a['slope'] / 1e6:.1f} | "
                     f"{a['q'] / 1e6:.3f} | {b['porosity']:.4f} | {b['mr'] / 1e6:.1f} / {b['slope'] / 1e6:.1f} | "
                     f"{b['q'] / 1e6:.3f} | {a['genesis_s']:.0f} / {b['genesis_s']:.0f} |")
    flag = lambda g: " (extrapolated: the ranges do not overlap)" if g.extrapolated else ""
    lines += ["", "Least-squares lines MR(n) through each set; the gain factor at the midpoint of the "
              f"common porosity range (n = {gf.at:.4f}): **{gf.ratio:.3f}** from the secant"
              f"{flag(gf)}, **{gs.ratio:.3f}** from the slope{flag(gs)}.", "",
              "| porosity | gain factor (secant) | gain factor (slope) |", "|---:|---:|---:|"]
    lines += [f"| {n:.4f} | {g:.3f} | {h:.3f} |" for n, g, h in zip(grid, curve, curve_s)]
    lines += ["", "memo §3.1: the grid has a negligible effect on the MR of this simple system."]
    write_report("gain_factor_ag.md", lines)


if __name__ == "__main__":
    sys.exit(main())
