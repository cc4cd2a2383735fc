"""StaticGridTest, static_grid_test: the grid calibration tests (SRT, MAT, ASM) as static
problems (jaxdem/statics.py), linear or geometrically non-linear.

The dynamic tests (grid_tests.run) are quasi-static: each value they read is a
function of a static equilibrium. Here the same clamps, gauge lengths and loaded balls
(grid_tests.boundary: srt_setup, mat_setup, asm_setup) define a linear static problem about the
undeformed grid, and each output is a pure function of the calibration parameters, given
as a dict by name (grid_tests.scene.PARAM_NAMES; PB: emod, krat, pb_rad_node, pb_rad_mid,
pb_rmul_join; beams: young, poisson, b_n, b_m, h_n, h_m), so jax.grad gives its implicit
derivative. The per-bond radii (sections) are traced functions of the generator's
multipliers (grid_tests.scene.bond_params with values=...): the gradient is with respect to the
named parameters, chained through Eq. (6) by jax.

* SRT: the moving junction displaced by 1 % of the gauge along +x: force_at_1pct_N is the
  x reaction on it, stiffness_N_per_m = F / delta.
* MAT: the right edge displaced by 1 % of the clamp distance: stiffness_N_per_m = F / delta,
  effective_modulus_Pa = k L / (D_n W), force_at_1pct_N.
* ASM: asm_force per rib on the loaded balls, boundary clamped: rotation_deg =
  atan(dy / r) of the ball on the +x rib, stiffness_Nm_per_deg = M / theta. The linear
  problem has k_t independent of the force; the dynamic test's stress stiffening (+2 % at
  5.9 N, +35 % at 40 N) is in the non-linear solve.

nonlinear=True solves the same clamps and loads with statics.solve_nonlinear_static (the
bond kernel's full kinematics, Newton-Krylov, load_steps, substeps; implicit gradients by
custom_root), with the same outputs. Its tolerance (default statics.DEFAULT_NL_TOL) is on
|R| / |b|, b the linear right-hand side.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import statics as S
from jaxdem import validation as V
from jaxdem.grid import generate_grid_set
from jaxdem.procedures.grid_tests.boundary import boundary_arrays
from jaxdem.procedures.grid_tests.config import TESTS, GridTestConfig, load_test_setup
from jaxdem.procedures.grid_tests.scene import (GRID_BONDS, bond_params, grid_param_values,
                                                grid_system)

OUTPUTS = {"srt": ("force_at_1pct_N", "stiffness_N_per_m"),
           "mat": ("force_at_1pct_N", "stiffness_N_per_m", "effective_modulus_Pa"),
           "asm": ("rotation_deg", "stiffness_Nm_per_deg")}


class StaticGridTest:
    """One calibration test of one grid as a static problem (host-side set-up).

    `self(values)` -> dict of the test's outputs (jax scalars) plus `residual` and
    `converged` of the solve; pure in `values` (jit, grad). `values0`: the config's
    parameters. tol: the solver's relative tolerance (None: statics.DEFAULT_TOL for CG,
    statics.DEFAULT_NL_TOL for Newton). nonlinear: the geometrically non-linear solve
    (statics.solve_nonlinear_static) with load_steps and substeps; False: the linear one."""

    def __init__(self, grid, test, tcfg=None, tol=None, maxiter=None, dtype=jnp.float64,
                 nonlinear=False, load_steps=1, substeps=S.DEFAULT_SUBSTEPS):
        V.check_choice("test", test, TESTS)
        tcfg = GridTestConfig() if tcfg is None else tcfg
        if tol is None:
            tol = S.DEFAULT_NL_TOL if nonlinear else S.DEFAULT_TOL
        if int(load_steps) < 1 or int(substeps) < 1:
            raise V.ConfigError(f"load_steps and substeps must be >= 1; got {load_steps}, "
                                f"{substeps}")
        self.grid, self.test, self.tcfg, self.tol, self.maxiter = grid, test, tcfg, tol, maxiter
        self.nonlinear = bool(nonlinear)
        self.load_steps, self.substeps = int(load_steps), int(substeps)
        self.dtype = dtype
        n = grid.n_balls
        extension = lambda gauge: 0.01 * gauge          # the extension at 1 %
        bc, fixed, prescribed, applied = boundary_arrays(grid, test, tcfg, extension)
        self.info = bc["info"]
        if test in ("srt", "mat"):
            moving, gauge = bc["moving"], bc["gauge"]
            self.delta = extension(gauge)
            self.moving = np.flatnonzero(moving)
            self.gauge = gauge
        else:
            self.asm = bc["asm"]
        # velocity 0: the static problem takes the prescribed displacement separately
        self.scene, self.system = grid_system(grid, fixed, np.zeros((n, 6)), applied,
                                              length_mode=tcfg.beam_length, dtype=dtype)
        S.check_scene(self.scene, self.system)
        self.free = S.free_dofs(self.system)
        self.prescribed = jnp.asarray(prescribed, dtype)
        self.law = {b.name: b.law for b in self.scene.bonds}[GRID_BONDS]
        self.values0 = grid_param_values(grid, dtype)

    def system_for(self, values):
        _, p = bond_params(self.grid, self.tcfg.beam_length, self.dtype, values)
        return self.system.replace(bond_params={GRID_BONDS: p})

    def solve(self, values):
        if self.nonlinear:
            return S.solve_nonlinear_static(self.scene, self.system_for(values), self.free,
                                            self.prescribed, None, self.tol, self.load_steps,
                                            self.substeps, maxiter=self.maxiter)
        return S.solve_linear_static(self.scene, self.system_for(values), self.free,
                                     self.prescribed, None, self.tol, self.maxiter)

    def outputs(self, sol):
        if self.test in ("srt", "mat"):
            f = -jnp.sum(sol.force[self.moving, 0])
            out = dict(force_at_1pct_N=f, stiffness_N_per_m=f / self.delta)
            if self.test == "mat":
                out["effective_modulus_Pa"] = (out["stiffness_N_per_m"] * self.gauge
                                               / (self.grid.config.D_n * self.info["effective_width_m"]))
        else:
            dy = sol.q[self.asm["right"], 1]
            theta = jnp.degrees(jnp.arctan(dy / self.asm["r"]))
            out = dict(rotation_deg=theta, stiffness_Nm_per_deg=self.asm["moment"] / theta)
        return dict(out, residual=sol.residual, converged=sol.converged)

    def __call__(self, values):
        return self.outputs(self.solve(values))

    def iterations(self, values=None):
        """Linear: (CG iterations, recursive relative residual) of this solve
        (statics.cg_iterations). Non-linear: (Newton iterations over all load steps, BiCGSTAB
        iterations over all Newton steps)."""
        values = self.values0 if values is None else values
        if self.nonlinear:
            sol = jax.jit(self.solve)(values)
            return int(sol.iterations), int(sol.krylov_iterations)
        k, r = jax.jit(lambda v: S.cg_iterations(self.scene, self.system_for(v), self.free,
                                                 self.prescribed, None, self.tol,
                                                 self.maxiter))(values)
        return int(k), float(r)

    def value_and_grad(self, output):
        """jit-ed values -> (output, d output / d values (dict by name))."""
        return jax.jit(jax.value_and_grad(lambda v: self(v)[output]))


def static_grid_test(path, test, nonlinear=False, load_steps=1, substeps=S.DEFAULT_SUBSTEPS,
                     **overrides):
    """The static counterpart of grid_tests.run_grid_test: the test's outputs (floats) at the
    config's parameters, the solver's residual and the solve time (compilation excluded: the
    second call's time, `solve_time_s`, and the first's, `first_call_s`). nonlinear,
    load_steps, substeps: as StaticGridTest; overrides: GridTestConfig fields (asm_force=...).
    Raises statics.StaticConvergenceError when the solve misses its tolerance."""
    import dataclasses
    grid_cfg, tcfg = load_test_setup(path, test)
    if overrides:
        tcfg = dataclasses.replace(tcfg, **overrides)
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    st = StaticGridTest(generate_grid_set(grid_cfg), test, tcfg, nonlinear=nonlinear,
                        load_steps=load_steps, substeps=substeps)
    fn = jax.jit(st)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(st.values0))
    t1 = time.perf_counter()
    out = jax.block_until_ready(fn(st.values0))
    t2 = time.perf_counter()
    if not bool(out["converged"]):
        kind = "non-linear" if nonlinear else "CG"
        raise S.StaticConvergenceError(f"{test}: static {kind} residual "
                                       f"{float(out['residual']):.3g} above the tolerance "
                                       f"(tol {st.tol:g})")
    res = {k: float(v) for k, v in out.items() if k != "converged"}
    res.update(st.info, test=test, config=str(path), n_balls=st.grid.n_balls,
               n_bonds=st.grid.n_bonds, n_free=int(len(st.free)), tol=st.tol,
               nonlinear=bool(nonlinear),
               first_call_s=t1 - t0, solve_time_s=t2 - t1)
    return res
