"""Command line: `jaxdem COMMAND ...`, one subcommand per entry of the COMMANDS table below
(compress, grid-test, genesis, triaxial, study, ensemble, calibrate, export-vtk); `jaxdem COMMAND
--help` lists each one's arguments.

Long commands show one progress display on stderr (a bar on a terminal, a plain line every
10 s otherwise); --quiet turns it off. --vtk-every N (genesis, triaxial, grid-test) writes
OUT/vtk/*.pvd for ParaView: a frame every N steps, at each phase end and at the end.

Exit codes: 0 done; 2 bad input (a config, an option or an input file; nothing was run, or
a saved state does not match what is asked); 3 a phase did not converge (its state saved);
4 unstable (the failed state saved, the last good checkpoint kept); 5 an output could not be
written (disk full, ...; the files already there are whole); 130 interrupted by Ctrl-C (the
state saved at the next chunk boundary: the same command with --resume continues it).
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys

DEFAULT_COMPRESS = os.path.join(os.path.dirname(__file__), "..", "configs", "compress.toml")

DONE, BAD_INPUT, NOT_CONVERGED, UNSTABLE, WRITE_FAILED, INTERRUPTED = 0, 2, 3, 4, 5, 130


def _say(msg):
    print(f"jaxdem: {msg}", file=sys.stderr, flush=True)


def _set_precision(name):
    import jax
    jax.config.update("jax_enable_x64", name == "float64")


def _writable(out):
    from jaxdem.io.atomic import check_writable
    check_writable(out)


def _writers(args):
    """The run's writer callbacks from --vtk-every (jaxdem.io.writers)."""
    if not getattr(args, "vtk_every", None):
        return []
    from jaxdem.io.writers import make_writer
    return [make_writer("vtk", os.path.join(args.out, "vtk"), every=args.vtk_every)]


def cmd_compress(args):
    from jaxdem.config import load_file
    from jaxdem.procedures.compress import CompressConfig, run, write_figure
    cfg = (load_file(args.config, CompressConfig.from_dict) if args.config
           else CompressConfig.from_dict({}))
    _writable(args.out)
    _set_precision(cfg.precision)
    summary, sim, rec = run(cfg, args.out, progress=not args.quiet)
    fig = write_figure(rec, summary, args.out)
    print()
    print(f"  grains            {summary['n_grains']}")
    print(f"  wall pressure     {summary['pressure_Pa'] / 1e3:.2f} kPa")
    print(f"  porosity (box)    {summary['porosity_box']:.4f}")
    print(f"  steps             {summary['steps']}  (simulated {summary['simulated_time_s']:.4f} s)")
    print(f"  run time          {summary['run_time_s']:.1f} s")
    print(f"  wrote             {os.path.join(args.out, 'summary.json')}, "
          f"{os.path.join(args.out, 'state.h5')}, {fig}")
    return DONE


def cmd_grid_test(args):
    from jaxdem.procedures.grid_tests import run_grid_test
    over = {}
    if args.beam_length:
        over["beam_length"] = args.beam_length
    if args.precision:
        over["precision"] = args.precision
    from jaxdem.callbacks import Progress
    _writable(args.out)
    callbacks = _writers(args) + ([] if args.quiet else [Progress()])
    out = run_grid_test(args.config, args.test, args.out, callbacks=callbacks, **over)
    keys = [k for k in out if k.endswith(("_N", "_m", "_Pa", "_deg", "_Nm", "_N_per_m", "_J", "_s"))
            and not isinstance(out[k], list)]
    for k in keys:
        print(f"  {k:28s} {out[k]:.6g}")
    print(f"  wrote {os.path.join(args.out, 'summary.json')} and {', '.join(out['figures'])}")
    return DONE


def cmd_genesis(args):
    from jaxdem.procedures.genesis import load_material_config, run_genesis, with_packing
    cfg = load_material_config(args.config)
    if args.n_lim is not None:
        cfg = with_packing(cfg, n_lim=args.n_lim)
    _writable(args.out)
    _set_precision(cfg.precision)
    summary, _ = run_genesis(cfg, args.out, progress=not args.quiet, resume=args.resume,
                             checkpoint_every=args.checkpoint_every, force=args.force,
                             callbacks=_writers(args))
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
    return DONE


def cmd_triaxial(args):
    import dataclasses
    from jaxdem.procedures.triaxial import load_triaxial_config, material_precision, run_triaxial
    cfg = load_triaxial_config(args.config)
    if args.material:
        from jaxdem.validation import ConfigError
        if not os.path.isfile(args.material):
            raise ConfigError(f"--material {args.material}: file not found")
        cfg = dataclasses.replace(cfg, material=os.path.abspath(args.material), base_dir=".")
    _writable(args.out)
    _set_precision(material_precision(cfg.material_path))
    summary, _ = run_triaxial(cfg, args.out, progress=not args.quiet, resume=args.resume,
                              force=args.force, callbacks=_writers(args))
    r = summary["result"]
    print()
    for k, v in r.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            print(f"  {k:34s} {v:.6g}")
    print(f"  wrote {os.path.join(args.out, 'results.h5')}, summary.json, "
          f"{', '.join(summary['figures'])}")
    return DONE


