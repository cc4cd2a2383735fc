"""memo Fig. 47 on the reduced specimen (configs/ensembles/fig47_reduced.toml): MR against
porosity with and without one SS20 grid, packed with mu_CA 0.1 ... 0.6, moist, 150 kPa.

    python benchmarks/fig47_reduced.py [--seeds 1 2] [--fric 0.1 0.2 0.3 0.4 0.5 0.6]
                                       [--grid both|no|yes]

The reduced specimen keeps the grading and the grid's aperture geometry of the full one
(configs/ensembles/fig47.toml, ~4e4 grains: a GPU job) in a 73 x 73 x 76 mm vessel with a
{2,2} grid (one aperture): about 1.3e3 grains; its config says what that changes. Each
selected member (of the config's 24: 6 mu_CA x 2 seeds x grid / no grid) is run with the
library's `run_ensemble` as a one-member ensemble in benchmarks/_work/fig47_reduced/members/
<tag>/, so that any subset can be run and a later run with more seeds or frictions resumes
(a finished member is read back; an interrupted one continues from its checkpoint). The
members' rows are then pooled: least-squares MR(n) lines per set with the standard errors of
slope and intercept, the gain factor (`jaxdem.procedures.ensemble.gain`) at n = 0.323 if that
lies inside the common porosity range, else at its middle, the seed scatter per (grid, mu_CA)
point, and whether the memo's trend holds. Writes benchmarks/results/fig47_reduced.{md,json}
and fig47_reduced.png (the library's MR-porosity figure of the pooled members).
"""
import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import HERE, RESULTS, ROOT, run_header, run_meta, write_report  # noqa: E402
from jaxdem.procedures.ensemble import COLUMNS, gain, load_ensemble_config, run_ensemble  # noqa: E402
from jaxdem.procedures.ensemble.figures import write_mr_porosity  # noqa: E402

CONFIG = os.path.join(ROOT, "configs", "ensembles", "fig47_reduced.toml")
WORK = os.path.join(HERE, "_work", "fig47_reduced")


def tag(spec):
    return f"{'grid' if spec.grid else 'nogrid'}_mu{spec.fric_ca:g}_s{spec.seed}"


def line_fit(n, m):
    """Least squares m = a + b n: slope, intercept and their standard errors (None with <= 2
    points: an exact fit leaves no residual), the residual standard deviation."""
    n, m = np.asarray(n, float), np.asarray(m, float)
    out = dict(points=int(n.size), slope=None, intercept=None, slope_stderr=None,
               intercept_stderr=None, residual_sd=None)
    if n.size < 2 or np.ptp(n) == 0:
        return out
    dn = n - n.mean()
    sxx = float(dn @ dn)
    b = float(dn @ (m - m.mean())) / sxx
    a = float(m.mean() - b * n.mean())
    out.update(slope=b, intercept=a)
    if n.size > 2:
        res = m - a - b * n
        s = math.sqrt(float(res @ res) / (n.size - 2))
        out.update(residual_sd=s, slope_stderr=s / math.sqrt(sxx),
                   intercept_stderr=s * math.sqrt(1.0 / n.size + n.mean() ** 2 / sxx))
    return out


def porosity_outside_band(member_tag):
    """The member's porosity (grains only) over the whole vessel cross-section outside
    |z - z_plane| < r_max (benchmarks/fig47_porosity_profile.py): z_plane the grid balls'
    mean height, or the vessel's mid-height without grid."""
    import fig47_porosity_profile as pp
    m = pp.load(os.path.join(WORK, "members", member_tag, "batches", "0", "genesis", "material_0.h5"))
    z = float(np.mean(m["x"][m["grid"], 2])) if m["grid"].any() else 0.5 * (m["lo"][2] + m["hi"][2])
    return pp.band_porosity(m, z, float(m["r"][~m["grid"]].max()))


def seed_scatter(rows):
    """Per (grid, mu_CA) point: members, mean and sample standard deviation over seeds."""
    out = []
    for key in sorted({(r["grid"], r["fric_ca"]) for r in rows}):
        sel = [r for r in rows if (r["grid"], r["fric_ca"]) == key]
        n = np.array([r["porosity"] for r in sel])
        m = np.array([r["mr_secant_Pa"] for r in sel])
        sd = (lambda v: float(np.std(v, ddof=1)) if v.size > 1 else None)
        out.append(dict(grid=key[0], fric_ca=key[1], seeds=[r["seed"] for r in sel],
                        porosity_mean=float(n.mean()), porosity_sd=sd(n),
                        mr_mean_Pa=float(m.mean()), mr_sd_Pa=sd(m)))
    return out


