"""Where the stress sits in a genesis specimen: mean stress by distance from the side walls.

    python benchmarks/genesis_stress_profile.py [MATERIAL.h5 ...]

For each material made by benchmarks/genesis_table.py (default: AG and AG_SS20 under
benchmarks/_work/genesis/), the vessel is cut into layers by the distance of a contact
point to the nearest wall, and each layer's stress is -(1/V_layer) sum F (x) L over its ball
contacts (plus the ball-wall contacts, which lie in the outermost layer). The volume-weighted
mean of the layers is the whole-vessel Love average, i.e. the wall stress in equilibrium, so
the table shows how the measurement spheres (which sample the interior) can read more than the
walls. Writes benchmarks/results/genesis_stress_profile.md.
"""
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxdem.bodies.vessel import vessel_bounds, wall_stress, stress_invariants  # noqa: E402
from jaxdem.dynamics.forces import contact_forces  # noqa: E402
from jaxdem.measure import wall_contact_dyadic  # noqa: E402
from bench_common import write_report  # noqa: E402
from jaxdem.procedures.genesis import load_material  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
WORK = os.path.join(HERE, "_work", "genesis")
EDGES = np.array([0.0, 0.01, 0.02, 0.03, 1.0])        # m from the nearest wall


def layer_volume(lo, hi, a, b):
    """Volume of the points of the box [lo, hi] whose distance to the nearest face is in [a, b)."""
    inner = lambda d: float(np.prod(np.maximum(hi - lo - 2 * d, 0.0)))
    return inner(a) - inner(b)


def profile(path):
    scene, s, cfg, _ = load_material(path)
    lo, hi = vessel_bounds(s.walls)
    x = np.asarray(s.bodies.position)
    dist = lambda p: np.min(np.minimum(p - lo, hi - p), axis=1)
    sums = np.zeros((len(EDGES) - 1, 3, 3))
    for c in contact_forces(scene, s):
        v = np.asarray(c.valid)
        f, pt = np.asarray(c.force)[v], np.asarray(c.point)[v]
        L = x[np.asarray(c.j)[v]] - x[np.asarray(c.i)[v]]
        k = np.clip(np.searchsorted(EDGES, dist(pt), side="right") - 1, 0, len(EDGES) - 2)
        np.add.at(sums, k, -np.einsum("pa,pb->pab", f, L))
    sums[0] += np.asarray(wall_contact_dyadic(scene, s))
    vols = np.array([layer_volume(lo, hi, EDGES[k], EDGES[k + 1]) for k in range(len(EDGES) - 1)])
    sigma_m = np.trace(sums, axis1=1, axis2=2) / 3.0 / vols
    whole = np.trace(sums.sum(0)) / 3.0 / vols.sum()
    wall = float(stress_invariants(wall_stress(s.walls))[2])
    return cfg.name, sigma_m, vols / vols.sum(), whole, wall


def main(paths):
    paths = paths or [os.path.join(WORK, n, "material.h5") for n in ("AG", "AG_SS20")]
    lines = ["# Mean stress by distance from the side walls (end of genesis)", "",
             "`python benchmarks/genesis_stress_profile.py`: layers by the distance of the "
             "contact point to the nearest wall; compression positive, MPa. The last columns: "
             "the volume-weighted layer mean (the whole-vessel Love average) and the wall "
             "value.", "",
             "| material | " + " | ".join(f"{1e3 * EDGES[k]:.0f}–{1e3 * EDGES[k + 1]:.0f} mm"
                                         if EDGES[k + 1] < 1 else f"> {1e3 * EDGES[k]:.0f} mm"
                                         for k in range(len(EDGES) - 1))
             + " | whole vessel | walls |",
             "|---|" + "---:|" * (len(EDGES) + 1)]
    for p in paths:
        name, sm, frac, whole, wall = profile(p)
        cells = " | ".join(f"{-v / 1e6:.3f} ({100 * f:.0f} % of V)" for v, f in zip(sm, frac))
        lines.append(f"| {name} | {cells} | {-whole / 1e6:.3f} | {-wall / 1e6:.3f} |")
    write_report("genesis_stress_profile.md", lines)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
