"""The ensemble's outputs from its batches' summaries: members.json and members.csv (one row
per member), results.h5 (one group per member: its inputs as attrs, its trace and records),
the gain factor MR(grid)/MR(no grid) at equal porosity with its uncertainty, the figure
(figures.py) and summary.json; and `summary_table`, the table the command prints.

Gain factor (jaxdem.measure.gain.gain_factor of the members' porosity and MR secant): at
the config's target_porosity if it lies inside the common porosity range of the grid and
no-grid members, else at the middle of that range. Its uncertainty comes from the two
least-squares fits' standard errors: the standard error of each fitted MR at that porosity,
s_fit(n) = s sqrt(1/N + (n - n_mean)^2 / Sxx) (s: residual standard deviation, N - 2
degrees of freedom), combined in quadrature as the ratio's relative error. With two or
fewer points in a set the fit is exact and the uncertainty is unavailable (the summary says
why): more seeds or friction values per set are needed.
"""
from __future__ import annotations

import csv
import json
import math
import os

import numpy as np

COLUMNS = ("member", "batch", "batch_size", "solo", "seed", "fric_ca", "pressure", "confinement",
           "suction", "strain_rate", "cycle_strain", "grid", "porosity", "material_porosity",
           "contacts", "coordination", "mr_secant_Pa", "mr_slope_Pa", "sigma_d_peak_Pa",
           "dilation_onset_strain", "dilation_reached", "finish_step", "test_steps",
           "run_time_s", "genesis_time_s", "test_time_s", "rebuilds_of_batch")
INPUT_KEYS = ("seed", "fric_ca", "pressure", "confinement", "suction", "strain_rate",
              "cycle_strain", "grid")


def _fit_stderr(n, m, at):
    """Standard error of the least-squares MR(n) line at porosity `at`, or None (<= 2 points
    or all at one porosity: no residual degrees of freedom)."""
    n, m = np.asarray(n, float), np.asarray(m, float)
    if n.size <= 2 or np.ptp(n) == 0:
        return None
    dn = n - n.mean()
    sxx = float(dn @ dn)
    b = float(dn @ (m - m.mean())) / sxx
    res = m - m.mean() - b * dn
    s = math.sqrt(float(res @ res) / (n.size - 2))
    return s * math.sqrt(1.0 / n.size + (at - n.mean()) ** 2 / sxx)


def gain(rows, target=None):
    """The gain factor of the members' rows (dict), or None when the ensemble lacks grid or
    no-grid members."""
    from jaxdem.measure.gain import gain_factor
    g = [r for r in rows if r["grid"]]
    n = [r for r in rows if not r["grid"]]
    if not g or not n:
        return dict(unavailable="the ensemble needs both grid and no-grid members")
    pg, mg = [r["porosity"] for r in g], [r["mr_secant_Pa"] for r in g]
    pn, mn = [r["porosity"] for r in n], [r["mr_secant_Pa"] for r in n]
    lo, hi = max(min(pg), min(pn)), min(max(pg), max(pn))
    at, where = None, "middle of the common porosity range"
    if lo > hi:
        where = (f"no common porosity range (grid {min(pg):.4f}-{max(pg):.4f}, no grid "
                 f"{min(pn):.4f}-{max(pn):.4f}): the mean porosity, extrapolated")
    elif target is not None and lo <= target <= hi:
        at, where = float(target), "target_porosity"
    elif target is not None:
        where = (f"middle of the common porosity range (target_porosity {target} is outside "
                 f"[{lo:.4f}, {hi:.4f}])")
    gf = gain_factor(pg, mg, pn, mn, at=at).to_dict()
    sg, sn = _fit_stderr(pg, mg, gf["at"]), _fit_stderr(pn, mn, gf["at"])
    out = dict(gf, at_from=where, n_grid=len(g), n_nogrid=len(n),
               uncertainty_method="standard errors of the two least-squares fits at `at`, "
                                  "combined in quadrature (relative)")
    if sg is None or sn is None:
        out["ratio_stderr"] = None
        out["ratio_stderr_unavailable"] = ("a set of <= 2 members (or all at one porosity) is "
                                           "fitted exactly: no residual to estimate it from")
    else:
        rel = math.hypot(sg / gf["mr_grid"], sn / gf["mr_nogrid"])
        out.update(ratio_stderr=gf["ratio"] * rel, mr_grid_stderr=sg, mr_nogrid_stderr=sn)
    return out


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return v


