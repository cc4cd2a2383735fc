"""Python part of benchmarks/gpu_check.sh: one stage per call, each writing a JSON file, and a
report that merges them into gpu_check.json + gpu_check.md.

    python benchmarks/gpu_check.py env        OUT.json
    python benchmarks/gpu_check.py throughput OUT.json --n 50000 --steps 500 [--precision float32]
    python benchmarks/gpu_check.py batch      OUT.json --members 16 --steps 500
    python benchmarks/gpu_check.py report     WORKDIR RESULTS_DIR [--smoke]
    python benchmarks/gpu_check.py smoke      WORKDIR     # env + tiny throughput + batch + report, in-process

Throughput reuses benchmarks/throughput.py's jaxdem worker (its dense 500-grain packing tiled
N/500 times, free, Hertz-Mindlin, fixed dt) on whatever device jax picks (JAX_PLATFORMS=cpu
for the CPU baseline). The batch case is the genesis of configs/materials/ag.toml
(`Genesis(...).run(max_steps=...)`: the real driver, criteria and records included) with M
members (seeds S_RN + k) against one member alone, same steps, same process.
"""
from __future__ import annotations

import argparse
import datetime
import glob
import json
import os
import shutil
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if HERE not in sys.path:
    sys.path.insert(0, HERE)
# a copy of throughput.py's packing (benchmarks/_work is not tracked): a fresh GPU machine
# skips the ~1.5 min compress run
SEED_PACKING = os.path.join(HERE, "data", "packing500.npz")
AG = os.path.join(ROOT, "configs", "materials", "ag.toml")

# every field the results file must have (tests/test_gpu_check.py checks them)
TOP_FIELDS = ("schema", "date", "smoke", "device", "jax_version", "jaxlib_version", "install",
              "stages", "tests", "throughput", "batch", "total_s")
DEVICE_FIELDS = ("platform", "name", "devices")
INSTALL_FIELDS = ("pinned", "attempted", "ok", "message")
STAGE_FIELDS = ("name", "status", "rc", "wall_s", "budget_s")
TEST_FIELDS = ("files", "status", "passed", "failed", "errors", "skipped", "wall_s")
CASE_FIELDS = ("case", "n", "platform", "precision", "steps", "wall_s", "steps_per_s",
               "body_steps_per_s", "baseline", "ratio")
BATCH_FIELDS = ("members", "bodies_per_member", "steps", "single", "batch", "ratio")
RUN_FIELDS = ("members", "steps", "wall_s", "steps_per_s", "member_steps_per_s",
              "body_steps_per_s")


def _dump(path, data):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1, default=str)
    os.replace(tmp, path)


def _load(path):
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


# ----------------------------------------------------------------------------------------
# stages
# ----------------------------------------------------------------------------------------
def env_info():
    import jax
    import jaxlib
    devs = jax.devices()
    try:
        from importlib.metadata import version
        plugin = version("jax-cuda12-plugin")
    except Exception:
        plugin = None
    d0 = devs[0]
    return dict(platform=d0.platform, name=getattr(d0, "device_kind", str(d0)),
                devices=str(devs), n_devices=len(devs), jax_version=jax.__version__,
                jaxlib_version=jaxlib.__version__, cuda_plugin=plugin,
                python=sys.version.split()[0])


def ensure_packing():
    import throughput as tp
    if not os.path.exists(tp.PACKING) and os.path.exists(SEED_PACKING):
        os.makedirs(tp.WORK, exist_ok=True)
        shutil.copy(SEED_PACKING, tp.PACKING)
    if not os.path.exists(tp.PACKING):     # ~1.5 min on 2 CPU cores
        tp.make_packing()
    return tp


