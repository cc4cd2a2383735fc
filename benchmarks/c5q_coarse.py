"""The C5Q example (memo §3.2) at a coarser resolution that this CPU can run.

    python benchmarks/c5q_coarse.py [--multiplier 2.0] [--out runs/c5q_coarse] [--dry-only]

configs/materials/c5q.toml holds about 41,000 grains (the Class 5Q proxy grading in a
230 x 230 x 240 mm cuboid): beyond a 2-core CPU. Here every grain diameter is multiplied by
`multiplier` (D_mult of memo Table 4), which divides the count by multiplier^3. A Hertz
assembly at a given stress is scale-free (contact strain (sigma/E)^(2/3) does not depend on
the size) and so is the suction force against the contact forces (psi pi r^2 against
sigma d^2), so the wetting gap is scaled with the grains too; the grid is not (its 39 mm
apertures against grains up to 46 mm), so C5Q_SS20 is not run. 150 kPa confinement, one
cycle at 0.02 %; the dry and the 30 kPa test run as one vmapped batch. (Before wet lists
kept their bridges by identity, a wet list searched out to the rupture distance of the
largest grains, 4 r_max = 91 mm here, and this batch outgrew the machine's 24 GB.) Writes
benchmarks/results/c5q_coarse.md with the peak memory of the process.
"""
import argparse
import dataclasses
import json
import os
import resource
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, fmt, run_header, run_meta, specimen, write_report  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402
from jaxdem.procedures.genesis import load_material_config, run_genesis  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--multiplier", type=float, default=2.0)
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "c5q_coarse"))
    ap.add_argument("--dry-only", action="store_true", help="skip the 30 kPa test")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    dry = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", "c5q_dry.toml"))
    wet = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", "c5q_wet.toml"))
    mcfg = load_material_config(dry.material_path)
    mcfg = dataclasses.replace(mcfg, name=f"C5Q_x{args.multiplier:g}", grading=dataclasses.replace(
        mcfg.grading, multiplier=args.multiplier))
    mdir = os.path.join(args.out, "material")
    if not os.path.exists(os.path.join(mdir, "material.h5")):
        run_genesis(mcfg, mdir, checkpoint_every=20000, resume=True)
    with open(os.path.join(mdir, "summary.json")) as fh:    # the genesis, whenever it ran
        t_gen = json.load(fh)["run_time_s"]
    test = dataclasses.replace(wet.test, wet_gap=wet.test.wet_gap * args.multiplier)
    members = [T.TestMember(dry.test.confinement, 0.0, dry.test.strain_rate, dry.test.cycle_strain)]
    moist = not args.dry_only
    if moist:
        members.append(T.TestMember(wet.test.confinement, wet.test.suction, wet.test.strain_rate,
                                    wet.test.cycle_strain))
    # the config as modified here (materials made before the fix of material_to_dict stored
    # the unmodified TOML, so it is passed rather than read back)
    scene, systems, mcfg, regions = specimen(os.path.join(mdir, "material.h5"), len(members), mcfg)
    system = jax.tree_util.tree_map(lambda a: a[0], systems)
    t2 = time.perf_counter()
    tri = T.Triaxial(test, T.scene_for_test(scene, moist), systems, members, name=mcfg.name,
                     regions=regions).run()
    t_test = time.perf_counter() - t2
    res = [T.analyse(tri.trace(), tri.records(), k) for k in range(len(members))]
    meta = run_meta(t0, load0)
    n = int((system.bodies.group == 0).sum())
    lines = ["# C5Q at a coarser resolution (memo §3.2)", "", run_header(meta), "",
             f"`python benchmarks/c5q_coarse.py --multiplier {args.multiplier:g}`: configs/materials/"
             f"c5q.toml with every diameter ×{args.multiplier:g} ({n} grains instead of about "
             f"41,000), wetting gap ×{args.multiplier:g} ({test.wet_gap * 1e3:.0f} mm). Genesis "
             f"{t_gen:.0f} s, {len(members)} test(s) as one batch {t_test:.0f} s on this CPU; peak "
             f"memory of the process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.1f} GB.", "",
             "| case | porosity | MR secant (MPa) | MR slope (MPa) | MR measured (MPa) | σ_d at 0.02 % (kPa) "
             "| wet bridges | memo MR (MPa) | memo porosity |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r, memo, n_memo in zip(("dry", "moist 30 kPa"), res, ("≈332", "≈386"), ("0.284", "0.290")):
        lines.append(f"| C5Q ×{args.multiplier:g} {name} | {r['porosity']:.4f} | "
                     f"{r['resilient_modulus_Pa'] / 1e6:.0f} | {fmt(r['resilient_modulus_slope_Pa'], 1e-6, 0)} | "
                     f"{fmt(r['resilient_modulus_measured_Pa'], 1e-6, 0)} | {r['deviator_at_peak_Pa'] / 1e3:.1f} | "
                     f"{r['wet_bridges_start']} | {memo} | {n_memo} |")
    lines += ["", "Not the memo's material: a coarser specimen of the same grading shape. The grading, "
              "vessel and friction of C5Q are not tabulated in the memo (docs/model.md §9.6: the "
              "grading is the fistPkg Class5 proxy [PROP])."]
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(dict(meta=meta, results=res), fh, indent=2)
    write_report("c5q_coarse.md", lines)


if __name__ == "__main__":
    sys.exit(main())
