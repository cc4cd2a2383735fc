"""The figures of a triaxial test: `write_figures` (deviator and volumetric strain vs axial
strain, the unload branch with the resilient modulus)."""
from __future__ import annotations

import os

import numpy as np


def write_figures(trace, results, name, out_dir):
    """Deviator stress and volumetric strain vs axial strain (memo Figs. 41-42) and the
    unload branch with the resilient-modulus secant and slope (memo Fig. 43). A quantity
    `analyse` reports unavailable (None) is left out of the plot and named in its legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.io.atomic import finish_figure
    stage = np.asarray(trace["stage"])[:, 0]
    s = stage >= 0
    ea = -np.asarray(trace["eps_a"])[s, 0] * 100
    q = -np.asarray(trace["sigma_d"])[s, 0] / 1e6
    ev = -np.asarray(trace["eps_v"])[s, 0] * 100
    r = results[0]
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].plot(ea, q, "k-")
    axes[0].set_xlabel("axial strain (%)")
    axes[0].set_ylabel("deviator stress (MPa)")
    axes[0].set_title(f"{name}: deviator stress (cf. memo Fig. 41)")
    axes[1].plot(ea, ev, "k-")
    if r.get("dilation_onset_strain") is not None:
        axes[1].axvline(r["dilation_onset_strain"] * 100, color="tab:red", ls="--", lw=0.8,
                        label=f"dilation onset {r['dilation_onset_strain'] * 100:.3f} %")
    else:
        axes[1].plot([], [], " ", label="dilation onset: "
                     + ("not reached" if r.get("dilation_reached") is False else "n/a"))
    axes[1].legend(fontsize=8)
    axes[1].set_xlabel("axial strain (%)")
    axes[1].set_ylabel("volumetric strain (%), contraction +")
    axes[1].set_title("volumetric strain (cf. memo Fig. 42)")
    p = finish_figure(fig, os.path.join(out_dir, "stress_strain.png"))
    paths.append(p)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    mr = r["resilient_modulus"]
    un = stage[s] == 1
    ax.plot(ea, q, color="0.7", lw=0.8)
    ax.plot(ea[un], q[un], "k-", lw=1.5, label="unload branch")
    x = np.array([mr["end_strain"], mr["peak_strain"]]) * 100
    ax.plot(x, [mr["end_stress"] / 1e6, mr["peak_stress"] / 1e6], "tab:red",
            label=f"secant MR = {mr['secant'] / 1e6:.0f} MPa")
    if mr.get("slope") is not None:
        ax.plot(x, (mr["peak_stress"] + (x / 100 - mr["peak_strain"]) * mr["slope"]) / 1e6,
                "tab:blue", ls="--", label=f"slope fit MR = {mr['slope'] / 1e6:.0f} MPa")
    else:
        ax.plot([], [], " ", label="slope fit MR: n/a")
    ax.set_xlabel("axial strain (%)")
    ax.set_ylabel("deviator stress (MPa)")
    ax.set_title(f"{name}: resilient modulus (cf. memo Fig. 43)")
    ax.legend(fontsize=8)
    p = finish_figure(fig, os.path.join(out_dir, "resilient_modulus.png"))
    paths.append(p)
    return paths
