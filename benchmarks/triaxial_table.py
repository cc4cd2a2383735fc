"""Regenerate the triaxial results table (memo §3.1, AG example) side by side with the memo.

    python benchmarks/triaxial_table.py [--study configs/studies/ag_all.toml] [--out runs/ag_all] [--fresh]

Runs (or resumes: finished cases are read back) the study — AG and AG_SS20, dry and wet at
20 kPa, genesis included, 1 MPa confinement, one load-unload cycle at 1 % — and writes
benchmarks/results/triaxial.{json,md}. Run times are wall-clock on this machine with
compilation, per case, plus the study total as measured (a resumed study reports the times
of the runs that made each case).
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import RESULTS, ROOT, fmt, run_header, run_meta, write_report  # noqa: E402
from jaxdem.procedures.study import load_study_config, run_study  # noqa: E402
from jaxdem.procedures.triaxial import load_triaxial_config  # noqa: E402

MEMO = {  # memo §3.1 / Figs. 41-43 (docs/model.md §9.1 rows 20, 31-33)
    "AG_dry": dict(mr="239", porosity="0.379"),
    "AG_SS20_dry": dict(mr="similar", porosity="0.379"),
    "AG_wet": dict(mr="similar", porosity="0.379"),
    "AG_SS20_wet": dict(mr="similar", porosity="0.379"),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--study", default=os.path.join(ROOT, "configs", "studies", "ag_all.toml"))
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "ag_all"))
    ap.add_argument("--fresh", action="store_true")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    study = load_study_config(args.study)
    summary = run_study(study, args.out, progress=True, fresh=args.fresh)
    meta = run_meta(t0, load0)
    cases = summary["cases"]
    genesis_s, test_s = {}, {}
    for c in study.cases:      # genesis times from each material's own summary
        t = load_triaxial_config(c)
        mat = os.path.splitext(os.path.basename(t.material_path))[0]
        with open(os.path.join(args.out, "materials", mat, "summary.json")) as fh:
            genesis_s[t.name] = json.load(fh)["run_time_s"]
        test_s[t.name] = summary["run_time_s"][t.name] - summary["material_time_s"][t.name]
    lines = ["# Triaxial tests of the AG materials (memo §3.1)", "",
             run_header(meta), "",
             f"`python benchmarks/triaxial_table.py` (study `{os.path.relpath(args.study, ROOT)}`, "
             f"outputs in `{os.path.relpath(args.out, ROOT)}/`). Compression positive. MR secant: "
             "peak deviator over the recoverable axial strain, from the peak to zero deviator "
             "(memo Fig. 2); slope: least-squares over the same unload branch; measured: the same "
             "secant from the measurement spheres (stress) and the grains' displacement gradient "
             "(strain). Strain rate 0.5 /s (quasi-static check: `triaxial_rate.md`).", "",
             "| case | porosity | MR secant (MPa) | MR slope (MPa) | MR measured (MPa) | MR over the whole unload stage (MPa) | "
             "σ_d at 1 % (MPa) | dilation onset (% axial) | ε_v at 1 % (%) | wet bridges | memo MR (MPa) | "
             "genesis of its material (s) | test (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for k, r in cases.items():
        dil = f"{fmt(r['dilation_onset_strain'], 100, 3)}" if r["dilation_reached"] else "not reached"
        lines.append(
            f"| {k} | {r['porosity']:.4f} | {r['resilient_modulus_Pa'] / 1e6:.0f} | "
            f"{fmt(r['resilient_modulus_slope_Pa'], 1e-6, 0)} | {fmt(r['resilient_modulus_measured_Pa'], 1e-6, 0)} | "
            f"{fmt(r['resilient_modulus_whole_stage_Pa'], 1e-6, 0)} | {r['deviator_at_peak_Pa'] / 1e6:.3f} | {dil} | "
            f"{r['volumetric_strain_at_peak'] * 100:.3f} | {r['wet_bridges_start']} | "
            f"{MEMO.get(k, {}).get('mr', '–')} | {genesis_s[k]:.0f} | {test_s[k]:.0f} |")
    lines += ["", "MR by the fraction of the deviator removed (secant from the peak, MPa; "
              "docs/model.md §7 asks for it):", "",
              "| case | 10 % | 25 % | 50 % | 100 % |", "|---|---:|---:|---:|---:|"]
    for k, r in cases.items():
        f = r["resilient_modulus"]["by_fraction"]
        lines.append(f"| {k} | " + " | ".join(fmt(f[x], 1e-6, 0) for x in ("0.1", "0.25", "0.5", "1.0"))
                     + " |")
    lines += ["", "Gain factors (MR with grid / without, at equal porosity; one specimen per case, "
              "so the porosities differ and the ratio is flagged as extrapolated):", ""]
    for g in summary["gain_factors"]:
        lines.append(f"- {g['grid']} / {g['nogrid']}: {g['ratio']:.3f} at porosity {g['at']:.4f}"
                     + (" (extrapolated)" if g["extrapolated"] else ""))
    total = sum(set(genesis_s.values())) + sum(test_s.values())
    lines += ["", f"The whole study: {total:.0f} s = each material's genesis once + every test "
              "(compilation included; the issue's goal is 5 min). Cases may have been run by "
              "earlier calls of this script (it resumes); the load average above is that of this "
              f"call, whose own wall time was {meta['total_s']:.0f} s.",
              "", "memo: MR of dry AG without grid 239 MPa (goal ±15 %); the grid and moisture raise "
              "σ_d at 1 %; the grid delays dilation onset; the other MR are similar."]
    write_report("triaxial.md", lines)
    with open(os.path.join(RESULTS, "triaxial.json"), "w") as fh:
        json.dump(dict(meta=meta, summary=summary), fh, indent=2)


if __name__ == "__main__":
    sys.exit(main())
