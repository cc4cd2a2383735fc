"""Shared pieces of the benchmark scripts."""
import json
import os
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
RESULTS = os.path.join(HERE, "results")


def num(value):
    """A result value as a float: NaN where the analysis reported it unavailable (None)."""
    return float("nan") if value is None else float(value)


def fmt(value, scale=1.0, digits=1):
    """A result value scaled and formatted, or 'n/a' where it is unavailable (None)."""
    return "n/a" if value is None else f"{value * scale:.{digits}f}"


def write_report(name, lines):
    """Write the lines of a results file to benchmarks/results/<name> and print them."""
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, name), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def central_difference(fn, values, key, rel):
    """(fn(values with key * (1 + rel)) - fn(values with key * (1 - rel))) / (2 h), h = rel
    values[key]: the derivative of a scalar function of a dict of named parameters."""
    h = rel * float(values[key])
    return (float(fn(dict(values, **{key: values[key] + h})))
            - float(fn(dict(values, **{key: values[key] - h})))) / (2 * h)


def read_cached(cache, key):
    """The JSON value kept under key in the file `cache` (see cached), or None."""
    if cache and os.path.exists(cache):
        with open(cache) as fh:
            return json.load(fh).get(key)
    return None


def cached(cache, key, compute):
    """compute() once: its JSON result is kept in the file `cache` (None: no file) under key,
    so a part measured by an earlier (or parallel) run of a script is reused. The file is
    re-read before writing so that parallel runs add to it rather than overwrite it."""
    hit = read_cached(cache, key)
    if hit is not None:
        return hit
    out = compute()
    if cache:
        data = {}
        if os.path.exists(cache):
            with open(cache) as fh:
                data = json.load(fh)
        data[key] = out
        tmp = cache + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(data, fh, default=lambda o: o.tolist() if hasattr(o, "tolist") else float(o))
        os.replace(tmp, cache)
    return out


def run_header(meta):
    """The line every results file opens with: machine, versions, commit (as the script
    loaded it), load, run time."""
    return (f"Machine: {meta['machine']}; jax {meta['jax']}; git {meta['git_head']}"
            + (f" with uncommitted engine changes in {', '.join(meta['engine_files_modified'])}"
               if meta["engine_files_modified"] else "")
            + (" (the engine on disk changed while it ran; these results are from the tree it "
               "started with)" if meta.get("engine_changed_during_run") else "")
            + f"; 1-min load average before / after {meta['load_before']} / {meta['load_after']} "
            f"(other jobs shared the 2 cores when above ~1); total script time {meta['total_s']:.0f} s. ")


def specimen(path, n=1, cfg=None):
    """(scene, systems, material cfg, regions) of a saved material: n stacked copies of its
    System and the measurement spheres it was measured with. cfg: the material config, if
    not the one stored in the file."""
    import jax
    import jax.numpy as jnp
    from jaxdem.procedures.genesis import load_material, material_regions
    scene, system, mcfg, _ = load_material(path, cfg)
    systems = jax.tree_util.tree_map(lambda a: jnp.stack([a] * n), system)
    return scene, systems, mcfg, material_regions(mcfg, system.walls)


def _git(*a):
    import subprocess
    try:
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                              timeout=20).stdout.rstrip("\n")
    except Exception:
        return ""


def _engine_state():
    """(commit, engine files that differ from it)."""
    return (_git("rev-parse", "--short", "HEAD"),
            [ln[3:] for ln in _git("status", "--porcelain", "--", "jaxdem").splitlines() if ln])


# the engine as this process loaded it: results belong to that tree, not to the one on
# disk when the script ends (the engine may be edited while a long benchmark runs)
_ENGINE_AT_START = _engine_state()


def run_meta(t_start, load_before):
    """Machine, jax, the git revision and modified engine files when the script started, and
    whether the engine on disk changed before it ended."""
    import platform

    import jax
    head, dirty = _ENGINE_AT_START
    return dict(machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
                        f"{jax.devices()[0].platform}",
                jax=jax.__version__, git_head=head, engine_files_modified=dirty,
                engine_changed_during_run=_engine_state() != _ENGINE_AT_START,
                total_s=time.perf_counter() - t_start,
                load_before=load_before, load_after="%.1f" % os.getloadavg()[0])


def time_run(sim, steps, warm=20, repeats=1, events=None):
    """Time `sim.run(steps)` (a jaxdem Simulation) with compilation kept out: a warm-up of
    `warm` steps and one rebuild compiles the chunk loop and the neighbour rebuild, then
    each of `repeats` timed runs starts from the state the Simulation had before the
    warm-up (its systems, neighbour buffers and rebuild count reset). events: a dict that
    a jax.monitoring listener fills with XLA compile seconds under "compile"
    (gpu_check._compile_events), or None. Returns the wall times, the best one, the
    warm-up's wall and compile seconds, compile seconds inside the timed runs and the
    rebuilds of the last run; `sim` is left at the end of the last timed run."""
    import jax
    events = {} if events is None else events
    sys0, nbrs0 = sim.systems, dict(sim.nbrs)
    t, c0 = time.time(), events.get("compile", 0.0)
    sim.run(warm)
    sim.rebuild()
    jax.block_until_ready(sim.systems)
    first, c1 = time.time() - t, events.get("compile", 0.0)
    walls = []
    for _ in range(repeats):     # from the same state each time; best repeat
        sim.systems, sim.nbrs, sim.rebuilds = sys0, dict(nbrs0), 0
        t = time.time()
        sim.run(steps)
        jax.block_until_ready(sim.systems)
        walls.append(time.time() - t)
    return dict(wall_s=min(walls), times_s=walls, first_run_s=first, compile_warm_s=c1 - c0,
                compile_timed_s=events.get("compile", 0.0) - c1, rebuilds=int(sim.rebuilds))
