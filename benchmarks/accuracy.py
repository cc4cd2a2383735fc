#!/usr/bin/env python
"""Accuracy against run time for the automatic and fixed timesteps, float32 and float64.

(a) head-on Hertz impact of two equal spheres (R 5 mm, E 29 GPa, nu 0.15, rho 2650, closing
    speed 1 m/s): peak force and contact duration against Johnson's closed form and against
    a fine-timestep float64 reference, for auto (safety 0.1 .. 0.8) and fixed dt;
(b) isotropic compression of a packing between six walls moving inward (as
    jaxdem/procedures/compress.py), continued for a fixed simulated time from one loaded
    state: final mean wall stress and grain positions against a fine-timestep (safety 0.05)
    float64 reference.

Run time is the wall clock of the time loop only: the first step of every run (which
compiles the chunk runner) and a forced neighbour rebuild (which compiles the per-instance
rebuild) happen before the clock starts; compile times are reported separately in the JSON.

    PYTHONPATH=. .venv/bin/python benchmarks/accuracy.py          # ~3-4 min on 2 CPU cores
Writes benchmarks/results/accuracy.{json,md,png}.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
RESULTS = os.path.join(HERE, "results")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_common import run_header, run_meta  # noqa: E402  (benchmarks/ is the script's folder)

from jaxdem.bodies import make_spheres  # noqa: E402
from jaxdem.procedures.compress import CompressConfig, build  # noqa: E402
from jaxdem.contacts import hill_params  # noqa: E402
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system  # noqa: E402
from jaxdem.simulate import InstabilityError, Simulation  # noqa: E402

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def enable_cache():
    """Persistent XLA cache (benchmarks/_work, gitignored): reruns skip most compilation.
    Never affects the timed loops, which exclude compilation anyway."""
    try:
        jax.config.update("jax_compilation_cache_dir", os.path.join(HERE, "_work", "jax_cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except Exception:       # older/newer jax without these options: just compile
        pass


# ======================================================================================
# two-sphere head-on impact
# ======================================================================================
def hertz_impact(r1, r2, e1, e2, nu1, nu2, rho1, rho2, v0):
    """Johnson (1985) closed form for a head-on elastic Hertz impact at closing speed v0."""
    m1 = 4.0 / 3.0 * np.pi * r1**3 * rho1
    m2 = 4.0 / 3.0 * np.pi * r2**3 * rho2
    e_star = 1.0 / ((1 - nu1**2) / e1 + (1 - nu2**2) / e2)
    r_star = r1 * r2 / (r1 + r2)
    m_star = m1 * m2 / (m1 + m2)
    d = (15.0 * m_star * v0**2 / (16.0 * e_star * np.sqrt(r_star))) ** 0.4
    return dict(delta_max=d, F_max=4.0 / 3.0 * e_star * np.sqrt(r_star) * d**1.5,
                t_c=2.9432 * d / v0, m1=m1, m2=m2)


def _rec_impact(s):
    b = s.bodies
    return dict(t=s.time, x0=b.position[0, 0], x1=b.position[1, 0], v0=b.velocity[0, 0],
                v1=b.velocity[1, 0], f=b.force[1, 0], dt=s.dt)


def impact_setup(precision="float64", mode="auto", safety=0.8, dt=1e-7, r1=5e-3, r2=5e-3,
                 e1=29e9, e2=29e9, nu=0.15, rho1=2650.0, rho2=2650.0, v0=1.0, fric=0.4,
                 skin=None, gap0=None):
    """Two spheres on the x axis closing at v0 with zero total momentum; initial gap
    gap0 (default 0.1 delta_max). Returns (scene, system, closed form, gap0)."""
    dtype = DTYPES[precision]
    cf = hertz_impact(r1, r2, e1, e2, nu, nu, rho1, rho2, v0)
    gap0 = 0.1 * cf["delta_max"] if gap0 is None else gap0
    m1, m2 = cf["m1"], cf["m2"]
    x = np.array([[-(r1 + 0.5 * gap0), 0, 0], [r2 + 0.5 * gap0, 0, 0]])
    v = np.array([[v0 * m2 / (m1 + m2), 0, 0], [-v0 * m1 / (m1 + m2), 0, 0]])
    b = make_spheres(x, [r1, r2], density=[rho1, rho2], young=[e1, e2], poisson=nu, velocity=v,
                     damping=0.0, dtype=dtype)
    skin = 0.2 * min(r1, r2) if skin is None else skin
    half = 10.0 * (r1 + r2)        # the domain is also the cell-list grid: keep it small
    policy = TimestepPolicy("auto", safety=safety) if mode == "auto" else TimestepPolicy("fixed")
    scene = Scene((PairInteraction("gg", "hill"),), (-half,) * 3, (half,) * 3, skin=skin,
                  timestep=policy, local_damping=False)
    system = make_system(scene, b, params=(hill_params(fric=fric, dtype=dtype),), dt=dt)
    return scene, system, cf, gap0


def _cat(recs):
    return {k: np.concatenate([r[k][:, 0] for r in recs if r is not None]).astype(np.float64)
            for k in recs[0]}


def start(scene, system, record, chunk, **kw):
    """A Simulation with its neighbour rebuild compiled (one forced rebuild at the initial
    positions: a no-op for the physics). Returns (sim, seconds)."""
    t_a = time.perf_counter()
    sim = Simulation(scene, system, record=record, chunk=chunk, **kw)
    sim.rebuild()
    return sim, time.perf_counter() - t_a


class Clock:
    """The first step compiles the chunk runner; the clock covers every later step."""

    def __init__(self, sim, t_setup):
        self.sim, self.t_setup = sim, t_setup
        self.t0 = self.t_compile = None

    def first(self):
        t_a = time.perf_counter()
        rec = self.sim.run(1)
        self.t0 = time.perf_counter()
        self.t_compile = self.t_setup + self.t0 - t_a
        return rec

    def stop(self):
        t0 = self.t0 if self.t0 is not None else time.perf_counter()
        return time.perf_counter() - t0, self.t_compile or self.t_setup


def run_impact(scene, system, cf, gap0, r_sum, v0, chunk=4096, max_steps=400000, repeats=3,
               reuse=None):
    """Time loop until the spheres have separated. Returns a result dict; wall_s excludes
    compilation (see Clock) and is the best of `repeats` runs of the same loop (each
    restarted from the state after the first step; the run is deterministic).

    reuse: a dict kept by the caller across fixed-dt runs of one scene and precision; the
    Simulation made on the first call is reused (its state swapped for the initial state
    with the new dt), so later runs do not pay the per-instance neighbour-list compilation."""
    x_init = np.asarray(system.bodies.position, np.float64)
    if reuse is not None and "sim" in reuse:
        sim, t_setup = reuse["sim"], 0.0
        init = reuse["initial"]
        dt_new = jnp.full_like(init.dt, system.dt)
        init = init.replace(dt=dt_new)
        if hasattr(init, "dt_prev"):          # engines with a staggered variable-step kick
            init = init.replace(dt_prev=dt_new)
        sim.systems = init
    else:
        sim, t_setup = start(scene, system, _rec_impact, chunk)
        if reuse is not None:
            reuse.update(sim=sim, initial=sim.systems)
    clock = Clock(sim, t_setup)
    err, walls = None, []
    try:
        first = clock.first()
    except InstabilityError as exc:
        first, err = None, exc
    after_first = sim.systems

    def loop():
        sim.systems = after_first
        t_end = gap0 / v0 + 1.6 * cf["t_c"]
        recs, steps = [first], 1
        t0 = time.perf_counter()
        try:
            while steps < max_steps:
                time_now, dt_now = float(sim.system.time), float(sim.system.dt)
                if time_now >= t_end:
                    g = _cat(recs)
                    gap = g["x1"] - g["x0"] - r_sum
                    if gap[-1] > 0 and (gap < 0).any():
                        break
                    t_end += 0.25 * cf["t_c"]       # not separated yet
                n = int(np.clip((t_end - time_now) / dt_now + 1, 1, max_steps - steps))
                recs.append(sim.run(n))
                steps = int(sim.system.step)
        except InstabilityError as exc:
            return recs, time.perf_counter() - t0, exc
        return recs, time.perf_counter() - t0, None

    recs = [first]
    for _ in range(repeats if err is None else 0):
        recs, w, err = loop()
        walls.append(w)
        if err is not None:
            break
    out = dict(wall_s=min(walls) if walls else 0.0, compile_s=clock.t_compile or t_setup,
               steps=int(sim.system.step))
    e = sim.system.energy
    out["energy_balance_rel"] = float(abs(e.balance()) / max(float(e.available()), 1e-300))
    if err is not None:
        out.update(stable=False, error=str(err), error_kind=getattr(err, "kind", None),
                   error_step=getattr(err, "step", None))
        return out
    rec = _cat(recs)
    t = np.concatenate([[0.0], rec["t"]])
    gap = np.concatenate([[x_init[1, 0] - x_init[0, 0] - r_sum], rec["x1"] - rec["x0"] - r_sum])
    f = np.concatenate([[0.0], rec["f"]])
    dts = np.concatenate([[np.nan], rec["dt"]])
    inside = gap < 0
    if not inside.any():
        out.update(stable=True, error="no contact recorded")
        return out
    i1 = int(np.argmax(inside))
    i2 = len(inside) - 1 - int(np.argmax(inside[::-1]))
    if i2 + 1 >= len(gap):
        out.update(stable=True, error="did not separate")
        return out

    def cross(a, b):      # gap is piecewise linear in t between leapfrog samples
        return t[a] + (t[b] - t[a]) * gap[a] / (gap[a] - gap[b])

    t_in, t_out = cross(i1 - 1, i1), cross(i2, i2 + 1)
    v_rel_after = rec["v1"][-1] - rec["v0"][-1]
    out.update(stable=True, F_peak=float(f[inside].max()), t_c=float(t_out - t_in),
               delta_peak=float(-gap.min()), restitution=float(v_rel_after / v0),
               contact_steps=int(inside.sum()), dt_contact_min=float(np.nanmin(dts[i1:i2 + 1])),
               dt_contact_max=float(np.nanmax(dts[i1:i2 + 1])),
               err_F_closed=float(abs(f[inside].max() / cf["F_max"] - 1)),
               err_tc_closed=float(abs((t_out - t_in) / cf["t_c"] - 1)))
    return out


def impact_sweep(log):
    r, v0 = 5e-3, 1.0
    cf = hertz_impact(r, r, 29e9, 29e9, 0.15, 0.15, 2650.0, 2650.0, v0)
    rows = []
    # fine float64 reference: fixed dt = t_c / 20000
    dt_ref = cf["t_c"] / 20000
    sc, s, _, g0 = impact_setup("float64", "fixed", dt=dt_ref)
    ref = run_impact(sc, s, cf, g0, 2 * r, v0)
    ref.update(case="impact", precision="float64", mode="fixed", param=dt_ref, dt=dt_ref,
               reference=True)
    log(f"impact reference dt={dt_ref:.3g}: F={ref['F_peak']:.6g} N (closed {cf['F_max']:.6g}), "
        f"t_c={ref['t_c']:.6g} s (closed {cf['t_c']:.6g}), e={ref['restitution']:.8f}, "
        f"{ref['wall_s']:.2f} s")
    for prec in ("float64", "float32"):
        safeties = (0.8, 0.4, 0.2, 0.1) + ((0.05, 0.025) if prec == "float64" else ())
        for safety in safeties:
            sc, s, _, g0 = impact_setup(prec, "auto", safety=safety)
            res = run_impact(sc, s, cf, g0, 2 * r, v0)
            res.update(case="impact", precision=prec, mode="auto", param=safety)
            rows.append(res)
        reuse = {}
        for dt in (2e-5, 1e-5, 5e-6, 2e-6, 1e-6, 3e-7, 1e-7, 3e-8):
            sc, s, _, g0 = impact_setup(prec, "fixed", dt=dt)
            res = run_impact(sc, s, cf, g0, 2 * r, v0, reuse=reuse)
            res.update(case="impact", precision=prec, mode="fixed", param=dt, dt=dt)
            rows.append(res)
    for res in rows:
        if res.get("F_peak") is not None:
            res["err_F_ref"] = abs(res["F_peak"] / ref["F_peak"] - 1)
            res["err_tc_ref"] = abs(res["t_c"] / ref["t_c"] - 1)
            res["err_restitution"] = abs(res["restitution"] - ref["restitution"])
        log(_fmt_impact(res))
    return cf, ref, rows


def variable_step_diagnostic(safeties=(0.8, 0.4, 0.2, 0.1, 0.05, 0.025, 0.0125)):
    """Pure-numpy 1-D model of the same impact with the engine's auto rule
    (dt = safety sqrt(m / (k_n + k_s)) at max(delta, delta_impact(v_n)), recomputed every
    step) integrated two ways: the engine's kick v += F/m dt_n (dynamics/integrate.py) and
    the staggered variable-step kick v += F/m (dt_{n-1} + dt_n)/2. Returns |1 - e| for both:
    the first falls only linearly with the safety factor, the second quadratically."""
    r, v0, e, nu, rho = 5e-3, 1.0, 29e9, 0.15, 2650.0
    m = 4 / 3 * np.pi * r**3 * rho
    ms, rs = m / 2, r / 2
    hn = 4 / 3 * e / (2 * (1 - nu**2)) * np.sqrt(rs)
    g_mod = e / (2 * (1 + nu))
    ss = 8 * (g_mod / (2 * (2 - nu))) * np.sqrt(rs)

    def rule(delta, vn, safety):
        d = max(delta, (1.25 * ms * vn**2 / hn) ** 0.4)
        return safety * np.sqrt(m / ((1.5 * hn + ss) * np.sqrt(d)))

    def run(safety, staggered):
        gap, u, f, dt_prev = 1.5e-6, -v0, 0.0, None
        dt = rule(-gap, u, safety)
        for n in range(10**6):
            u += f / ms * (dt if dt_prev is None or not staggered else 0.5 * (dt + dt_prev))
            gap += u * dt
            f = hn * max(-gap, 0.0) ** 1.5
            dt_prev, dt = dt, rule(-gap, u, safety)
            if gap > 0 and u > 0 and n > 5:
                return abs(u / v0 - 1)

    return [dict(safety=sf, engine_kick=run(sf, False), staggered_kick=run(sf, True))
            for sf in safeties]


def _fmt_impact(r):
    lab = f"impact {r['precision']} {r['mode']} {r['param']:.3g}"
    if not r.get("stable", False) or "F_peak" not in r:
        return f"{lab}: {r.get('error')}"
    return (f"{lab}: dt {r['dt_contact_min']:.3g}..{r['dt_contact_max']:.3g}, "
            f"{r['contact_steps']} contact steps, F err {r['err_F_closed']:.2e} (cf) "
            f"{r['err_F_ref']:.2e} (ref), t_c err {r['err_tc_closed']:.2e} / {r['err_tc_ref']:.2e}, "
            f"|de| {r['err_restitution']:.1e}, {r['wall_s'] * 1e3:.1f} ms")


# ======================================================================================
# isotropic compression of a packing
# ======================================================================================
def _rec_compress(s):
    w = s.walls
    return dict(t=s.time, fn=-jnp.sum(w.plane_force * w.normal, -1), pt=w.point, dt=s.dt)


def _stress(fn, pt):
    """Mean normal stress on the six walls over the current face areas (as compress.measure)."""
    ext = pt[..., 1::2, :] - pt[..., 0::2, :]
    lx, ly, lz = np.abs(ext[..., 0, 0]), np.abs(ext[..., 1, 1]), np.abs(ext[..., 2, 2])
    areas = np.stack([ly * lz, ly * lz, lz * lx, lz * lx, lx * ly, lx * ly], -1)
    return np.mean(fn / areas, -1)


def compress_setup(precision, safety, n_grains, wall_speed, fric, seed):
    cfg = CompressConfig(n_grains=n_grains, cloud_porosity=0.71, precision=precision,
                         safety=safety, fric=fric, seed=seed)
    scene, system, size = build(cfg)
    w = system.walls
    w = w.replace(velocity=jnp.asarray(np.asarray(w.normal) * wall_speed, w.point.dtype))
    return scene, system.replace(walls=w), cfg


def run_compress(scene, system, t_final, chunk=1000, cap=3.0):
    recs, err = [], None
    sim, t_setup = start(scene, system, _rec_compress, chunk, capacity_multiplier=cap)
    s0 = sim.system                                # initialized state at t = 0
    rec0 = dict(t=np.zeros(1), fn=np.asarray(_rec_compress(s0)["fn"], np.float64)[None],
                pt=np.asarray(s0.walls.point, np.float64)[None])
    clock = Clock(sim, t_setup)
    try:
        recs.append(clock.first())
        while float(sim.system.time) < t_final:
            n = int(np.clip((t_final - float(sim.system.time)) / float(sim.system.dt) + 1, 1, 10**6))
            recs.append(sim.run(n))
    except InstabilityError as exc:
        err = exc
    wall, t_compile = clock.stop()
    s = sim.system
    out = dict(wall_s=wall, compile_s=t_compile, steps=int(s.step), rebuilds=sim.rebuilds,
               reallocations=sim.reallocations)
    e = s.energy
    out["energy_balance_rel"] = float(abs(e.balance()) / max(float(e.available()), 1e-300))
    if err is not None:
        out.update(stable=False, error=str(err))
        return out, None
    rec = _cat_multi(recs)
    t = np.concatenate([rec0["t"], rec["t"]])
    stress = _stress(np.concatenate([rec0["fn"], rec["fn"]]), np.concatenate([rec0["pt"], rec["pt"]]))
    k = int(np.searchsorted(t, t_final))          # t[k-1] < T <= t[k]
    a = (t_final - t[k - 1]) / (t[k] - t[k - 1])
    sig = float((1 - a) * stress[k - 1] + a * stress[k])
    # time average over [0, T] (trapezoid on the step samples, the last interval cut at T)
    tt = np.concatenate([t[:k], [t_final]])
    ss = np.concatenate([stress[:k], [sig]])
    sig_mean = float(np.sum(0.5 * (ss[1:] + ss[:-1]) * np.diff(tt)) / t_final)
    # leapfrog drift is exact-linear within a step: x(T) = x - v_{n-1/2} (t_n - T)
    x = np.asarray(s.bodies.position, np.float64)
    v = np.asarray(s.bodies.velocity, np.float64)
    x_t = x - v * (float(s.time) - t_final)
    out.update(stable=True, stress_Pa=sig, stress_mean_Pa=sig_mean, dt_min=float(rec["dt"].min()),
               dt_max=float(rec["dt"].max()), t_end=float(s.time))
    return out, dict(x=x_t, r=np.asarray(s.bodies.radius, np.float64))


def _cat_multi(recs):
    recs = [r for r in recs if r is not None]
    return {k: np.concatenate([r[k][:, 0] for r in recs]).astype(np.float64) for k in recs[0]}


def _cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def prepare_packing(log, n_grains, wall_speed, fric, seed, target_stress, max_steps=40000):
    """compress.build cloud compressed (float64, auto 0.8) until the mean wall stress passes
    target_stress; returns (scene, System with clock and energy ledger reset, cfg, info).
    Pair histories (shear) and wall velocities are kept: the benchmark continues the same
    compression from this loaded state."""
    sc, s, cfg = compress_setup("float64", 0.8, n_grains, wall_speed, fric, seed)
    t0 = time.perf_counter()
    sim = Simulation(sc, s, record=None, chunk=250, capacity_multiplier=3.0)
    from jaxdem.procedures.compress import measure
    p = 0.0
    while p < target_stress:
        if int(sim.system.step) >= max_steps:
            raise RuntimeError(f"packing did not reach {target_stress} Pa in {max_steps} steps")
        sim.run(250)
        p, porosity = measure(sim.system)
    st = sim.system
    info = dict(prep_steps=int(st.step), prep_time_s=float(st.time), prep_stress_Pa=p,
                prep_porosity=porosity, prep_wall_s=time.perf_counter() - t0)
    log(f"packing prepared: {info['prep_steps']} steps, t = {info['prep_time_s']:.4g} s, "
        f"stress {p:.4g} Pa, box porosity {porosity:.4f} ({info['prep_wall_s']:.0f} s with compile)")
    st = st.replace(step=jnp.zeros_like(st.step), time=jnp.zeros_like(st.time),
                    energy=jax.tree_util.tree_map(jnp.zeros_like, st.energy))
    return sc, st, cfg, info


def compress_sweep(log, n_grains, t_final, wall_speed=0.5, fric=0.3, seed=7,
                   target_stress=1e5, ref_safety=0.05, safeties=(0.8, 0.4, 0.2, 0.1)):
    import dataclasses
    sc, st0, cfg, info = prepare_packing(log, n_grains, wall_speed, fric, seed, target_stress)

    def scene_with(safety):
        return dataclasses.replace(sc, timestep=dataclasses.replace(sc.timestep, safety=safety))

    ref, ref_state = run_compress(scene_with(ref_safety), st0, t_final)
    ref.update(case="compress", precision="float64", mode="auto", param=ref_safety, reference=True)
    if not ref.get("stable"):
        raise RuntimeError(f"compression reference failed: {ref.get('error')}")
    log(f"compress reference safety {ref_safety}: stress {ref['stress_Pa']:.6g} Pa, "
        f"{ref['steps']} steps, dt {ref['dt_min']:.3g}..{ref['dt_max']:.3g}, {ref['wall_s']:.1f} s, "
        f"balance {ref['energy_balance_rel']:.1e}")
    def compare(res, state, label):
        if state is not None:
            d = np.linalg.norm(state["x"] - ref_state["x"], axis=1) / ref_state["r"]
            res.update(err_stress_ref=abs(res["stress_Pa"] / ref["stress_Pa"] - 1),
                       err_stress_mean_ref=abs(res["stress_mean_Pa"] / ref["stress_mean_Pa"] - 1),
                       err_pos_rms=float(np.sqrt(np.mean(d**2))), err_pos_max=float(d.max()))
            log(f"compress {label}: stress {res['stress_Pa']:.6g} Pa (err {res['err_stress_ref']:.2e}, "
                f"time-mean err {res['err_stress_mean_ref']:.2e}), pos rms/R {res['err_pos_rms']:.2e} "
                f"max/R {res['err_pos_max']:.2e}, {res['steps']} steps, "
                f"dt {res['dt_min']:.3g}..{res['dt_max']:.3g}, {res['wall_s']:.1f} s, "
                f"balance {res['energy_balance_rel']:.1e}")
        else:
            log(f"compress {label}: {res.get('error')}")

    # chaos floor: the reference run again from positions moved by 1e-9 R (random directions)
    rng = np.random.default_rng(0)
    r0 = np.asarray(st0.bodies.radius)
    kick = rng.normal(size=r0.shape + (3,))
    kick *= (1e-9 * r0 / np.linalg.norm(kick, axis=1))[:, None]
    st_p = st0.replace(bodies=st0.bodies.replace(position=st0.bodies.position + kick))
    floor, fstate = run_compress(scene_with(ref_safety), st_p, t_final)
    floor.update(case="compress", precision="float64", mode="perturbed", param=ref_safety)
    compare(floor, fstate, f"float64 safety {ref_safety}, positions moved by 1e-9 R (floor)")
    rows = []
    for prec in ("float64", "float32"):
        for safety in safeties:
            res, state = run_compress(scene_with(safety), _cast(st0, DTYPES[prec]), t_final)
            res.update(case="compress", precision=prec, mode="auto", param=safety)
            compare(res, state, f"{prec} safety {safety}")
            rows.append(res)
    ref["floor"] = floor
    info.update(n_grains=n_grains, t_final_s=t_final, wall_speed_m_s=wall_speed, fric=fric,
                seed=seed, d_lo=cfg.d_lo, d_hi=cfg.d_hi, local_damping=cfg.damping,
                wall_emod=cfg.wall_emod, cloud_porosity=cfg.cloud_porosity, ref_safety=ref_safety,
                target_stress_Pa=target_stress)
    return info, ref, rows


# ======================================================================================
# output
# ======================================================================================
def _g(x, f="{:.3g}"):
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f.format(x)


def write_markdown(path, meta, cf, impact_ref, impact_rows, comp_info, comp_ref, comp_rows,
                   diag):
    L = ["# Accuracy against run time", "",
         run_header(meta) +
         "Run time = wall clock of the time loop only (compilation excluded, listed separately "
         "in the JSON). Command: `PYTHONPATH=. .venv/bin/python benchmarks/accuracy.py`.", "",
         "## (a) Head-on Hertz impact, two spheres R = 5 mm, E = 29 GPa, nu = 0.15, "
         "rho = 2650, closing speed 1 m/s", "",
         f"Closed form (Johnson): delta_max = {cf['delta_max']:.6g} m, F_max = {cf['F_max']:.6g} N, "
         f"t_c = {cf['t_c']:.6g} s.  Reference (float64, fixed dt = t_c/20000 = "
         f"{impact_ref['dt']:.3g} s): F = {impact_ref['F_peak']:.6g} N "
         f"(err vs closed form {impact_ref['err_F_closed']:.1e}), t_c = {impact_ref['t_c']:.6g} s "
         f"(err {impact_ref['err_tc_closed']:.1e}), restitution {impact_ref['restitution']:.8f}.", "",
         "Peak force = largest sampled contact force; contact duration from the zero crossings "
         "of the gap (linear between leapfrog samples). |de| = error of the coefficient of "
         "restitution vs the reference (energy error of the scheme). Run time = best of 3; for "
         "two bodies it is the fixed host cost of the chunk loop (tens of ms), not the steps.", "",
         "| precision | timestep | dt in contact (s) | contact steps | F err vs closed | "
         "F err vs ref | t_c err vs closed | t_c err vs ref | abs(de) | run time (ms) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in impact_rows:
        ts = f"auto, safety {r['param']}" if r["mode"] == "auto" else f"fixed {r['param']:.3g} s"
        if "F_peak" not in r:
            L.append(f"| {r['precision']} | {ts} | - | - | {r.get('error')} | | | | | "
                     f"{r['wall_s'] * 1e3:.1f} |")
            continue
        L.append(f"| {r['precision']} | {ts} | {r['dt_contact_min']:.3g} - {r['dt_contact_max']:.3g} | "
                 f"{r['contact_steps']} | {r['err_F_closed']:.2e} | {r['err_F_ref']:.2e} | "
                 f"{r['err_tc_closed']:.2e} | {r['err_tc_ref']:.2e} | {r['err_restitution']:.1e} | "
                 f"{r['wall_s'] * 1e3:.1f} |")
    ci = comp_info
    L += ["", f"## (b) Isotropic compression, {ci['n_grains']} grains", "",
          f"Grains d = U({ci['d_lo'] * 1e3:.0f}, {ci['d_hi'] * 1e3:.0f}) mm, E 29 GPa, hill law "
          f"mu = {ci['fric']}, local damping {ci['local_damping']}; cloud (porosity "
          f"{ci['cloud_porosity']}, compress.build, seed {ci['seed']}) in six box walls (linear, "
          f"E* = {ci['wall_emod']:.2g} Pa) moving inward at {ci['wall_speed_m_s']} m/s. The cloud is "
          f"first compressed once (float64, safety 0.8, {ci['prep_steps']} steps, "
          f"{ci['prep_time_s'] * 1e3:.1f} ms simulated) to a mean wall stress of "
          f"{ci['prep_stress_Pa'] / 1e3:.0f} kPa (box porosity {ci['prep_porosity']:.3f}); from that "
          f"loaded state (pair histories kept, clock and energy ledger reset, cast to float32 for "
          f"the float32 runs) every run continues the same compression for {ci['t_final_s'] * 1e3:g} ms. "
          f"Error measures at exactly t = {ci['t_final_s'] * 1e3:g} ms: mean wall stress over the "
          f"current face areas (interpolated between the two steps around t), its time average "
          f"over the {ci['t_final_s'] * 1e3:g} ms, and grain centres (moved back to t along the "
          f"leapfrog drift), against a float64 run at safety {ci['ref_safety']}: stress "
          f"{comp_ref['stress_Pa']:.6g} Pa (time average {comp_ref['stress_mean_Pa']:.6g} Pa), "
          f"{comp_ref['steps']} steps, {comp_ref['wall_s']:.1f} s, energy balance "
          f"{comp_ref['energy_balance_rel']:.1e} of the energy available. The first row repeats the "
          f"reference with every grain moved by 1e-9 R: the spread that any perturbation (rounding "
          f"included) grows to in this time, i.e. the floor below which no timestep or precision "
          f"can be judged.", "",
          "| precision | safety | steps | dt range (s) | stress (Pa) | stress err vs ref | "
          "time-mean stress err | position err rms / R | max / R | energy balance / available | "
          "run time (s) |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    floor = comp_ref.get("floor")
    for r in ([floor] if floor else []) + list(comp_rows):
        lab = (f"{r['param']}, grains moved 1e-9 R (floor)" if r["mode"] == "perturbed"
               else f"{r['param']}")
        if not r.get("stable"):
            L.append(f"| {r['precision']} | {lab} | {r['steps']} | - | {r.get('error')} | | | | | | "
                     f"{r['wall_s']:.2f} |")
            continue
        L.append(f"| {r['precision']} | {lab} | {r['steps']} | {r['dt_min']:.3g} - "
                 f"{r['dt_max']:.3g} | {r['stress_Pa']:.5g} | {_g(r.get('err_stress_ref'), '{:.2e}')} | "
                 f"{_g(r.get('err_stress_mean_ref'), '{:.2e}')} | "
                 f"{_g(r.get('err_pos_rms'), '{:.2e}')} | {_g(r.get('err_pos_max'), '{:.2e}')} | "
                 f"{r['energy_balance_rel']:.1e} | {r['wall_s']:.2f} |")
    eng = {r["param"]: r.get("err_restitution") for r in impact_rows
           if r["mode"] == "auto" and r["precision"] == "float64"}
    fixed = {r["param"]: r.get("err_restitution") for r in impact_rows
             if r["mode"] == "fixed" and r["precision"] == "float64"}
    L += ["", "### Energy error of the auto timestep: variable-step kick", "",
          "With a step that changes every step the staggered leapfrog is second order only if "
          "the velocity kick spans (dt_{n-1} + dt_n)/2; kicking with dt_n is first order. "
          "The table sets the engine's measured |de| (float64, auto) beside a pure-numpy 1-D "
          "model of the same impact with the same dt rule, integrated both ways:", "",
          "| safety | engine (measured) | 1-D model, kick dt_n | 1-D model, kick (dt_{n-1}+dt_n)/2 |",
          "|---|---|---|---|"]
    for d in diag:
        L.append(f"| {d['safety']} | {_g(eng.get(d['safety']), '{:.2e}')} | {d['engine_kick']:.2e} | "
                 f"{d['staggered_kick']:.2e} |")
    if eng.get(0.05) and eng.get(0.025):
        ratio = eng[0.05] / max(eng[0.025], 1e-300)
        L += ["", f"Measured |de|: {eng[0.05]:.1e} at safety 0.05, {eng[0.025]:.1e} at 0.025 "
              f"(ratio {ratio:.3g}; about 2 would mean first order, the dt_n kick; 4 or more "
              f"second order, the staggered kick: "
              f"{'first order' if ratio < 3 else 'second order'} here. Single ratios are noisy: "
              f"the phase of contact entry within a step varies with dt). "
              f"For comparison the fixed step dt = 1e-6 s (like safety 0.1) gives |de| "
              f"{_g(fixed.get(1e-6), '{:.1e}')}."]
    L += ["", "Plot: `accuracy.png` (error against run time, log-log)."]
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


def write_plot(path, impact_rows, comp_rows, floor=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    ax = axes[0]
    colors = {"float64": "C0", "float32": "C3"}
    for prec in ("float64", "float32"):
        for mode, mk in (("auto", "o"), ("fixed", "s")):
            rs = [r for r in impact_rows if r["precision"] == prec and r["mode"] == mode
                  and "err_F_ref" in r]
            if not rs:
                continue
            rs = sorted(rs, key=lambda r: -r["param"])      # coarse to fine
            t = np.array([r["wall_s"] for r in rs])
            for key, ls, name in (("err_F_ref", "-", "peak force"), ("err_tc_ref", ":", "t_c")):
                e = np.maximum([r[key] for r in rs], 1e-16)
                o = np.arange(len(rs))
                ax.loglog(t[o], e[o], ls, marker=mk, color=colors[prec], mfc="none" if ls == ":" else None,
                          label=f"impact {prec} {mode}: {name}")
            for r in rs:
                lab = f"{r['param']}" if mode == "auto" else f"{r['param']:.0e}"
                ax.annotate(lab, (r["wall_s"], max(r["err_F_ref"], 1e-16)), fontsize=6,
                            textcoords="offset points", xytext=(3, 2))
    ax.set_xlabel("run time of the time loop (s)")
    ax.set_ylabel("relative error vs float64 fine-dt reference")
    ax.set_title("(a) Hertz impact (labels: safety / fixed dt; lines coarse to fine)")
    ax.legend(fontsize=6)
    ax = axes[1]
    for prec in ("float64", "float32"):
        rs = [r for r in comp_rows if r["precision"] == prec and "err_stress_ref" in r]
        if not rs:
            continue
        rs = sorted(rs, key=lambda r: -r["param"])          # coarse to fine
        t = np.array([r["wall_s"] for r in rs])
        o = np.arange(len(rs))
        for key, ls, mk, name in (("err_stress_ref", "-", "o", "final wall stress"),
                                  ("err_stress_mean_ref", "--", "^", "time-mean wall stress"),
                                  ("err_pos_rms", ":", "s", "positions (rms / R)")):
            e = np.maximum([r[key] for r in rs], 1e-16)
            ax.loglog(t[o], e[o], ls, marker=mk, color=colors[prec],
                      label=f"compression {prec}: {name}")
        for r in rs:
            ax.annotate(f"{r['param']}", (r["wall_s"], max(r["err_stress_ref"], 1e-16)), fontsize=7,
                        textcoords="offset points", xytext=(3, 2))
    if floor and "err_stress_ref" in floor:
        for key, ls, name in (("err_stress_ref", "-", "final stress"),
                              ("err_stress_mean_ref", "--", "time-mean stress"),
                              ("err_pos_rms", ":", "positions")):
            ax.axhline(max(floor[key], 1e-16), color="grey", ls=ls, lw=0.8,
                       label=f"floor (reference from grains moved 1e-9 R): {name}")
    ax.set_xlabel("run time of the time loop (s)")
    ax.set_ylabel("relative error vs float64 safety-0.05 reference")
    ax.set_title("(b) isotropic compression (labels: safety)")
    ax.legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grains", type=int, default=150)
    ap.add_argument("--t-final", type=float, default=0.003,
                    help="compression time from the loaded state (s)")
    ap.add_argument("--target-stress", type=float, default=1e5,
                    help="mean wall stress of the loaded starting state (Pa)")
    ap.add_argument("--cache", action="store_true",
                    help="persistent XLA compilation cache in benchmarks/_work (faster reruns)")
    ap.add_argument("--out", default=RESULTS)
    ap.add_argument("--replot", action="store_true",
                    help="only rewrite accuracy.md/png from an existing accuracy.json")
    args = ap.parse_args(argv)
    if args.replot:
        with open(os.path.join(args.out, "accuracy.json")) as fh:
            d = json.load(fh)
        im, co = d["impact"], d["compression"]
        write_markdown(os.path.join(args.out, "accuracy.md"), d["meta"], im["closed_form"],
                       im["reference"], im["runs"], co["setup"], co["reference"], co["runs"],
                       d["variable_step_kick_1d"])
        write_plot(os.path.join(args.out, "accuracy.png"), im["runs"], co["runs"],
                   co["reference"].get("floor"))
        return
    if args.cache:
        enable_cache()
    os.makedirs(args.out, exist_ok=True)
    t_start = time.perf_counter()
    load_before = "%.1f" % os.getloadavg()[0]
    log = lambda m: print(m, flush=True)          # noqa: E731
    cf, iref, irows = impact_sweep(log)
    cinfo, cref, crows = compress_sweep(log, args.grains, args.t_final,
                                        target_stress=args.target_stress)
    diag = variable_step_diagnostic()
    for d in diag:
        log(f"1-D variable-step model, safety {d['safety']}: |1-e| engine kick "
            f"{d['engine_kick']:.2e}, staggered kick {d['staggered_kick']:.2e}")
    meta = run_meta(t_start, load_before)
    data = dict(meta=meta, impact=dict(closed_form=cf, reference=iref, runs=irows),
                compression=dict(setup=cinfo, reference=cref, runs=crows),
                variable_step_kick_1d=diag)
    with open(os.path.join(args.out, "accuracy.json"), "w") as fh:
        json.dump(_clean(data), fh, indent=1)
    write_markdown(os.path.join(args.out, "accuracy.md"), meta, cf, iref, irows, cinfo, cref, crows,
                   diag)
    write_plot(os.path.join(args.out, "accuracy.png"), irows, crows, cref.get("floor"))
    log(f"wrote {args.out}/accuracy.{{json,md,png}} in {meta['total_s']:.0f} s")


if __name__ == "__main__":
    main()
