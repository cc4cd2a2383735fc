"""The AG gain factor over seeds: is the grid's effect larger than the packing scatter?

    python benchmarks/gain_factor_seeds.py [--seeds 10000 1 2 3 4] [--fresh]

One specimen per material says little: over seeds the MR of AG_SS20 scatters by about 6 %
(genesis_grid_mass.md), as much as the grid is expected to change it (memo §3.1: a negligible
effect). This packs AG and AG_SS20 (configs/materials, as configured) for every seed, runs
the dry test of each (configs/triaxial/ag_dry.toml, ag_ss20_dry.toml), and gives the gain
factor three ways: the ratio of the mean MRs with its standard error, and the library's
`gain_factor` at equal porosity from least-squares lines through every specimen's
(porosity, MR). Rows are kept in benchmarks/_work/gain_factor_seeds.json, so an interrupted
run resumes. Writes benchmarks/results/gain_factor_seeds.md.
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
from bench_common import HERE, ROOT, run_header, run_meta, write_report  # noqa: E402
from genesis_grid_mass import one  # noqa: E402
from jaxdem.measure.response import gain_factor  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402
from jaxdem.procedures.genesis import load_material_config  # noqa: E402
from jaxdem.simulate import free_compiled_if_crowded  # noqa: E402

CASES = {"AG": "ag", "AG_SS20": "ag_ss20"}
STORE = os.path.join(HERE, "_work", "gain_factor_seeds.json")
COLS = [("porosity", "porosity", "{:.4f}"), ("mr", "MR secant (MPa)", "{:.1f}"),
        ("mr_slope", "MR slope (MPa)", "{:.1f}"), ("sd", "σ_d at 1 % (MPa)", "{:.3f}"),
        ("onset", "dilation onset (%)", "{:.3f}"), ("ratio", "measured / wall mean stress", "{:.3f}")]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[10000, 1, 2, 3, 4])
    ap.add_argument("--fresh", action="store_true", help="ignore the rows of an earlier run")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    done = {}
    if os.path.exists(STORE) and not args.fresh:
        with open(STORE) as fh:
            done = {(r["material"], r["seed"]): r for r in json.load(fh)}
    rows = {name: [] for name in CASES}
    for name, stem in CASES.items():
        cfg = load_material_config(os.path.join(ROOT, "configs", "materials", stem + ".toml"))
        test = T.load_triaxial_config(os.path.join(ROOT, "configs", "triaxial", stem + "_dry.toml")).test
        for seed in args.seeds:
            r = done.get((name, seed))
            if r is None:
                r = dict(one(cfg, test, seed, cfg.packing.grid_density_scale, True), material=name)
                done[(name, seed)] = r
                os.makedirs(os.path.dirname(STORE), exist_ok=True)
                with open(STORE, "w") as fh:
                    json.dump(list(done.values()), fh, indent=1)
            rows[name].append(r)
            maps = free_compiled_if_crowded()      # ~9,000 maps an AG_SS20 specimen
            print(json.dumps(r), f"memory maps {maps}", flush=True)
    meta = run_meta(t0, load0)
    n = len(args.seeds)
    lines = ["# AG gain factor over seeds (memo §3.1: the grid has a negligible effect on MR)", "",
             run_header(meta), "",
             f"`python benchmarks/gain_factor_seeds.py --seeds {' '.join(map(str, args.seeds))}`: "
             "AG and AG_SS20 packed as configured for each seed, each followed by its dry test "
             "(1 MPa, cycle at 1 %, 0.5 /s). Run times include compilation (the first specimen "
             "of each material compiles).", "",
             "| material | seed | " + " | ".join(t for _, t, _ in COLS) + " | genesis (s) | test (s) |",
             "|---|---:|" + "---:|" * (len(COLS) + 2)]
    stats = {}
    for name, rs in rows.items():
        for r in rs:
            lines.append(f"| {name} | {r['seed']} | " + " | ".join(f.format(r[k]) for k, _, f in COLS)
                         + f" | {r['genesis_s']:.0f} | {r['test_s']:.0f} |")
        a = {k: np.array([r[k] for r in rs], float) for k, _, _ in COLS}
        stats[name] = a
        lines.append(f"| {name} | mean ± s.d. | " + " | ".join(
            f"{f.format(a[k].mean())} ± {f.format(a[k].std(ddof=1))}" for k, _, f in COLS) + " | | |")
    g, b = stats["AG_SS20"], stats["AG"]
    ratio = g["mr"].mean() / b["mr"].mean()
    rel_se = np.sqrt(g["mr"].var(ddof=1) / n / g["mr"].mean() ** 2 + b["mr"].var(ddof=1) / n / b["mr"].mean() ** 2)
    lines += ["", "Gain factor MR(AG_SS20) / MR(AG):", "",
              f"- ratio of the mean secant MRs: **{ratio:.3f} ± {ratio * rel_se:.3f}** (standard "
              f"error from the seed scatter, {n} specimens each); t = {(ratio - 1) / (ratio * rel_se):+.2f} "
              "against no effect",
              "- single specimens with the same seed (not a pairing: the grid changes the whole "
              "packing): " + ", ".join(
                  f"{x / y:.3f}" for x, y in zip(g["mr"], b["mr"]))]
    for key, label in (("mr", "secant"), ("mr_slope", "slope")):
        gf = gain_factor(g["porosity"], g[key] * 1e6, b["porosity"], b[key] * 1e6)
        lines.append(f"- at equal porosity ({label}, `jaxdem.measure.gain_factor`, linear fits "
                     f"through the {n} + {n} points): **{gf.ratio:.3f}** at n = {gf.at:.4f}"
                     + (" (extrapolated: the porosity ranges do not overlap)" if gf.extrapolated else ""))
    lines += ["", "σ_d at 1 %: AG_SS20 minus AG = "
              f"{g['sd'].mean() - b['sd'].mean():+.3f} MPa (s.e. "
              f"{np.sqrt(g['sd'].var(ddof=1) / n + b['sd'].var(ddof=1) / n):.3f}); dilation onset: "
              f"{g['onset'].mean() - b['onset'].mean():+.3f} % (s.e. "
              f"{np.sqrt(g['onset'].var(ddof=1) / n + b['onset'].var(ddof=1) / n):.3f}). Memo: the "
              "grid raises σ_d at 1 % and delays the dilation onset."]
    with open(os.path.join(HERE, "_work", "gain_factor_seeds_summary.json"), "w") as fh:
        json.dump(dict(meta=meta, rows=rows), fh, indent=1)
    write_report("gain_factor_seeds.md", lines)


if __name__ == "__main__":
    sys.exit(main())