def write_outputs(cfg, out_dir, batches, results, extra, batch_dirs=None):
    """members.json/.csv, results.h5, mr_porosity.png and summary.json; the summary.
    batch_dirs: each batch's folder (default out_dir/batches/<index>)."""
    import h5py
    from jaxdem.io.atomic import atomic_path, write_json
    from jaxdem.procedures.ensemble.figures import write_mr_porosity
    rows, where = [], {}
    if batch_dirs is None:
        batch_dirs = [os.path.join(out_dir, "batches", str(b.index)) for b in batches]
    for bdir, res in zip(batch_dirs, results):
        for j, r in enumerate(res["members"]):
            rows.append(r)
            where[r["member"]] = (os.path.join(bdir, "members.h5"), str(j))
    rows.sort(key=lambda r: r["member"])
    table = [{c: r.get(c) for c in COLUMNS} for r in rows]
    write_json(os.path.join(out_dir, "members.json"), table)
    with atomic_path(os.path.join(out_dir, "members.csv")) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            for r in table:
                w.writerow([_cell(r[c]) for c in COLUMNS])
    g = gain(rows, cfg.target_porosity)
    summary = dict(name=cfg.name, members=table, gain_factor=g,
                   batches=[dict(index=b.index, members=list(b.members), reason=b.reason,
                                 solo=res.get("solo", False), solo_reason=res.get("solo_reason"),
                                 run_time_s=res["run_time_s"], genesis_time_s=res["genesis_time_s"],
                                 test_time_s=res["test_time_s"], rebuilds=res["rebuilds"],
                                 done_at=res.get("done_at"), batch_end_step=res.get("batch_end_step"),
                                 warnings=res.get("warnings", []))
                            for b, res in zip(batches, results)],
                   results={str(r["member"]): r["result"] for r in rows},
                   conventions="compression positive; SI units",
                   early_finish=("the load phase runs until every member of a batch has "
                                 "finished; a member's result is cut at the check where it "
                                 "finished (finish_step), where it would stop alone"),
                   **extra)
    with atomic_path(os.path.join(out_dir, "results.h5")) as tmp:
        with h5py.File(tmp, "w") as f:
            for r in rows:
                path, grp = where[r["member"]]
                name = f"member_{r['member']:03d}"
                with h5py.File(path, "r") as src:
                    src.copy(f"{grp}/trace", f, name=f"{name}/trace")
                    src.copy(f"{grp}/history", f, name=f"{name}/history")
                for k in INPUT_KEYS + ("batch",):
                    f[name].attrs[k] = r[k]
                f[name].attrs["result"] = json.dumps(r["result"])
            f.attrs["summary"] = json.dumps({k: v for k, v in summary.items() if k != "results"})
    summary["figures"] = [write_mr_porosity(os.path.join(out_dir, "mr_porosity.png"), rows, g)]
    write_json(os.path.join(out_dir, "summary.json"), summary)
    return summary


def summary_table(summary) -> str:
    """The members as a markdown table, then the gain factor."""
    def f(v, scale=1.0, fmt=".4g"):
        return "n/a" if v is None else format(v / scale, fmt)
    lines = ["| member | batch | grid | seed | fric_ca | cycle strain | porosity | contacts | "
             "MR secant (MPa) | MR slope (MPa) | sigma_d peak (MPa) | dilation onset (%) | "
             "run time of batch (s) |", "|" + "---:|" * 13]
    for r in summary["members"]:
        lines.append(
            f"| {r['member']} | {r['batch']}{' (solo)' if r['solo'] else ''} | "
            f"{'yes' if r['grid'] else 'no'} | {r['seed']} | {r['fric_ca']:g} | "
            f"{r['cycle_strain']:g} | {f(r['porosity'])} | {r['contacts']} | "
            f"{f(r['mr_secant_Pa'], 1e6, '.1f')} | {f(r['mr_slope_Pa'], 1e6, '.1f')} | "
            f"{f(r['sigma_d_peak_Pa'], 1e6, '.3f')} | {f(r['dilation_onset_strain'], 1e-2, '.3f')} | "
            f"{r['run_time_s']:.0f} |")
    g = summary["gain_factor"]
    if "ratio" in g:
        err = (f" +- {g['ratio_stderr']:.3f}" if g.get("ratio_stderr") is not None
               else f" (uncertainty n/a: {g['ratio_stderr_unavailable']})")
        lines.append(f"\ngain factor MR(grid)/MR(no grid) at porosity {g['at']:.4f} "
                     f"({g['at_from']}): {g['ratio']:.3f}{err}"
                     + (" [extrapolated]" if g["extrapolated"] else ""))
    else:
        lines.append(f"\ngain factor: n/a ({g['unavailable']})")
    return "\n".join(lines)
