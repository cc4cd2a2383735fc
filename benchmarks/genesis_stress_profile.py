"""Where the stress sits in a genesis specimen: tractions on plane sections, by distance
from the side walls.

    python benchmarks/genesis_stress_profile.py [MATERIAL.h5 ...]

Why the measurement spheres can read more than the walls. A plane perpendicular to axis a
cuts the box vessel; the force that the bodies on one side exert on the other is the sum of
the contact (and bond) forces whose branch vector crosses the plane. In static equilibrium it
equals the end wall's force exactly (the side walls are frictionless, so they add nothing
along a), whatever the stress field: the area-weighted mean traction over the section must be
the wall stress. This needs no averaging formula, so it also checks the Love sum of the
spheres: split by where each branch crosses the plane (distance to the nearest side wall),
the section shows which part carries what. Planes stay 1.5 r_max from the end walls (closer,
a grain's wall contact would cross them), 33 per axis, averaged over the three axes.

For each material (default: AG and AG_SS20 under benchmarks/_work/genesis/, made by
genesis_table.py) writes benchmarks/results/genesis_stress_profile.md; genesis_seeds.py
uses `section_profile` on its specimens too. Box vessels only.
"""
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import HERE, write_report  # noqa: E402
from jaxdem.bodies.vessel import vessel_bounds, wall_stress  # noqa: E402
from jaxdem.dynamics.forces import contact_forces  # noqa: E402
from jaxdem.procedures.genesis import load_material, material_regions, material_report  # noqa: E402

WORK = os.path.join(HERE, "_work", "genesis")
EDGES = np.array([0.0, 0.01, 0.02, 0.03, np.inf])      # m from the nearest side wall
N_PLANES = 33


def band_areas(width, edges):
    """Areas of the rectangle `width` (2,) at distance [e_k, e_k+1) from its nearest edge."""
    inner = lambda d: float(np.prod(np.maximum(np.asarray(width) - 2 * d, 0.0)))
    return np.array([inner(a) - inner(b) for a, b in zip(edges[:-1], edges[1:])])


def section_profile(scene, system, edges=EDGES, n_planes=N_PLANES):
    """Compression-positive traction (Pa) on plane sections of a box specimen, per band of
    distance to the nearest side wall: (bands (len(edges)-1,), area fractions, section mean
    (area-weighted, = the end-wall stress in equilibrium), end-wall stress), each averaged
    over the three axes."""
    lo, hi = vessel_bounds(system.walls)
    x = np.asarray(system.bodies.position)
    r_max = float(np.asarray(system.bodies.radius).max())
    recs = [(np.asarray(c.i)[v], np.asarray(c.j)[v], np.asarray(c.force)[v])
            for c in contact_forces(scene, system).values() for v in [np.asarray(c.valid)]]
    i = np.concatenate([r[0] for r in recs])
    j = np.concatenate([r[1] for r in recs])
    f = np.concatenate([r[2] for r in recs])        # on j, by i (the Love sum's convention)
    xi, xj = x[i], x[j]
    walls = -np.asarray(wall_stress(system.walls))   # compression positive, per axis
    bands, fracs, means = [], [], []
    for a in range(3):
        side = [b for b in range(3) if b != a]
        width = (hi - lo)[side]
        areas = band_areas(width, edges)
        sums = np.zeros(len(areas))
        for c in np.linspace(lo[a] + 1.5 * r_max, hi[a] - 1.5 * r_max, n_planes):
            cross = (xi[:, a] - c) * (xj[:, a] - c) < 0
            t = (c - xi[cross, a]) / (xj[cross, a] - xi[cross, a])
            p = xi[cross] + t[:, None] * (xj[cross] - xi[cross])
            d = np.min(np.minimum(p[:, side] - lo[side], hi[side] - p[:, side]), axis=1)
            k = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, len(areas) - 1)
            # force on the upper body along +a: compressive contacts push it up
            np.add.at(sums, k, f[cross, a] * np.sign(xj[cross, a] - xi[cross, a]))
        bands.append(sums / n_planes / areas)
        fracs.append(areas / areas.sum())
        means.append(sums.sum() / n_planes / areas.sum())
    return (np.mean(bands, 0), np.mean(fracs, 0), float(np.mean(means)), float(walls.mean()))


def band_labels(edges=EDGES):
    return [f"{1e3 * a:.0f}–{1e3 * b:.0f} mm" if np.isfinite(b) else f"> {1e3 * a:.0f} mm"
            for a, b in zip(edges[:-1], edges[1:])]


def main(paths):
    paths = paths or [os.path.join(WORK, n, "material.h5") for n in ("AG", "AG_SS20")]
    lines = ["# Tractions on plane sections by distance from the side walls (end of genesis)", "",
             "`python benchmarks/genesis_stress_profile.py`: compression-positive traction on "
             f"{N_PLANES} planes per axis, by where each crossing branch vector meets the plane "
             "(distance to the nearest side wall), over the wall mean stress; area fractions "
             "in brackets. Section mean: area-weighted over the bands, = 1 in static "
             "equilibrium (the check). Spheres: the measurement spheres' mean stress over the "
             "wall value, as genesis reports it.", "",
             "| material | " + " | ".join(band_labels()) + " | section mean | spheres |",
             "|---|" + "---:|" * (len(EDGES) + 1)]
    for path in paths:
        scene, s, cfg, _ = load_material(path)
        bands, frac, mean, wall = section_profile(scene, s)
        rep = material_report(scene, s, material_regions(cfg, s.walls))
        cells = " | ".join(f"{v / wall:.3f} ({100 * q:.0f} %)" for v, q in zip(bands, frac))
        lines.append(f"| {cfg.name} | {cells} | {mean / wall:.4f} | "
                     f"{rep['measured_mean_stress_Pa'] / rep['wall_mean_stress_Pa']:.3f} |")
    write_report("genesis_stress_profile.md", lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
