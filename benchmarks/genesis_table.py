"""Regenerate the material-genesis table (memo §3.1) side by side with the memo.

    python benchmarks/genesis_table.py [--only AG|AG_SS20|AG_SS20_real]

Runs the genesis of configs/materials/ag.toml and ag_ss20.toml (whose freed grid packs with
its ball masses x100 [PROP mass scaling, docs/model.md §5.3]), and of AG_SS20 with real grid
masses throughout, to show what the scaling changes on one seed (the seed scatter that
judges it: benchmarks/genesis_grid_mass.py). Writes
benchmarks/results/genesis.{json,md} and each run's folder under benchmarks/_work/genesis/
(material.h5, summary.json, figures). Run times are wall-clock on this machine and include
compilation.
"""
import argparse
import json
import os
import shutil
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import HERE, RESULTS, ROOT, run_header, run_meta, write_report  # noqa: E402
from jaxdem.procedures.genesis import load_material_config, run_genesis, with_packing  # noqa: E402

CFG = os.path.join(ROOT, "configs", "materials")
WORK = os.path.join(HERE, "_work", "genesis")

RUNS = [("AG", "ag.toml", {}), ("AG_SS20", "ag_ss20.toml", {}),
        ("AG_SS20_real", "ag_ss20.toml", {"grid_density_scale": 1.0})]

# (label, report key or callable, memo AG, memo AG_SS20, goal text)
ROWS = [
    ("grains", "n_grains", 550, 550, "about 550"),
    ("porosity (measurement spheres)", "porosity", 0.379, 0.379, "±0.01"),
    ("dry hill contacts", "contacts_grain-grain", 1362, 1328, "±10 %"),
    ("grid balls", "n_grid_balls", 0, 1143, "±10 %"),
    ("grid bonds", "contacts_bond:grid", None, 2388, "±10 %"),
    ("grid–grain contacts", "contacts_grain-grid", None, 421, "±10 %"),
    ("wall mean stress (MPa)", lambda r: -r["wall_mean_stress_Pa"] / 1e6, 1.0, 1.0, "P_m"),
    ("measured mean stress (MPa)", lambda r: -r["measured_mean_stress_Pa"] / 1e6, 1.0, 1.0, "within 2 % of P_m"),
    ("measured / wall mean stress", lambda r: r["measured_mean_stress_Pa"] / r["wall_mean_stress_Pa"], 1.0, 1.0, "1"),
    ("whole-vessel Love stress / wall (check)", lambda r: r["vessel_average_mean_stress_Pa"] / r["wall_mean_stress_Pa"], None, None, "1 in equilibrium"),
    ("grid strain energy (J)", "grid_strain_energy_J", None, 4.4, "memo 4.4"),
    ("max grain–grain force (N)", "max_force_grain-grain_N", 2000, 2000, "about 2000"),
    ("max grain–grid force (N)", "max_force_grain-grid_N", None, 250, "memo: 250 on the middle grid"),
    ("coordination number", "coordination", None, None, ""),
    ("steps", "steps", None, None, ""),
]


def value(r, key):
    if callable(key):
        return key(r)
    return r.get(key)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None)
    ap.add_argument("--table-only", action="store_true",
                    help="rewrite genesis.md from genesis.json without running")
    args = ap.parse_args()
    if args.table_only:
        with open(os.path.join(RESULTS, "genesis.json")) as fh:
            saved = json.load(fh)
        return write_table(saved["runs"], saved["meta"])
    t_start = time.perf_counter()
    load_before = "%.1f" % os.getloadavg()[0]
    results = {}
    old = os.path.join(RESULTS, "genesis.json")
    if args.only and os.path.exists(old):      # rerun one material, keep the others' rows
        with open(old) as fh:
            results = json.load(fh)["runs"]
    for name, toml, over in RUNS:
        if args.only and name != args.only:
            continue
        cfg = load_material_config(os.path.join(CFG, toml))
        if over:
            cfg = with_packing(cfg, **over)
        out = os.path.join(WORK, name)
        shutil.rmtree(out, ignore_errors=True)
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        summary, _ = run_genesis(cfg, out, progress=True)
        summary["wall_s"] = time.perf_counter() - t0
        results[name] = summary
    meta = run_meta(t_start, load_before)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "genesis.json"), "w") as fh:
        json.dump(dict(meta=meta, runs=results), fh, indent=2)
    return write_table(results, meta)


def write_table(results, meta):
    names = [n for n, _, _ in RUNS if n in results]
    lines = ["# Material genesis against the memo (§3.1)", "",
             f"`python benchmarks/genesis_table.py`, float64. " + run_header(meta), "",
             "AG_SS20 packs its freed grid with ball masses x100 (config `packing."
             "grid_density_scale`, [PROP] docs/model.md §5.3; finalize restores them); AG_SS20_real "
             "keeps real masses throughout, to show what the scaling changes on this seed (over "
             "seeds: genesis_grid_mass.md). Porosity and mean stress are the averages of "
             "the three measurement spheres (docs/model.md §6.3); contacts are active contacts at "
             "the end of genesis.", "",
             "| quantity | " + " | ".join(names) + " | memo AG | memo AG_SS20 | goal |",
             "|---|" + "---:|" * len(names) + "---:|---:|---|"]
    fmt = lambda v: "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
    for label, key, m_ag, m_grid, goal in ROWS:
        vals = [value(results[n]["report"], key) for n in names]
        lines.append(f"| {label} | " + " | ".join(fmt(v) for v in vals)
                     + f" | {fmt(m_ag)} | {fmt(m_grid)} | {goal} |")
    lines.append("| run time (s, incl. compile) | " + " | ".join(f"{results[n]['wall_s']:.0f}" for n in names)
                 + " | - | - | under 120 |")
    lines.append("| grains deleted (expelled while calming) | "
                 + " | ".join(str(sum(results[n]["deleted_grains"])) for n in names) + " | - | - | |")
    lines += ["", "Phases (step at the end, wall-clock seconds since the start, list rebuilds):", ""]
    for n in names:
        ph = ", ".join(f"{p['phase']} {p['end']} ({p['wall_s']:.0f} s, {p['rebuilds']})"
                       for p in results[n]["phases"])
        lines.append(f"- {n}: {ph}")
    write_report("genesis.md", lines)


if __name__ == "__main__":
    sys.exit(main())
