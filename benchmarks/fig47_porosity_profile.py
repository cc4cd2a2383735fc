"""Where the grid specimens of the reduced Fig. 47 are looser: the porosity profile along the
specimen axis of each finished member's material (benchmarks/fig47_reduced.py), grid
against no grid at the same mu_CA and seed.

    python benchmarks/fig47_porosity_profile.py [--slab 0.006]

From each material_0.h5 (the end of genesis: grains, grid balls, walls) it computes, in
horizontal slabs of thickness `--slab` across the whole vessel cross-section, the porosity
n(z) = 1 - V_solid / V_slab with the exact volume of each ball inside the slab (a sphere
cut by two planes; the grains' contact overlaps, of order 1e-6 of a volume, are not taken
off), grains and grid balls counted separately, so n_grains(z) treats the grid as void and
n_all(z) as solid. It then gives the porosity of the whole specimen and of the specimen
without a band |z - z_grid| < h (h = 1 and 2 largest-grain radii) for grid and no grid, and
the measurement spheres' porosity the ensemble reports (spheres of radius 0.4 x 73 mm
centred within 1.2 mm of the grid plane: they weigh the grid's band heavily). Host numpy
only, seconds. Writes benchmarks/results/fig47_porosity_profile.{md,json,png}.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import RESULTS, run_header, run_meta, write_report  # noqa: E402

BANDS = (1, 2)        # band half-widths in largest-grain radii (3 reaches the lids here)
WORK = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_work", "fig47_reduced",
                    "members")


def slab_volume(z, r, a, b):
    """Volume of spheres (centre height z, radius r) between the planes a < b."""
    lo = np.clip(a - z, -r, r)
    hi = np.clip(b - z, -r, r)
    prim = lambda t: np.pi * (r**2 * t - t**3 / 3.0)
    return prim(hi) - prim(lo)


def load(path):
    import jax
    jax.config.update("jax_enable_x64", True)      # the materials are float64
    from jaxdem.bodies import GRID
    from jaxdem.bodies.vessel import vessel_bounds
    from jaxdem.procedures.genesis import load_material
    _, system, cfg, _ = load_material(path)
    b = system.bodies
    x, r, g = (np.asarray(v) for v in (b.position, b.radius, b.group))
    lo, hi = vessel_bounds(system.walls)
    return dict(x=x, r=r, grid=g == GRID, lo=lo, hi=hi, name=cfg.name)


def profile(m, slab):
    lo, hi = m["lo"], m["hi"]
    area = (hi[0] - lo[0]) * (hi[1] - lo[1])
    edges = np.arange(lo[2], hi[2] + 1e-12, slab)
    z, r, grid = m["x"][:, 2], m["r"], m["grid"]
    rows = []
    for a, b in zip(edges[:-1], edges[1:]):
        v = slab_volume(z, r, a, b)
        vol = area * (b - a)
        rows.append(dict(z_mid=0.5 * (a + b), n_grains=1 - v[~grid].sum() / vol,
                         n_all=1 - v.sum() / vol))
    return rows


def band_porosity(m, z_grid, h):
    """Porosity (grains only, grid as void) of the specimen outside |z - z_grid| < h."""
    lo, hi = m["lo"], m["hi"]
    area = (hi[0] - lo[0]) * (hi[1] - lo[1])
    z, r, grains = m["x"][:, 2], m["r"], ~m["grid"]
    parts = [(lo[2], max(lo[2], z_grid - h)), (min(hi[2], z_grid + h), hi[2])]
    v = sum(slab_volume(z[grains], r[grains], a, b).sum() for a, b in parts)
    vol = area * sum(b - a for a, b in parts)
    return 1 - v / vol


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--slab", type=float, default=0.006, help="slab thickness (m)")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    pairs = []
    for tag in sorted(os.listdir(WORK)) if os.path.isdir(WORK) else []:
        if not tag.startswith("grid_"):
            continue
        other = "no" + tag
        paths = [os.path.join(WORK, t, "batches", "0", "genesis", "material_0.h5") for t in (tag, other)]
        summ = [os.path.join(WORK, t, "summary.json") for t in (tag, other)]
        if all(os.path.exists(p) for p in paths + summ):
            pairs.append((tag[len("grid_"):], paths, summ))
    if not pairs:
        sys.exit(f"no finished grid / no-grid pair under {WORK}: run benchmarks/fig47_reduced.py")
    out = []
    for key, paths, summ in pairs:
        g, ng = (load(p) for p in paths)
        z_grid = float(np.mean(g["x"][g["grid"], 2]))
        r_max = float(ng["r"].max())
        reported = []
        for s in summ:
            with open(s) as fh:
                reported.append(json.load(fh)["members"][0]["porosity"])
        row = dict(member=key, z_grid_m=z_grid, r_max_m=r_max,
                   measured_sphere_porosity=dict(grid=reported[0], nogrid=reported[1]),
                   whole=dict(grid=band_porosity(g, z_grid, 0.0), nogrid=band_porosity(ng, z_grid, 0.0)),
                   without_band={f"{k}r_max": dict(grid=band_porosity(g, z_grid, k * r_max),
                                                   nogrid=band_porosity(ng, z_grid, k * r_max))
                                 for k in BANDS},
                   profile=dict(grid=profile(g, args.slab), nogrid=profile(ng, args.slab)))
        out.append(row)
    meta = run_meta(t0, load0)
    with open(os.path.join(RESULTS, "fig47_porosity_profile.json"), "w") as fh:
        json.dump(dict(meta=meta, slab_m=args.slab, pairs=out), fh, indent=1, default=float)
    figure(out)
    L = ["# Reduced Fig. 47: where the grid specimens are looser", "", run_header(meta), "",
         f"`python benchmarks/fig47_porosity_profile.py --slab {args.slab:g}` on the finished members "
         "of `benchmarks/fig47_reduced.py` (each ONE specimen; the end of genesis). Porosity of grains "
         "only (grid balls counted as void) over the whole vessel cross-section; 'without band': the "
         "specimen less the slab |z - z_grid| < h, h in largest-grain radii (r_max = "
         f"{out[0]['r_max_m'] * 1e3:.1f} mm). The ensemble's porosity is that of the measurement "
         "spheres.", "",
         "| member | spheres: grid / no grid | whole: grid / no grid | without 1 r_max | without 2 r_max |",
         "|---|---|---|---|---|"]
    for r in out:
        cell = lambda d: f"{d['grid']:.4f} / {d['nogrid']:.4f} (Δ {d['grid'] - d['nogrid']:+.4f})"
        L.append(f"| {r['member']} | {cell(r['measured_sphere_porosity'])} | {cell(r['whole'])} | "
                 + " | ".join(cell(r["without_band"][f"{k}r_max"]) for k in BANDS) + " |")
    L += ["", "Figure: benchmarks/results/fig47_porosity_profile.png (n(z) of grains, grid and no "
          "grid, and of grains and grid balls (dashed); the grid plane marked)."]
    write_report("fig47_porosity_profile.md", L)


def figure(out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from jaxdem.io.atomic import finish_figure
    fig, axes = plt.subplots(1, len(out), figsize=(3.2 * len(out), 4.2), sharey=True, squeeze=False)
    for ax, r in zip(axes[0], out):
        for k, style in (("nogrid", "k-"), ("grid", "r-")):
            p = r["profile"][k]
            zz = [q["z_mid"] * 1e3 for q in p]
            ax.plot([q["n_grains"] for q in p], zz, style, label=k)
            if k == "grid":
                ax.plot([q["n_all"] for q in p], zz, "r--", lw=0.8, label="grid, grid balls solid")
        ax.axhline(r["z_grid_m"] * 1e3, color="r", lw=0.6, ls=":")
        ax.set_title(r["member"], fontsize=9)
        ax.set_xlabel("porosity of grains in slab")
    axes[0][0].set_ylabel("z (mm)")
    axes[0][0].legend(fontsize=8)
    finish_figure(fig, os.path.join(RESULTS, "fig47_porosity_profile.png"))


if __name__ == "__main__":
    main()
