"""Derivatives of the resilient modulus with respect to the grain Young's modulus and
friction coefficient, through the differentiable load-unload cycle, against central
differences; and what they cost.

    python benchmarks/triaxial_grad.py [--material PATH] [--skin 2.5e-3] [--rate auto|R]
        [--damping frame|viscous|dashpot] [--zeta 0.3] [--segment 64] [--single]
        [--variants damping:zeta:rate,...]

The specimen: a genesis material of ~300 grains (uniform 8-11 mm in a 60 x 60 x 90 mm box
at 200 kPa; made by this script into a temporary folder unless --material names a saved
one, whose genesis fingerprint is then compared with this script's MATERIAL settings),
seated at 200 kPa with the forward pipeline, then copied into the differentiable scene
(jaxdem.procedures.triaxial.grad: fixed timestep, fixed lists with a wide skin). The cycle:
re-seating, then 0.5 % axial strain and back, lateral walls under servo.

1. Rate table (forward only): MR at 1, 0.5, 0.25, 0.125 /s for the frame-relative viscous
   damping (the default: grains damped on their velocity relative to the affine
   deformation of the box) and for plain viscous damping (absolute velocity), each at the
   chosen damping ratio (--zeta), and the frame form also at zeta 0.03 and 0.01, with the
   change per halving of the rate.
2. At the chosen rate (--rate auto: the fastest rate of the table whose MR, for the chosen
   damping and ratio, is within 2 % of the MR at half that rate; the slowest if none):
   dMR/dE and dMR/dmu by jvp (forward mode) and grad (reverse mode, nested checkpointing)
   and by central differences at relative steps 1e-2 .. 1e-6, with the contacts that
   open/close or slip differently between the +-h runs; the elasticities x/MR dMR/dx.
3. Cost: wall times of the forward run, the jvp, the grad; the compiled programs'
   temporary memory (XLA memory analysis) and the process peak RSS (--single adds reverse
   mode with one checkpoint per step, for the memory comparison).
4. Variants (--variants): other damping ratios / rates, jvp against FD at h = 1e-6.

Writes benchmarks/results/triaxial_grad.md.
"""
import argparse
import json
import os
import resource
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import run_header, run_meta, write_report  # noqa: E402
from jaxdem.io import fingerprint as FP  # noqa: E402
from jaxdem.procedures import genesis as G  # noqa: E402
from jaxdem.procedures import triaxial as T  # noqa: E402
from jaxdem.procedures.triaxial import grad as TG  # noqa: E402

MATERIAL = dict(name="grad300", grains=dict(fric=0.4, damping=0.7),
                grading=dict(kind="uniform", d_lo=0.008, d_hi=0.011),
                vessel=dict(kind="polyaxial", size=[0.06, 0.06, 0.09], emod=5e8),
                packing=dict(seed=3, pressure=2e5, cloud_porosity=0.58, n_lim=60000,
                             check_every=250))
STEPS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
RATES = (1.0, 0.5, 0.25, 0.125)
ZETA = 0.3               # damping ratio of the differentiable copy
QUASI_STATIC = 0.02      # the forward test's own rate check: < 2 % change per halving


