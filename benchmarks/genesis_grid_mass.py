"""Does scaling the grid-ball masses in genesis change the AG_SS20 material?

    python benchmarks/genesis_grid_mass.py [--seeds 10000 1 2] [--scales 1 100] [--no-test]

While the freed grid packs (the embed phase), its balls (1.7e-6 kg against ~4e-3 kg grains)
set the timestep, about 15x below the grains' (docs/model.md §5.2). Scaling their masses
[PROP, packing.grid_density_scale, docs/model.md §5.3] lets the step grow; finalize restores the
real masses. A packing is chaotic, so one seed cannot say whether the scaling moved it:
this packs AG_SS20 for every seed at every scale (one after the other; they share the
compiled step), runs the dry triaxial test (configs/triaxial/ag_ss20_dry.toml) on each
material, and compares the per-scale means of porosity, contacts, grid strain energy and MR
against the seed-to-seed spread. Rows are kept in benchmarks/_work/genesis_grid_mass.json,
so an interrupted run resumes. Writes benchmarks/results/genesis_grid_mass.md.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import HERE, ROOT, num, run_header, run_meta, write_report  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402
from jaxdem.procedures.genesis import (Genesis, Member, load_material_config, material_report,  # noqa: E402
                                       member_system, with_packing)

CFG = os.path.join(ROOT, "configs", "materials", "ag_ss20.toml")
TEST = os.path.join(ROOT, "configs", "triaxial", "ag_ss20_dry.toml")
STORE = os.path.join(HERE, "_work", "genesis_grid_mass.json")

# (row key, column title, format)
COLUMNS = [("porosity", "porosity", "{:.4f}"), ("contacts", "dry hill contacts", "{:.0f}"),
           ("grid_contacts", "grid–grain contacts", "{:.0f}"),
           ("grid_energy", "grid strain energy (J)", "{:.2f}"),
           ("ratio", "measured / wall mean stress", "{:.3f}"),
           ("mr", "MR secant (MPa)", "{:.1f}"), ("mr_slope", "MR slope (MPa)", "{:.1f}"),
           ("sd", "σ_d at 1 % (MPa)", "{:.3f}"), ("onset", "dilation onset (%)", "{:.3f}")]


def one(cfg, test, seed, scale, with_test):
    t0 = time.perf_counter()
    c = with_packing(cfg, grid_density_scale=scale)
    gen = Genesis(c, [Member(seed, c.packing.fric_ca, c.packing.pressure)], progress=False)
    gen.run()
    rep = material_report(gen.scene, member_system(gen.sim.systems, 0), gen.regions)
    row = dict(seed=seed, scale=scale, porosity=rep["porosity"],
               contacts=rep["contacts_grain-grain"], grid_contacts=rep.get("contacts_grain-grid", 0),
               grid_energy=rep["grid_strain_energy_J"],
               ratio=rep["measured_mean_stress_Pa"] / rep["wall_mean_stress_Pa"],
               steps=rep["steps"], genesis_s=time.perf_counter() - t0,
               deleted=int(gen.deleted.sum()))
    if with_test:
        t1 = time.perf_counter()
        tri = T.Triaxial(test, gen.scene, gen.sim.systems, progress=False, regions=gen.regions).run()
        r = T.analyse(tri.trace(), tri.records())
        row.update(mr=r["resilient_modulus_Pa"] / 1e6, mr_slope=num(r["resilient_modulus_slope_Pa"]) / 1e6,
                   sd=r["deviator_at_peak_Pa"] / 1e6, onset=num(r["dilation_onset_strain"]) * 100,
                   test_s=time.perf_counter() - t1)
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[10000, 1, 2])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 100.0])
    ap.add_argument("--no-test", action="store_true", help="genesis only")
    ap.add_argument("--fresh", action="store_true", help="ignore the rows of an earlier run")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    cfg = load_material_config(CFG)
    test = T.load_triaxial_config(TEST).test
    done = {}
    if os.path.exists(STORE) and not args.fresh:
        with open(STORE) as fh:
            done = {(r["seed"], r["scale"]): r for r in json.load(fh)}
    rows = []
    for f in args.scales:
        for seed in args.seeds:
            r = done.get((seed, f))
            if r is None or (not args.no_test and "mr" not in r):
                r = one(cfg, test, seed, f, not args.no_test)
                done[(seed, f)] = r
                os.makedirs(os.path.dirname(STORE), exist_ok=True)
                with open(STORE, "w") as fh:
                    json.dump(list(done.values()), fh, indent=1)
            rows.append(r)
            print(json.dumps(r), flush=True)
    meta = run_meta(t0, load0)
    cols = [c for c in COLUMNS if all(c[0] in r for r in rows)]
    lines = ["# AG_SS20 genesis with scaled grid-ball masses: seeds against scales", "",
             run_header(meta), "",
             f"`python benchmarks/genesis_grid_mass.py --seeds {' '.join(map(str, args.seeds))} "
             f"--scales {' '.join(f'{f:g}' for f in args.scales)}`"
             + (" --no-test" if args.no_test else "") + ": configs/materials/ag_ss20.toml packed "
             "with the grid masses times the scale while the freed grid packs (embed phase; "
             "finalize restores them)"
             + ("" if args.no_test else ", then the dry test of configs/triaxial/ag_ss20_dry.toml "
                "(1 MPa, cycle at 1 %, 0.5 /s, grid masses x100 in the test as always)")
             + ". Run times include compilation (the first run of the script compiles).", "",
             "| scale | seed | " + " | ".join(t for _, t, _ in cols) + " | steps | genesis (s) |"
             + ("" if args.no_test else " test (s) |"),
             "|" + "---:|" * (len(cols) + 4 + (0 if args.no_test else 1))]
    for r in rows:
        lines.append(f"| {r['scale']:g} | {r['seed']} | "
                     + " | ".join(fmt.format(r[k]) for k, _, fmt in cols)
                     + f" | {r['steps']} | {r['genesis_s']:.0f} |"
                     + ("" if args.no_test else f" {r['test_s']:.0f} |"))
    stats = {}
    for f in args.scales:
        sub = [r for r in rows if r["scale"] == f]
        a = {k: np.array([r[k] for r in sub], float) for k, _, _ in cols}
        stats[f] = a
        lines.append(f"| {f:g} | mean ± s.d. | "
                     + " | ".join(f"{fmt.format(a[k].mean())} ± {fmt.format(a[k].std(ddof=1))}"
                                  if len(sub) > 1 else fmt.format(a[k].mean()) for k, _, fmt in cols)
                     + f" | {np.mean([r['steps'] for r in sub]):.0f} | "
                       f"{np.mean([r['genesis_s'] for r in sub]):.0f} |"
                     + ("" if args.no_test else f" {np.mean([r['test_s'] for r in sub]):.0f} |"))
    if len(args.scales) > 1 and len(args.seeds) > 1:
        base, other = args.scales[0], args.scales[-1]
        lines += ["", f"Difference of the means, scale {other:g} minus scale {base:g}, in units of "
                  "its standard error sqrt(s1²/n1 + s2²/n2) (|t| below ~2: not distinguishable "
                  "from the seed-to-seed scatter with these few seeds):", ""]
        for k, title, fmt in cols:
            a, b = stats[base][k], stats[other][k]
            se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
            d = b.mean() - a.mean()
            lines.append(f"- {title}: {fmt.format(d)} (t = {d / se:+.2f})" if se > 0
                         else f"- {title}: {fmt.format(d)}")
        sa = np.mean([r["genesis_s"] for r in rows if r["scale"] == base])
        sb = np.mean([r["genesis_s"] for r in rows if r["scale"] == other])
        lines += ["", f"Genesis run time, mean over seeds: {sa:.0f} s at scale {base:g}, {sb:.0f} s "
                  f"at scale {other:g} (ratio {sa / sb:.2f}, same process and machine)."]
    write_report("genesis_grid_mass.md", lines)


if __name__ == "__main__":
    sys.exit(main())
