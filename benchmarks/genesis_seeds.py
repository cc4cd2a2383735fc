"""Seed-to-seed scatter of the AG material.

    python benchmarks/genesis_seeds.py [--seeds 10000 1 2 3]

Runs configs/materials/ag.toml for several seeds, one after the other (they share the
compiled step; a vmapped batch would stop if one seed expels a grain while calming and the
others do not), and reports, per seed, the porosity, the contact count and the
ratio of the measurement-sphere mean stress to the wall mean stress, with their spread. This
says how far the single-seed numbers of genesis.md can be trusted. The spheres are placed both
ways of `packing.regions` (from the nominal vessel, the default, and from the final specimen)
on the same specimens, since genesis itself does not depend on where the spheres are.
Writes benchmarks/results/genesis_seeds.md.
"""
import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxdem.measure import vessel_regions  # noqa: E402
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import run_header, run_meta, write_report  # noqa: E402
from genesis_stress_profile import section_profile  # noqa: E402
from jaxdem.procedures.genesis import (Genesis, Member, load_material_config, material_report,  # noqa: E402
                                       member_system, with_packing)

HERE = os.path.dirname(os.path.abspath(__file__))
CFG = os.path.join(HERE, "..", "configs", "materials", "ag.toml")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[10000, 1, 2, 3, 4, 5])
    args = ap.parse_args()
    cfg = with_packing(load_material_config(CFG), regions="current")   # the other is computed below
    p = cfg.packing
    members = [Member(seed, p.fric_ca, p.pressure) for seed in args.seeds]
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    rows = []
    for m in members:
        gen = Genesis(cfg, [m], progress=False)
        gen.run()
        st = member_system(gen.sim.systems, 0)
        nominal = material_report(gen.scene, st, vessel_regions(*cfg.vessel.shape().bounds()))
        bands, _, section, wall = section_profile(gen.scene, st)
        rows.append(dict(material_report(gen.scene, st, gen.regions), deleted=int(gen.deleted.sum()),
                         nominal=nominal, section=section / wall, core=bands[-1] / wall))
        print(m.seed, rows[-1]["porosity"], flush=True)
    wall_s = time.perf_counter() - t0
    ratio = np.array([r["measured_mean_stress_Pa"] / r["wall_mean_stress_Pa"] for r in rows])
    ratio_n = np.array([r["nominal"]["measured_mean_stress_Pa"] / r["wall_mean_stress_Pa"] for r in rows])
    por = np.array([r["porosity"] for r in rows])
    por_n = np.array([r["nominal"]["porosity"] for r in rows])
    con = np.array([r["contacts_grain-grain"] for r in rows])
    sec = np.array([r["section"] for r in rows])
    core = np.array([r["core"] for r in rows])
    lines = ["# AG genesis: scatter over seeds", "", run_header(run_meta(t0, load0)), "",
             f"`python benchmarks/genesis_seeds.py --seeds {' '.join(map(str, args.seeds))}`: "
             f"{len(members)} specimens, {wall_s:.0f} s in all on this 2-core CPU including "
             "compilation.", "",
             "Spheres from the final specimen (`packing.regions = \"current\"`) and, "
             "in the last two columns, from the nominal vessel (`\"nominal\"`, the default), "
             "on the same specimens. Section / wall: the traction on plane sections over the "
             "wall stress (genesis_stress_profile.py; = 1 in static equilibrium, whatever the "
             "stress field), and its part more than 30 mm from every side wall (core).", "",
             "| seed | grains | porosity | dry hill contacts | measured / wall mean stress | steps "
             "| porosity (nominal spheres) | measured / wall (nominal spheres) | section / wall "
             "| core section / wall |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for m, r, q, qn in zip(members, rows, ratio, ratio_n):
        lines.append(f"| {m.seed} | {r['n_grains']} | {r['porosity']:.4f} | {r['contacts_grain-grain']} | "
                     f"{q:.3f} | {r['steps']} | {r['nominal']['porosity']:.4f} | {qn:.3f} | "
                     f"{r['section']:.4f} | {r['core']:.3f} |")
    sd = lambda a: f"{a.mean():.3f} ± {a.std(ddof=1):.3f}"
    lines += [f"| mean ± s.d. | | {por.mean():.4f} ± {por.std(ddof=1):.4f} | {con.mean():.0f} ± "
              f"{con.std(ddof=1):.0f} | {sd(ratio)} | | {por_n.mean():.4f} ± {por_n.std(ddof=1):.4f} "
              f"| {sd(ratio_n)} | {sd(sec)} | {sd(core)} |",
              "", "memo: porosity 0.379, 1362 contacts, measured = wall mean stress (Fig. 37)."]
    write_report("genesis_seeds.md", lines)


if __name__ == "__main__":
    sys.exit(main())
