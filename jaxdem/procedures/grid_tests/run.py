"""The forward (host-loop) runners of the calibration tests: srt, mat, asm (RUNNERS) on a
GridSet, and run_grid_test, one test from a grid TOML with its summary and figures."""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.callbacks import Hooks, run_hooks
from jaxdem.dynamics.step import average_ratio
from jaxdem.grid import GridSet, generate_grid_set
from jaxdem.procedures.grid_tests.boundary import _moving, asm_setup, mat_setup, srt_setup
from jaxdem.procedures.grid_tests.config import GridTestConfig, GridTestError, load_test_setup
from jaxdem.procedures.grid_tests.figures import write_figures
from jaxdem.procedures.grid_tests.scene import grid_system
from jaxdem.simulate import ConvergenceError, Simulation


def _tension_run(grid, tcfg, fixed_mask, moving_mask, gauge, dtype, hooks=None):
    """Pull `moving_mask` along +x at tcfg.velocity (fixed_mask held); return the curve.
    hooks: the run's callbacks (jaxdem.callbacks.Hooks), told the fraction of t_end done."""
    hooks = Hooks() if hooks is None else hooks
    fixed, presc = _moving(moving_mask, tcfg.velocity)
    fixed[fixed_mask] = True
    scene, system = grid_system(grid, fixed, presc, length_mode=tcfg.beam_length, dtype=dtype)
    sim = Simulation(scene, system, chunk=512)
    x0 = np.asarray(grid.position)[moving_mask, 0].mean()
    strains, forces = [0.0], [0.0]
    t_end = tcfg.max_strain * gauge / tcfg.velocity
    dt_sample = t_end / tcfg.samples
    steps = 0
    while float(sim.system.time) < t_end:
        t_next = min(float(sim.system.time) + dt_sample, t_end)
        while float(sim.system.time) < t_next - 1e-15:
            k = max(1, int(np.ceil((t_next - float(sim.system.time)) / float(sim.system.dt))))
            hooks.fraction = float(sim.system.time) / t_end
            sim.run(min(k, 4096), callbacks=hooks)
            steps += min(k, 4096)
            if steps > tcfg.max_steps:
                raise GridTestError(f"the test did not reach its strain {tcfg.max_strain} within "
                                    f"max_steps = {tcfg.max_steps}", sim)
        s = sim.system
        x = np.asarray(s.bodies.position)[moving_mask, 0].mean()
        f = -float(np.sum(np.asarray(s.bodies.force)[moving_mask, 0]))
        strains.append((x - x0) / gauge)
        forces.append(f)
    return np.array(strains), np.array(forces), sim


def _at_one_percent(strain, force):
    return float(np.interp(0.01, strain, force))


def _linear_stiffness(strain, force, gauge, lo=0.002, hi=0.01):
    sel = (strain >= lo) & (strain <= hi)
    k = np.polyfit(strain[sel] * gauge, force[sel], 1)[0]
    return float(k)


def srt(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, hooks=None):
    fixed_mask, moving_mask, gauge = srt_setup(grid)
    strain, force, sim = _tension_run(grid, tcfg, fixed_mask, moving_mask, gauge, dtype, hooks)
    out = dict(test="srt", gauge_length_m=gauge, force_at_1pct_N=_at_one_percent(strain, force),
               stiffness_N_per_m=_linear_stiffness(strain, force, gauge),
               strain=strain.tolist(), force_N=force.tolist())
    return out, sim


def mat(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, hooks=None):
    cfg = grid.config
    left, right, length, width = mat_setup(grid)
    strain, force, sim = _tension_run(grid, tcfg, left, right, length, dtype, hooks)
    k = _linear_stiffness(strain, force, length)
    out = dict(test="mat", clamp_distance_m=length, effective_width_m=width,
               stiffness_N_per_m=k, effective_modulus_Pa=k * length / (cfg.D_n * width),
               force_at_1pct_N=_at_one_percent(strain, force), strain=strain.tolist(),
               force_N=force.tolist())
    return out, sim


def asm(grid: GridSet, tcfg: GridTestConfig, dtype=jnp.float64, force=None, hooks=None):
    f_mag = tcfg.asm_force if force is None else force
    x = grid.position
    a = asm_setup(grid, tcfg.asm_radius, f_mag)
    clamp, loaded, applied = a["clamp"], a["loaded"], a["applied"]
    fixed = np.zeros((len(x), 6), bool)
    fixed[clamp] = True
    scene, system = grid_system(grid, fixed, np.zeros((len(x), 6)), applied,
                                length_mode=tcfg.beam_length, dtype=dtype)
    sim = Simulation(scene, system, chunk=512)
    try:
        steps = sim.run_until(lambda s: average_ratio(s) < tcfg.equilibrium, tcfg.max_steps,
                              every=4000, name=f"static equilibrium (average ratio < {tcfg.equilibrium})",
                              callbacks=Hooks() if hooks is None else hooks)
    except ConvergenceError as exc:
        raise GridTestError(str(exc), sim) from None
    right, r, moment = a["right"], a["r"], a["moment"]
    dy = float(np.asarray(sim.system.bodies.position)[right, 1] - x[right, 1])
    theta = float(np.degrees(np.arctan(dy / r)))
    out = dict(test="asm", force_N=f_mag, n_ribs=int(len(loaded)), radius_m=r,
               moment_Nm=moment, rotation_deg=theta, stiffness_Nm_per_deg=moment / theta,
               steps=int(steps), equilibrium_ratio=float(average_ratio(sim.system)))
    return out, sim


RUNNERS = dict(srt=srt, asm=asm, mat=mat)


def run_grid_test(path, test, out_dir=None, callbacks=None, **overrides):
    """Run one calibration test from a grid TOML; write summary.json and figures to out_dir.
    callbacks: host functions called between chunks and at the end (jaxdem.callbacks)."""
    grid_cfg, tcfg = load_test_setup(path, test)
    if overrides:
        tcfg = dataclasses.replace(tcfg, **overrides)
    from jaxdem.procedures import quasistatic as QS     # too fast to be quasi-static: warn/refuse
    qs_warnings = QS.check_grid_test(test, grid_cfg, tcfg, say=test.upper())
    dtype = jnp.float64 if tcfg.precision == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    t0 = time.time()
    if out_dir:                  # before the test: an unwritable folder must not lose a run
        from jaxdem.io.atomic import check_writable
        check_writable(out_dir)
    grid = generate_grid_set(grid_cfg)
    try:
        with run_hooks(callbacks, label=test.upper(), sim=lambda: sim) as (hooks, _):
            out, sim = RUNNERS[test](grid, tcfg, dtype, hooks=hooks)
    except GridTestError as exc:
        if not (out_dir and exc.sim is not None):
            raise
        from jaxdem.io.atomic import atomic_path
        path = os.path.join(out_dir, "failed_state.h5")
        with atomic_path(path) as tmp:
            exc.sim.save(tmp, attrs=dict(kind="grid-test-failed", test=test))
        raise GridTestError(str(exc), path=path) from None
    out.update(config=str(path), grid_kind=int(grid_cfg.kind), n_balls=grid.n_balls,
               n_bonds=grid.n_bonds, beam_length=tcfg.beam_length, steps_total=int(sim.system.step),
               grid_strain_energy_J=float(sim.system.bond_strain), run_time_s=time.time() - t0,
               setup=dataclasses.asdict(tcfg))
    out["warnings"] = qs_warnings
    if out_dir:
        from jaxdem.io.atomic import write_json
        out["figures"] = write_figures(out, grid, sim, out_dir, tcfg)
        write_json(os.path.join(out_dir, "summary.json"), out)
    return out
