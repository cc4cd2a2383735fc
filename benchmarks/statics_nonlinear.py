"""The non-linear static grid tests (statics.solve_nonlinear_static) against the dynamic
driver: the `--nonlinear` section of benchmarks/statics.py (it imports nonlinear_section).

* ASM at 5.9, 20 and 40 N per rib (and the config's force where it differs: 12.8 N on
  tx160_beam): dynamic k_t (grid_tests.asm), linear and non-linear static k_t, Newton and
  BiCGSTAB iterations, times. One compiled non-linear solve per grid serves every force: the
  applied forces are a traced input (the system's bodies.applied_force scaled).
* SRT and MAT: the non-linear static value against the dynamic one of the linear section.
* Cost: value and gradient wrt every named parameter (lax.custom_root's implicit adjoint) as a
  ratio to one solve, best of `repeats` warm calls, SRT and ASM.
* Gradients: the ASM implicit gradient on ss20_pb against central differences of the static
  model (step 1e-4 p); the static implicit gradient against central differences of the
  dynamic driver at a 1 % step (SRT ss20_pb: every parameter; ASM ss20_pb: E*, R_m).
"""
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp

from bench_common import ROOT, cached as _cached, central_difference, read_cached as _read
from jaxdem import statics as S
from jaxdem.grid import generate_grid_set
from jaxdem.procedures.grid_tests import static as GS
from jaxdem.procedures import grid_tests as GT
from jaxdem.simulate import free_compiled_if_crowded

GRIDS = ("ss20_beam", "ss20_pb", "tx160_beam")
FORCES = (5.9, 20.0, 40.0)
KEY = {"srt": "force_at_1pct_N", "mat": "effective_modulus_Pa", "asm": "stiffness_Nm_per_deg"}


def _path(name):
    return os.path.join(ROOT, "configs", "grids", name + ".toml")


def _best(fn, args, repeats):
    out = jax.block_until_ready(fn(*args))          # compile
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best, out


def _asm_scaled(st):
    """jit (values, c) -> (k_t, NonlinearStaticSolution) at c times the config's rib force."""
    a = st.asm

    def run(values, c):
        sysm = st.system_for(values)
        b = sysm.bodies
        sysm = sysm.replace(bodies=b.replace(applied_force=c * b.applied_force))
        sol = S.solve_nonlinear_static(st.scene, sysm, st.free, st.prescribed, None, st.tol,
                                       st.load_steps, st.substeps)
        theta = jnp.degrees(jnp.arctan(sol.q[a["right"], 1] / a["r"]))
        return c * a["moment"] / theta, sol
    return jax.jit(run)


def asm_forces(log, cache=None, grids=GRIDS):
    """One row per grid and force; each row is kept in `cache` as it is measured (key
    asm:<grid>:<force>). Non-linear time: one call after an ahead-of-time compilation (its
    time `t_first`)."""
    rows = []
    for name in grids:
        grid_cfg, tcfg = GT.load_test_setup(_path(name), "asm")
        forces = sorted(set(FORCES) | {tcfg.asm_force})
        todo = [f for f in forces if _read(cache, f"asm:{name}:{f:g}") is None]
        if todo:
            grid = generate_grid_set(grid_cfg)
            st = GS.StaticGridTest(grid, "asm", tcfg, nonlinear=True)
            lin = GS.StaticGridTest(grid, "asm", tcfg)
            k_lin = float(jax.jit(lin)(lin.values0)["stiffness_Nm_per_deg"])
            t = time.perf_counter()
            fn = _asm_scaled(st).lower(st.values0, jnp.asarray(1.0)).compile()
            t_first = time.perf_counter() - t
        for force in forces:
            def measure():
                c = jnp.asarray(force / tcfg.asm_force)
                t = time.perf_counter()
                k_nl, sol = jax.block_until_ready(fn(st.values0, c))
                t_nl = time.perf_counter() - t
                t = time.perf_counter()
                dyn, _ = GT.asm(grid, tcfg, force=force)
                t_dyn = time.perf_counter() - t
                return dict(name=name, force=force, dynamic=dyn["stiffness_Nm_per_deg"],
                            rotation=dyn["rotation_deg"], linear=k_lin, nonlinear=float(k_nl),
                            newton=int(sol.iterations), krylov=int(sol.krylov_iterations),
                            residual=float(sol.residual), converged=bool(sol.converged),
                            t_nl=t_nl, t_first=t_first, t_dyn=t_dyn, n_free=len(st.free))
            r = _cached(cache, f"asm:{name}:{force:g}", measure)
            rows.append(r)
            log(f"asm {name} {force:g} N: dynamic {r['dynamic']:.6g} linear {r['linear']:.6g} "
                f"non-linear {r['nonlinear']:.6g} ({100 * (r['nonlinear'] / r['dynamic'] - 1):+.3f} %)"
                f", {r['newton']} Newton / {r['krylov']} BiCGSTAB, {r['t_nl']:.3g} s, dyn "
                f"{r['t_dyn']:.1f} s")
        free_compiled_if_crowded()
    return rows


