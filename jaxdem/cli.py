"""Command line: `jaxdem compress [CONFIG] [--out DIR]`, `jaxdem grid-test CONFIG --test srt|asm|mat --out DIR`,
`jaxdem genesis CONFIG --out DIR [--resume] [--checkpoint-every N]`,
`jaxdem triaxial CONFIG --out DIR [--material H5] [--resume]`, `jaxdem study CONFIG --out DIR [--fresh]`."""
from __future__ import annotations

import argparse
import json
import os
import sys
import tomllib

DEFAULT_COMPRESS = os.path.join(os.path.dirname(__file__), "..", "configs", "compress.toml")


def _load_toml(path):
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def cmd_compress(args):
    import jax
    from jaxdem.procedures.compress import CompressConfig, run, write_figure
    raw = _load_toml(args.config) if args.config else {}
    cfg = CompressConfig.from_dict(raw.get("compress", raw))
    if cfg.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    summary, sim, rec = run(cfg, args.out, progress=True)
    fig = write_figure(rec, summary, args.out)
    print()
    print(f"  grains            {summary['n_grains']}")
    print(f"  wall pressure     {summary['pressure_Pa'] / 1e3:.2f} kPa")
    print(f"  porosity (box)    {summary['porosity_box']:.4f}")
    print(f"  steps             {summary['steps']}  (simulated {summary['simulated_time_s']:.4f} s)")
    print(f"  run time          {summary['run_time_s']:.1f} s")
    print(f"  wrote             {os.path.join(args.out, 'summary.json')}, "
          f"{os.path.join(args.out, 'state.h5')}, {fig}")
    return 0


def cmd_grid_test(args):
    from jaxdem.procedures.grid_tests import run_grid_test
    over = {}
    if args.beam_length:
        over["beam_length"] = args.beam_length
    if args.precision:
        over["precision"] = args.precision
    out = run_grid_test(args.config, args.test, args.out, **over)
    keys = [k for k in out if k.endswith(("_N", "_m", "_Pa", "_deg", "_Nm", "_N_per_m", "_J", "_s"))
            and not isinstance(out[k], list)]
    for k in keys:
        print(f"  {k:28s} {out[k]:.6g}")
    print(f"  wrote {os.path.join(args.out, 'summary.json')} and {', '.join(out['figures'])}")
    return 0


def cmd_genesis(args):
    import jax
    from jaxdem.procedures.genesis import GenesisError, load_material_config, run_genesis
    cfg = load_material_config(args.config)
    if args.n_lim:
        from jaxdem.procedures.genesis import with_packing
        cfg = with_packing(cfg, n_lim=args.n_lim)
    if cfg.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    try:
        summary, _ = run_genesis(cfg, args.out, progress=True, resume=args.resume,
                                 checkpoint_every=args.checkpoint_every)
    except GenesisError as exc:
        print(f"jaxdem: genesis failed: {exc}", file=sys.stderr)
        return 3
    r = summary["report"]
    print()
    for key in ("n_grains", "n_grid_balls", "porosity", "coordination", "measured_mean_stress_Pa",
                "wall_mean_stress_Pa", "grid_strain_energy_J", "steps"):
        print(f"  {key:28s} {r[key]:.6g}")
    for key in sorted(k for k in r if k.startswith(("contacts_", "max_force_"))):
        print(f"  {key:28s} {r[key]:.6g}")
    print(f"  {'run_time_s':28s} {summary['run_time_s']:.1f}")
    print(f"  wrote {os.path.join(args.out, 'material.h5')}, summary.json, "
          f"{', '.join(summary['figures'])}")
    return 0


def _material_precision(path):
    """Set jax's precision to that of a material config (TOML) or a saved material (.h5)."""
    import jax
    if path.endswith(".toml"):
        from jaxdem.procedures.genesis import load_material_config
        name = load_material_config(path).precision
    else:
        from jaxdem.io.hdf5 import load_attrs
        raw = json.loads(load_attrs(path, "system")["config_json"])
        name = raw.get("material", raw).get("precision", "float64")
    jax.config.update("jax_enable_x64", name == "float64")