def cmd_study(args):
    from jaxdem.procedures.study import load_study_config, run_study, summary_table
    cfg = load_study_config(args.config)
    _writable(args.out)
    summary = run_study(cfg, args.out, progress=not args.quiet, fresh=args.fresh, force=args.force)
    print()
    print(f"{summary['name']} study (compression positive)")
    print(summary_table(summary))
    print(f"\nwrote {os.path.join(args.out, 'results.h5')}, {os.path.join(args.out, 'summary.json')}, "
          f"{', '.join(summary['figures'])} (each case's own files in {args.out}/<case>/)")
    return DONE


def cmd_ensemble(args):
    from jaxdem.procedures.ensemble import (load_ensemble_config, merge_ensemble, parse_max_batch,
                                            parse_share, run_ensemble, summary_table)
    cfg = load_ensemble_config(args.config)
    max_batch = parse_max_batch(args.max_batch)
    if args.merge and args.members_of:
        from jaxdem.validation import ConfigError
        raise ConfigError("--merge and --members-of: merge the finished parts, or run one")
    share = None if args.merge else parse_share(args.members_of)
    _writable(args.out)
    if args.merge:
        summary = merge_ensemble(cfg, args.merge, args.out)
    else:
        summary = run_ensemble(cfg, args.out, max_batch=max_batch, progress=not args.quiet,
                               fresh=args.fresh, force=args.force, share=share)
    print()
    print(f"{summary['name']} ensemble (compression positive)")
    print(summary_table(summary))
    print(f"\nwrote {', '.join(os.path.join(args.out, n) for n in ('results.h5', 'members.json', 'members.csv', 'summary.json'))}, "
          f"{', '.join(summary['figures'])} (each batch's own files in {args.out}/batches/<k>/)")
    return DONE


def cmd_export_vtk(args):
    from jaxdem.io.export import export, saved_precision
    from jaxdem.validation import ConfigError
    if not os.path.isfile(args.file):
        raise ConfigError(f"{args.file}: file not found")
    _writable(args.out)
    _set_precision(saved_precision(args.file))
    dirs = export(args.file, args.out, material=args.material,
                  members=None if args.member is None else [args.member])
    for d in dirs:
        print(f"  wrote {', '.join(sorted(n for n in os.listdir(d) if n.endswith('.pvd')))} in {d}")
    return DONE


def _count(lo):
    """argparse type: an integer >= lo, or a usage error naming the value (exit 2)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}; got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}; got {value}")
        return value
    return parse


@dataclasses.dataclass(frozen=True)
class Option:
    """One argument of a command: argparse's add_argument(*flags, **kw)."""
    flags: tuple
    kw: dict


def opt(*flags, **kw) -> Option:
    return Option(flags, kw)


def out(default=None) -> Option:
    return (opt("--out", required=True, help="output folder") if default is None
            else opt("--out", default=default, help=f"output folder (default {default})"))


QUIET = opt("--quiet", action="store_true", help="no progress display")
VTK = opt("--vtk-every", type=_count(1), default=None, metavar="N",
          help="write ParaView files to OUT/vtk every N steps (and at each phase end and the "
               "end): balls, walls, contact forces, bonds")