def throughput_case(n, steps, precision="float32", repeats=1, warm=20, name=None):
    """One throughput.py worker run, in this process (the device jax picks)."""
    import jax
    tp = ensure_packing()
    out = os.path.join(tp.WORK, f"gpu_check_tp_{n}_{precision}_{os.getpid()}.json")
    t = time.time()
    tp.jax_worker(int(n), precision, int(steps), int(repeats), int(warm), out)
    with open(out) as fh:
        r = json.load(fh)
    os.remove(out)
    plat = jax.devices()[0].platform
    return dict(case=name or f"{plat}_{n}", n=int(n), platform=plat, precision=precision,
                steps=int(steps), repeats=int(repeats), wall_s=r["best_s"],
                steps_per_s=steps / r["best_s"], body_steps_per_s=r["particle_steps_per_s"],
                window_steps=r["window"], window_body_steps_per_s=r["window_particle_steps_per_s"],
                setup_s=r["t_setup_s"], first_run_s=r["t_first_run_s"],
                compile_s=r["compile_s"].get("total"),
                compile_after_warmup_s=r["compile_after_warmup_s"], rebuilds=r["rebuilds"],
                pair_capacity=r["pair_capacity"], contacts_start=r["contacts_start"],
                contacts_end=r["contacts_end"], process_s=time.time() - t)


def _compile_events():
    """A dict that jax.monitoring fills with the XLA compile seconds of this process."""
    from jax import monitoring
    events = {}

    def on_event(ev, dur, **kw):
        if ev.startswith("/jax/core/compile/"):
            events["compile"] = events.get("compile", 0.0) + dur

    monitoring.register_event_duration_secs_listener(on_event)
    return events


def batch_case(members=16, steps=500, precision=None, warm=20, config=AG, repeats=2):
    """A vmapped batch of `members` AG-size packings (throughput.py's 500-grain packing, AG
    grains: D U(14, 20) mm, E 29 GPa, mu 0.4; identical copies, so every member does the same
    work and rebuilds with the others) against one packing alone (the plain, unvmapped step a
    single member runs, as the genesis driver does), the same fixed steps from the same state,
    timed after a warm-up that compiled both (best of `repeats`). precision: the AG config's
    if None."""
    import jax
    tp = ensure_packing()
    if precision is None:
        from jaxdem.procedures.genesis import load_material_config
        precision = load_material_config(config).precision
    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jaxdem.bodies import make_spheres
    from jaxdem.contacts import hill_params
    from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
    from jaxdem.simulate import Simulation
    from bench_common import time_run
    events = _compile_events()
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    x, r, lo, hi = tp.scene_arrays(500)
    bodies = make_spheres(x, r, density=tp.DENSITY, young=tp.YOUNG, poisson=tp.POISSON,
                          damping=0.0, dtype=dtype)
    scene = Scene((PairInteraction("gg", "hill"),), tuple(lo), tuple(hi), skin=tp.SKIN,
                  timestep=TimestepPolicy("fixed"), local_damping=False)
    system = make_system(scene, bodies, walls=None,
                         params=(hill_params(fric=tp.FRIC, dtype=dtype),), dt=tp.DT)

    def one(m):
        state = system if m == 1 else jax.tree_util.tree_map(lambda a: jnp.stack([a] * m), system)
        t = time.time()
        sim = Simulation(scene, state, batched=m > 1, chunk=tp.CHUNK)
        jax.block_until_ready(sim.systems)
        setup = time.time() - t
        tr = time_run(sim, steps, warm, repeats, events)
        wall = tr["wall_s"]
        return dict(members=m, steps=int(steps), warm_steps=int(warm), steps_per_s=steps / wall,
                    member_steps_per_s=m * steps / wall, body_steps_per_s=m * len(r) * steps / wall,
                    bodies=len(r), setup_s=setup, batched=m > 1, **tr)

    single = one(1)
    batch = one(int(members))
    return dict(kind="vmapped packings", config=os.path.relpath(config, ROOT),
                platform=jax.devices()[0].platform, precision=precision, members=int(members),
                bodies_per_member=len(r), steps=int(steps), single=single, batch=batch,
                ratio=batch["member_steps_per_s"] / single["member_steps_per_s"],
                ratio_meaning=RATIO_MEANING)