def trend(fits, g):
    """The memo's trend: MR falls as porosity rises (slope < 0 in each set), the grid curve
    above the no-grid one (gain factor > 1), each with its standard error and t = value/se."""
    out = {}
    for k, f in fits.items():
        b, se = f["slope"], f["slope_stderr"]
        out[f"mr_decreases_{k}"] = dict(
            holds=None if b is None else b < 0, slope=b, slope_stderr=se,
            t=None if (b is None or not se) else b / se)
    r, se = g.get("ratio"), g.get("ratio_stderr")
    out["grid_above_nogrid"] = dict(holds=None if r is None else r > 1, gain=r, gain_stderr=se,
                                    t=None if (r is None or not se) else (r - 1) / se)
    return out


def f_(v, scale=1.0, fmt=".1f"):
    return "n/a" if v is None else format(v / scale, fmt)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--fric", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
                    help="mu_CA values to run (of the config's), in the order given")
    ap.add_argument("--grid", choices=("both", "no", "yes"), default="both")
    ap.add_argument("--force", action="store_true",
                    help="reuse / continue members saved by another code version (the ensemble "
                         "records the differences: forced_mismatch in the report)")
    ap.add_argument("--report-only", action="store_true",
                    help="run nothing: write the report of the members finished so far")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    cfg = load_ensemble_config(CONFIG)
    grids = {"both": (False, True), "no": (False,), "yes": (True,)}[args.grid]
    known = sorted({m.fric_ca for m in cfg.members})
    for f in args.fric:
        if not any(abs(f - k) < 1e-9 for k in known):
            ap.error(f"--fric {f}: not one of the config's mu_CA values {known}")
    chosen = [m for s in args.seeds for f in args.fric for g in grids for m in cfg.members
              if m.seed == s and abs(m.fric_ca - f) < 1e-9 and m.grid == g]
    if args.report_only:
        chosen = []
    elif not chosen:
        ap.error(f"no member of {CONFIG} has seed in {args.seeds}")
    ran = []
    for spec in chosen:       # each a one-member ensemble: resumable whatever subset is run
        out = os.path.join(WORK, "members", tag(spec))
        t = time.perf_counter()
        summ = run_ensemble(dataclasses.replace(cfg, name=f"{cfg.name}/{tag(spec)}",
                                                members=(spec,)), out, progress=True,
                            force=args.force)
        ran.append(dict(tag=tag(spec), reused=bool(summ.get("reused_batches")),
                        forced_mismatch=summ.get("forced_mismatch") or None,
                        wall_this_call_s=time.perf_counter() - t))
    # every member run so far (this call or an earlier one), not only the chosen ones
    pooled = []
    for spec in cfg.members:
        p = os.path.join(WORK, "members", tag(spec), "summary.json")
        if os.path.exists(p):
            with open(p) as fh:
                summ = json.load(fh)
            with open(os.path.join(WORK, "members", tag(spec), "batches", "0", "summary.json")) as fh:
                code = json.load(fh)["fingerprint"]["code"]
            pooled.append(dict(summ["members"][0], member=cfg.members.index(spec), tag=tag(spec),
                               n_grains=summ["plan"][0]["n_grains"],
                               code=f"{code.get('git', '')[:7]}/{code.get('source_sha256', '')[:6]}",
                               forced_mismatch=summ.get("forced_mismatch") or None))
    report(cfg, pooled, ran, args, t0, load0)


