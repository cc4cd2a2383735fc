"""Force chains of the AG specimen at the end of genesis (memo §3.1, P_m = 1 MPa).

    python benchmarks/force_chains.py [--material FILE.h5]

Without --material it runs the genesis of configs/materials/ag.toml (about 550 granite
spheres, dry, polyaxial vessel; about 70 s on an idle 2-core CPU, a few minutes when the
machine is shared) into benchmarks/_work/force_chains/, with the VTK writer on
(benchmarks/_work/force_chains/vtk/*.pvd: open them in ParaView), or reuses the
material.h5 it left there. The figure is drawn from the material's contacts as the VTK
writer saves them (jaxdem.io.vtk.frame_data: normal force along the centre line,
compression +): two sections through the vessel centre, x-z and y-z, each showing the
contacts whose contact point lies within one mean grain diameter of the section plane,
as segments between the two centres, width and colour by normal force; the grains cut by
the plane are drawn as circles. Writes benchmarks/results/force_chains.png.
"""
import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
from jaxdem.bodies.spheres import GRAIN  # noqa: E402
from jaxdem.bodies.vessel import vessel_bounds  # noqa: E402
from jaxdem.io.vtk import frame_data  # noqa: E402
from jaxdem.procedures.genesis import load_material, load_material_config, run_genesis  # noqa: E402
from jaxdem.procedures.genesis.figures import outline_section  # noqa: E402

CFG = os.path.join(ROOT, "configs", "materials", "ag.toml")
WORK = os.path.join(HERE, "_work", "force_chains")
OUT = os.path.join(HERE, "results", "force_chains.png")


def material(path=None):
    """A saved AG material: `path`, the one an earlier run left in WORK, or a new genesis."""
    if path:
        return path
    mat = os.path.join(WORK, "material.h5")
    if not os.path.exists(mat):
        from jaxdem.io.writers import make_writer
        t0 = time.time()
        run_genesis(load_material_config(CFG), WORK, progress=True, checkpoint_every=20000,
                    callbacks=[make_writer("vtk", os.path.join(WORK, "vtk"), every=2000)])
        print(f"genesis: {time.time() - t0:.0f} s", flush=True)
    return mat


def draw(path, out=OUT):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.colors import Normalize
    from matplotlib.patches import Circle

    scene, system, cfg, _ = load_material(path)
    data = frame_data(scene, system)
    x, (_, lines), _, cd = data["contacts"]
    r = np.asarray(system.bodies.radius)
    grains = np.asarray(system.bodies.group) == GRAIN
    fn = cd["normal_force"]
    lo, hi = (np.asarray(v) for v in vessel_bounds(system.walls))
    mid = 0.5 * (lo + hi)
    slab = 2.0 * float(np.mean(r[grains]))
    point = 0.5 * (x[lines[:, 0]] + x[lines[:, 1]])
    norm = Normalize(0.0, float(fn.max()))
    cmap = plt.get_cmap("inferno_r")
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 7.6), constrained_layout=True)
    for ax, (a, b, cut, lab) in zip(axes, ((0, 2, 1, "x-z"), (1, 2, 0, "y-z"))):
        d = x[:, cut] - mid[cut]
        hit = (np.abs(d) < r) & grains
        rc = np.sqrt(np.maximum(r**2 - d**2, 0.0))
        ax.add_collection(PatchCollection([Circle((x[k, a], x[k, b]), rc[k]) for k in np.nonzero(hit)[0]],
                                          facecolor="0.93", edgecolor="0.75", lw=0.4))
        near = np.abs(point[:, cut] - mid[cut]) < 0.5 * slab
        order = np.argsort(fn[near])          # the strongest chains drawn last, on top
        seg = np.stack([x[lines[near, 0]][:, [a, b]], x[lines[near, 1]][:, [a, b]]], 1)[order]
        f = fn[near][order]
        ax.add_collection(LineCollection(seg, linewidths=0.3 + 4.5 * f / fn.max(),
                                         colors=cmap(norm(f)), capstyle="round"))
        outline_section(ax, lo, hi, a, b, pad=0.005)
        ax.set_xlabel(f"{'xyz'[a]} (m)")
        if a == 0:
            ax.set_ylabel("z (m)")
        ax.set_title(f"{lab} section: {int(near.sum())} contacts within {slab * 1e3:.0f} mm",
                     fontsize=9)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, shrink=0.7, label="contact normal force (N), compression +")
    fig.suptitle(f"{cfg.name} at the end of genesis (P_m = {cfg.packing.pressure / 1e6:g} MPa): "
                 f"{int(grains.sum())} grains, {len(fn)} contacts, max {fn.max():.0f} N",
                 fontsize=10)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    print(f"wrote {out}: {len(fn)} contacts, normal force max {fn.max():.1f} N, "
          f"mean {fn.mean():.1f} N")
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--material", default=None, help="a saved AG material (default: make one)")
    args = p.parse_args()
    t0 = time.time()
    draw(material(args.material))
    print(f"total {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