RATIO_MEANING = ("member-steps/s of the batch / member-steps/s of one member alone in the same "
                 "run (>1: batching pays; = members: the batch costs no more than one member)")


def genesis_case(members=16, steps=500, config=AG, warm=None, check_every=None):
    """Genesis of `config` with `members` members (seeds S_RN + k) against one member alone:
    `Genesis.run(max_steps=...)` (whole check_every chunks, criteria and records included),
    timed after a warm-up call of one chunk that compiled each driver. check_every: the
    chunk, if not the config's (smoke runs)."""
    import jax
    from jaxdem.procedures.genesis import (Genesis, Member, default_member, load_material_config,
                                           with_packing)
    cfg = load_material_config(config)
    if check_every:
        cfg = with_packing(cfg, check_every=int(check_every))
    jax.config.update("jax_enable_x64", cfg.precision == "float64")
    m0 = default_member(cfg)
    events = _compile_events()

    def one(m):
        ms = [Member(m0.seed + k, m0.fric_ca, m0.pressure) for k in range(m)]
        t = time.time()
        g = Genesis(cfg, ms, progress=False)
        jax.block_until_ready(g.sim.systems)
        setup = time.time() - t
        w = int(warm or g._chunk(g.phases[g.phase]))
        t, c0 = time.time(), events.get("compile", 0.0)
        g.run(max_steps=w)
        jax.block_until_ready(g.sim.systems)
        first, c1 = time.time() - t, events.get("compile", 0.0)
        s0, rb0 = g._step, g.sim.rebuilds
        t = time.time()
        g.run(max_steps=steps)
        jax.block_until_ready(g.sim.systems)
        wall = time.time() - t
        done = g._step - s0
        nb = int(g.sim.systems.bodies.position.shape[1])
        return dict(members=m, steps=int(done), warm_steps=w, wall_s=wall,
                    steps_per_s=done / wall, member_steps_per_s=m * done / wall,
                    body_steps_per_s=m * nb * done / wall, bodies=nb, setup_s=setup,
                    first_run_s=first, compile_warm_s=c1 - c0,
                    compile_timed_s=events.get("compile", 0.0) - c1,
                    rebuilds=int(g.sim.rebuilds - rb0), phase=g.phases[min(g.phase, len(g.phases) - 1)])

    single = one(1)
    batch = one(int(members))
    plat = jax.devices()[0].platform
    return dict(kind="genesis", config=os.path.relpath(config, ROOT), platform=plat,
                precision=cfg.precision, members=int(members), bodies_per_member=batch["bodies"],
                steps=int(steps), single=single, batch=batch,
                ratio=batch["member_steps_per_s"] / single["member_steps_per_s"],
                ratio_meaning=RATIO_MEANING)


# ----------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------
def _read_stages(work):
    """stages.tsv (written by gpu_check.sh): name, rc, wall_s, budget_s, status."""
    rows = []
    path = os.path.join(work, "stages.tsv")
    if os.path.exists(path):
        with open(path) as fh:
            for line in fh:
                p = line.rstrip("\n").split("\t")
                if len(p) >= 5:
                    rows.append(dict(name=p[0], rc=int(p[1]) if p[1].lstrip("-").isdigit() else None,
                                     wall_s=float(p[2]), budget_s=float(p[3]), status=p[4]))
    return rows