def _fmt(t, spec=".3g"):
    return "-" if t is None else format(t, spec)



def srt_mat(rows_lin, log):
    out = []
    for r in rows_lin:
        # MAT on tx160_beam (15786 free dofs) is left out: its non-linear solve is the
        # longest of all and the strain is 1 %, where the linear MAT already holds
        if r["test"] not in ("srt", "mat") or (r["test"] == "mat" and r["name"] == "tx160_beam"):
            continue
        grid_cfg, tcfg = GT.load_test_setup(_path(r["name"]), r["test"])
        st = GS.StaticGridTest(generate_grid_set(grid_cfg), r["test"], tcfg, nonlinear=True)
        t = time.perf_counter()
        val = jax.block_until_ready(jax.jit(st)(st.values0))
        t_first = time.perf_counter() - t
        newton, krylov = st.iterations()
        out.append(dict(name=r["name"], test=r["test"], key=r["key"], dynamic=r["dynamic"],
                        linear=r["static"], nonlinear=float(val[r["key"]]),
                        residual=float(val["residual"]), newton=newton, krylov=krylov,
                        t_first=t_first))
        o = out[-1]
        log(f"{o['test']} {o['name']}: non-linear {o['nonlinear']:.6g} "
            f"({100 * (o['nonlinear'] / o['dynamic'] - 1):+.3f} % of dynamic), {newton} Newton")
        free_compiled_if_crowded()
    return out


def cost(repeats, log, cases=(("srt", GRIDS), ("asm", ("ss20_beam",))), cache=None):
    out = []
    for test, grids in cases:
        for name in grids:
            row = _read(cache, f"cost:{test}:{name}")
            if row is not None:
                out.append(row)
                continue
            grid_cfg, tcfg = GT.load_test_setup(_path(name), test)
            grid = generate_grid_set(grid_cfg)
            row = dict(name=name, test=test)
            for kind in ("linear", "nonlinear"):
                st = GS.StaticGridTest(grid, test, tcfg, nonlinear=kind == "nonlinear")
                t_solve, _ = _best(jax.jit(st), (st.values0,), repeats)
                t_grad, (val, grad) = _best(st.value_and_grad(KEY[test]), (st.values0,), repeats)
                row[kind] = dict(solve=t_solve, grad=t_grad, value=float(val),
                                 gradient={k: float(v) for k, v in grad.items()})
            row["repeats"] = repeats
            out.append(_cached(cache, f"cost:{test}:{name}", lambda: row))
            log(f"cost {test} {name}: linear {row['linear']['grad'] / row['linear']['solve']:.2f}x "
                f"non-linear {row['nonlinear']['grad'] / row['nonlinear']['solve']:.2f}x "
                f"(solve {row['nonlinear']['solve']:.3g} s)")
            free_compiled_if_crowded()
    return out


def static_fd(cost_rows, log, name="ss20_beam", test="asm", rel=1e-4):
    """Non-linear implicit gradient against central differences of the same static model;
    error on the log-sensitivity scale (as tests/test_statics.py)."""
    row = next(r for r in cost_rows if r["name"] == name and r["test"] == test)
    grid_cfg, tcfg = GT.load_test_setup(_path(name), test)
    st = GS.StaticGridTest(generate_grid_set(grid_cfg), test, tcfg, nonlinear=True, tol=1e-12)
    fn = jax.jit(lambda v: st(v)[KEY[test]])
    value = row["nonlinear"]["value"]
    out = {}
    for k, p in st.values0.items():
        fd = central_difference(fn, st.values0, k, rel)
        g = row["nonlinear"]["gradient"][k]
        out[k] = dict(implicit=g, fd=fd, err=abs(g - fd) / max(abs(fd), abs(value) / abs(float(p))))
        log(f"static fd {test} {name} {k}: implicit {g:.6g} fd {fd:.6g} err {out[k]['err']:.1e}")
    return out


