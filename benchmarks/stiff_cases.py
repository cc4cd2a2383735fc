#!/usr/bin/env python
"""Stiff and extreme cases with the automatic timestep (TimestepPolicy("auto", safety=0.8)).

(i)   stiffness contrast between bodies: E = 29 GPa against 2.9e5 / 2.9e6 / 2.9e13 Pa
      (ratios 1e5, 1e4, 1e3): head-on impacts (Hertz closed form with the mixed E*) and a
      small compressed packing with alternating soft / stiff grains;
(ii)  radius ratio 10: 1 mm against 10 mm impact, and a small mixed packing;
(iii) wet contacts, suction 1 MPa: two spheres settling to delta = (F_m / h_n)^(2/3), and a
      small wet packing;
(iv)  very small masses: density 1e-3 kg/m3 and 0.1 mm radii (impacts in float64 and float32,
      a 0.1 mm packing);
(v)   a neighbour skin too small for the kinematic step bound (the engine should say so).

For each: stable or the InstabilityError text, |energy balance| / energy available, the dt
chosen, the closed-form error where there is one, and the wall-clock run time (time loop
only; compile time is listed separately in the JSON).

    PYTHONPATH=. .venv/bin/python benchmarks/stiff_cases.py     # ~3-4 min on 2 CPU cores
Writes benchmarks/results/stiff_cases.{json,md}.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import accuracy as A  # noqa: E402  (sets jax_enable_x64, puts the repo root on sys.path)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_common import run_header  # noqa: E402  (benchmarks/ is the script's folder)

from jaxdem.bodies import box_walls, make_spheres  # noqa: E402
from jaxdem.procedures.moisture import make_wet  # noqa: E402
from jaxdem.procedures.packing import box_for_porosity, random_sequential  # noqa: E402
from jaxdem.contacts import hill_params  # noqa: E402
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system  # noqa: E402
from jaxdem.simulate import InstabilityError, Simulation  # noqa: E402

E0, NU, RHO = 29e9, 0.15, 2650.0
SAFETY = 0.8


def _balance(sim):
    e = sim.system.energy
    avail = float(e.available())
    return float(abs(e.balance()) / avail) if avail > 0 else float("nan"), avail


# ======================================================================================
# impacts (closed form)
# ======================================================================================
def impact_case(name, group, precision="float64", **kw):
    v0 = kw.get("v0", 1.0)
    sc, s, cf, g0 = A.impact_setup(precision, "auto", safety=SAFETY, **kw)
    r1, r2 = kw.get("r1", 5e-3), kw.get("r2", 5e-3)
    res = A.run_impact(sc, s, cf, g0, r1 + r2, v0, repeats=1)
    row = dict(case=name, group=group, kind="impact", precision=precision,
               params={k: v for k, v in kw.items()}, closed_form=cf, **res)
    if "F_peak" in res:
        row["err_restitution"] = abs(res["restitution"] - 1.0)
        row["dt_contact_ratio"] = res["dt_contact_min"] / cf["t_c"]
    return row


# ======================================================================================
# packings
# ======================================================================================
def _rec_pack(s):
    return dict(dt=s.dt, ke=s.energy.kinetic)


def _stress(s):
    from jaxdem.procedures.compress import measure
    return measure(s)


def _max_overlap(s):
    x = np.asarray(s.bodies.position, np.float64)
    r = np.asarray(s.bodies.radius, np.float64)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    ov = (r[:, None] + r[None] - d) / np.minimum(r[:, None], r[None])
    np.fill_diagonal(ov, -np.inf)
    return float(ov.max())


def packing_case(name, group, diameters, young=E0, density=RHO, fric=0.3, damping=0.7,
                 cloud_porosity=0.70, target_porosity=0.45, wall_speed=0.2, relax_steps=3000,
                 wet=None, precision="float64", seed=3, max_steps=200000, skin=None, keep=None):
    """Cloud of grains (diameters; young may be per grain in placement order, which is
    largest first) compressed by six walls moving inward until the box porosity would be
    target_porosity, then walls stopped and `relax_steps` more (after make_wet when wet =
    (suction, gap))."""
    dtype = A.DTYPES[precision]
    rng = np.random.default_rng(seed)
    d = np.asarray(diameters, float)
    size = box_for_porosity(d, cloud_porosity)
    x, r = random_sequential(d, -size / 2, size / 2, rng)
    young = np.broadcast_to(np.asarray(young, float), (len(r),))
    b = make_spheres(x, r, density=density, young=young, poisson=NU, damping=damping, dtype=dtype)
    walls = box_walls(-size / 2, size / 2, emod=5e8, dtype=dtype)
    walls = walls.replace(velocity=jnp.asarray(np.asarray(walls.normal) * wall_speed, dtype))
    skin = 0.1 * float(d.min()) if skin is None else skin
    scene = Scene((PairInteraction("gg", "hill", wet=wet is not None),), tuple(-0.6 * size),
                  tuple(0.6 * size), skin=skin, timestep=TimestepPolicy("auto", safety=SAFETY),
                  local_damping=True)
    system = make_system(scene, b, walls, (hill_params(fric=fric, dtype=dtype),))
    vs = float(np.sum(np.pi / 6 * d**3))
    t_move = float(size[0] - np.cbrt(vs / (1 - target_porosity))) / (2 * wall_speed)
    row = dict(case=name, group=group, kind="packing", precision=precision, n=len(r),
               r_min=float(r.min()), r_max=float(r.max()), young_min=float(young.min()),
               young_max=float(young.max()), density=float(np.min(density)), skin=skin,
               wall_speed=wall_speed, t_move=t_move, relax_steps=relax_steps,
               wet=None if wet is None else dict(suction=wet[0], gap=wet[1]))
    t_a = time.perf_counter()
    sim = Simulation(scene, system, record=_rec_pack, chunk=1000, capacity_multiplier=3.0)
    sim.rebuild()
    row["pair_capacity"] = int(sim.nbrs["gg"].idx.shape[-1])
    recs, err, t0 = [], None, None
    try:
        recs.append(sim.run(1))
        t0 = time.perf_counter()
        row["compile_s"] = t0 - t_a
        while float(sim.system.time) < t_move and int(sim.system.step) < max_steps:
            n = int(np.clip((t_move - float(sim.system.time)) / float(sim.system.dt) + 1, 1, 20000))
            recs.append(sim.run(n))
        row["stress_moved_Pa"], row["porosity_moved"] = _stress(sim.system)
        sim.systems = sim.systems.replace(walls=sim.systems.walls.replace(
            velocity=jnp.zeros_like(sim.systems.walls.velocity)))
        if wet is not None:
            make_wet(sim, wet[0], wet[1])
            row["wet_pairs"] = int(np.sum(np.asarray(sim.system.pairs["gg"].history.moisture) == 2))
        recs.append(sim.run(relax_steps))
    except InstabilityError as exc:
        err = exc
    row["wall_s"] = time.perf_counter() - (t0 or time.perf_counter())
    row.setdefault("compile_s", float("nan"))
    row["steps"] = int(sim.system.step)
    row["simulated_s"] = float(sim.system.time)
    row["energy_balance_rel"], row["energy_available_J"] = _balance(sim)
    rec = [r_ for r_ in recs if r_ is not None]
    if rec:
        dt = np.concatenate([r_["dt"][:, 0] for r_ in rec]).astype(float)
        row.update(dt_min=float(dt.min()), dt_max=float(dt.max()), dt_median=float(np.median(dt)))
    row["rebuilds"], row["reallocations"] = sim.rebuilds, sim.reallocations
    if err is not None:
        row.update(stable=False, error=str(err), error_kind=err.kind, error_step=err.step,
                   error_body=err.body)
        return row
    row["stable"] = True
    if keep is not None:
        keep["sim"] = sim
    row["stress_final_Pa"], row["porosity_final"] = _stress(sim.system)
    row["max_overlap_over_rmin"] = _max_overlap(sim.system)
    row["ke_final_J"] = float(sim.system.energy.kinetic)
    if wet is not None:
        row["wet_pairs_final"] = int(np.sum(np.asarray(sim.system.pairs["gg"].history.moisture) == 2))
    return row


def lighten_case(name, group, sim, density, steps=3000):
    """Continue a finished packing Simulation (walls stopped, loaded) after scaling every
    body's mass and inertia to `density` with sim.apply (which re-evaluates forces and dt);
    the energy ledger restarts at that state so the balance covers this phase only."""
    rho0 = RHO

    def lighten(s):
        b = s.bodies
        f = density / rho0
        b = b.replace(mass=b.mass * f, inertia=b.inertia * f)
        ke = 0.5 * (jnp.sum(b.mass[:, None] * b.velocity**2) + jnp.sum(b.inertia[:, None] * b.omega**2))
        e = jax.tree_util.tree_map(jnp.zeros_like, s.energy)
        e = e.replace(kinetic=ke, strain=s.strain, initial=ke + s.strain)
        if hasattr(e, "exchanged"):
            e = e.replace(exchanged=ke + s.strain)
        return s.replace(bodies=b, energy=e)

    row = dict(case=name, group=group, kind="packing", precision=str(sim.system.dt.dtype),
               n=int(sim.system.bodies.n), density=density, relax_steps=steps,
               pair_capacity=int(sim.nbrs["gg"].idx.shape[-1]), compile_s=0.0)
    step0, reb0 = int(sim.system.step), sim.rebuilds
    t0 = time.perf_counter()
    recs, err = [], None
    try:
        sim.apply(lighten)
        row["dt_after_apply"] = float(sim.system.dt)
        recs.append(sim.run(steps))
    except InstabilityError as exc:
        err = exc
    row["wall_s"] = time.perf_counter() - t0
    row["steps"] = int(sim.system.step) - step0
    row["energy_balance_rel"], row["energy_available_J"] = _balance(sim)
    rec = [r_ for r_ in recs if r_ is not None]
    if rec:
        dt = np.concatenate([r_["dt"][:, 0] for r_ in rec]).astype(float)
        row.update(dt_min=float(dt.min()), dt_max=float(dt.max()), dt_median=float(np.median(dt)))
    row["rebuilds"], row["reallocations"] = sim.rebuilds - reb0, sim.reallocations
    if err is not None:
        row.update(stable=False, error=str(err), error_kind=err.kind, error_step=err.step,
                   error_body=err.body)
        return row
    row["stable"] = True
    row["stress_final_Pa"], row["porosity_final"] = _stress(sim.system)
    row["max_overlap_over_rmin"] = _max_overlap(sim.system)
    row["ke_final_J"] = float(sim.system.energy.kinetic)
    return row


# ======================================================================================
# wet pair settling to its equilibrium overlap
# ======================================================================================
def _rec_wet(s):
    b = s.bodies
    return dict(dt=s.dt, gap=b.position[1, 0] - b.position[0, 0] - b.radius[0] - b.radius[1])


def wet_pair_case(name, group, r1=5e-3, r2=5e-3, suction=1e6, gap0=1e-4, wet_gap=3e-3,
                  precision="float64", damping=0.7, max_steps=200000, tol=1e-6,
                  reset_dt_prev=False):
    dtype = A.DTYPES[precision]
    x = np.array([[-(r1 + 0.5 * gap0), 0, 0], [r2 + 0.5 * gap0, 0, 0]])
    b = make_spheres(x, [r1, r2], density=RHO, young=E0, poisson=NU, damping=damping, dtype=dtype)
    scene = Scene((PairInteraction("gg", "hill", wet=True),), (-0.1,) * 3, (0.1,) * 3,
                  skin=1e-3, timestep=TimestepPolicy("auto", safety=SAFETY),
                  local_damping=True)
    s = make_system(scene, b, params=(hill_params(fric=0.4, dtype=dtype),))
    e_star = 1 / (2 * (1 - NU**2) / E0)
    r_star = r1 * r2 / (r1 + r2)
    h_n = 4 / 3 * e_star * np.sqrt(r_star)
    f_m = suction * np.pi * min(r1, r2) ** 2
    delta_eq = (f_m / h_n) ** (2 / 3)
    row = dict(case=name, group=group, kind="wet pair", precision=precision, r1=r1, r2=r2,
               suction=suction, F_m=f_m, delta_closed=delta_eq)
    t_a = time.perf_counter()
    sim = Simulation(scene, s, record=_rec_wet, chunk=2000)
    make_wet(sim, suction, wet_gap)
    row["dt_after_make_wet"] = float(sim.system.dt)
    if hasattr(sim.systems, "dt_prev"):
        row["dt_prev_after_make_wet"] = float(sim.system.dt_prev)
        if reset_dt_prev:     # workaround: first kick = the new dt (as after initialize)
            sim.systems = sim.systems.replace(dt_prev=sim.systems.dt)
    elif reset_dt_prev:
        row["note"] = "engine has no dt_prev: nothing to reset"
    recs, err, t0 = [], None, None
    try:
        recs.append(sim.run(1))
        t0 = time.perf_counter()
        row["compile_s"] = t0 - t_a
        while int(sim.system.step) < max_steps:
            recs.append(sim.run(2000))
            delta = -float(recs[-1]["gap"][-1, 0])
            if abs(delta / delta_eq - 1) < tol and float(sim.system.energy.kinetic) < 1e-12 * f_m * delta_eq:
                break
    except InstabilityError as exc:
        err = exc
    row["wall_s"] = time.perf_counter() - (t0 or time.perf_counter())
    row["steps"] = int(sim.system.step)
    row["simulated_s"] = float(sim.system.time)
    row["energy_balance_rel"], row["energy_available_J"] = _balance(sim)
    rec = [r_ for r_ in recs if r_ is not None]
    if err is not None:
        v = np.asarray(sim.system.bodies.velocity, np.float64)
        row.update(stable=False, error=str(err), error_kind=err.kind, error_step=err.step,
                   dt_at_error=float(sim.system.dt), speed_at_error=float(np.abs(v).max()),
                   kinetic_at_error_J=float(sim.system.energy.kinetic),
                   moisture_work_at_error_J=float(sim.system.energy.moisture))
        return row
    dt = np.concatenate([r_["dt"][:, 0] for r_ in rec]).astype(float)
    gap = np.concatenate([r_["gap"][:, 0] for r_ in rec]).astype(float)
    row.update(dt_min=float(dt.min()), dt_max=float(dt.max()), dt_final=float(dt[-1]))
    row.update(stable=True, delta_final=float(-gap[-1]), max_overlap=float(-gap.min()),
               err_delta_closed=float(abs(-gap[-1] / delta_eq - 1)),
               ke_final_J=float(sim.system.energy.kinetic),
               settled=bool(abs(-gap[-1] / delta_eq - 1) < tol))
    return row


# ======================================================================================
def run_all(log, quick=False):
    rows = []

    def add(row):
        rows.append(row)
        log(_fmt(row))

    d_std = lambda n, rng: rng.uniform(0.014, 0.020, n)   # noqa: E731  compress.py grains
    rng = np.random.default_rng(11)
    # (i) stiffness contrast --------------------------------------------------------------
    for e2 in (2.9e5, 2.9e6, 2.9e13):
        add(impact_case(f"impact E 29e9 vs {e2:.2g}", "i", e1=E0, e2=e2))
    n = 60
    d60 = d_std(n, rng)
    base = {}
    add(packing_case(f"packing {n}, E 29e9 (baseline)", "i", d60, keep=base))
    for e2 in (2.9e5, 2.9e13):
        young = np.where(np.arange(n) % 2 == 0, E0, e2)
        add(packing_case(f"packing {n}, E alternating 29e9 / {e2:.2g}", "i", d60, young=young))
    # (ii) radius ratio 10 ---------------------------------------------------------------
    add(impact_case("impact R 1 mm vs 10 mm", "ii", r1=1e-3, r2=10e-3))
    d_mix = np.concatenate([np.full(6, 20e-3), np.full(100, 2e-3)])
    add(packing_case("packing 6 x R 10 mm + 100 x R 1 mm", "ii", d_mix, cloud_porosity=0.75,
                     target_porosity=0.58, skin=0.5e-3, wall_speed=0.5, relax_steps=1500))
    # (iii) wet, suction 1 MPa ------------------------------------------------------------
    add(wet_pair_case("wet pair R 5 mm, psi 1 MPa", "iii"))
    add(wet_pair_case("wet pair R 7.5 / 5 mm, psi 1 MPa", "iii", r1=7.5e-3, r2=5e-3))
    add(packing_case(f"wet packing {n}, psi 1 MPa", "iii", d60, target_porosity=0.50,
                     wet=(1e6, 1e-3), relax_steps=4000))
    # (iv) very small masses --------------------------------------------------------------
    for prec in ("float64", "float32"):
        add(impact_case("impact rho 1e-3 kg/m3, R 5 mm", "iv", precision=prec, rho1=1e-3,
                        rho2=1e-3))
    add(impact_case("impact R 0.1 mm", "iv", r1=1e-4, r2=1e-4))
    add(packing_case(f"packing {n}, d 0.14-0.20 mm", "iv", d60 / 100.0))
    add(packing_case(f"packing {n}, d 0.14-0.20 mm", "iv", d60 / 100.0, precision="float32"))
    add(lighten_case(f"loaded packing {n} of (i) baseline, density set to 1e-3 kg/m3 "
                     "(sim.apply), relaxing", "iv", base["sim"], 1e-3))
    # (v) neighbour skin below the kinematic bound ---------------------------------------
    add(impact_case("impact R 5 mm, skin 1e-5 m (0.002 R)", "v", skin=1e-5, gap0=2e-3))
    return rows


def _fmt(r):
    head = f"[{r['group']}] {r['case']} ({r['precision']})"
    if not r.get("stable"):
        return f"{head}: UNSTABLE after {r.get('steps')} steps: {r.get('error')}"
    if r["kind"] == "impact":
        if "F_peak" not in r:
            return f"{head}: {r.get('error')}"
        return (f"{head}: dt {r['dt_contact_min']:.3g}..{r['dt_contact_max']:.3g} s "
                f"({r['contact_steps']} contact steps), F err {r['err_F_closed']:.2e}, t_c err "
                f"{r['err_tc_closed']:.2e}, |1-e| {r['err_restitution']:.1e}, balance "
                f"{r['energy_balance_rel']:.1e}, {r['wall_s']:.2f} s")
    if r["kind"] == "wet pair":
        return (f"{head}: delta {r['delta_final']:.6g} m vs {r['delta_closed']:.6g} (err "
                f"{r['err_delta_closed']:.1e}), dt {r['dt_min']:.3g}..{r['dt_max']:.3g}, "
                f"{r['steps']} steps, balance {r['energy_balance_rel']:.1e}, {r['wall_s']:.2f} s")
    return (f"{head}: {r['steps']} steps, dt {r['dt_min']:.3g}..{r['dt_max']:.3g} (median "
            f"{r['dt_median']:.3g}), stress {r['stress_final_Pa']:.4g} Pa, porosity "
            f"{r['porosity_final']:.3f}, max overlap/Rmin {r['max_overlap_over_rmin']:.3f}, balance "
            f"{r['energy_balance_rel']:.1e}, {r['wall_s']:.1f} s")


def write_markdown(path, rows, meta):
    L = ["# Stiff and extreme cases with the automatic timestep", "",
         run_header(meta) +
         f"Auto timestep, safety {SAFETY}, kinematic 0.02, dt_max 1e-4 s. Command: "
         "`PYTHONPATH=. .venv/bin/python benchmarks/stiff_cases.py`.", "",
         "Stable = no InstabilityError. Balance = |energy balance| / energy available "
         "(`sim.system.energy.balance()` / `.available()`). Run time = wall clock of the time "
         "loop (first step, which compiles, excluded).", ""]
    groups = dict(i="(i) stiffness contrast", ii="(ii) radius ratio 10",
                  iii="(iii) wet contacts, suction 1 MPa", iv="(iv) very small masses",
                  v="(v) neighbour skin smaller than the kinematic step bound")
    for g, title in groups.items():
        sel = [r for r in rows if r["group"] == g]
        if not sel:
            continue
        L += [f"## {title}", ""]
        imp = [r for r in sel if r["kind"] == "impact"]
        if imp:
            L += ["Head-on impacts, closing speed 1 m/s, against the Hertz closed form "
                  "(Johnson, mixed E*, R*, m*):", "",
                  "| case | precision | stable | dt in contact (s) | dt / t_c | contact steps | "
                  "F_max err | t_c err | abs(1-e) | balance | run time (s) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in imp:
                if "F_peak" not in r:
                    L.append(f"| {r['case']} | {r['precision']} | {'yes' if r.get('stable') else 'NO'} | "
                             f"{r.get('error')} | | | | | | {_g(r.get('energy_balance_rel'))} | "
                             f"{r['wall_s']:.2f} |")
                    continue
                L.append(f"| {r['case']} | {r['precision']} | yes | {r['dt_contact_min']:.3g} - "
                         f"{r['dt_contact_max']:.3g} | {r['dt_contact_ratio']:.3f} | "
                         f"{r['contact_steps']} | {r['err_F_closed']:.2e} | {r['err_tc_closed']:.2e} | "
                         f"{r['err_restitution']:.1e} | {r['energy_balance_rel']:.1e} | "
                         f"{r['wall_s']:.2f} |")
            L.append("")
        wet = [r for r in sel if r["kind"] == "wet pair"]
        if wet:
            L += ["Two spheres, initial gap 0.1 mm, wetted (`make_wet(sim, 1e6, 3e-3)`), local "
                  "damping 0.7, run until the overlap is within 1e-6 of the closed form "
                  "delta = (F_m/h_n)^(2/3):", "",
                  "| case | stable | delta closed (m) | delta final (m) | rel. err | peak overlap (m) | "
                  "dt range (s) | dt / dt_prev after make_wet (s) | steps | balance | run time (s) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in wet:
                dts = f"{r['dt_after_make_wet']:.3g} / {_g(r.get('dt_prev_after_make_wet'))}"
                if not r.get("stable"):
                    L.append(f"| {r['case']} | NO: {r.get('error')} (max speed "
                             f"{r.get('speed_at_error', float('nan')):.3g} m/s) | {r['delta_closed']:.6g} "
                             f"| | | | | {dts} | {r['steps']} | | {r['wall_s']:.2f} |")
                    continue
                L.append(f"| {r['case']} | yes | {r['delta_closed']:.6g} | {r['delta_final']:.6g} | "
                         f"{r['err_delta_closed']:.1e} | {r['max_overlap']:.4g} | {r['dt_min']:.3g} - "
                         f"{r['dt_max']:.3g} | {dts} | {r['steps']} | {r['energy_balance_rel']:.1e} | "
                         f"{r['wall_s']:.2f} |")
            L.append("")
        pk = [r for r in sel if r["kind"] == "packing"]
        if pk:
            L += ["Packings: random cloud in six walls (linear, E* 5e8 Pa) moving inward, local "
                  "damping 0.7, mu 0.3, then walls stopped and relaxed (wet: `make_wet` after the "
                  "walls stop):", "",
                  "| case | precision | stable | steps | dt min / median / max (s) | final stress (Pa) | "
                  "porosity | max overlap / R_min | pair slots | balance | run time (s) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in pk:
                if not r.get("stable"):
                    L.append(f"| {r['case']} | {r['precision']} | NO: {r.get('error')} | {r['steps']} | "
                             f"{_g(r.get('dt_min'))} / {_g(r.get('dt_median'))} / {_g(r.get('dt_max'))} | | | | "
                             f"{r['pair_capacity']} | {_g(r.get('energy_balance_rel'))} | {r['wall_s']:.1f} |")
                    continue
                extra = f" ({r['wet_pairs']} wet pairs)" if r.get("wet") else ""
                L.append(f"| {r['case']}{extra} | {r['precision']} | yes | {r['steps']} | "
                         f"{r['dt_min']:.3g} / {r['dt_median']:.3g} / {r['dt_max']:.3g} | "
                         f"{r['stress_final_Pa']:.4g} | {r['porosity_final']:.3f} | "
                         f"{r['max_overlap_over_rmin']:.3g} | {r['pair_capacity']} | "
                         f"{r['energy_balance_rel']:.1e} | {r['wall_s']:.1f} |")
            L.append("")
    L += meta.get("notes", [])
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


def _g(x, f="{:.3g}"):
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f.format(x)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=A.RESULTS)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t_start = time.perf_counter()
    load_before = "%.1f" % os.getloadavg()[0]
    log = lambda m: print(m, flush=True)          # noqa: E731
    rows = run_all(log)
    meta = A.run_meta(t_start, load_before)
    with open(os.path.join(args.out, "stiff_cases.json"), "w") as fh:
        json.dump(A._clean(dict(meta=meta, cases=rows)), fh, indent=1)
    write_markdown(os.path.join(args.out, "stiff_cases.md"), rows, meta)
    log(f"wrote {args.out}/stiff_cases.{{json,md}} in {meta['total_s']:.0f} s")


if __name__ == "__main__":
    main()