def _pytest_counts(work, group):
    """Counts of a test stage from its junit XML, else from its -v log."""
    import re
    res = dict(passed=0, failed=0, errors=0, skipped=0, source=None)
    xml = os.path.join(work, f"junit_{group}.xml")
    if os.path.exists(xml):
        try:
            import xml.etree.ElementTree as ET
            root = ET.parse(xml).getroot()
            suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
            tot = {k: sum(int(s.get(k, 0)) for s in suites)
                   for k in ("tests", "failures", "errors", "skipped")}
            res.update(passed=tot["tests"] - tot["failures"] - tot["errors"] - tot["skipped"],
                       failed=tot["failures"], errors=tot["errors"], skipped=tot["skipped"],
                       source="junit")
            failing = [f"{c.get('classname')}::{c.get('name')}" for s in suites
                       for c in s.iter("testcase")
                       if c.find("failure") is not None or c.find("error") is not None]
            res["failing"] = failing[:50]
            return res
        except Exception as exc:    # a half-written file: fall back to the log
            res["junit_error"] = repr(exc)
    log = os.path.join(work, f"{group}.log")
    if os.path.exists(log):
        with open(log, errors="replace") as fh:
            text = fh.read()
        for key, word in (("passed", "PASSED"), ("failed", "FAILED"), ("errors", "ERROR"),
                          ("skipped", "SKIPPED")):
            res[key] = len(re.findall(rf"::\S+ {word}\b", text))
        res["source"] = "log (no junit file: the stage was cut short)"
    return res


def build_report(work, smoke=False):
    stages = _read_stages(work)
    status = {s["name"]: s for s in stages}
    env = _load(os.path.join(work, "env.json")) or {}
    setup = _load(os.path.join(work, "setup.json")) or {}
    meta = _load(os.path.join(work, "meta.json")) or {}
    install = dict(pinned=setup.get("pinned"), attempted=setup.get("attempted", False),
                   ok=setup.get("ok", False), message=setup.get("message", "no setup record"),
                   **{k: v for k, v in setup.items()
                      if k not in ("pinned", "attempted", "ok", "message")})
    install["stage_status"] = status.get("setup", {}).get("status", "not run")
    device = dict(platform=env.get("platform"), name=env.get("name"), devices=env.get("devices"),
                  n_devices=env.get("n_devices"), nvidia_smi=meta.get("nvidia_smi"),
                  cuda_plugin=env.get("cuda_plugin"))
    tests = []
    for group, files in meta.get("test_groups", {}).items():
        st = status.get(f"tests_{group}", {})
        c = _pytest_counts(work, group)
        tests.append(dict(group=group, files=files, status=st.get("status", "not run"),
                          rc=st.get("rc"), wall_s=st.get("wall_s"), **c))
    cases = []
    for path in sorted(glob.glob(os.path.join(work, "tp_*.json"))):
        c = _load(path)
        if c:
            c.update(status=status.get(os.path.basename(path)[:-5], {}).get("status", "ok"))
            cases.append(c)
    failed_cases = [dict(case=s["name"], status=s["status"]) for s in stages
                    if s["name"].startswith("tp_")
                    and not os.path.exists(os.path.join(work, s["name"] + ".json"))]
    # baselines: the CPU case (the smallest N it ran at) for every case of the run; scaling:
    # against the smallest-N case of the same platform
    cpu = [c for c in cases if c["platform"] == "cpu" and c["case"].startswith("tp_cpu")]
    cpu = min(cpu, key=lambda c: c["n"]) if cpu else None
    for c in cases:
        same = [d for d in cases if d["platform"] == c["platform"] and d is not cpu]
        small = min(same, key=lambda d: d["n"]) if same else c
        if cpu is not None and c is not cpu:
            c["baseline"] = cpu["case"]
            c["ratio"] = c["body_steps_per_s"] / cpu["body_steps_per_s"]
        else:
            c["baseline"], c["ratio"] = c["case"], 1.0
        c["scaling_baseline"] = small["case"]
        c["scaling_ratio"] = c["body_steps_per_s"] / small["body_steps_per_s"]
    batch = _load(os.path.join(work, "batch.json"))
    bstat = status.get("batch", {}).get("status", "not run")
    gen = _load(os.path.join(work, "genesis.json"))
    gstat = status.get("genesis", {}).get("status", "not run")
    res = dict(schema=1, date=datetime.datetime.now().isoformat(timespec="seconds"),
               smoke=bool(smoke), device=device, jax_version=env.get("jax_version"),
               jaxlib_version=env.get("jaxlib_version"), install=install, stages=stages,
               tests=tests, throughput=dict(cases=cases, missing=failed_cases),
               batch=dict(batch, status=bstat) if batch else dict(status=bstat),
               genesis=dict(gen, status=gstat) if gen else dict(status=gstat),
               total_s=meta.get("total_s") or sum(s["wall_s"] for s in stages),
               budget_s=meta.get("deadline_s"), command=meta.get("command"),
               compilation_cache=meta.get("compilation_cache"),
               work_dir=os.path.abspath(work))
    return res


