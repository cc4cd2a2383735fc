"""What batching buys on this CPU: B members run as one vmapped Simulation against the same B
members run one after another, in the same script run.

    python benchmarks/batch_throughput.py                # B = 1 2 4 8 16, 3000 steps (~8 min)
    python benchmarks/batch_throughput.py --steps 500 --sizes 1 2 4

Members: AG-size specimens (configs/materials/ag.toml grains: D U(14, 20) mm, E 29 GPa,
nu 0.15, density 2650 kg/m3, local damping 0.7, hill contacts; frictionless vessel walls of
E* 500 MPa), each the 500-grain dense packing of benchmarks/data/packing500.npz
(throughput.py's, via gpu_check.ensure_packing) in its six-wall box, compressed axially: the
two z walls move inward at the member's speed. Members differ in that speed (member 0 the
fastest, V_HI; member k: V_HI - (V_HI - V_LO) * vdc(k), vdc the van der Corput sequence
0, 1/2, 1/4, 3/4, ..., so every batch spans the range) and in friction
(`jaxdem.scene.with_params(system, "grain-grain", fric=...)`: FRIC_LO .. FRIC_HI in the same
order), so their neighbour lists need rebuilding at different times. Fixed dt 1e-6 s, skin
2 mm, chunks of 500 steps; the AG precision (float64) unless --precision.

Timed (bench_common.time_run, compilation kept out): for each B, the batch as ONE
`Simulation(scene, stacked members, batched=True)` (B = 1 included: the vmapped step with a
member axis of one) and each of its B members alone, each its own `Simulation(batched=False)`
(the plain step a single specimen runs): `sim.run(steps)` from the same initial state after a
warm-up of 20 steps and a rebuild that compiled everything. The repeats alternate (batch then
members, members then batch, ...) so that load drift on the shared cores hits both; best
repeat of each. Sequential time of B = the sum of its members' best runs. Compile / warm-up
(Simulation setup + warm-up wall, and the XLA compile seconds jax.monitoring reports) are
listed apart. Each batch member's final positions and velocities are compared with the same
member run alone: batching must change no number beyond round-off.

Writes benchmarks/results/batch_throughput.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from bench_common import RESULTS, run_header, run_meta, time_run, write_report  # noqa: E402
import gpu_check  # noqa: E402  (ensure_packing, _compile_events, AG)

SIZES = (1, 2, 4, 8, 16)
STEPS, WARM, REPEATS = 3000, 20, 2
V_HI, V_LO = 1.0, 0.25           # m/s, axial wall speeds (each z wall inward)
FRIC_LO, FRIC_HI = 0.3, 0.5      # grain friction range around AG's 0.4
INTER = "grain-grain"


def vdc(k):
    """The van der Corput sequence in base 2: 0, 1/2, 1/4, 3/4, 1/8, ..."""
    x, f = 0.0, 0.5
    while k:
        x, k, f = x + f * (k & 1), k >> 1, f / 2
    return x


def member_params(k):
    """(axial wall speed m/s, friction) of member k: member 0 the fastest."""
    return V_HI - (V_HI - V_LO) * vdc(k), FRIC_LO + (FRIC_HI - FRIC_LO) * vdc(k)


def build(precision="float64"):
    """(scene, base System): the dense 500-grain packing in its six-wall box, at rest, walls
    still (AG grains and vessel modulus, hill contacts)."""
    import jax
    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jaxdem.bodies import box_walls, make_spheres
    from jaxdem.contacts import hill_params
    from jaxdem.procedures.genesis import load_material_config
    from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
    tp = gpu_check.ensure_packing()
    cfg = load_material_config(gpu_check.AG)
    g = cfg.grains
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    p = np.load(tp.PACKING)
    wp = p["wall_point"]
    lo, hi = wp.min(0), wp.max(0)
    bodies = make_spheres(p["position"], p["radius"], density=g.density, young=g.young,
                          poisson=g.poisson, damping=g.damping, dtype=dtype)
    walls = box_walls(lo, hi, emod=cfg.vessel.emod, dtype=dtype)
    scene = Scene((PairInteraction(INTER, "hill"),), tuple(1.2 * lo), tuple(1.2 * hi),
                  skin=tp.SKIN, timestep=TimestepPolicy("fixed"), local_damping=True)
    system = make_system(scene, bodies, walls, (hill_params(fric=g.fric, dtype=dtype),), dt=tp.DT)
    return scene, system


def member(base, k):
    """Member k: the base System with its z walls moving inward at its speed and its friction."""
    import jax.numpy as jnp
    from jaxdem.scene import with_params
    v, mu = member_params(k)
    w = base.walls
    axial = jnp.abs(w.normal[:, 2:3]) > 0.5
    w = w.replace(velocity=jnp.where(axial, w.normal * v, 0.0).astype(w.point.dtype))
    return with_params(base.replace(walls=w), INTER, fric=mu)


def stack(systems):
    import jax
    import jax.numpy as jnp
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *systems)


def make_case(scene, systems, batched, events, chunk=500):
    """A Simulation of `systems` and what its timed runs collect (see time_case)."""
    import jax
    from jaxdem.simulate import Simulation
    t, c0 = time.time(), events.get("compile", 0.0)
    sim = Simulation(scene, systems, batched=batched, chunk=chunk)
    jax.block_until_ready(sim.systems)
    return dict(sim=sim, s0=sim.systems, n0=dict(sim.nbrs), setup_s=time.time() - t,
                compile_setup_s=events.get("compile", 0.0) - c0, runs=[])


def time_case(case, steps, warm, events):
    """One timed run of a case (bench_common.time_run) from its initial state."""
    sim = case["sim"]
    sim.systems, sim.nbrs, sim.rebuilds = case["s0"], dict(case["n0"]), 0
    case["runs"].append(time_run(sim, steps, warm, 1, events))


def case_result(case):
    """(result dict, final positions (B, N, 3), final velocities (B, N, 3)) of a timed case:
    best wall time, compile seconds of setup + first warm-up, compile inside timed runs."""
    runs, sim = case["runs"], case["sim"]
    walls = [r["wall_s"] for r in runs]
    res = dict(wall_s=min(walls), times_s=walls, setup_s=case["setup_s"],
               first_run_s=runs[0]["first_run_s"],
               compile_s=case["compile_setup_s"] + runs[0]["compile_warm_s"],
               compile_timed_s=sum(r["compile_timed_s"] for r in runs),
               rebuilds=runs[-1]["rebuilds"], rebuilds_each_run=[r["rebuilds"] for r in runs],
               reallocations=int(sim.reallocations))
    b = sim.systems.bodies
    return res, np.asarray(b.position), np.asarray(b.velocity)


def measure(sizes=SIZES, steps=STEPS, warm=WARM, repeats=REPEATS, precision="float64",
            progress=True):
    """Rows (one per batch size) and the members run alone in the largest batch's row; see
    the module docstring."""
    events = gpu_check._compile_events()
    scene, base = build(precision)
    n = int(base.bodies.position.shape[0])
    rows, members = [], []
    for B in sorted(set(int(s) for s in sizes)):
        alone = [make_case(scene, member(base, k), False, events) for k in range(B)]
        batch = make_case(scene, stack([member(base, k) for k in range(B)]), True, events)
        for rep in range(repeats):   # batch first, then members first, ...: load drift hits both
            for c in ([batch] + alone if rep % 2 == 0 else alone + [batch]):
                time_case(c, steps, warm, events)
        res, x, v = case_result(batch)
        seq, xs, vs = zip(*[case_result(c) for c in alone])
        del alone, batch
        seq_wall = sum(a["wall_s"] for a in seq)
        reb = [a["rebuilds"] for a in seq]
        dx = max(float(np.max(np.abs(x[k] - xs[k][0]))) for k in range(B))
        vscale = max(float(np.max(np.abs(a))) for a in vs)
        dv = max(float(np.max(np.abs(v[k] - vs[k][0]))) for k in range(B))
        members = [dict(a, member=k, wall_speed=member_params(k)[0], fric=member_params(k)[1])
                   for k, a in enumerate(seq)]
        row = dict(B=B, steps=int(steps), bodies_per_member=n, batch_wall_s=res["wall_s"],
                   batch_times_s=res["times_s"], seq_wall_s=seq_wall,
                   seq_times_s=[a["times_s"] for a in seq],
                   batch_member_steps_per_s=B * steps / res["wall_s"],
                   seq_member_steps_per_s=B * steps / seq_wall,
                   speedup=seq_wall / res["wall_s"],
                   batch_compile_s=res["compile_s"],
                   batch_setup_warm_s=res["setup_s"] + res["first_run_s"],
                   batch_compile_timed_s=res["compile_timed_s"],
                   seq_compile_s=sum(a["compile_s"] for a in seq),
                   seq_setup_warm_s=sum(a["setup_s"] + a["first_run_s"] for a in seq),
                   seq_compile_timed_s=sum(a["compile_timed_s"] for a in seq),
                   batch_rebuilds=res["rebuilds"], member_rebuilds=reb,
                   sum_member_rebuilds=sum(reb), max_member_rebuilds=max(reb),
                   fastest_member_rebuilds=reb[0],
                   batch_rebuilds_more_than_fastest=res["rebuilds"] > reb[0],
                   batch_reallocations=res["reallocations"],
                   max_abs_dx_m=dx, max_abs_dx_over_dlo=dx / 0.014, max_abs_dv_m_s=dv,
                   max_abs_dv_rel=dv / vscale if vscale else 0.0, members=members)
        rows.append(row)
        if progress:
            print(f"B={B}: batch {row['batch_wall_s']:.2f} s, sequential {seq_wall:.2f} s, "
                  f"speedup {row['speedup']:.2f}, rebuilds batch {row['batch_rebuilds']} / "
                  f"members {reb}, max |dx| {dx:.2e} m, compile batch {res['compile_s']:.1f} s",
                  flush=True)
    return dict(rows=rows, members=members, bodies_per_member=n, steps=int(steps),
                warm_steps=int(warm), repeats=int(repeats), precision=precision,
                dt=float(base.dt), skin=float(scene.skin), v_hi=V_HI, v_lo=V_LO,
                fric_lo=FRIC_LO, fric_hi=FRIC_HI)


def report_lines(res, meta):
    L = ["# Batch throughput: B members as one vmapped Simulation vs one after another (CPU)", "",
         run_header(meta), "",
         f"{res['bodies_per_member']} grains per member (benchmarks/data/packing500.npz in its "
         f"six-wall box, AG grains, hill contacts, local damping 0.7, {res['precision']}, fixed dt "
         f"{res['dt']:g} s, skin {res['skin'] * 1e3:g} mm), z walls moving inward at "
         f"{res['v_lo']:g} .. {res['v_hi']:g} m/s and friction {res['fric_lo']:g} .. "
         f"{res['fric_hi']:g} per member (member 0 fastest); {res['steps']} timed steps, best of "
         f"{res['repeats']}, after a warm-up that compiled everything. Sequential = the sum of "
         "the members' own runs (each its own unbatched Simulation), timed in alternation with "
         "the batch. Speedup = sequential wall / "
         "batch wall. Compile: XLA compile seconds (jax.monitoring) in setup + warm-up, listed "
         "apart from the timed runs; 'setup+warm' is the wall time of both.", "",
         "| B | batch wall (s) | sequential wall (s) | batch member-steps/s | sequential "
         "member-steps/s | speedup | batch compile (s) / setup+warm (s) | sequential compile (s) / "
         "setup+warm (s) | rebuilds: batch | members alone: sum / max / fastest | batch > fastest "
         "| max abs dx (m) | max abs dv / max abs v |",
         "|---:|---:|---:|---:|---:|---:|---|---|---:|---|---|---:|---:|"]
    for r in res["rows"]:
        L.append(f"| {r['B']} | {r['batch_wall_s']:.2f} | {r['seq_wall_s']:.2f} | "
                 f"{r['batch_member_steps_per_s']:.0f} | {r['seq_member_steps_per_s']:.0f} | "
                 f"{r['speedup']:.2f} | {r['batch_compile_s']:.1f} / {r['batch_setup_warm_s']:.1f} | "
                 f"{r['seq_compile_s']:.1f} / {r['seq_setup_warm_s']:.1f} | {r['batch_rebuilds']} | "
                 f"{r['sum_member_rebuilds']} / {r['max_member_rebuilds']} / "
                 f"{r['fastest_member_rebuilds']} | "
                 f"{'yes' if r['batch_rebuilds_more_than_fastest'] else 'no'} | "
                 f"{r['max_abs_dx_m']:.1e} | {r['max_abs_dv_rel']:.1e} |")
    L += ["", "Members alone:", "",
          "| member | wall speed (m/s) | friction | wall (s) | rebuilds | compile (s) |",
          "|---:|---:|---:|---:|---:|---:|"]
    L += [f"| {m['member']} | {m['wall_speed']:.3f} | {m['fric']:.3f} | {m['wall_s']:.2f} | "
          f"{m['rebuilds']} | {m['compile_s']:.1f} |" for m in res["members"]]
    timed = sum(r["batch_compile_timed_s"] + r["seq_compile_timed_s"] for r in res["rows"])
    L += ["", f"Compile seconds inside the timed runs, all rows: {timed:.2f} (0: nothing was "
          "compiled while timing)."]
    return L


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--repeats", type=int, default=REPEATS)
    ap.add_argument("--precision", default="float64", choices=("float32", "float64"))
    ap.add_argument("--out", default="batch_throughput", help="results name (no extension)")
    a = ap.parse_args()
    t0, load0 = time.perf_counter(), "%.1f" % os.getloadavg()[0]
    res = measure(a.sizes, a.steps, WARM, a.repeats, a.precision)
    meta = run_meta(t0, load0)
    res["meta"] = meta
    res["command"] = "python benchmarks/batch_throughput.py " + " ".join(sys.argv[1:])
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, a.out + ".json"), "w") as fh:
        json.dump(res, fh, indent=1, default=float)
    write_report(a.out + ".md", report_lines(res, meta))


if __name__ == "__main__":
    main()
