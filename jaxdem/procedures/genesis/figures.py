"""Genesis figures: mean stress vs step (walls and measurement spheres, memo Fig. 37) and
a section view of the finished specimen's grains and grid."""
from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from jaxdem.bodies import GRAIN
from jaxdem.bodies.vessel import vessel_bounds
from jaxdem.procedures.genesis.specimen import member_system

if TYPE_CHECKING:
    from jaxdem.procedures.genesis.phases import Genesis


def outline_section(ax, lo, hi, a, b, pad):
    """The vessel's outline in the section plane of axes (a, b), the view `pad` (m) wider."""
    import matplotlib.pyplot as plt
    ax.add_patch(plt.Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], fill=False,
                               color="k", lw=1))
    ax.set_xlim(lo[a] - pad, hi[a] + pad)
    ax.set_ylim(lo[b] - pad, hi[b] + pad)
    ax.set_aspect("equal")


def write_figures(gen: Genesis, out_dir):
    """Mean stress vs step for walls and measurement regions (memo Fig. 37), and a side
    view of grains and grid."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    from jaxdem.io.atomic import finish_figure
    rec = gen.records()
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 4))
    step = rec["step"][:, 0]
    ax.plot(step, rec["wall_pressure"][:, 0] / 1e6, color="red", label="walls")
    ax.plot(step, rec["measured_pressure"][:, 0] / 1e6, color="black", label="measurement spheres")
    for entry in gen.phase_log:
        ax.axvline(entry["start"], color="0.8", lw=0.8)
        ax.text(entry["start"], 0.02, entry["phase"], rotation=90, fontsize=7, color="0.4",
                va="bottom", transform=ax.get_xaxis_transform())
    pm = gen.members[0].pressure / 1e6
    ax.axhline(pm, color="0.5", ls="--", lw=0.8, label="P_m")
    # the calm phase starts from cloud overlaps far above P_m: keep P_m's scale readable
    top = float(np.nanmax(rec["measured_pressure"][:, 0])) / 1e6
    ax.set_ylim(-0.05 * pm, 1.6 * pm)
    if top > 1.6 * pm:
        ax.text(0.99, 0.97, f"calm phase off scale (up to {top:.3g} MPa)", transform=ax.transAxes,
                ha="right", va="top", fontsize=7, color="0.4")
    ax.set_xlabel("step")
    ax.set_ylabel("mean stress, compression + (MPa)")
    ax.set_title(f"{gen.cfg.name}: mean stress during genesis (cf. memo Fig. 37)")
    ax.legend(loc="upper left", fontsize=8)
    p = finish_figure(fig, os.path.join(out_dir, "mean_stress.png"))
    paths.append(p)

    s = member_system(gen.sim.systems, 0)
    x = np.asarray(s.bodies.position)
    r = np.asarray(s.bodies.radius)
    grp = np.asarray(s.bodies.group)
    gr = grp == GRAIN
    fig, axes = plt.subplots(1, 2, figsize=(8, 6))
    lo, hi = vessel_bounds(s.walls)
    mid = 0.5 * (lo + hi)
    for ax, (a, b, cut, lab) in zip(axes, ((0, 2, 1, "x-z"), (1, 2, 0, "y-z"))):
        # a section through the vessel centre: each ball cut by the plane shows its circle
        d = x[:, cut] - mid[cut]
        hit = np.abs(d) < r
        rc = np.sqrt(np.maximum(r**2 - d**2, 0.0))
        ax.add_collection(PatchCollection([Circle((x[k, a], x[k, b]), rc[k])
                                           for k in np.nonzero(hit & gr)[0]],
                                          facecolor="tan", edgecolor="0.3", lw=0.4))
        if (~gr).any():
            ax.add_collection(PatchCollection([Circle((x[k, a], x[k, b]), rc[k])
                                               for k in np.nonzero(hit & ~gr)[0]],
                                              facecolor="tab:red", edgecolor="none"))
            near = ~gr & (np.abs(d) < 0.5 * (hi[cut] - lo[cut]))
            ax.scatter(x[near, a], x[near, b], s=0.3, color="tab:red", alpha=0.3,
                       label="grid balls (all, projected)")
            ax.legend(loc="upper right", fontsize=7)
        outline_section(ax, lo, hi, a, b, pad=0.01)
        ax.set_title(f"{lab} section through the centre")
        ax.set_xlabel("m")
    fig.suptitle(f"{gen.cfg.name} at the end of genesis: {int(gr.sum())} grains")
    p = finish_figure(fig, os.path.join(out_dir, "material.png"))
    paths.append(p)
    return paths