RESUME = opt("--resume", action="store_true", help="continue from OUT/checkpoint.h5 if present")
FORCE = opt("--force", action="store_true",
            help="continue or reuse a saved state made by another config or code version (the "
                 "differences are recorded in summary.json as forced_mismatch)")


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand: its name, one-line help, arguments, and the function that runs it
    (a callable taking the parsed args and returning the exit code, or "module:function",
    imported when the command runs so that `jaxdem --help` loads no jax)."""
    name: str
    help: str
    run: object
    options: tuple = ()

    def function(self):
        if callable(self.run):
            return self.run
        module, name = self.run.split(":")
        return getattr(importlib.import_module(module), name)


# every subcommand, in the order `jaxdem --help` lists them; a new command is one entry here
COMMANDS = (
    Command("compress", "compress a polydisperse Hertz packing between moving walls",
            cmd_compress,
            (opt("config", nargs="?", default=None, help="TOML file (default: built-in)"),
             out("runs/compress"), QUIET)),
    Command("grid-test", "grid calibration test (SRT, ASM, MAT) from a grid TOML", cmd_grid_test,
            (opt("config", help="grid TOML, e.g. configs/grids/ss20_pb.toml"),
             opt("--test", required=True, choices=("srt", "asm", "mat")),
             out("runs/grid-test"),
             opt("--beam-length", choices=("centre", "radii"), default=None,
                 help="beam length: centre distance (default) or R1 + R2 [PROP]"),
             opt("--precision", choices=("float32", "float64"), default=None), QUIET, VTK)),
    Command("genesis", "material genesis (packing with optional grid) from a material TOML",
            cmd_genesis,
            (opt("config", help="material TOML, e.g. configs/materials/ag.toml"),
             out("runs/genesis"), RESUME, FORCE,
             opt("--checkpoint-every", type=_count(1), default=20000,
                 help="steps between checkpoints (default 20000; also at every phase change "
                      "and on Ctrl-C)"),
             opt("--n-lim", type=_count(1), default=None,
                 help="override packing.n_lim (steps per phase)"), QUIET, VTK)),
    Command("triaxial", "triaxial test (genesis first, or a saved material)", cmd_triaxial,
            (opt("config", help="triaxial TOML, e.g. configs/triaxial/ag_dry.toml"),
             out("runs/triaxial"),
             opt("--material", default=None,
                 help="a saved material (HDF5) or a material TOML instead of the config's"),
             RESUME, FORCE, QUIET, VTK)),
    Command("study", "several triaxial cases, a summary table and gain factors", cmd_study,
            (opt("config", help="study TOML, e.g. configs/studies/ag.toml"), out("runs/study"),
             opt("--fresh", action="store_true", help="start over (default: resume)"),
             FORCE, QUIET)),
    Command("ensemble", "many triaxial specimens as batched genesis + test programs, a "
            "members table and the gain factor at equal porosity", cmd_ensemble,
            (opt("config", help="ensemble TOML, e.g. configs/ensembles/fig47_small.toml"),
             out("runs/ensemble"),
             opt("--max-batch", default=None, metavar="N|auto",
                 help="at most N members a batch; auto: the largest that fits the device "
                      "(default: one batch per static structure, checked to fit)"),
             opt("--fresh", action="store_true", help="start over (default: resume)"),
             opt("--members-of", default=None, metavar="h/H|auto",
                 help="run only the members i with i %% H == h (process h of H, each with its "
                      "own --out); auto: jax.distributed's process index and count"),
             opt("--merge", nargs="+", default=None, metavar="DIR",
                 help="combine the finished --out folders of the processes into --out"),
             FORCE, QUIET)),
    Command("calibrate", "fit grid parameters to test targets (linear static, non-linear "
            "static or dynamic path)", "jaxdem.calibrate.cli:cmd_calibrate",
            (opt("config", help="calibration TOML, e.g. configs/calibrate/ss20_pb.toml"),
             out("runs/calibrate"),
             opt("--verify", action="store_true",
                 help="rerun each target's test dynamically at the answer (20-180 s each)"))),
    Command("export-vtk", "a saved material, checkpoint or triaxial result as ParaView files "
            "(.pvd, .vtu)", cmd_export_vtk,
            (opt("file", help="an HDF5 file: material.h5, checkpoint.h5 or results.h5"), out(),
             opt("--material", default=None,
                 help="for a triaxial file: the material it was made from (default: "
                      "material/material.h5 beside it)"),
             opt("--member", type=_count(0), default=None,
                 help="only this ensemble member (default: all, one folder each)"))),
)


def parser(commands=COMMANDS):
    p = argparse.ArgumentParser(prog="jaxdem", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for c in commands:
        sp = sub.add_parser(c.name, help=c.help, description=c.help)
        for o in c.options:
            sp.add_argument(*o.flags, **o.kw)
        sp.set_defaults(command=c)
    return p


def main(argv=None):
    try:
        args = parser().parse_args(argv)
    except SystemExit as exc:             # usage errors: argparse has printed them
        return BAD_INPUT if exc.code else DONE
    from jaxdem.procedures.driver import Interrupted
    from jaxdem.simulate import ConvergenceError, InstabilityError
    from jaxdem.validation import ConfigError
    # the commands with --resume continue with it; the others (study, ensemble) resume by default
    again = ("the same command with --resume" if RESUME in args.command.options
             else "the same command again")
    try:
        return args.command.function()(args)
    except ConfigError as exc:
        _say(f"configuration error: {exc}")
        return BAD_INPUT
    except ConvergenceError as exc:
        _say(f"did not converge: {exc}")
        return NOT_CONVERGED
    except InstabilityError as exc:
        where = []
        if getattr(exc, "path", None):
            where.append(f"the failed state is in {exc.path}")
        if getattr(exc, "checkpoint", None):
            where.append(f"the last good checkpoint is {exc.checkpoint} ({again} continues "
                         "from it; with the same inputs it fails the same way: lower `safety` "
                         "or check the inputs, then add --force)")
        _say(f"unstable: {exc}" + ("; " + "; ".join(where) if where else ""))
        return UNSTABLE
    except Interrupted as exc:
        _say(f"{exc}; {again} continues from it" if exc.path else f"{exc}")
        return INTERRUPTED
    except KeyboardInterrupt:
        _say(f"interrupted; the last checkpoint in {args.out} (if any) is kept: {again} "
             "continues from it")
        return INTERRUPTED
    except OSError as exc:
        _say(f"could not write an output: {exc}; every file is written atomically, so those "
             f"already in {args.out} (the last good checkpoint among them) are whole")
        return WRITE_FAILED


if __name__ == "__main__":
    sys.exit(main())