def _dynamic(name, test, values):
    grid_cfg, tcfg = GT.load_test_setup(_path(name), test)
    grid = generate_grid_set(dataclasses.replace(grid_cfg, **values))
    out, _ = GT.RUNNERS[test](grid, tcfg)
    return out[KEY[test]]


def dynamic_fd(cost_rows, log, cases=(("srt", None), ("asm", ("emod", "pb_rad_mid"))),
               name="ss20_pb", rel=0.01, cache=None):
    """The static implicit gradients (linear and non-linear) against central differences of
    the dynamic driver at a parameter step `rel` (grid regenerated with the changed value)."""
    out = []
    for test, params in cases:
        row = next(r for r in cost_rows if r["name"] == name and r["test"] == test)
        grid_cfg, _ = GT.load_test_setup(_path(name), test)
        values0 = {k: float(v) for k, v in GT.grid_param_values(generate_grid_set(grid_cfg)).items()}
        for k in (params or values0):
            def measure():
                p = values0[k]
                t = time.perf_counter()
                fp = _dynamic(name, test, {k: p * (1 + rel)})
                fm = _dynamic(name, test, {k: p * (1 - rel)})
                fd = (fp - fm) / (2 * rel * p)
                return dict(test=test, name=name, param=k, fd=fd,
                            linear=row["linear"]["gradient"][k],
                            nonlinear=row["nonlinear"]["gradient"][k],
                            t=time.perf_counter() - t)
            key = f"dfd:{test}:{name}:{k}" + ("" if rel == 0.01 else f":{rel:g}")
            out.append(dict(_cached(cache, key, measure), rel=rel))
            o = out[-1]
            log(f"dynamic fd ({rel:g}) {test} {name} {k}: fd {o['fd']:.6g} non-linear {o['nonlinear']:.6g} "
                f"({100 * (o['nonlinear'] / o['fd'] - 1):+.3f} %) linear {o['linear']:.6g} "
                f"({100 * (o['linear'] / o['fd'] - 1):+.3f} %), {o['t']:.0f} s")
            free_compiled_if_crowded()
    return out


def fixed_dt_fd(params, log, name="ss20_pb", test="srt", rel=1e-4):
    """Central differences (step rel p) of the differentiable dynamic path
    (procedures/grid_tests/dynamic.py DynamicGridTest: viscous damping, dt fixed at the config's
    parameters), which has no timestep that moves with the stiffness."""
    from jaxdem.procedures.grid_tests.dynamic import DynamicGridTest
    grid_cfg, tcfg = GT.load_test_setup(_path(name), test)
    dt = DynamicGridTest(generate_grid_set(grid_cfg), test, tcfg)
    fn = jax.jit(lambda v: dt(v)[KEY[test]])
    out = {}
    for k in params:
        out[k] = central_difference(fn, dt.values0, k, rel)
        log(f"fixed-dt dynamic fd {test} {name} {k}: {out[k]:.6g}")
    free_compiled_if_crowded()
    return dict(rel=rel, steps=int(dt.n_steps), dt=float(dt.dt), fd=out)


def step_dependence(dfd, cost_rows, log, cache=None, params=("emod", "krat", "pb_rmul_join"),
                    rels=(0.05, 0.1)):
    """Report lines: the driver's central difference at larger steps and the fixed-dt
    dynamic path's, beside the 1 % rows `dfd` and the static gradient, for parameters
    the force hardly depends on (and emod as the control)."""
    wide = {rel: {o["param"]: o for o in dynamic_fd(cost_rows, log, (("srt", params),),
                                                   rel=rel, cache=cache)} for rel in rels}
    fixed = _cached(cache, "fixed_dt_fd:srt:ss20_pb", lambda: fixed_dt_fd(params, log))
    one = {o["param"]: o for o in dfd}
    grid_cfg, _ = GT.load_test_setup(_path("ss20_pb"), "srt")
    values0 = GT.grid_param_values(generate_grid_set(grid_cfg))
    force = next(r for r in cost_rows if r["name"] == "ss20_pb" and r["test"] == "srt")["nonlinear"]["value"]
    rels_all = (0.01,) + tuple(rels)
    lines = ["", "The same for the parameters the force hardly depends on (emod as the control): "
             "the driver's central difference at steps of "
             + ", ".join(f"{100 * r:g} %" for r in rels_all) + " (its timestep follows the "
             "stiffness, so the step count to 1 % strain moves with the parameter), and a "
             f"central difference (step {fixed['rel']:g} p) of the fixed-dt dynamic path "
             f"(DynamicGridTest, viscous, {fixed['steps']} steps at dt = {fixed['dt']:.4g} s). "
             "rel. = non-linear static / that - 1.", "",
             "| parameter | elasticity | " + " | ".join(f"driver FD {100 * r:g} % | rel." for r in rels_all)
             + " | fixed-dt FD | rel. | non-linear static |",
             "|---|---:|" + "---:|---:|" * (len(rels_all) + 1) + "---:|"]
    for k in params:
        if k not in one:
            continue
        g = one[k]["nonlinear"]
        row = [one[k]] + [wide[r][k] for r in rels]
        cells = " | ".join(f"{o['fd']:.6g} | {100 * (g / o['fd'] - 1):+.2f} %" for o in row)
        f = fixed["fd"][k]
        el = g * float(values0[k]) / force
        lines.append(f"| {k} | {el:+.4f} | {cells} | {f:.6g} | {100 * (g / f - 1):+.2f} % | {g:.6g} |")
    return lines


