"""Throughput of jaxdem against LAMMPS on the same dense polydisperse Hertz-Mindlin scene.

    python benchmarks/throughput.py            # N = 500, 5000, 50000   (~10-15 min on 2 cores)
    python benchmarks/throughput.py --quick    # N = 500, 5000          (< 3 min)

Scene: a 500-grain packing (diameters U(14, 20) mm, E 29 GPa, nu 0.15, density 2650 kg/m3)
made once by `jaxdem.procedures.compress` (frictionless, walls stop at box porosity 0.40;
cached in benchmarks/_work/packing500.npz) and tiled 1, 10 or 100 times side by side, each copy
shifted by the grains' own extent so copies do not overlap. The walls are removed: the
packing is free (non-periodic), starts at rest and expands under its stored contact
stresses; no damping in either code; mu = 0.4; fixed dt = 1e-6 s; skin 2 mm; lists checked
every step and rebuilt when a body moved more than skin/2 (both codes).

Timed: jaxdem - `Simulation.run(steps)` wall time (host loop over compiled 500-step
while_loop chunks + any neighbor rebuilds), after a warm-up that compiled everything; the
state is reset to the initial one before each timed repeat, best repeat reported. Compile:
the warm-up wall times and the XLA trace+lower+compile durations from jax.monitoring.
LAMMPS - the "Loop time" of `run steps` (pair_style granular hertz/material + mindlin,
fix nve/sphere; float64 only).

Cores: "1 core" pins both to CPU 0 (taskset -c 0; XLA_FLAGS single-threaded, jaxdem in a
subprocess); "2 cores" runs jaxdem unpinned and LAMMPS as `mpirun -np 2` (this LAMMPS build
has no OPENMP package, so MPI is the only way to use two cores).

Writes benchmarks/results/throughput.{json,md,png}.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WORK = os.path.join(HERE, "_work")
RESULTS = os.path.join(HERE, "results")
PACKING = os.path.join(WORK, "packing500.npz")
LMP_TEMPLATE = os.path.join(HERE, "lammps", "throughput.in")

# material / scene constants shared by both codes
D_LO, D_HI = 0.014, 0.020
DENSITY, YOUNG, POISSON, FRIC = 2650.0, 29e9, 0.15, 0.4
DT, SKIN, CHUNK = 1e-6, 2e-3, 500
WINDOW = 100                     # first timed window (steps): the contact-rich start
RELAX_PRESSURE = 1e5             # Pa: walls back off until the pressure is below this
PAD = 5 * D_HI                   # domain padding around the tiled packing (m)
TILES = {500: (1, 1, 1), 5000: (5, 2, 1), 50000: (5, 5, 4)}
PLAN = {500: (1000, 3), 5000: (1000, 2), 50000: (200, 2)}   # N: (steps, jaxdem repeats)
PLAN_QUICK = {500: (1000, 1), 5000: (500, 1)}
LMP_REPEATS, LMP_REPEATS_QUICK = 5, 2
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


# ----------------------------------------------------------------------------------------
# scene
# ----------------------------------------------------------------------------------------
def make_packing():
    """Compress 500 grains between walls (jaxdem, float64), then back the walls off until the
    wall pressure is below RELAX_PRESSURE and let the packing settle; cache positions, radii."""
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jaxdem.procedures.compress import CompressConfig, measure, run
    cfg = CompressConfig(n_grains=500, d_lo=D_LO, d_hi=D_HI, density=DENSITY, young=YOUNG,
                         poisson=POISSON, fric=0.0, target_porosity=0.40)
    t0 = time.time()
    summary, sim, _ = run(cfg, progress=False)
    print(f"packing: compressed to box porosity {summary['porosity_box']:.4f} at "
          f"{summary['pressure_Pa'] / 1e6:.2f} MPa ({time.time() - t0:.0f} s)", flush=True)
    # the walls stop up to 1000 steps late (the MPa range); back them off slowly (local
    # damping 0.7 still on) so the free packing is released from a moderate stress
    w = sim.systems.walls
    sim.systems = sim.systems.replace(walls=w.replace(velocity=-w.normal * 0.02))
    for _ in range(400):
        sim.run(200)
        if measure(sim.system)[0] < RELAX_PRESSURE:
            break
    sim.systems = sim.systems.replace(walls=sim.systems.walls.replace(
        velocity=jnp.zeros_like(w.velocity)))
    sim.run(5000)
    p, n = measure(sim.system)
    s = sim.system
    os.makedirs(WORK, exist_ok=True)
    np.savez(PACKING, position=np.asarray(s.bodies.position), radius=np.asarray(s.bodies.radius),
             wall_point=np.asarray(s.walls.point), pressure=p, porosity=n,
             compressed_pressure=summary["pressure_Pa"], compressed_porosity=summary["porosity_box"],
             seconds=time.time() - t0)
    print(f"packing: relaxed to box porosity {n:.4f} at {p / 1e3:.1f} kPa, "
          f"{time.time() - t0:.0f} s in all", flush=True)


def tiles_for(n, per_tile):
    """(a, b, c) copies of the packing for N bodies outside TILES (benchmarks/gpu_check.py:
    N = 2e5, 1e6): a * b * c = n / per_tile, as near a cube as the factors allow."""
    k, rem = divmod(n, per_tile)
    if rem or k < 1:
        raise ValueError(f"N = {n} is not a multiple of the {per_tile}-grain packing")
    best = None
    for a in range(1, k + 1):
        if k % a:
            continue
        for b in range(1, k // a + 1):
            if (k // a) % b:
                continue
            t = tuple(sorted((a, b, k // a // b), reverse=True))
            if best is None or t[0] / t[2] < best[0] / best[2]:
                best = t
    return best


def scene_arrays(n):
    """(x (n,3), r (n,), lo (3,), hi (3,)) float64 numpy: the cached packing tiled."""
    p = np.load(PACKING)
    x0, r0 = p["position"], p["radius"]
    lo0 = (x0 - r0[:, None]).min(0)
    ext = (x0 + r0[:, None]).max(0) - lo0
    base = x0 - lo0
    tiles = TILES[n] if n in TILES else tiles_for(n, len(r0))
    xs = [base + np.array([a, b, c]) * ext for a in range(tiles[0]) for b in range(tiles[1])
          for c in range(tiles[2])]
    x = np.concatenate(xs)
    r = np.tile(r0, len(xs))
    assert x.shape[0] == n, (x.shape, n)
    lo = -PAD * np.ones(3)
    hi = np.array(tiles) * ext + PAD
    return x, r, lo, hi


def count_contacts(x, r, idx):
    """Pairs of a candidate list (2, P) with gap < 0."""
    x, r, idx = np.asarray(x, float), np.asarray(r, float), np.asarray(idx)
    n = x.shape[0]
    i, j = idx[0], idx[1]
    ok = (i < n) & (j < n)
    i, j = i[ok], j[ok]
    d = np.linalg.norm(x[j] - x[i], axis=1)
    return int(np.sum(d < r[i] + r[j]))


# ----------------------------------------------------------------------------------------
# jaxdem worker (one subprocess per configuration)
# ----------------------------------------------------------------------------------------
def jax_worker(n, precision, steps, repeats, warm, out):
    t_start = time.time()
    import jax
    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax import monitoring
    events = {}

    def on_event(name, dur, **kw):
        if name.startswith("/jax/core/compile/"):
            key = name.rsplit("/", 1)[-1]
            events[key] = events.get(key, 0.0) + dur

    monitoring.register_event_duration_secs_listener(on_event)
    from jaxdem.bodies import make_spheres
    from jaxdem.contacts import hill_params
    from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
    from jaxdem.simulate import Simulation
    t_import = time.time() - t_start

    dtype = jnp.float64 if precision == "float64" else jnp.float32
    x, r, lo, hi = scene_arrays(n)
    bodies = make_spheres(x, r, density=DENSITY, young=YOUNG, poisson=POISSON, damping=0.0,
                          dtype=dtype)
    scene = Scene((PairInteraction("gg", "hill"),), tuple(lo), tuple(hi), skin=SKIN,
                  timestep=TimestepPolicy("fixed"), local_damping=False)
    system = make_system(scene, bodies, walls=None, params=(hill_params(fric=FRIC, dtype=dtype),),
                         dt=DT)

    def compile_total():
        return sum(events.values())

    t = time.time()
    sim = Simulation(scene, system, chunk=CHUNK)
    jax.block_until_ready(sim.systems)
    t_setup = time.time() - t
    c_setup = compile_total()
    sys0, nbrs0 = sim.systems, dict(sim.nbrs)
    contacts0 = count_contacts(sim.system.bodies.position, r, sim.system.pairs["gg"].idx)
    capacity = int(sim.system.pairs["gg"].idx.shape[-1])

    # warm-up: compiles the chunk loop (n_steps is a traced argument: no recompilation later)
    t = time.time()
    sim.run(warm)
    jax.block_until_ready(sim.systems)
    t_first = time.time() - t
    c_first = compile_total() - c_setup
    # a rebuild, twice: the first compiles the jax-md update and the history remap
    t = time.time()
    sim.rebuild()
    jax.block_until_ready(sim.systems)
    t_rebuild_first = time.time() - t
    t = time.time()
    sim.rebuild()
    jax.block_until_ready(sim.systems)
    t_rebuild = time.time() - t
    c_warm = compile_total()

    import resource
    win = min(WINDOW, steps)
    t_win, t_all, rebuilds, cpu = [], [], [], []
    contacts_win = None
    for k in range(repeats):
        sim.systems, sim.nbrs = sys0, dict(nbrs0)
        sim.rebuilds, sim.reallocations = 0, 0
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        t = time.time()
        sim.run(win)
        jax.block_until_ready(sim.systems)
        t1 = time.time() - t
        if k == 0:
            contacts_win = count_contacts(sim.system.bodies.position, r, sim.system.pairs["gg"].idx)
        t = time.time()
        if steps > win:
            sim.run(steps - win)
            jax.block_until_ready(sim.systems)
        t2 = time.time() - t
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        t_win.append(t1)
        t_all.append(t1 + t2)
        cpu.append((ru1.ru_utime - ru0.ru_utime + ru1.ru_stime - ru0.ru_stime) / (t1 + t2))
        rebuilds.append(sim.rebuilds)
    s = sim.system
    idx = np.asarray(sys0.pairs["gg"].idx[0])
    res = dict(code="jaxdem", n=n, precision=precision, steps=steps, window=win,
               repeats=repeats, warm_steps=warm, chunk=CHUNK, times_s=t_all, best_s=min(t_all),
               window_times_s=t_win, best_window_s=min(t_win), cpu_per_wall=cpu,
               rebuilds=rebuilds, reallocations=sim.reallocations, pair_capacity=capacity,
               pairs_used=int(np.sum(idx[0] < n)),
               t_import_s=t_import, t_setup_s=t_setup, t_first_run_s=t_first,
               t_rebuild_first_s=t_rebuild_first, t_rebuild_s=t_rebuild,
               compile_s=dict(setup=c_setup, first_run=c_first, total=c_warm, **events),
               compile_after_warmup_s=compile_total() - c_warm,
               contacts_start=contacts0, contacts_window=contacts_win,
               contacts_end=count_contacts(s.bodies.position, r, s.pairs["gg"].idx),
               kinetic_end_J=float(s.energy.kinetic), sim_time_end_s=float(s.time),
               devices=str(jax.devices()), xla_flags=os.environ.get("XLA_FLAGS", ""),
               affinity=sorted(os.sched_getaffinity(0)), loadavg_end=os.getloadavg())
    res["window_particle_steps_per_s"] = n * win / res["best_window_s"]
    res["particle_steps_per_s"] = n * steps / res["best_s"]
    with open(out, "w") as fh:
        json.dump(res, fh, indent=1)


def run_jax(n, precision, cores, steps, repeats, warm, timeout):
    out = os.path.join(WORK, f"jax_{n}_{precision}_{cores}c.json")
    if os.path.exists(out):
        os.remove(out)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
               JAX_PLATFORMS="cpu")
    cmd = [sys.executable, os.path.abspath(__file__), "--_worker", str(n), precision,
           str(steps), str(repeats), str(warm), out]
    if cores == 1:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()
        cmd = ["taskset", "-c", "0"] + cmd
    else:
        env.pop("XLA_FLAGS", None)
    t, load = time.time(), os.getloadavg()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0 or not os.path.exists(out):
        raise RuntimeError(f"jaxdem worker failed ({' '.join(cmd)}):\n{p.stdout}\n{p.stderr}")
    with open(out) as fh:
        res = json.load(fh)
    res.update(cores=cores, command=("XLA_FLAGS='%s' " % env["XLA_FLAGS"] if cores == 1 else "")
               + " ".join(cmd[:-1]) + " OUT", process_wall_s=time.time() - t, loadavg_start=load)
    return res


# ----------------------------------------------------------------------------------------
# LAMMPS
# ----------------------------------------------------------------------------------------
def write_lammps_data(path, x, r, lo, hi):
    with open(path, "w") as fh:
        fh.write(f"jaxdem throughput scene, {len(r)} spheres\n\n{len(r)} atoms\n1 atom types\n\n")
        for k, ax in enumerate("xyz"):
            fh.write(f"{lo[k]:.17g} {hi[k]:.17g} {ax}lo {ax}hi\n")
        fh.write("\nAtoms # sphere\n\n")
        for k in range(len(r)):
            fh.write(f"{k + 1} 1 {2 * r[k]:.17g} {DENSITY:.17g} {x[k, 0]:.17g} {x[k, 1]:.17g} "
                     f"{x[k, 2]:.17g}\n")


def lammps_launcher(cores):
    lmp = shutil.which("lmp")
    if cores == 1:
        return ["taskset", "-c", "0", lmp]
    mpirun = shutil.which("mpirun")
    extra = ["--allow-run-as-root"] if os.geteuid() == 0 else []
    return [mpirun] + extra + ["-np", str(cores), "--bind-to", "core", lmp]


def _parse_lammps(log):
    """Per `run` block: (loop s, procs, steps, atoms, cpu %, pair %, neighbors, builds)."""
    runs = []
    for blk in log.split("Loop time of ")[1:]:
        m = re.match(r"([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", blk)
        cpu = re.search(r"([\d.]+)% CPU use", blk)
        pair = re.search(r"^Pair\s*\|.*\|\s*([\d.]+)\s*$", blk, re.M)
        nb = re.search(r"Total # of neighbors = (\d+)", blk)
        bl = re.search(r"Neighbor list builds = (\d+)", blk)
        runs.append(dict(loop_s=float(m.group(1)), procs=int(m.group(2)), steps=int(m.group(3)),
                         atoms=int(m.group(4)), cpu_pct=float(cpu.group(1)) if cpu else None,
                         pair_pct=float(pair.group(1)) if pair else None,
                         neighbors=int(nb.group(1)) if nb else None,
                         builds=int(bl.group(1)) if bl else None))
    marks = {k: (float(c), float(ke), float(er)) for k, c, ke, er in
             re.findall(r"BENCH (start|window|end) contacts2 (\S+) ke (\S+) erot (\S+)", log)}
    return [r for r in runs if r["steps"] > 0], marks


def run_lammps(n, cores, steps, repeats, timeout):
    x, r, lo, hi = scene_arrays(n)
    data = os.path.join(WORK, f"lmp_{n}.data")
    write_lammps_data(data, x, r, lo, hi)
    win = min(WINDOW, steps)
    cmd = lammps_launcher(cores) + ["-in", LMP_TEMPLATE, "-log", "none", "-var", "data", data,
                                    "-var", "window", str(win), "-var", "rest",
                                    str(max(steps - win, 1)), "-var", "dt", repr(DT)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    tries = []
    for k in range(repeats):
        t, load = time.time(), os.getloadavg()
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=WORK)
        wall = time.time() - t
        log = p.stdout + p.stderr
        with open(os.path.join(WORK, f"lmp_{n}_{cores}c_{k}.log"), "w") as fh:
            fh.write(log)
        runs, marks = _parse_lammps(log) if p.returncode == 0 else ([], {})
        if p.returncode != 0 or len(runs) != 2 or len(marks) != 3:
            raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{log[-3000:]}")
        tries.append((runs, marks, wall, load))
    best = min(tries, key=lambda t: t[0][0]["loop_s"] + t[0][1]["loop_s"])
    runs, marks, wall, load = best
    ver = re.search(r"LAMMPS \(([^)]*)\)", log)
    total = runs[0]["loop_s"] + runs[1]["loop_s"]
    res = dict(code="lammps", n=n, precision="float64", cores=cores, steps=steps, window=win,
               repeats=repeats, times_s=[t[0][0]["loop_s"] + t[0][1]["loop_s"] for t in tries],
               best_s=total, window_times_s=[t[0][0]["loop_s"] for t in tries],
               best_window_s=min(t[0][0]["loop_s"] for t in tries),
               procs=runs[0]["procs"], atoms_end=runs[1]["atoms"],
               contacts_start=int(round(marks["start"][0] / 2)),
               contacts_window=int(round(marks["window"][0] / 2)),
               contacts_end=int(round(marks["end"][0] / 2)),
               kinetic_end_J=marks["end"][1] + marks["end"][2],
               neighbor_builds=runs[0]["builds"] + runs[1]["builds"],
               neighbors=runs[0]["neighbors"], cpu_pct=[r["cpu_pct"] for r in runs],
               pair_pct=[r["pair_pct"] for r in runs],
               version=ver.group(1) if ver else "?", process_wall_s=wall, loadavg_start=load,
               command=" ".join(cmd))
    res["particle_steps_per_s"] = n * steps / total
    res["window_particle_steps_per_s"] = n * win / res["best_window_s"]
    return res


# ----------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------
def machine():
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    info = {}
    for line in out.splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            info[k.strip()] = v.strip()
    keys = ["Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket", "Socket(s)",
            "Hypervisor vendor", "L1d cache", "L2 cache", "L3 cache", "CPU max MHz", "BogoMIPS"]
    return {k: info[k] for k in keys if k in info}


def versions():
    v = {"python": platform.python_version()}
    try:
        import jax, jaxlib
        v.update(jax=jax.__version__, jaxlib=jaxlib.__version__)
    except Exception:
        pass
    try:
        from importlib.metadata import version
        v["jax_md"] = version("jax-md")
    except Exception:
        pass
    return v


def git_state():
    """Engine revision the numbers belong to (the tree changes while others work)."""
    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                                  timeout=20).stdout.strip()
        except Exception:
            return "?"
    return dict(commit=git("rev-parse", "--short", "HEAD"),
                dirty_engine=git("status", "--porcelain", "--", "jaxdem").splitlines())


def write_markdown(path, results, meta):
    jx = [r for r in results if r["code"] == "jaxdem"]
    lm = {(r["n"], r["cores"]): r for r in results if r["code"] == "lammps"}
    L = []
    L.append("# jaxdem vs LAMMPS throughput (dense Hertz-Mindlin packing, CPU)\n")
    g = meta["git"]
    L.append(f"Generated {meta['date']} by `{meta['command']}` ({meta['total_s']:.0f} s), engine at "
             f"commit {g['commit']}" + (f" with uncommitted changes {g['dirty_engine']}"
                                        if g["dirty_engine"] else "") + ".\n")
    if meta.get("git_end"):
        L.append(f"**Warning: the engine changed during the run** (now {meta['git_end']}).\n")
    L.append("## Machine\n")
    L.append("| | |\n|---|---|")
    for k, v in meta["machine"].items():
        L.append(f"| {k} | {v} |")
    L.append(f"| software | " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
             + f", LAMMPS {meta.get('lammps_version', '?')} |\n")
    L.append("## Throughput (particle-steps per second, steady state)\n")
    L.append("Ratio = jaxdem / LAMMPS at the same N and cores (LAMMPS is always float64). "
             f"'all steps' is the whole timed run; 'first {WINDOW}' is its first {WINDOW} "
             "steps alone, while the released packing still has most of its contacts. Best of "
             "the repeats for each code.\n")
    L.append(f"| N | cores | code | precision | steps | time (s) | particle-steps/s | ratio | "
             f"first {WINDOW}: particle-steps/s | ratio | rebuilds | contacts start / "
             f"{WINDOW} / end | KE end (J) |")
    L.append("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for n in meta["sizes"]:
        for c in (1, 2):
            l = lm.get((n, c))
            rows = [r for r in jx if r["n"] == n and r["cores"] == c]
            if l:
                L.append(f"| {n} | {c} | LAMMPS ({l['procs']} MPI) | float64 | {l['steps']} | "
                         f"{l['best_s']:.3f} | {l['particle_steps_per_s']:.3g} | 1 | "
                         f"{l['window_particle_steps_per_s']:.3g} | 1 | {l['neighbor_builds']} | "
                         f"{l['contacts_start']} / {l['contacts_window']} / {l['contacts_end']} | "
                         f"{l['kinetic_end_J']:.4g} |")
            for r in sorted(rows, key=lambda r: r["precision"]):
                ratio = r["particle_steps_per_s"] / l["particle_steps_per_s"] if l else float("nan")
                rw = (r["window_particle_steps_per_s"] / l["window_particle_steps_per_s"]
                      if l else float("nan"))
                L.append(f"| {n} | {c} | jaxdem | {r['precision']} | {r['steps']} | "
                         f"{r['best_s']:.3f} | {r['particle_steps_per_s']:.3g} | {ratio:.3f} | "
                         f"{r['window_particle_steps_per_s']:.3g} | {rw:.3f} | "
                         f"{max(r['rebuilds'])} | {r['contacts_start']} / {r['contacts_window']} / "
                         f"{r['contacts_end']} | {r['kinetic_end_J']:.4g} |")
    L.append("\nCandidate pairs: jaxdem computes every slot of its fixed-capacity list; LAMMPS "
             "loops over its size-dependent (R_i + R_j + skin) half list.\n")
    L.append("| N | jaxdem pairs in list (cutoff 2 R_max + skin) | jaxdem slots computed | "
             "LAMMPS neighbors |")
    L.append("|---:|---:|---:|---:|")
    for n in meta["sizes"]:
        r = next((r for r in jx if r["n"] == n), None)
        l = lm.get((n, 1))
        if r:
            L.append(f"| {n} | {r['pairs_used']} | {r['pair_capacity']} | "
                     f"{l['neighbors'] if l else '-'} |")
    L.append("\n## jaxdem compile / setup time (s, excluded from the throughput above)\n")
    L.append("| N | cores | precision | setup (lists + init) | first run (warm-up steps, "
             "incl. compile) | first rebuild | later rebuild | XLA compile total | "
             "compile during timed runs |")
    L.append("|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in sorted(jx, key=lambda r: (r["n"], r["cores"], r["precision"])):
        L.append(f"| {r['n']} | {r['cores']} | {r['precision']} | {r['t_setup_s']:.2f} | "
                 f"{r['t_first_run_s']:.2f} ({r['warm_steps']}) | {r['t_rebuild_first_s']:.2f} | "
                 f"{r['t_rebuild_s']:.3f} | {r['compile_s']['total']:.2f} | "
                 f"{r['compile_after_warmup_s']:.2f} |")
    L.append("\n## Load on the machine\n")
    L.append("1-minute load average when each measurement started (other jobs on this 2-core "
             "machine inflate the times; best-of-repeats is reported):\n")
    L.append("| code | N | precision | cores | load | CPU use |")
    L.append("|---|---:|---|---:|---:|---|")
    for r in results:
        use = (f"{max(r['cpu_per_wall']):.2f} CPU-s per s" if r["code"] == "jaxdem"
               else "LAMMPS: " + ", ".join(f"{c}%" for c in r["cpu_pct"]))
        L.append(f"| {r['code']} | {r['n']} | {r['precision']} | {r['cores']} | "
                 f"{r['loadavg_start'][0]:.2f} | {use} |")
    L.append("\n## What was timed\n")
    L.extend(f"- {s}" for s in meta["notes"])
    L.append("\n## Commands\n")
    for r in results:
        L.append(f"- {r['code']} N={r['n']} {r['precision']} {r['cores']} core(s): "
                 f"`{r['command']}`")
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


def write_plot(path, results, sizes):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, c in zip(axes, (1, 2)):
        for code, prec, style in (("lammps", "float64", "k-o"), ("jaxdem", "float32", "b-s"),
                                  ("jaxdem", "float64", "r-^")):
            pts = sorted((r["n"], r["particle_steps_per_s"]) for r in results
                         if r["code"] == code and r["precision"] == prec and r["cores"] == c)
            if pts:
                ax.loglog(*zip(*pts), style, label=f"{code} {prec}")
        ax.set_title(f"{c} core(s)")
        ax.set_xlabel("N")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("particle-steps / s")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 500 and 5000 only")
    ap.add_argument("--no-lammps", action="store_true", help="skip the LAMMPS runs")
    ap.add_argument("--_worker", nargs=6, help=argparse.SUPPRESS)
    ap.add_argument("--_packing", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a._packing:
        return make_packing()
    if a._worker:
        n, prec, steps, rep, warm, out = a._worker
        return jax_worker(int(n), prec, int(steps), int(rep), int(warm), out)

    t_all = time.time()
    git0 = git_state()
    os.makedirs(WORK, exist_ok=True)
    os.makedirs(RESULTS, exist_ok=True)
    if not os.path.exists(PACKING):
        print("making the 500-grain packing (once, ~1.5 min) ...", flush=True)
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        subprocess.run([sys.executable, os.path.abspath(__file__), "--_packing"], env=env,
                       check=True, timeout=900)
    sizes = [500, 5000] if a.quick else [500, 5000, 50000]
    plan = dict(PLAN_QUICK if a.quick else PLAN)
    lmp_rep = LMP_REPEATS_QUICK if a.quick else LMP_REPEATS
    have_lmp = shutil.which("lmp") is not None and not a.no_lammps
    results = []
    for n in sizes:
        steps, rep = plan[n]
        for cores in (1, 2):
            if have_lmp:
                r = run_lammps(n, cores, steps, lmp_rep, timeout=900)
                results.append(r)
                print(f"N={n:6d} {cores}c LAMMPS  float64: {r['particle_steps_per_s']:.3g} "
                      f"particle-steps/s ({r['best_s']:.2f} s, {r['neighbor_builds']} builds, "
                      f"contacts {r['contacts_start']}->{r['contacts_end']})", flush=True)
            for prec in ("float32", "float64"):
                r = run_jax(n, prec, cores, steps, rep, warm=20, timeout=900)
                results.append(r)
                print(f"N={n:6d} {cores}c jaxdem  {prec}: {r['particle_steps_per_s']:.3g} "
                      f"particle-steps/s ({r['best_s']:.2f} s, {max(r['rebuilds'])} rebuilds, "
                      f"contacts {r['contacts_start']}->{r['contacts_end']}; setup+compile "
                      f"{r['t_setup_s'] + r['t_first_run_s'] + r['t_rebuild_first_s']:.1f} s)",
                      flush=True)
    pk = np.load(PACKING)
    notes = [
        f"Scene: a 500-grain packing from jaxdem.procedures.compress (frictionless, walls stop "
        f"at target box porosity 0.40; they stopped late, at "
        f"{float(pk['compressed_porosity']):.4f} and {float(pk['compressed_pressure']) / 1e6:.1f} "
        f"MPa), walls then backed off to {float(pk['pressure']) / 1e3:.0f} kPa (box porosity "
        f"{float(pk['porosity']):.4f}) and settled; cached in benchmarks/_work/packing500.npz. "
        f"Tiled {TILES} copies side by side (shift = the grains' extent, so copies only touch); "
        f"walls removed; domain padded by {PAD} m. Bodies start at rest; diameters U(14,20) mm, "
        f"E 29 GPa, nu 0.15, rho 2650, mu 0.4; no damping in either code (no local damping, "
        f"no dashpot; LAMMPS damping coefficient 0).",
        "The free packing unloads from its surface (an elastic wave, ~0.1-0.3 ms across a "
        "13 cm cube): contacts fall from ~2.3 per grain to nearly none within ~300 steps at "
        "N=500 and 5000, while the grains hardly move (no or few rebuilds). The all-steps "
        f"numbers therefore mostly time a dense contact-free state; the first-{WINDOW}-steps "
        "numbers time the contact-rich start. The 50000 block is larger and keeps more contacts.",
        "Contacts: jaxdem hill law (Hertz + Mindlin shear with incremental history); "
        "LAMMPS `pair_style granular`, `hertz/material 29e9 0.0 0.15 tangential mindlin NULL "
        "0.0 0.4` (same Hertz and Mindlin stiffness formulas), `fix nve/sphere`.",
        f"dt = {DT} s fixed, skin {SKIN} m; lists checked every step and rebuilt when a body "
        f"moved more than skin/2 (LAMMPS `neighbor {SKIN} bin`, `neigh_modify delay 0 every 1 "
        f"check yes`). Same number of steps in both codes, N: (steps, jaxdem repeats) = {plan}; "
        f"LAMMPS best of {lmp_rep} processes.",
        f"jaxdem time: wall time of `Simulation.run({WINDOW})` + `Simulation.run(steps - "
        f"{WINDOW})` (chunk {CHUNK}: compiled lax.while_loop chunks of the vmapped step, host "
        "loop, host-side rebuilds included) after a 20-step warm-up run and two explicit "
        "rebuilds that compiled everything (no compilation happened in the timed runs: see "
        "the compile table); state reset to the initial one before each repeat; best repeat. "
        "One fresh Python subprocess per (N, precision, cores).",
        "jaxdem compile: setup = `Simulation()` (jax-md allocation, run op by op, + compiled "
        "init), first run = the 20 warm-up steps including compilation of the chunk loop, "
        "first rebuild = jax-md update + history remap compile; XLA compile total = trace + "
        "lower + backend-compile durations reported by jax.monitoring during setup and warm-up.",
        f"LAMMPS time: 'Loop time' of `run {WINDOW}` + `run steps-{WINDOW}` (excludes read_data, "
        "setup and the untimed `run 0` that count contacts before, between and after).",
        "1 core: `taskset -c 0` for both; jaxdem with XLA_FLAGS='" + SINGLE_THREAD_XLA + "'. "
        "2 cores: jaxdem unpinned with default XLA threading; LAMMPS `mpirun -np 2 --bind-to "
        "core` (the installed LAMMPS has no OPENMP package, so -sf omp is unavailable).",
        "Contacts: jaxdem counts list pairs with gap < 0; LAMMPS sums compute contact/atom / 2. "
        "KE end: translational + rotational kinetic energy after the run (jaxdem's ledger value "
        "is at the last integer time, one step earlier than LAMMPS's).",
    ]
    lmp_ver = next((r["version"] for r in results if r["code"] == "lammps"), None)
    meta = dict(date=datetime.datetime.now().isoformat(timespec="seconds"),
                command="python benchmarks/throughput.py" + (" --quick" if a.quick else ""),
                machine=machine(), versions=versions(), lammps_version=lmp_ver, sizes=sizes,
                notes=notes, total_s=time.time() - t_all, git=git0)
    if git_state() != git0:
        print(f"WARNING: the engine changed during the run ({git0} -> {git_state()})")
        meta["git_end"] = git_state()
    with open(os.path.join(RESULTS, "throughput.json"), "w") as fh:
        json.dump(dict(meta=meta, results=results), fh, indent=1)
    write_markdown(os.path.join(RESULTS, "throughput.md"), results, meta)
    write_plot(os.path.join(RESULTS, "throughput.png"), results, sizes)
    print(f"wrote {RESULTS}/throughput.{{json,md,png}} in {time.time() - t_all:.0f} s")


if __name__ == "__main__":
    main()
