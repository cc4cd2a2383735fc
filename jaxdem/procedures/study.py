"""A study: several triaxial cases (e.g. the AG example of memo §3.1, with and without grid),
their materials made once each, one summary table and the geogrid gain factors.

Config (TOML):

    [study]
    name = "AG"
    cases = ["../triaxial/ag_dry.toml", "../triaxial/ag_ss20_dry.toml"]
    gain = [["AG_SS20_dry", "AG_dry"]]     # (grid case, no-grid case) pairs

Output folder: materials/<material>/ (genesis), <case>/ (each test), summary.json,
results.h5 (every case's records) and the comparison figures. Running the same command
again resumes: finished cases are read back, an interrupted one continues from its
checkpoint.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
import tomllib


from jaxdem import validation as V
from jaxdem.measure.response import gain_factor
from jaxdem.procedures.triaxial import load_triaxial_config, run_triaxial
from jaxdem.simulate import free_compiled_if_crowded


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    name: str
    cases: tuple
    gain: tuple = ()
    base_dir: str = "."


def load_study_config(path) -> StudyConfig:
    with open(path, "rb") as fh:
        raw = tomllib.load(fh)
    s = raw.get("study", raw)
    base = os.path.dirname(os.path.abspath(path))
    if not s.get("cases"):
        raise V.ConfigError("study.cases: list one or more triaxial configs")
    cases = tuple(os.path.normpath(os.path.join(base, c)) for c in s["cases"])
    for c in cases:
        if not os.path.exists(c):
            raise V.ConfigError(f"study.cases: {c} does not exist")
    gain = tuple(tuple(g) for g in s.get("gain", ()))
    for g in gain:
        if len(g) != 2:
            raise V.ConfigError(f"study.gain: each entry is [grid case, no-grid case]; got {g}")
    return StudyConfig(str(s.get("name", "study")), cases, gain, base)


def run_study(cfg: StudyConfig, out_dir, progress=True, fresh=False):
    t0 = time.time()
    os.makedirs(out_dir, exist_ok=True)
    tests = [load_triaxial_config(c) for c in cfg.cases]
    names = [t.name for t in tests]
    for g in cfg.gain:
        for n in g:
            if n not in names:
                raise V.ConfigError(f"study.gain: case '{n}' is not among the cases {names}")
    results, made = {}, set()
    for t in tests:
        case_dir = os.path.join(out_dir, t.name)
        done = os.path.join(case_dir, "summary.json")
        if not fresh and os.path.exists(done):
            with open(done) as fh:
                results[t.name] = json.load(fh)
            if progress:
                print(f"[{t.name}] done earlier: {done}", flush=True)
            continue
        mat = os.path.splitext(os.path.basename(t.material_path))[0]
        # fresh: every material is made again, once, for the first case that uses it
        summary, _ = run_triaxial(t, case_dir, progress=progress, resume=not fresh,
                                  material_dir=os.path.join(out_dir, "materials", mat),
                                  remake_material=fresh and mat not in made)
        made.add(mat)
        results[t.name] = summary
        free_compiled_if_crowded()       # a long study must not run out of memory maps
    gains = []
    for grid, nogrid in cfg.gain:
        rg, rn = results[grid]["result"], results[nogrid]["result"]
        gf = gain_factor([rg["porosity"]], [rg["resilient_modulus_Pa"]],
                         [rn["porosity"]], [rn["resilient_modulus_Pa"]])
        gains.append(dict(grid=grid, nogrid=nogrid, **gf.to_dict()))
    summary = dict(name=cfg.name, cases={k: v["result"] for k, v in results.items()},
                   run_time_s={k: v["run_time_s"] for k, v in results.items()},
                   material_time_s={k: v["material_time_s"] for k, v in results.items()},
                   gain_factors=gains, conventions="compression positive; SI units",
                   wall_s=time.time() - t0)
    import h5py
    with h5py.File(os.path.join(out_dir, "results.h5"), "w") as f:
        for k in results:
            src = os.path.join(out_dir, k, "results.h5")
            with h5py.File(src, "r") as g:
                g.copy("history", f, name=f"{k}/history")
                g.copy("trace", f, name=f"{k}/trace")
        f.attrs["summary"] = json.dumps(summary)
    summary["figures"] = write_study_figures(out_dir, list(results))
    with open(os.path.join(out_dir, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return summary


def summary_table(summary) -> str:
    lines = ["| case | porosity | MR secant (MPa) | MR slope (MPa) | MR measured (MPa) | "
             "sigma_d at peak (MPa) | dilation onset (%) | run time (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for k, r in summary["cases"].items():
        dil = f"{r['dilation_onset_strain'] * 100:.3f}" if r["dilation_reached"] else "not reached"
        lines.append(f"| {k} | {r['porosity']:.4f} | {r['resilient_modulus_Pa'] / 1e6:.1f} | "
                     f"{r['resilient_modulus_slope_Pa'] / 1e6:.1f} | "
                     f"{r['resilient_modulus_measured_Pa'] / 1e6:.1f} | "
                     f"{r['deviator_at_peak_Pa'] / 1e6:.3f} | {dil} | "
                     f"{summary['run_time_s'][k]:.0f} |")
    for g in summary["gain_factors"]:
        flag = " (porosities differ: single points, extrapolated)" if g["extrapolated"] else ""
        lines.append(f"\ngain factor {g['grid']} / {g['nogrid']} at porosity {g['at']:.4f}: "
                     f"{g['ratio']:.3f}{flag}")
    return "\n".join(lines)


def write_study_figures(out_dir, names):
    import h5py
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for k in names:
        with h5py.File(os.path.join(out_dir, k, "results.h5"), "r") as f:
            h = f["trace"]
            st = h["stage"][()][:, 0]
            s = st >= 0
            ea = -h["eps_a"][()][s, 0] * 100
            axes[0].plot(ea, -h["sigma_d"][()][s, 0] / 1e6, label=k)
            axes[1].plot(ea, -h["eps_v"][()][s, 0] * 100, label=k)
    axes[0].set_xlabel("axial strain (%)")
    axes[0].set_ylabel("deviator stress (MPa)")
    axes[0].set_title("deviator stress (cf. memo Fig. 41)")
    axes[1].set_xlabel("axial strain (%)")
    axes[1].set_ylabel("volumetric strain (%), contraction +")
    axes[1].set_title("volumetric strain (cf. memo Fig. 42)")
    for a in axes:
        a.legend(fontsize=8)
    fig.tight_layout()
    p = os.path.join(out_dir, "stress_strain.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]
