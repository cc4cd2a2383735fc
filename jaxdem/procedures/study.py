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
    """A study TOML, strictly (jaxdem.config), with every case's triaxial config and every
    material config they name (so that a bad case fails now, not after the cases before it
    have run), and the case names of `gain`; every problem is one ConfigError."""
    from typing import Tuple as T
    from jaxdem import config as C
    from jaxdem.procedures.genesis import load_material_config
    raw = C.read_toml(path)
    p = C.Problems(path)
    keys = [f.name for f in dataclasses.fields(StudyConfig)]
    s, prefix = C.section(raw, "study", p, valid=keys)
    base = os.path.dirname(os.path.abspath(path))
    cfg = C.from_table(StudyConfig, s, prefix, p, given=dict(base_dir=base),
                       defaults=dict(name="study", cases=()),
                       types=dict(cases=T[str, ...], gain=T[T[str, str], ...]))
    if cfg is None:
        p.raise_if_any()
    if not cfg.cases:
        p.add(f"{C.join(prefix, 'cases')}: list one or more triaxial configs")
    cases = tuple(os.path.normpath(os.path.join(base, c)) for c in cfg.cases)
    names, materials = [], set()
    for c in cases:
        if not os.path.exists(c):
            p.add(f"{C.join(prefix, 'cases')}: {c} does not exist")
            continue
        with p.collect():
            t = load_triaxial_config(c)
            names.append(t.name)
            if t.material_path.endswith(".toml") and t.material_path not in materials:
                materials.add(t.material_path)
                load_material_config(t.material_path)
    if len(names) == len(cases):
        for k, g in enumerate(cfg.gain):
            for n in g:
                if n not in names:
                    p.add(f"{C.join(prefix, 'gain')}[{k}]: case {n!r} is not among the cases "
                          f"{names}{C.suggest(n, names)}")
    p.raise_if_any()
    return dataclasses.replace(cfg, cases=cases)


def run_study(cfg: StudyConfig, out_dir, progress=True, fresh=False, force=False):
    """Run every case (each at its own material's precision), then the table, the gain
    factors, results.h5, the figures and summary.json (each written atomically). A case
    whose summary.json is there is read back if its fingerprint matches the case's config
    and the code; a mismatch is refused (MismatchError naming the fields) unless force
    (then reused, the differences recorded as the study's `forced_mismatch`) or fresh."""
    import jax
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.atomic import atomic_path, write_json
    from jaxdem.procedures.triaxial import expected_fingerprint, material_precision
    t0 = time.time()
    os.makedirs(out_dir, exist_ok=True)
    tests = [load_triaxial_config(c) for c in cfg.cases]
    names = [t.name for t in tests]
    for g in cfg.gain:
        for n in g:
            if n not in names:
                raise V.ConfigError(f"study.gain: case '{n}' is not among the cases {names}")
    results, made, forced = {}, set(), {}
    x64 = bool(jax.config.jax_enable_x64)
    try:
        for t in tests:
            case_dir = os.path.join(out_dir, t.name)
            done = os.path.join(case_dir, "summary.json")
            finished = None if fresh else fp.read_finished(
                done, expected_fingerprint(t), f"case {t.name} in {case_dir}", force,
                "run the study with --fresh to redo it, or --force to reuse it anyway")
            if finished:
                saved, diffs = finished
                if diffs:
                    forced[t.name] = diffs
                results[t.name] = saved
                if progress:
                    print(f"[{t.name}] done earlier: {done}", flush=True)
                continue
            # each case at its own material's precision (a study may mix them)
            jax.config.update("jax_enable_x64", material_precision(t.material_path) == "float64")
            mat = os.path.splitext(os.path.basename(t.material_path))[0]
            # fresh: every material is made again, once, for the first case that uses it
            summary, _ = run_triaxial(t, case_dir, progress=progress, resume=not fresh,
                                      material_dir=os.path.join(out_dir, "materials", mat),
                                      remake_material=fresh and mat not in made, force=force)
            made.add(mat)
            results[t.name] = summary
            if summary.get("forced_mismatch"):
                forced[t.name] = summary["forced_mismatch"]
            free_compiled_if_crowded()       # a long study must not run out of memory maps
    finally:
        jax.config.update("jax_enable_x64", x64)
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
                   forced_mismatch=forced, wall_s=time.time() - t0)
    import h5py
    with atomic_path(os.path.join(out_dir, "results.h5")) as tmp:
        with h5py.File(tmp, "w") as f:
            for k in results:
                src = os.path.join(out_dir, k, "results.h5")
                with h5py.File(src, "r") as g:
                    g.copy("history", f, name=f"{k}/history")
                    g.copy("trace", f, name=f"{k}/trace")
            f.attrs["summary"] = json.dumps(summary)
    summary["figures"] = write_study_figures(out_dir, list(results))
    write_json(os.path.join(out_dir, "summary.json"), summary)
    return summary


def summary_table(summary) -> str:
    """The study's markdown table. A quantity a case reports unavailable (None, or nan in a
    summary.json of an older jaxdem) is printed "n/a" with a numbered note, and the notes
    with the reasons (the case's `<key>_unavailable` entries) follow the table."""
    import math
    notes = []

    def cell(r, case, key, scale, fmt):
        v = r.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            return format(v / scale, fmt)
        notes.append(f"{case}, {key}: {r.get(f'{key}_unavailable') or 'not reported'}")
        return f"n/a [{len(notes)}]"

    lines = ["| case | porosity | MR secant (MPa) | MR slope (MPa) | MR measured (MPa) | "
             "sigma_d at peak (MPa) | dilation onset (%) | run time (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for k, r in summary["cases"].items():
        dil = ("not reached" if r.get("dilation_reached") is False
               else cell(r, k, "dilation_onset_strain", 1e-2, ".3f"))
        lines.append(f"| {k} | {cell(r, k, 'porosity', 1, '.4f')} | "
                     f"{cell(r, k, 'resilient_modulus_Pa', 1e6, '.1f')} | "
                     f"{cell(r, k, 'resilient_modulus_slope_Pa', 1e6, '.1f')} | "
                     f"{cell(r, k, 'resilient_modulus_measured_Pa', 1e6, '.1f')} | "
                     f"{cell(r, k, 'deviator_at_peak_Pa', 1e6, '.3f')} | {dil} | "
                     f"{summary['run_time_s'][k]:.0f} |")
    if notes:
        lines.append("")
        lines += [f"[{i}] n/a: {n}" for i, n in enumerate(notes, 1)]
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

    from jaxdem.io.atomic import finish_figure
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
    p = finish_figure(fig, os.path.join(out_dir, "stress_strain.png"))
    return [p]
