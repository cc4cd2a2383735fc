"""The `calibrate` subcommand: `jaxdem calibrate CONFIG --out DIR [--verify]`.

Its entry (name, arguments) is in the COMMANDS table of jaxdem/cli.py; cmd_calibrate returns
the exit code (0 done) and raises jaxdem.validation.ConfigError for bad input (main maps it
to 2).
"""
from __future__ import annotations

import os
import sys


def cmd_calibrate(args):
    from jaxdem.calibrate.run import load_calibration_config, run_calibration
    cfg = load_calibration_config(args.config)
    say = lambda m: print(f"jaxdem: {m}", file=sys.stderr, flush=True)
    s = run_calibration(cfg, args.out, verify=getattr(args, "verify", False), progress=say)
    print()
    for k, v in s["answer"].items():
        print(f"  {k:28s} {v:.6g}   (start {s['start'][k]:.6g})")
    for r in s["targets"]:
        print(f"  {r['test'] + '.' + r['output']:28s} {r['value']:.6g}   target {r['target']:.6g}"
              f"   residual {100 * r['rel_residual']:+.2e} %")
    ident = s["identifiability"]
    print(f"  {'loss':28s} {s['loss']:.3e}   ({s['iterations']} iterations, "
          f"{s['value_and_grad_calls']} value-and-grad calls, {s['stop']})")
    print(f"  {'singular values':28s} {', '.join(f'{x:.3g}' for x in ident['singular_values'])}"
          f"   (condition {ident['condition_number']:.3g})")
    if ident["undetermined_parameters"]:
        print(f"  undetermined by the targets: {', '.join(ident['undetermined_parameters'])}")
    for pair in ident["pairs"]:
        print(f"  {' / '.join(pair['targets']):28s} gradient directions {pair['angle_deg']:.2f} deg "
              f"apart; ratio {pair['model_ratio']:.4g} (target {pair['target_ratio']:.4g}), "
              f"its sensitivity |d log ratio / d log p| {pair['ratio_elasticity_norm']:.3g}")
    print(f"  {'cost':28s} {s['forward_equivalents']:.0f} forward-equivalents (a value-and-grad "
          f"call = {s['call_cost']['ratio']:.2f} forward calls)")
    if "baseline_nelder_mead" in s:
        b = s["baseline_nelder_mead"]
        print(f"  {'nelder-mead baseline':28s} loss {b['loss']:.3e}, {b['forward_calls']} forward calls")
    for r in s.get("dynamic_verify", []):
        print(f"  {'dynamic ' + r['test'] + '.' + r['output']:28s} {r['dynamic']:.6g}   target "
              f"{r['target']:.6g}   residual {100 * r['rel_residual']:+.2f} %")
    print(f"  wall time {s['wall_s']:.1f} s; wrote {os.path.join(args.out, 'summary.json')}, "
          f"{s['calibrated_grid_toml']}, {s['figure']}")
    return 0
