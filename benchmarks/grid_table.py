"""Regenerate the grid-calibration table (memo §2.2-2.4) side by side with the memo.

    python benchmarks/grid_table.py [--quick]

Runs SRT, ASM and MAT for the SS20 parallel-bonded, SS20 beamed and TX160 beamed grids
(configs/grids/*.toml), both beam-length choices [PROP], and the D_m 2.5 -> 1.5 mm
sensitivity; writes benchmarks/results/grid_table.{json,md}. Run times are on this machine.
--quick runs the SRT rows only.
"""
import argparse
import dataclasses
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

from jaxdem.grid import generate_grid_set, load_grid_config
from jaxdem.procedures.grid_tests import RUNNERS, load_test_setup

HERE = os.path.dirname(os.path.abspath(__file__))
CFG = os.path.join(HERE, "..", "configs", "grids")
OUT = os.path.join(HERE, "results")

# (label, config, variant or None, test, beam length, extra test overrides, quantity, memo value, unit)
ROWS = [
    ("SRT SS20 PB: F at 1 %", "ss20_pb", "srt", "srt", "centre", {}, "force_at_1pct_N", 127.0, "N"),
    ("SRT SS20 beamed: F at 1 %", "ss20_beam", None, "srt", "centre", {}, "force_at_1pct_N", 127.0, "N"),
    ("SRT SS20 beamed: F at 1 %", "ss20_beam", None, "srt", "radii", {}, "force_at_1pct_N", 127.0, "N"),
    ("SRT SS20 beamed, half the pull rate (quasi-static check)", "ss20_beam", None, "srt", "centre", {"velocity": 0.05}, "force_at_1pct_N", 127.0, "N"),
    ("SRT SS20 beamed D_m 1.5: F at 1 %", "ss20_beam", "srt_dm15", "srt", "centre", {}, "force_at_1pct_N", 127.0, "N"),
    ("SRT TX160: stiffness", "tx160_beam", None, "srt", "centre", {}, "stiffness_N_per_m", 1.05e5, "N/m"),
    ("SRT TX160: stiffness", "tx160_beam", None, "srt", "radii", {}, "stiffness_N_per_m", 1.05e5, "N/m"),
    ("SRT TX160 D_m 1.5: stiffness", "tx160_beam", "srt_dm15", "srt", "centre", {}, "stiffness_N_per_m", 1.05e5, "N/m"),
    ("ASM SS20 PB 5.9 N: k_t", "ss20_pb", "asm", "asm", "centre", {}, "stiffness_Nm_per_deg", 0.15, "Nm/deg"),
    ("ASM SS20 PB 20 N: rotation", "ss20_pb", "asm", "asm", "centre", {"asm_force": 20.0}, "rotation_deg", 5.9, "deg"),
    ("ASM SS20 PB 20 N: k_t", "ss20_pb", "asm", "asm", "centre", {"asm_force": 20.0}, "stiffness_Nm_per_deg", 0.17, "Nm/deg"),
    ("ASM SS20 PB 40 N: rotation", "ss20_pb", "asm", "asm", "centre", {"asm_force": 40.0}, "rotation_deg", 9.5, "deg"),
    ("ASM SS20 PB 40 N: k_t", "ss20_pb", "asm", "asm", "centre", {"asm_force": 40.0}, "stiffness_Nm_per_deg", 0.22, "Nm/deg"),
    ("ASM SS20 beamed: k_t", "ss20_beam", "asm", "asm", "centre", {}, "stiffness_Nm_per_deg", 0.17, "Nm/deg"),
    ("ASM SS20 beamed: k_t", "ss20_beam", "asm", "asm", "radii", {}, "stiffness_Nm_per_deg", 0.17, "Nm/deg"),
    ("ASM TX160: k_t", "tx160_beam", "asm", "asm", "centre", {"asm_force": 12.8, "asm_radius": 0.0121}, "stiffness_Nm_per_deg", 0.47, "Nm/deg"),
    ("ASM TX160: k_t", "tx160_beam", "asm", "asm", "radii", {"asm_force": 12.8, "asm_radius": 0.0121}, "stiffness_Nm_per_deg", 0.47, "Nm/deg"),
    ("ASM TX160 D_m 1.5: k_t", "tx160_beam", "asm_dm15", "asm", "centre", {"asm_force": 12.8, "asm_radius": 0.0121}, "stiffness_Nm_per_deg", 0.43, "Nm/deg"),
    ("MAT SS20 PB: E'", "ss20_pb", "mat", "mat", "centre", {}, "effective_modulus_Pa", 85.4e6, "Pa"),
    ("MAT SS20 beamed: E'", "ss20_beam", "mat", "mat", "centre", {}, "effective_modulus_Pa", 85.8e6, "Pa"),
    ("MAT SS20 beamed: E'", "ss20_beam", "mat", "mat", "radii", {}, "effective_modulus_Pa", 85.8e6, "Pa"),
    ("MAT TX160: E'", "tx160_beam", "mat", "mat", "centre", {}, "effective_modulus_Pa", 62.3e6, "Pa"),
    ("MAT TX160: E'", "tx160_beam", "mat", "mat", "radii", {}, "effective_modulus_Pa", 62.3e6, "Pa"),
]


