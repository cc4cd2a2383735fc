"""Figures of a calibration test: the force-extension curve (with the memo's target marked,
_mark_memo) and the deformed grid (write_figures)."""
from __future__ import annotations

import os

import numpy as np


def _mark_memo(ax, out, tcfg):
    """The memo's target on a force-extension curve: the force at 1 %, or the line of the
    target stiffness (an effective modulus drawn as the stiffness it gives, E' being
    proportional to the stiffness)."""
    if tcfg is None or not tcfg.memo_output:
        return
    key, value = tcfg.memo_output, tcfg.memo_value
    if key == "force_at_1pct_N":
        ax.plot([1.0], [value], "r*", ms=12, label=f"memo: {value:g} N at 1 %")
    else:
        k = value if key == "stiffness_N_per_m" else \
            value * out["stiffness_N_per_m"] / out["effective_modulus_Pa"]
        length = out.get("gauge_length_m", out.get("clamp_distance_m"))
        e = np.linspace(0.0, float(np.max(out["strain"])), 2)
        text = (f"k = {value:.4g} N/m" if key == "stiffness_N_per_m"
                else f"E' = {value / 1e6:.4g} MPa")
        ax.plot(100 * e, k * e * length, "r--", lw=1, label=f"memo: {text}")
    ax.legend(fontsize=8)


def write_figures(out, grid, sim, out_dir, tcfg=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    if out["test"] in ("srt", "mat"):
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(100 * np.asarray(out["strain"]), out["force_N"], "-o", ms=3, label="jaxdem")
        ax.axvline(1.0, color="0.7", lw=0.8)
        _mark_memo(ax, out, tcfg)
        ax.set_xlabel("extension (%)")
        ax.set_ylabel("force (N)")
        ax.set_title(f"{out['test'].upper()}: {out['force_at_1pct_N']:.1f} N at 1 %")
        paths.append(_save(fig, os.path.join(out_dir, f"{out['test']}_curve.png")))
    x0 = np.asarray(grid.position)
    x1 = np.asarray(sim.system.bodies.position)
    disp = np.linalg.norm(x1 - x0, axis=1)
    fig, ax = plt.subplots(figsize=(6, 5))
    sc = ax.scatter(x1[:, 0], x1[:, 1], s=(2e3 * np.asarray(grid.radius)) ** 2, c=disp * 1e3,
                    cmap="viridis")
    fig.colorbar(sc, ax=ax, label="displacement (mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    title = f"{out['test'].upper()}: deformed grid"
    if out["test"] == "asm":
        title += f", k_t {out['stiffness_Nm_per_deg']:.3g} Nm/deg"
        if tcfg is not None and tcfg.memo_output:
            title += f" (memo: {tcfg.memo_output} {tcfg.memo_value:g})"
    ax.set_title(title)
    paths.append(_save(fig, os.path.join(out_dir, f"{out['test']}_grid.png")))
    return paths


def _save(fig, path):
    import matplotlib.pyplot as plt

    from jaxdem.io.atomic import finish_figure
    return finish_figure(fig, path)