def check_results(res):
    """The fields missing from a results dict (empty list: complete)."""
    miss = [k for k in TOP_FIELDS if k not in res]
    miss += [f"device.{k}" for k in DEVICE_FIELDS if k not in res.get("device", {})]
    miss += [f"install.{k}" for k in INSTALL_FIELDS if k not in res.get("install", {})]
    for i, s in enumerate(res.get("stages", [])):
        miss += [f"stages[{i}].{k}" for k in STAGE_FIELDS if k not in s]
    for i, t in enumerate(res.get("tests", [])):
        miss += [f"tests[{i}].{k}" for k in TEST_FIELDS if k not in t]
    for i, c in enumerate(res.get("throughput", {}).get("cases", [])):
        miss += [f"throughput.cases[{i}].{k}" for k in CASE_FIELDS if k not in c]
    for key in ("batch", "genesis"):
        b = res.get(key, {})
        if "status" not in b:
            miss.append(f"{key}.status")
        if b.get("status") == "ok":
            miss += [f"{key}.{k}" for k in BATCH_FIELDS if k not in b]
            for part in ("single", "batch"):
                miss += [f"{key}.{part}.{k}" for k in RUN_FIELDS if k not in b.get(part, {})]
    return miss


def _g(x, fmt="{:.3g}"):
    return "n/a" if x is None else fmt.format(x)