def timed(fn, *args, repeat=3):
    """(result, best wall time of `repeat` calls) of a compiled function."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return out, best


def compiled(fn, *args):
    """(compiled executable, compile time, temporary bytes from XLA's memory analysis or None)."""
    t = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    dt = time.perf_counter() - t
    try:
        mem = exe.memory_analysis()
        temp = None if mem is None else int(mem.temp_size_in_bytes)
    except Exception:       # not every backend reports it
        temp = None
    return exe, dt, temp


def material_origin(path):
    """How the material at `path` relates to MATERIAL: its genesis fingerprint's config
    compared with the one run_genesis would record for MATERIAL (summary.json beside it)."""
    summ = os.path.join(os.path.dirname(path), "summary.json")
    if not os.path.exists(summ):
        return f"read from {path} (--material; no summary.json beside it to compare with this script's MATERIAL)"
    with open(summ) as fh:
        saved = FP.read(json.load(fh))
    now = G.material_fingerprint(G.material_from_dict(MATERIAL, base_dir="."))
    diffs = [d for d in FP.compare(saved, now) if d.startswith("config")]
    if not diffs:
        return (f"read from {path} (--material): made by an earlier run_genesis call whose genesis "
                "fingerprint config equals this script's MATERIAL settings")
    return f"read from {path} (--material); its genesis config differs from MATERIAL in: " + "; ".join(diffs)


def mib(b):
    return "n/a" if b is None else f"{b / 2**20:.1f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--material", default=None)
    ap.add_argument("--skin", type=float, default=2.5e-3)
    ap.add_argument("--rate", default="auto")
    ap.add_argument("--damping", default="frame", choices=TG.DAMPINGS)
    ap.add_argument("--zeta", type=float, default=ZETA)
    ap.add_argument("--segment", type=int, default=64)
    ap.add_argument("--variants", default="frame:0.1:0.5,frame:0.03:0.25,frame:0.01:0.5",
                    help="damping:zeta:rate,... cycles checked by jvp against FD at h = 1e-6 ('' for none)")
    ap.add_argument("--single", action="store_true",
                    help="also reverse mode with one checkpoint per step (memory comparison)")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]

    path = args.material
    t = time.perf_counter()
    if path is None or not os.path.exists(path):
        out_dir = os.path.dirname(path) if path else tempfile.mkdtemp(prefix="triaxial_grad_")
        G.run_genesis(G.material_from_dict(MATERIAL, base_dir="."), out_dir, progress=False)
        path = os.path.join(out_dir, "material.h5")
        origin = f"made by this script (run_genesis with MATERIAL) in {time.perf_counter() - t:.0f} s"
    else:
        origin = material_origin(path)
    scene, system, _, _ = G.load_material(path)
    scene = T.scene_for_test(scene, False)
    base_cfg = dict(confinement=2e5, cycle_strain=5e-3, n_seat=300, segment=args.segment,
                    lateral="servo")
    t = time.perf_counter()
    seated, n_seated = TG.seat_forward(scene, system, base_cfg["confinement"], RATES[0])
    t_seat = time.perf_counter() - t
    specimens = {}

    def specimen(damping, zeta):
        if (damping, zeta) not in specimens:
            specimens[damping, zeta] = TG.differentiable_specimen(
                scene, seated, args.skin, TG.GradCycleConfig(damping=damping, zeta=zeta, **base_cfg))
        return specimens[damping, zeta]

    sc, s = specimen(args.damping, args.zeta)
    n_grains, n_slots = int(s.bodies.n), int(s.pairs[TG.grain_contact(sc).name].idx.shape[-1])
    e0, mu0 = float(s.bodies.young[0]), float(s.params[TG.grain_contact(sc).name].fric)
    v0 = {"emod": jnp.asarray(e0), "fric": jnp.asarray(mu0)}
    unit = lambda e, m: {"emod": jnp.asarray(e), "fric": jnp.asarray(m)}

    # 1. rate table, forward only
    table = []
    kinds = [(args.damping, args.zeta), ("frame", args.zeta), ("viscous", args.zeta),
             ("frame", 0.03), ("frame", 0.01)]
    for damping, zeta in dict.fromkeys(kinds):
        dsc, ds = specimen(damping, zeta)
        prev = None
        for rate in RATES:
            cfg = TG.GradCycleConfig(damping=damping, zeta=zeta, strain_rate=rate, **base_cfg)
            t = time.perf_counter()
            o = jax.block_until_ready(jax.jit(TG.make_cycle(dsc, ds, cfg))(v0, ds))
            mr = float(o["mr"])
            table.append(dict(damping=damping, zeta=zeta, rate=rate, mr=mr, q_peak=float(o["q_peak"]),
                              eps_rec=float(o["eps_recoverable"]), guard=bool(o["guard_ok"]),
                              disp=float(o["max_displacement"]), steps=int(o["n_steps"]),
                              sat=int(o["servo_saturated"]), s=time.perf_counter() - t,
                              change=None if prev is None else mr / prev - 1.0))
            prev = mr
            print(table[-1], flush=True)
    mine = [r for r in table if (r["damping"], r["zeta"]) == (args.damping, args.zeta)]
    if args.rate == "auto":
        rate = mine[-1]["rate"]
        for a, b in zip(mine, mine[1:]):
            if abs(b["change"]) < QUASI_STATIC:
                rate = a["rate"]
                break
        rate_note = (f"--rate auto: the fastest rate whose MR is within {QUASI_STATIC:.0%} of the "
                     "MR at half that rate" if any(abs(r["change"] or 1) < QUASI_STATIC for r in mine)
                     else f"--rate auto: no halving changed MR by less than {QUASI_STATIC:.0%}; the slowest rate")
    else:
        rate, rate_note = float(args.rate), "--rate given"
    cfg = TG.GradCycleConfig(damping=args.damping, zeta=args.zeta, strain_rate=rate, **base_cfg)

    # 2. the chosen case: AD and FD
    cyc = TG.make_cycle(sc, s, cfg)
    ev = TG.make_cycle(sc, s, cfg, events=True)
    fwd, c_fwd, m_fwd = compiled(cyc, v0, s)
    base, t_fwd = timed(fwd, v0, s)
    evx, c_ev, _ = compiled(ev, v0, s)
    base_ev = evx(v0, s)
    changes = TG.contact_changes(base_ev, int(base_ev["n_load"]))

    def jvp(v, tan, sys_):
        return jax.jvp(lambda x: TG.scalar_outputs(cyc(x, sys_)), (v,), (tan,))[1]
    jx, c_jvp, m_jvp = compiled(jvp, v0, v0, s)
    tan_e, t_jvp = timed(jx, v0, unit(1.0, 0.0), s, repeat=1)
    tan_mu, _ = timed(jx, v0, unit(0.0, 1.0), s, repeat=1)

    gx, c_grad, m_grad = compiled(jax.grad(lambda v, sys_: cyc(v, sys_)["mr"]), v0, s)
    g, t_grad = timed(gx, v0, s, repeat=1)
    if args.single:
        cyc1 = TG.make_cycle(sc, s, TG.GradCycleConfig(**{**cfg.__dict__, "segment": 0}))
        g1x, c_grad1, m_grad1 = compiled(jax.grad(lambda v, sys_: cyc1(v, sys_)["mr"]), v0, s)
        g1, t_grad1 = timed(g1x, v0, s, repeat=1)

    rows = []
    for name, x0, d in (("emod", e0, float(tan_e["mr"])), ("fric", mu0, float(tan_mu["mr"]))):
        for hr in STEPS:
            vp, vm = dict(v0), dict(v0)
            vp[name], vm[name] = jnp.asarray(x0 * (1 + hr)), jnp.asarray(x0 * (1 - hr))
            op, om = evx(vp, s), evx(vm, s)
            fd = (float(op["mr"]) - float(om["mr"])) / (2 * hr * x0)
            rows.append((name, hr, fd, fd / d - 1.0, TG.compare_events(op, om),
                         bool(op["guard_ok"]) and bool(om["guard_ok"]),
                         int(op["servo_saturated"]) + int(om["servo_saturated"])))
            print(rows[-1][:4], flush=True)
    # variants: other damping ratios / rates, jvp against FD at h = 1e-6
    variants = []
    for item in filter(None, args.variants.split(",")):
        vd, vz, vr = item.split(":")
        vz, vr = float(vz), float(vr)
        vsc, vs = specimen(vd, vz)
        vcyc = TG.make_cycle(vsc, vs, TG.GradCycleConfig(damping=vd, zeta=vz, strain_rate=vr, **base_cfg),
                             events=True)
        vx = jax.jit(lambda v, t, sys_, vcyc=vcyc: jax.jvp(lambda x: vcyc(x, sys_), (v,), (t,)))
        vb, vte = vx(v0, unit(1.0, 0.0), vs)
        _, vtm = vx(v0, unit(0.0, 1.0), vs)
        fds = []
        for name, x0, d in (("emod", e0, float(vte["mr"])), ("fric", mu0, float(vtm["mr"]))):
            vp, vm = dict(v0), dict(v0)
            vp[name], vm[name] = jnp.asarray(x0 * (1 + 1e-6)), jnp.asarray(x0 * (1 - 1e-6))
            op, om = vx(vp, unit(0.0, 0.0), vs)[0], vx(vm, unit(0.0, 0.0), vs)[0]
            fd = (float(op["mr"]) - float(om["mr"])) / (2e-6 * x0)
            fds.append((fd / d - 1.0, TG.compare_events(op, om)))
        variants.append((vd, vz, vr, vb, float(vte["mr"]), float(vtm["mr"]), fds))
        print(variants[-1][:3], fds, flush=True)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    meta = run_meta(t0, load0)
    f = lambda x: f"{x:.6g}"
    mr0 = float(base["mr"])
    kind = {"frame": "every grain, on its velocity relative to the affine deformation of the box "
                     "(-c (v - v_frame(x)), v_frame from the wall velocities and box lengths)",
            "viscous": "every grain, on its absolute velocity (-c v)",
            "dashpot": "the hill law's contact dashpot on each contact's relative velocity, alpha_h"}
    lines = [
        "# Derivatives of the resilient modulus through the differentiable triaxial cycle", "",
        "Generated by `python benchmarks/triaxial_grad.py` "
        f"(--skin {args.skin} --rate {args.rate} --damping {args.damping} --zeta {args.zeta} --segment {args.segment}"
        f"{' --single' if args.single else ''}{' --material ' + args.material if args.material else ''}).", "",
        run_header(meta), "",
        "## Specimen and cycle", "",
        f"- material: {n_grains} grains, uniform 8-11 mm, 60 x 60 x 90 mm polyaxial box, genesis at "
        f"200 kPa, {origin}; seated with the forward pipeline (local damping, rebuilt lists, servo "
        f"speed limit of the {RATES[0]:g} /s test) at P_c = 200 kPa in {n_seated} steps ({t_seat:.0f} s).",
        f"- differentiable copy: {args.damping} damping at ratio {cfg.zeta} ({kind[args.damping]}), "
        f"c = 2 zeta sqrt(m k); fixed dt = {float(s.dt):.4g} s, "
        f"skin {args.skin * 1e3:.2f} mm, {n_slots} pair slots in the fixed list, "
        f"{int(s.wall_near.shape[-1])} near-wall slots.",
        f"- cycle: {cfg.n_seat} re-seating steps at the given properties, then strain-controlled platens at "
        f"{cfg.strain_rate:g} /s ({rate_note}) to {cfg.cycle_strain * 100:.2f} % axial strain and back "
        f"({int(base['n_load'])} loading steps, {int(base['n_steps'])} in all); lateral walls under servo at P_c "
        "(piecewise smooth: the clip at v_lim and the no-contact branch are the only switches; "
        f"servo-steps at a switch during loading: {int(base['servo_saturated'])}).",
        f"- guard_ok (the fixed lists stayed valid every step): {bool(base['guard_ok'])}; largest body "
        f"displacement from the list positions {float(base['max_displacement']) * 1e3:.3f} mm "
        f"(guard limit skin/2 = {args.skin * 500:.3f} mm).",
        f"- nominal E = {e0:.4g} Pa, mu = {mu0:.3g}: MR = {mr0 / 1e6:.2f} MPa (secant peak to zero deviator), "
        f"q_peak = {float(base['q_peak']) / 1e3:.2f} kPa, recoverable strain {float(base['eps_recoverable']):.4e} "
        f"(of {float(base['eps_peak']):.4e}), whole-stage secant {float(base['mr_stage']) / 1e6:.2f} MPa, "
        f"deviator reached zero on the unload: {bool(base['crossed'])}.",
        f"- contacts in the nominal loading: {changes['pairs_touching']} pair slots touch, "
        f"{changes['pairs_open_or_close']} of them open or close during it, {changes['pairs_slipping']} slip "
        "on at least one step.", "",
        "## Rate dependence (forward only, nominal E and mu)", "",
        f"Quasi-static when MR changes by less than {QUASI_STATIC:.0%} per halving of the strain rate "
        "(the forward test's own rate check). Same seated specimen, lists and dt for every row.", "",
        "| damping | zeta | rate (1/s) | steps | MR (MPa) | change from the rate above | q_peak (kPa) | "
        "recoverable strain | guard | max displacement (mm) | servo switch | run incl. compile (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    for r in table:
        ch = "-" if r["change"] is None else f"{r['change'] * 100:+.2f} %"
        lines.append(f"| {r['damping']} | {r['zeta']:g} | {r['rate']:g} | {r['steps']} | {r['mr'] / 1e6:.2f} | {ch} | "
                     f"{r['q_peak'] / 1e3:.2f} | {r['eps_rec']:.4e} | {r['guard']} | {r['disp'] * 1e3:.3f} | "
                     f"{r['sat']} | {r['s']:.0f} |")
    lines += [
        "", f"## Derivatives (AD), {args.damping} damping, zeta {cfg.zeta:g}, at {cfg.strain_rate:g} /s", "",
        "| quantity | d/dE (per Pa) | d/dmu | E/y dy/dE | mu/y dy/dmu |", "|---|---:|---:|---:|---:|"]
    for k in ("mr", "q_peak", "eps_recoverable", "mr_stage"):
        y = float(base[k])
        de, dm = float(tan_e[k]), float(tan_mu[k])
        lines.append(f"| {k} | {de:.6g} | {dm:.6g} | {e0 * de / y:.4f} | {mu0 * dm / y:.4f} |")
    lines += [
        "", f"Reverse mode (grad of MR): dMR/dE = {float(g['emod']):.10g}, dMR/dmu = {float(g['fric']):.10g}; "
        f"relative difference to jvp {float(g['emod']) / float(tan_e['mr']) - 1:.2e} (E), "
        f"{float(g['fric']) / float(tan_mu['mr']) - 1:.2e} (mu)."
        + (f" Single-level checkpointing gives {float(g1['emod']) / float(g['emod']) - 1:.2e} / "
           f"{float(g1['fric']) / float(g['fric']) - 1:.2e} relative to nested." if args.single else ""), "",
        "## AD against central differences", "",
        "FD = (MR(x(1+h)) - MR(x(1-h))) / (2 h x). 'open/close differ': pair slots whose touching steps "
        "differ between the +h and -h runs; 'slip differ': the same for steps at the Coulomb limit; "
        "'wall differ': grain-wall couples with a different number of touching steps (all over the "
        "loading steps). guard: both runs kept valid lists; servo switch: servo-steps at the clip or "
        "without contact, both runs together.", "",
        "| parameter | h (relative) | FD | FD/AD - 1 | open/close differ | slip differ | wall differ | guard | servo switch |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    for name, hr, fd, rel, ch, ok, sat in rows:
        lines.append(f"| {name} | {hr:.0e} | {f(fd)} | {rel:.2e} | {ch['pairs_open_close_differ']} | "
                     f"{ch['pairs_slip_differ']} | {ch['wall_contacts_differ']} | {ok} | {sat} |")
    if variants:
        lines += [
            "", "## Variants (forward mode against FD at h = 1e-6)", "",
            "| damping | zeta | rate (1/s) | MR (MPa) | guard | dMR/dE | dMR/dmu | E/MR dMR/dE | mu/MR dMR/dmu | "
            "FD/AD - 1 (E) | FD/AD - 1 (mu) | open/close + slip differ (E; mu) |",
            "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|"]
        for vd, vz, vr, vb, vde, vdm, fds in variants:
            m = float(vb["mr"])
            lines.append(
                f"| {vd} | {vz:g} | {vr:g} | {m / 1e6:.2f} | {bool(vb['guard_ok'])} | {vde:.6g} | {vdm:.6g} | "
                f"{e0 * vde / m:.4g} | {mu0 * vdm / m:.4g} | {fds[0][0]:.2e} | {fds[1][0]:.2e} | "
                f"{fds[0][1]['pairs_open_close_differ'] + fds[0][1]['pairs_slip_differ']}; "
                f"{fds[1][1]['pairs_open_close_differ'] + fds[1][1]['pairs_slip_differ']} |")
    lines += [
        "", "## Cost", "",
        "| program | compile (s) | run (s) | ratio to forward | XLA temporary memory (MiB) |",
        "|---|---:|---:|---:|---:|",
        f"| forward (MR and pieces) | {c_fwd:.1f} | {t_fwd:.3f} (best of 3) | 1 | {mib(m_fwd)} |",
        f"| forward with contact-event counts | {c_ev:.1f} | - | - | - |",
        f"| jvp (one direction, all outputs) | {c_jvp:.1f} | {t_jvp:.3f} (1 run) | {t_jvp / t_fwd:.2f} | {mib(m_jvp)} |",
        f"| grad, nested checkpointing (segments of {cfg.segment}) | {c_grad:.1f} | {t_grad:.3f} (1 run) | {t_grad / t_fwd:.2f} | {mib(m_grad)} |"]
    if args.single:
        lines.append(f"| grad, one checkpoint per step | {c_grad1:.1f} | {t_grad1:.3f} (1 run) | "
                     f"{t_grad1 / t_fwd:.2f} | {mib(m_grad1)} |")
    lines += [
        "", f"Process peak RSS {peak_rss:.0f} MiB (the whole script: every program above and the "
        "rate table). One grad gives both derivatives; jvp needs one run per parameter. The System is "
        "a jit argument of every program (not a baked constant). Timings on the shared 2-core machine "
        "(see the load averages above).",
    ]
    write_report("triaxial_grad.md", lines)


if __name__ == "__main__":
    main()