def report(cfg, rows, ran, args, t0, load0):
    sets = {"grid": [r for r in rows if r["grid"]], "nogrid": [r for r in rows if not r["grid"]]}
    fits = {k: line_fit([r["porosity"] for r in v], [r["mr_secant_Pa"] for r in v])
            for k, v in sets.items()}
    g = gain(rows, cfg.target_porosity)
    band = [dict(r, porosity=porosity_outside_band(r["tag"])) for r in rows]
    g_band = gain(band, None)
    scatter = seed_scatter(rows)
    tr = trend(fits, g)
    os.makedirs(WORK, exist_ok=True)
    fig = write_mr_porosity(os.path.join(WORK, "mr_porosity.png"), rows, g)
    os.makedirs(RESULTS, exist_ok=True)
    shutil.copy(fig, os.path.join(RESULTS, "fig47_reduced.png"))
    missing = [tag(m) for m in cfg.members if not any(r["tag"] == tag(m) for r in rows)]
    started = [t for t in missing if os.path.isdir(os.path.join(WORK, "members", t))]
    meta = run_meta(t0, load0)
    table = [dict({c: r.get(c) for c in COLUMNS}, tag=r["tag"]) for r in rows]
    data = dict(meta=meta, config=os.path.relpath(CONFIG, ROOT), command=" ".join(sys.argv[1:]),
                members_run=[r["tag"] for r in rows], members_not_run=missing, members_started=started,
                this_call=ran, members=table, fits=fits, gain_factor=g, seed_scatter=scatter,
                trend=tr, memo=dict(gain_at_0_323=1.8, gain_range=[1.0, 2.5]),
                porosity_outside_band={r["tag"]: r["porosity"] for r in band},
                gain_factor_outside_band=g_band,
                figure="benchmarks/results/fig47_reduced.png")
    with open(os.path.join(RESULTS, "fig47_reduced.json"), "w") as fh:
        json.dump(data, fh, indent=1, default=float)

    L = ["# memo Fig. 47 on the reduced specimen (MR against porosity, with / without grid)", "",
         run_header(meta), "",
         f"`python benchmarks/fig47_reduced.py {data['command']}` on "
         f"`{data['config']}`: C5Q grading and a {{2,2}} SS20 grid (one 39 mm aperture, the "
         "full grid's aperture geometry) in a 73 x 73 x 76 mm vessel (~1.3e3 grains instead of "
         "~4e4 with a {6,6} grid); 150 kPa, 30 kPa suction within 3 mm, one cycle at 0.02 % "
         "(0.008 /s: the full test's rate scaled with the height). The config lists what the "
         "reduction changes. Every member is ONE specimen of ~1.3e3 grains: its MR carries the "
         "packing scatter of so small a specimen (see the seed scatter below).", "",
         f"**Members run ({len(rows)} of {len(cfg.members)}):** "
         + (", ".join(r["tag"] for r in rows) or "none") + ".",
         f"Not finished: {', '.join(missing) if missing else 'none'}"
         + (f" (started: {', '.join(started)}; the next run resumes it from its checkpoint where "
               "one was saved: genesis and test save every 20000 steps and on Ctrl-C)"
            if started else "") + ".", "",
         "| member | grid | μ_CA | seed | grains (cloud) | porosity | MR secant (MPa) | MR slope (MPa) | "
         "σ_d peak (kPa) | contacts | genesis (s) | test (s) | code (git/source) |",
         "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        L.append(f"| {r['tag']} | {'yes' if r['grid'] else 'no'} | {r['fric_ca']:g} | {r['seed']} | "
                 f"{r.get('n_grains', 'n/a')} | {r['porosity']:.4f} | {f_(r['mr_secant_Pa'], 1e6)} | "
                 f"{f_(r['mr_slope_Pa'], 1e6)} | {f_(r['sigma_d_peak_Pa'], 1e3)} | {r['contacts']} | "
                 f"{f_(r['genesis_time_s'], 1, '.0f')} | {f_(r['test_time_s'], 1, '.0f')} | "
                 f"{r.get('code', 'n/a')} |")
    L += ["", "Times are of the member's last run: a member resumed from a checkpoint counts only "
          "the part after it (genesis / test of one member, 2 cores shared with other jobs). "
          "Code: the engine revision that ran the member (git commit / hash of the engine "
          "source). The revisions here change no model or parameter; they differ in code "
          "structure and speed, which moves round-off (different floating-point order), so each "
          "member is one realization of the same specimen statistics."]
    forced = [r["tag"] for r in rows if r.get("forced_mismatch")]
    if forced:
        L.append(f"Reused with --force (saved by another engine version, the differences are in "
                 f"their summary.json forced_mismatch): {', '.join(forced)}.")
    L += ["", "Least-squares lines MR = a + b n (MR secant; standard errors need 3 or more points):",
          "", "| set | points | slope b (MPa per unit porosity) | intercept a (MPa) | residual sd (MPa) |",
          "|---|---:|---:|---:|---:|"]
    for k, fi in fits.items():
        se = (lambda v, s: f_(v, 1e6) + ("" if s is None else f" ± {f_(s, 1e6)}"))
        L.append(f"| {k} | {fi['points']} | {se(fi['slope'], fi['slope_stderr'])} | "
                 f"{se(fi['intercept'], fi['intercept_stderr'])} | {f_(fi['residual_sd'], 1e6)} |")
    L += [""]
    if "ratio" in g:
        err = (f" ± {g['ratio_stderr']:.3f}" if g.get("ratio_stderr") is not None
               else f" (uncertainty n/a: {g['ratio_stderr_unavailable']})")
        L.append(f"**Gain factor** MR(grid)/MR(no grid) at porosity {g['at']:.4f} ({g['at_from']}): "
                 f"**{g['ratio']:.3f}**{err}{' [extrapolated]' if g['extrapolated'] else ''} "
                 f"(fitted MR {g['mr_grid'] / 1e6:.1f} / {g['mr_nogrid'] / 1e6:.1f} MPa). "
                 "memo: 1.8 at n = 0.323, range 1.0-2.5.")
    else:
        L.append(f"Gain factor: n/a ({g['unavailable']}).")
    L += ["", "Seed scatter per point (sample sd over the seeds run; n/a with one seed):", "",
          "| grid | μ_CA | seeds | porosity mean (sd) | MR mean (sd) (MPa) |", "|---|---:|---|---|---|"]
    for s in scatter:
        L.append(f"| {'yes' if s['grid'] else 'no'} | {s['fric_ca']:g} | {s['seeds']} | "
                 f"{s['porosity_mean']:.4f} ({f_(s['porosity_sd'], 1, '.4f')}) | "
                 f"{s['mr_mean_Pa'] / 1e6:.1f} ({f_(s['mr_sd_Pa'], 1e6)}) |")
    L += ["", "Memo trend (Fig. 47): MR decreases as porosity rises; the grid curve lies above the "
          "no-grid curve.", ""]
    for k, v in tr.items():
        if v["holds"] is None:
            verdict = "not measurable with the members run"
        else:
            what = (f"slope {v['slope'] / 1e6:.4g} MPa per unit porosity" if "slope" in v
                    else f"gain factor {v['gain']:.3f}")
            sig = (", no standard error (too few points)" if v["t"] is None else
                   f", t = {v['t']:.2f}: {'beyond' if abs(v['t']) >= 2 else 'within'} 2 standard errors"
                   f" of {'zero' if 'slope' in v else 'one'}")
            word = "holds" if v["holds"] else "does not hold"
            verdict = f"{word if v['t'] is not None else 'nominally ' + word} ({what}{sig})"
        if k == "grid_above_nogrid" and g.get("extrapolated"):
            verdict += ("; the gain factor is EXTRAPOLATED (the grid and no-grid porosity ranges "
                        "do not overlap), so this rests on the lines' extrapolation, not on data")
        L.append(f"- {k}: {verdict}")
    L += ["", "Sensitivity to where porosity is measured (not the memo's method): the grid "
          "specimens' excess porosity sits largely (about half or more) in a loose band at the grid plane "
          "(benchmarks/results/fig47_porosity_profile.md), which the measurement spheres, centred "
          "on that plane, weigh heavily (~30 % of their volume lies within 6 mm of it here, ~10 % in "
          "the full specimen). With each member's porosity taken instead over the whole vessel "
          "cross-section outside |z - z_plane| < r_max (grains only, wall layers included, so the "
          "values sit above the spheres'):", ""]
    if "ratio" in g_band:
        err = (f" ± {g_band['ratio_stderr']:.3f}" if g_band.get("ratio_stderr") is not None
               else " (uncertainty n/a: too few members)")
        L.append(f"- gain factor at porosity {g_band['at']:.4f} ({g_band['at_from']}): "
                 f"{g_band['ratio']:.3f}{err}{' [extrapolated]' if g_band['extrapolated'] else ''}.")
    else:
        L.append(f"- gain factor: n/a ({g_band['unavailable']}).")
    L += ["", "Figure: benchmarks/results/fig47_reduced.png (members, lines, gain factor).",
          "Member outputs: benchmarks/_work/fig47_reduced/members/<member>/ (members.json, summary.json)."]
    write_report("fig47_reduced.md", L)


if __name__ == "__main__":
    main()
