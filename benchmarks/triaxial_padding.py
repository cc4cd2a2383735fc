"""How much does the headroom of the compacted pair lists cost in a triaxial test?

    python benchmarks/triaxial_padding.py [--capacities 2.0 1.25] [--repeats 2]

Every slot of a compacted pair list costs one contact-law evaluation per step, used or not.
This runs the AG dry test (configs/triaxial/ag_dry.toml) on one material with each pair
capacity (slots per pair found at the start), one after the other in this process, twice
each: the first run of a capacity compiles, the repeat gives the steady run time. Padding
slots hold no pair, so MR must come out identical to every digit; the script checks it.
Writes benchmarks/results/triaxial_padding.md.
"""
import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import ROOT, run_header, run_meta, specimen, write_report  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--capacities", type=float, nargs="+", default=[2.0, 1.25])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--material", default=os.path.join(ROOT, "runs", "ag_all", "materials", "ag",
                                                       "material.h5"))
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    cfg = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", "ag_dry.toml"))
    scene, systems, _, regions = specimen(args.material)
    rows = []
    for rep in range(args.repeats):
        for c in args.capacities:
            t1 = time.perf_counter()
            tri = T.Triaxial(cfg.test, scene, systems, progress=False, regions=regions,
                             pair_capacity=c).run()
            r = T.analyse(tri.trace(), tri.records())
            rows.append(dict(capacity=c, repeat=rep, wall_s=time.perf_counter() - t1,
                             mr=r["resilient_modulus_Pa"], steps=r["steps"],
                             slots=[f.capacity for f in tri.sim.finders.values()],
                             realloc=tri.sim.reallocations))
            print(rows[-1], flush=True)
    identical = len({r["mr"] for r in rows}) == 1
    meta = run_meta(t0, load0)
    last = {r["capacity"]: r for r in rows if r["repeat"] == args.repeats - 1}
    base = last[args.capacities[0]]["wall_s"]
    lines = ["# Pair-list headroom in the AG dry triaxial test", "", run_header(meta), "",
             f"`python benchmarks/triaxial_padding.py --capacities "
             f"{' '.join(f'{c:g}' for c in args.capacities)} --repeats {args.repeats}` on "
             f"`{os.path.relpath(args.material, ROOT)}`: the same test with each pair capacity "
             "(slots per pair found when the test starts), in one process. Run 1 of a "
             "capacity includes its compilation; the ratio uses the last repeat.", "",
             "| pair capacity | grain–grain slots | reallocations | steps | MR secant (MPa) | "
             "run | wall time (s) | time / first capacity's |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['wall_s'] / base:.2f}" if r["repeat"] == args.repeats - 1 else "-"
        lines.append(f"| {r['capacity']:g} | {r['slots'][0]} | {r['realloc']} | {r['steps']} | "
                     f"{r['mr'] / 1e6:.6f} | {r['repeat'] + 1} | {r['wall_s']:.1f} | {ratio} |")
    lines += ["", "MR identical to every printed digit across capacities and repeats: "
              + ("yes" if identical else "**no**") + "."]
    write_report("triaxial_padding.md", lines)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