def nonlinear_section(rows_lin, repeats, quick=False, cache=None, parts=None):
    """The report lines; cache: a JSON file of measured parts (see _cached); parts: the
    parts to measure (asm, srt_mat, cost, static_fd, dynamic_fd, dfd_steps; None: all), the
    others are
    read from the cache or left out."""
    def log(msg):
        print(msg, flush=True)

    def part(key, compute, default):
        if parts is not None and key not in parts:
            data = {}
            if cache and os.path.exists(cache):
                with open(cache) as fh:
                    data = json.load(fh)
            return data.get(key, default)
        return _cached(cache, key, compute)

    lines = ["## Non-linear statics", "",
             "statics.solve_nonlinear_static: the incremental bond kernel stepped from rest to "
             f"the total displacement in {S.DEFAULT_SUBSTEPS} midpoint sub-increments "
             "(internal_force), Newton-Krylov (Jacobi-preconditioned BiCGSTAB on the tangent "
             f"from jax.linearize), one load step, tolerance {S.DEFAULT_NL_TOL:g} on |R| / |b| "
             "(b the linear right-hand side); gradients by lax.custom_root (one adjoint BiCGSTAB "
             "solve with J^T). Times: warm calls, compilation excluded ('first call' / ahead-of-time "
             "compile time separately). Parts of this section may come from `--nl-only --cache` "
             "runs made alongside the linear section on the same shared machine (the header's "
             "load average is this script's own run); a part not measured is left out."]
    asm = [] if quick else (asm_forces(log, cache) if parts is None or "asm" in parts else
                            [r for r in (_read(cache, f"asm:{g}:{f:g}") for g in GRIDS
                                         for f in (5.9, 12.8, 20.0, 40.0)) if r])
    if asm:
        lines += ["", "ASM k_t (N m/deg) at each rib force: dynamic (grid_tests.asm, to its "
                  "equilibrium ratio), linear static, non-linear static.", "",
                  "| grid | F (N) | dynamic rotation (deg) | dynamic k_t | linear | rel. | non-linear "
                  "| rel. | Newton it. | BiCGSTAB it. | residual | non-linear solve (s) | "
                  "first call (s) | dynamic run (s) |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in asm:
            lines.append(f"| {r['name']} | {r['force']:g} | {_fmt(r['rotation'], '.3f')} | {r['dynamic']:.5g} | "
                         f"{r['linear']:.5g} | {100 * (r['linear'] / r['dynamic'] - 1):+.2f} % | "
                         f"{r['nonlinear']:.5g} | {100 * (r['nonlinear'] / r['dynamic'] - 1):+.3f} % | "
                         f"{r['newton']} | {r['krylov']} | {_fmt(r['residual'], '.1e')} | {r['t_nl']:.3g} | "
                         f"{_fmt(r['t_first'])} | {r['t_dyn']:.1f} |")
    sm = part("srt_mat", lambda: srt_mat(rows_lin, log), []) if rows_lin else []
    cost_cases = (("srt", ("ss20_pb", "ss20_beam", "tx160_beam")), ("asm", ("ss20_beam",)))
    if parts is None or "cost" in parts:
        cr = cost(repeats, log, cost_cases, cache)
    else:
        cr = [r for r in (_read(cache, f"cost:{t}:{g}") for t, gs in cost_cases
                          for g in gs) if r]
    if not sm and rows_lin:
        # the SRT values of the cost runs (same solves) when srt_mat was not measured
        dyn = {(r["test"], r["name"]): r for r in rows_lin}
        sm = [dict(name=r["name"], test="srt", key=KEY["srt"], dynamic=dyn["srt", r["name"]]["dynamic"],
                   linear=r["linear"]["value"], nonlinear=r["nonlinear"]["value"], residual=None,
                   newton=None, krylov=None, t_first=None)
              for r in cr if r["test"] == "srt" and ("srt", r["name"]) in dyn]
    lines += ["", "SRT (F at 1 %, N) and MAT (E_eff, MPa): the dynamic value of the table above, "
              "linear and non-linear static.", "",
              "| test | grid | dynamic | linear | rel. | non-linear | rel. | Newton it. | "
              "BiCGSTAB it. | residual | first call (s) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for o in sm:
        sc = 1e-6 if o["test"] == "mat" else 1.0
        lines.append(f"| {o['test'].upper()} | {o['name']} | {o['dynamic'] * sc:.6g} | "
                     f"{o['linear'] * sc:.6g} | {100 * (o['linear'] / o['dynamic'] - 1):+.3f} % | "
                     f"{o['nonlinear'] * sc:.6g} | {100 * (o['nonlinear'] / o['dynamic'] - 1):+.3f} % | "
                     f"{_fmt(o['newton'], 'd')} | {_fmt(o['krylov'], 'd')} | "
                     f"{_fmt(o['residual'], '.1e')} | {_fmt(o['t_first'])} |")
    reps = sorted({r.get("repeats", repeats) for r in cr}) or [repeats]
    lines += ["", f"Value and gradient wrt every named parameter, as a ratio to one solve of the "
              f"same kind (best of {'/'.join(map(str, reps))} warm calls each). The two are separately "
              "compiled programs: the timed solve returns every output of the test and the "
              "solve's diagnostics, the value-and-gradient program one output, so a ratio "
              "below 1 is possible.", "",
              "| test | grid | linear solve (s) | linear value+grad / solve | non-linear solve (s) | "
              "non-linear value+grad / solve |", "|---|---|---:|---:|---:|---:|"]
    for r in cr:
        li, nl = r["linear"], r["nonlinear"]
        lines.append(f"| {r['test'].upper()} | {r['name']} | {li['solve']:.3g} | "
                     f"{li['grad'] / li['solve']:.2f} | {nl['solve']:.3g} | "
                     f"{nl['grad'] / nl['solve']:.2f} |")
    sfd = {} if quick or not cr else part("static_fd", lambda: static_fd(cr, log), {})
    if sfd:
        lines += ["", "Non-linear ASM (ss20_beam, 5.9 N) implicit gradient against central "
                  "differences of the same static model (step 1e-4 p, tolerance 1e-12); error "
                  "|g - fd| / max(|fd|, |k_t| / p).", "",
                  "| parameter | implicit | central difference | error |", "|---|---:|---:|---:|"]
        for k, o in sfd.items():
            lines.append(f"| {k} | {o['implicit']:.8g} | {o['fd']:.8g} | {o['err']:.1e} |")
    srt_params = ("emod", "pb_rad_mid", "krat", "pb_rad_node", "pb_rmul_join")
    if parts is None or "dynamic_fd" in parts:
        dfd = dynamic_fd(cr, log, (("srt", srt_params),), cache=cache) if cr else []
    else:
        dfd = [r for r in (_read(cache, f"dfd:srt:ss20_pb:{k}") for k in srt_params) if r]
    lines += ["", "Static implicit gradient against central differences of the dynamic driver "
              "(grid_tests.srt / asm on the regenerated grid, parameter p (1 +- 1 %)), ss20_pb.", "",
              "| test | parameter | dynamic FD | non-linear static | rel. | linear static | rel. | "
              "dynamic runs (s) |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for o in dfd:
        lines.append(f"| {o['test'].upper()} {KEY[o['test']]} | {o['param']} | {o['fd']:.6g} | "
                     f"{o['nonlinear']:.6g} | {100 * (o['nonlinear'] / o['fd'] - 1):+.3f} % | "
                     f"{o['linear']:.6g} | {100 * (o['linear'] / o['fd'] - 1):+.3f} % | {o['t']:.0f} |")
    if dfd and (parts is None or "dfd_steps" in parts
                or _read(cache, "fixed_dt_fd:srt:ss20_pb") is not None):
        lines += step_dependence(dfd, cr, log, cache)
    return lines