def run_row(cfg_name, variant, test, beam_length, extra):
    path = os.path.join(CFG, cfg_name + ".toml")
    _, tcfg = load_test_setup(path, test)
    grid_cfg = load_grid_config(path, variant)
    tcfg = dataclasses.replace(tcfg, beam_length=beam_length, **extra)
    t0 = time.time()
    grid = generate_grid_set(grid_cfg)
    out, sim = RUNNERS[test](grid, tcfg)
    out["run_time_s"] = time.time() - t0
    out["n_balls"], out["n_bonds"] = grid.n_balls, grid.n_bonds
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rows = [r for r in ROWS if not args.quick or r[3] == "srt"]
    cache, results = {}, []
    for label, cfg_name, variant, test, bl, extra, qty, memo, unit in rows:
        is_pb = cfg_name.endswith("_pb")
        key = (cfg_name, variant, test, "pb" if is_pb else bl, tuple(sorted(extra.items())))
        if key not in cache:
            print(f"running {test} {cfg_name} {variant or ''} beam_length={bl} {extra}", flush=True)
            cache[key] = run_row(cfg_name, variant, test, bl, extra)
        out = cache[key]
        val = out[qty]
        results.append(dict(label=label, config=cfg_name, variant=variant, test=test,
                            beam_length=None if is_pb else bl, quantity=qty, value=val,
                            memo=memo, unit=unit, rel_diff=val / memo - 1.0,
                            run_time_s=out["run_time_s"], n_balls=out["n_balls"],
                            details={k: v for k, v in out.items() if not isinstance(v, list)}))
        print(f"  {label:38s} {val:.4g} {unit}  memo {memo:.4g}  ({100 * (val / memo - 1):+.1f} %)",
              flush=True)
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "grid_table.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    lines = ["# Grid calibration tests against the memo", "",
             f"`python benchmarks/grid_table.py{' --quick' if args.quick else ''}`, float64, this 2-core CPU. "
             "Beam length: 'centre' = centre distance, 'radii' = R1 + R2 [PROP, docs/model.md §4]; "
             "the PB grid has no such choice. Run time per test includes compilation.", "",
             "| test | beam L | ours | memo | rel. diff | balls | run time (s) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for r in results:
        scale = 1e6 if r["unit"] == "Pa" else 1.0
        unit = "MPa" if r["unit"] == "Pa" else r["unit"]
        lines.append(f"| {r['label']} | {r['beam_length'] or '-'} | {r['value'] / scale:.4g} {unit} | "
                     f"{r['memo'] / scale:.4g} {unit} | {100 * r['rel_diff']:+.1f} % | {r['n_balls']} | "
                     f"{r['run_time_s']:.1f} |")
    with open(os.path.join(OUT, "grid_table.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
