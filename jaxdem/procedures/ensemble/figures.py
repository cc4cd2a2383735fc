"""The ensemble figure mr_porosity.png: MR (secant) against porosity for the grid and the
no-grid members, their least-squares lines and the gain factor at equal porosity
(cf. memo Fig. 47)."""
from __future__ import annotations

import numpy as np


def write_mr_porosity(path, rows, gain):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.io.atomic import save_figure
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for grid, label, color in ((False, "no grid", "tab:blue"), (True, "grid", "tab:red")):
        sel = [r for r in rows if bool(r["grid"]) == grid]
        if not sel:
            continue
        n = np.asarray([r["porosity"] for r in sel], float)
        m = np.asarray([r["mr_secant_Pa"] for r in sel], float) / 1e6
        ax.plot(n, m, "o", color=color, label=f"{label} ({len(sel)})")
        if len(sel) >= 2 and np.ptp(n) > 0:
            b, a = np.polyfit(n, m, 1)
            xs = np.linspace(n.min(), n.max(), 20)
            ax.plot(xs, a + b * xs, "-", color=color, lw=1)
    if gain and "ratio" in gain:
        ax.axvline(gain["at"], color="0.5", ls="--", lw=0.8)
        err = (f" ± {gain['ratio_stderr']:.3f}" if gain.get("ratio_stderr") is not None else "")
        ext = " (extrapolated)" if gain.get("extrapolated") else ""
        ax.set_title(f"gain factor {gain['ratio']:.3f}{err} at porosity {gain['at']:.4f}{ext}",
                     fontsize=10)
    ax.set_xlabel("porosity")
    ax.set_ylabel("resilient modulus, secant (MPa)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