def write_markdown(path, res):
    d, ins = res["device"], res["install"]
    L = [f"# GPU check{' (smoke run, CPU, tiny sizes)' if res['smoke'] else ''}", "",
         f"Generated {res['date']} by `{res.get('command') or 'benchmarks/gpu_check.sh'}` "
         f"in {res['total_s']:.0f} s (budget {res.get('budget_s')} s)"
         + (f"; XLA compilation cache {res['compilation_cache']} (setup and first-run times "
            "of a rerun are smaller)" if res.get("compilation_cache") else "") + ".", "",
         f"- device: **{d.get('name')}** ({d.get('platform')}; {d.get('devices')})"
         + (f"; nvidia-smi: {d['nvidia_smi']}" if d.get("nvidia_smi") else ""),
         f"- jax {res['jax_version']}, jaxlib {res['jaxlib_version']}, "
         f"jax-cuda12-plugin {d.get('cuda_plugin')}",
         f"- install: pinned jax {ins.get('pinned')}; attempted {ins.get('attempted')}; "
         f"ok {ins.get('ok')}; {ins.get('message')}", "",
         "## Stages", "", "| stage | status | rc | wall (s) | budget (s) |", "|---|---|---:|---:|---:|"]
    L += [f"| {s['name']} | {s['status']} | {s['rc']} | {s['wall_s']:.1f} | {s['budget_s']:.0f} |"
          for s in res["stages"]]
    L += ["", "## Tests (`-n 0`, default tier)", "",
          "| group | files | status | passed | failed | errors | skipped | wall (s) |",
          "|---|---|---|---:|---:|---:|---:|---:|"]
    L += [f"| {t['group']} | {' '.join(t['files'])} | {t['status']} | {t['passed']} | "
          f"{t['failed']} | {t['errors']} | {t['skipped']} | {_g(t['wall_s'], '{:.0f}')} |"
          for t in res["tests"]]
    fails = [f for t in res["tests"] for f in t.get("failing", [])]
    if fails:
        L += ["", "Failing: " + ", ".join(f"`{f}`" for f in fails)]
    L += ["", "## Throughput (benchmarks/throughput.py scene: tiled 500-grain packing, free, "
          "Hertz-Mindlin, fixed dt)", "",
          "Ratio: body-steps/s over the baseline case's (the CPU case of this run); scaling: "
          "over the smallest N on the same device. 'first window' = the contact-rich first "
          "steps alone.", "",
          "| case | N | device | precision | steps | wall (s) | steps/s | body-steps/s | "
          "first window body-steps/s | baseline | ratio | scaling | setup+first run (s) |",
          "|---|---:|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    for c in res["throughput"]["cases"]:
        L.append(f"| {c['case']} | {c['n']} | {c['platform']} | {c['precision']} | {c['steps']} | "
                 f"{c['wall_s']:.3f} | {c['steps_per_s']:.3g} | {c['body_steps_per_s']:.3g} | "
                 f"{_g(c.get('window_body_steps_per_s'))} | {c['baseline']} | {c['ratio']:.3g} | "
                 f"{_g(c.get('scaling_ratio'))} | "
                 f"{_g((c.get('setup_s') or 0) + (c.get('first_run_s') or 0), '{:.1f}')} |")
    for m in res["throughput"]["missing"]:
        L.append(f"| {m['case']} | | | | | {m['status']} | | | | | | | |")
    titles = dict(batch="Batch: vmapped AG-size packings, fixed steps",
                  genesis="Batch: genesis of the AG specimen, `Genesis.run(max_steps)`")
    for key, title in titles.items():
        b = res[key]
        L += ["", f"## {title}", ""]
        if b.get("status") != "ok":
            L.append(f"not measured: {b.get('status')}")
            continue
        L += [f"{b['config']}, {b['precision']}, {b['bodies_per_member']} bodies per member, "
              f"{b['platform']}. Baseline: one member alone (single); ratio: {b['ratio_meaning']}.",
              "", "| run | members | steps | wall (s) | steps/s | member-steps/s | body-steps/s | "
              "rebuilds | setup + warm-up (s) | compile in timed run (s) | ratio |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for part, ratio in (("single", 1.0), ("batch", b["ratio"])):
            r = b[part]
            L.append(f"| {part} | {r['members']} | {r['steps']} | {r['wall_s']:.3f} | "
                     f"{r['steps_per_s']:.3g} | {r['member_steps_per_s']:.3g} | "
                     f"{r['body_steps_per_s']:.3g} | {r['rebuilds']} | "
                     f"{r['setup_s'] + r['first_run_s']:.1f} | {r['compile_timed_s']:.2f} | "
                     f"{ratio:.3g} |")
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


def report(work, results, smoke=False):
    res = build_report(work, smoke)
    os.makedirs(results, exist_ok=True)
    _dump(os.path.join(results, "gpu_check.json"), res)
    write_markdown(os.path.join(results, "gpu_check.md"), res)
    miss = check_results(res)
    print(f"wrote {results}/gpu_check.json and gpu_check.md"
          + (f"; MISSING FIELDS: {miss}" if miss else ""))
    return res


def smoke(work, results=None, n=500, steps=20, members=2):
    """The Python part of the smoke mode in one process (tests/test_gpu_check.py): env, one
    tiny throughput case (its own baseline), a tiny float32 batch, then the report (no tests,
    no genesis: gpu_check.sh --smoke runs every stage)."""
    os.makedirs(work, exist_ok=True)
    rows, t_all = [], time.time()

    def stage(name, fn, path):
        t = time.time()
        try:
            _dump(path, fn())
            st, rc = "ok", 0
        except Exception as exc:     # recorded, the run goes on
            print(f"stage {name} failed: {exc!r}")
            st, rc = f"failed: {type(exc).__name__}", 1
        rows.append(f"{name}\t{rc}\t{time.time() - t:.2f}\t0\t{st}\n")

    stage("env", env_info, os.path.join(work, "env.json"))
    _dump(os.path.join(work, "setup.json"), dict(pinned=None, attempted=False, ok=False,
                                                 message="smoke (in-process): no install"))
    stage(f"tp_cpu_{n}", lambda: throughput_case(n, steps, name=f"tp_cpu_{n}"),
          os.path.join(work, f"tp_cpu_{n}.json"))
    stage("batch", lambda: batch_case(members, steps, "float32"),
          os.path.join(work, "batch.json"))
    with open(os.path.join(work, "stages.tsv"), "w") as fh:
        fh.writelines(rows)
    _dump(os.path.join(work, "meta.json"), dict(total_s=time.time() - t_all, deadline_s=None,
                                                command="gpu_check.py smoke", test_groups={}))
    return report(work, results or work, smoke=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("env")
    p.add_argument("out")
    p = sub.add_parser("throughput")
    p.add_argument("out")
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--precision", default="float32", choices=("float32", "float64"))
    p = sub.add_parser("batch")
    p.add_argument("out")
    p.add_argument("--members", type=int, default=16)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--precision", default=None, choices=("float32", "float64"),
                   help="default: the AG config's")
    p = sub.add_parser("genesis")
    p.add_argument("out")
    p.add_argument("--members", type=int, default=16)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--check-every", type=int, default=None)
    p.add_argument("--config", default=AG)
    p = sub.add_parser("report")
    p.add_argument("work")
    p.add_argument("results")
    p.add_argument("--smoke", action="store_true")
    p = sub.add_parser("smoke")
    p.add_argument("work")
    a = ap.parse_args()
    if a.cmd == "env":
        info = env_info()
        print(f"jax {info['jax_version']} (jaxlib {info['jaxlib_version']}, cuda plugin "
              f"{info['cuda_plugin']}): jax.devices() = {info['devices']}")
        _dump(a.out, info)
    elif a.cmd == "throughput":
        name = os.path.basename(a.out)[:-5]
        c = throughput_case(a.n, a.steps, a.precision, a.repeats, name=name)
        print(f"{name}: N={c['n']} {c['platform']} {c['precision']}: {c['steps']} steps in "
              f"{c['wall_s']:.3f} s = {c['steps_per_s']:.3g} steps/s, "
              f"{c['body_steps_per_s']:.3g} body-steps/s (setup {c['setup_s']:.1f} s, first run "
              f"{c['first_run_s']:.1f} s, rebuilds {c['rebuilds']})")
        _dump(a.out, c)
    elif a.cmd in ("batch", "genesis"):
        b = (batch_case(a.members, a.steps, a.precision) if a.cmd == "batch" else
             genesis_case(a.members, a.steps, a.config, check_every=a.check_every))
        for part in ("single", "batch"):
            r = b[part]
            print(f"{a.cmd} {part}: {r['members']} x {r['bodies']} bodies, {r['steps']} steps in "
                  f"{r['wall_s']:.3f} s = {r['member_steps_per_s']:.3g} member-steps/s, "
                  f"{r['body_steps_per_s']:.3g} body-steps/s (setup {r['setup_s']:.1f} s, "
                  f"warm-up {r['first_run_s']:.1f} s, rebuilds {r['rebuilds']})")
        print(f"{a.cmd} ratio (member-steps/s, {b['members']} members / 1): {b['ratio']:.3g}")
        _dump(a.out, b)
    elif a.cmd == "report":
        report(a.work, a.results, a.smoke)
    elif a.cmd == "smoke":
        res = smoke(a.work)
        miss = check_results(res)
        sys.exit(1 if miss else 0)


if __name__ == "__main__":
    main()