def cmd_triaxial(args):
    import dataclasses
    from jaxdem.procedures.triaxial import TriaxialError, load_triaxial_config, run_triaxial
    from jaxdem.simulate import ConvergenceError
    cfg = load_triaxial_config(args.config)
    if args.material:
        cfg = dataclasses.replace(cfg, material=os.path.abspath(args.material), base_dir=".")
    _material_precision(cfg.material_path)
    try:
        summary, _ = run_triaxial(cfg, args.out, progress=True, resume=args.resume)
    except (TriaxialError, ConvergenceError) as exc:
        print(f"jaxdem: {exc}", file=sys.stderr)
        return 3
    r = summary["result"]
    print()
    for k, v in r.items():
        if isinstance(v, (int, float)):
            print(f"  {k:34s} {v:.6g}")
    print(f"  wrote {os.path.join(args.out, 'results.h5')}, summary.json, "
          f"{', '.join(summary['figures'])}")
    return 0


def cmd_study(args):
    from jaxdem.procedures.study import load_study_config, run_study, summary_table
    from jaxdem.procedures.triaxial import TriaxialError, load_triaxial_config
    from jaxdem.simulate import ConvergenceError
    cfg = load_study_config(args.config)
    _material_precision(load_triaxial_config(cfg.cases[0]).material_path)
    try:
        summary = run_study(cfg, args.out, progress=True, fresh=args.fresh)
    except (TriaxialError, ConvergenceError) as exc:
        print(f"jaxdem: {exc}", file=sys.stderr)
        return 3
    print()
    print(f"{summary['name']} study (compression positive)")
    print(summary_table(summary))
    print(f"\nwrote {os.path.join(args.out, 'results.h5')}, {os.path.join(args.out, 'summary.json')}, "
          f"{', '.join(summary['figures'])} (each case's own files in {args.out}/<case>/)")
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(prog="jaxdem", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compress", help="compress a polydisperse Hertz packing between moving walls")
    c.add_argument("config", nargs="?", default=None, help="TOML file (default: built-in)")
    c.add_argument("--out", default="runs/compress", help="output folder")
    c.set_defaults(fn=cmd_compress)
    g = sub.add_parser("grid-test", help="grid calibration test (SRT, ASM, MAT) from a grid TOML")
    g.add_argument("config", help="grid TOML, e.g. configs/grids/ss20_pb.toml")
    g.add_argument("--test", required=True, choices=("srt", "asm", "mat"))
    g.add_argument("--out", default="runs/grid-test", help="output folder")
    g.add_argument("--beam-length", choices=("centre", "radii"), default=None,
                   help="beam length: centre distance (default) or R1 + R2 [PROP]")
    g.add_argument("--precision", choices=("float32", "float64"), default=None)
    g.set_defaults(fn=cmd_grid_test)
    m = sub.add_parser("genesis", help="material genesis (packing with optional grid) from a material TOML")
    m.add_argument("config", help="material TOML, e.g. configs/materials/ag.toml")
    m.add_argument("--out", default="runs/genesis", help="output folder")
    m.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.h5 if present")
    m.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints")
    m.add_argument("--n-lim", type=int, default=None, help="override packing.n_lim (steps per phase)")
    m.set_defaults(fn=cmd_genesis)
    t = sub.add_parser("triaxial", help="triaxial test (genesis first, or a saved material)")
    t.add_argument("config", help="triaxial TOML, e.g. configs/triaxial/ag_dry.toml")
    t.add_argument("--out", default="runs/triaxial", help="output folder")
    t.add_argument("--material", default=None, help="a saved material.h5 instead of the config's")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.h5 if present")
    t.set_defaults(fn=cmd_triaxial)
    st = sub.add_parser("study", help="several triaxial cases, a summary table and gain factors")
    st.add_argument("config", help="study TOML, e.g. configs/studies/ag.toml")
    st.add_argument("--out", default="runs/study", help="output folder")
    st.add_argument("--fresh", action="store_true", help="start over (default: resume)")
    st.set_defaults(fn=cmd_study)
    args = p.parse_args(argv)
    from jaxdem.validation import ConfigError
    try:
        return args.fn(args)
    except ConfigError as exc:
        print(f"jaxdem: configuration error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
