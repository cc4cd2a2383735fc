"""The shipped calibrations (configs/calibrate/*.toml) on the static path: iterations,
value-and-grad calls, wall time, the residual per target and the Nelder-Mead baseline's
forward calls for the same problem and start. Writes benchmarks/results/calibrate.md."""
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench_common import ROOT, run_header, run_meta, write_report  # noqa: E402

CONFIGS = ["ss20_pb.toml", "tx160_beam.toml"]


def main():
    t_start, load_before = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    import jax
    jax.config.update("jax_enable_x64", True)
    from calibrate.run import load_calibration_config, run_calibration
    rows = []
    for name in CONFIGS:
        cfg = load_calibration_config(os.path.join(ROOT, "configs", "calibrate", name))
        with tempfile.TemporaryDirectory() as out:
            s = run_calibration(cfg, out)
        rows.append((name, s))
    meta = run_meta(t_start, load_before)
    lines = ["# Calibration on the static path (calibrate package)", "", run_header(meta), "",
             "L-BFGS (optax direction, host Armijo line search, gtol 1e-8 on the log-scale "
             "variables) from the config's start; Nelder-Mead (scipy) from the same start on "
             "the same loss. Wall times include compilation; the machine was shared.", "",
             "| config | free: start -> answer | iterations | value-and-grad calls | L-BFGS s "
             "| residuals (answer; relative) | singular values (cond.) | Nelder-Mead forward calls | NM loss | NM s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in rows:
        free = "; ".join(f"{k}: {s['start'][k]:.4g} -> {v:.6g}" for k, v in s["answer"].items())
        res = "; ".join(f"{r['test']}.{r['output']} {r['value']:.6g} ({r['rel_residual']:+.1e})"
                        for r in s["targets"])
        idn = s["identifiability"]
        sv = ", ".join(f"{x:.3g}" for x in idn["singular_values"])
        nm = s["baseline_nelder_mead"]
        lines.append(f"| {name} | {free} | {s['iterations']} | {s['value_and_grad_calls']} | "
                     f"{s['optimizer_wall_s']:.1f} | {res} | {sv} ({idn['condition_number']:.3g}) | "
                     f"{nm['forward_calls']} | {nm['loss']:.2e} | {nm['wall_s']:.1f} |")
    lines += ["", "Start residuals: " + "; ".join(
        f"{name}: " + ", ".join(f"{r['test']}.{r['output']} {r['rel_residual']:+.1%}"
                                for r in s["targets_start"]) for name, s in rows)]
    write_report("calibrate.md", lines)


if __name__ == "__main__":
    main()
