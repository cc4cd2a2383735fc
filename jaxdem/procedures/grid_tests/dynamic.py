"""DynamicGridTest: the grid calibration tests (SRT, MAT, ASM) as one pure, differentiable
dynamic run each.

The driver of grid_tests.run runs the tests on the host (a loop over
`Simulation.run`, an automatic timestep, PFC local damping, results read with numpy).
`DynamicGridTest` runs the same clamps, gauge lengths and loaded balls (grid_tests.boundary:
srt_setup, mat_setup, asm_setup) on the pure path of `jaxdem.simulate.rollout`: a grid-only
scene has no unbonded contact, so its (empty) pair lists never need a rebuild and the whole test is a
`lax.scan` over a fixed number of steps. Each output is a pure function of the calibration
parameters, given as a dict by name (grid_tests.PARAM_NAMES; PB: emod, krat, pb_rad_node,
pb_rad_mid, pb_rmul_join; beams: young, poisson, b_n, b_m, h_n, h_m) and traced through
grid_tests.bond_params, so jax.grad / jax.jvp differentiate the run itself.

What is held fixed so that the step count does not depend on the parameters:

* the timestep: dt = `safety` x the stiffness bound min_i sqrt(m_i / k_i) (timestep.py) of the
  config's parameters, then shortened so that a whole number of steps spans each sample of
  the loading (SRT/MAT). The driver uses 0.8; the default 0.7 keeps the leapfrog stable
  for parameter sets up to (0.8 / 0.7)^2 = 1.3x stiffer with the driver's margin (the
  `dt_ratio` diagnostic is dt over the bound at the parameters evaluated);
* the loading: SRT/MAT pull the clamp at the driver's prescribed velocity (GridTestConfig
  .velocity) for K samples of max_strain / samples each, K the first sample at or beyond 1 %
  strain; ASM relaxes under its applied forces for `relax_steps` steps.

Damping: 'viscous' (default; Scene.viscous_damping, force -2 zeta sqrt(m k_t) v per body, a
smooth function of the state, so derivatives through the run stay bounded), 'local' (the
driver's -alpha |F| sign(v); its derivative through many steps does not converge) or 'none'.

Outputs, in jax.numpy on the recorded curve (the same definitions as grid_tests):

* SRT / MAT: force_at_1pct_N (linear interpolation of the curve at exactly 1 % strain; with
  the default samples 1 % is a sample), stiffness_N_per_m (least-squares slope of force
  against clamp displacement over the samples within 0.2-1 % strain), MAT
  effective_modulus_Pa = k L / (D_n W);
* ASM: rotation_deg = atan(dy / r) of the loaded ball on the +x rib and stiffness_Nm_per_deg
  = M / theta after the relaxation, with the out-of-balance left: equilibrium_ratio
  (dynamics.step.average_ratio) and rotation_drift (relative change of theta over the last
  tenth of the relaxation).

Reverse mode stores few states: the outer scan (samples of the loading, or tenths of the
relaxation) is checkpointed, and each sample runs `rollout(..., segments='sqrt')`, nested
checkpointing of its steps, so a test of n steps keeps about K + 2 sqrt(n / K) Systems.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxdem import validation as V
from jaxdem.dynamics.step import average_ratio, restart
from jaxdem.dynamics.timestep import stiffness_timestep
from jaxdem.procedures.grid_tests.boundary import boundary_arrays
from jaxdem.procedures.grid_tests.config import TESTS, GridTestConfig, GridTestError
from jaxdem.procedures.grid_tests.scene import (GRID_BONDS, bond_params, grid_param_values,
                                                grid_system)
from jaxdem.procedures.grid_tests.static import OUTPUTS, StaticGridTest
from jaxdem.scene import TimestepPolicy
from jaxdem.simulate import prepare, rollout

DAMPING = ("viscous", "local", "none")
# strain window of the least-squares stiffness and the strain of the force reading (grid_tests)
FIT_LO, FIT_HI, READ_AT = 0.002, 0.01, 0.01
ASM_RECORDS = 10            # theta is recorded at the end of each tenth of the relaxation
# Default critical-damping ratio of the ASM relaxation. Per-body viscous damping at the
# grid's alpha (0.7) overdamps the grid's low modes, which then creep: on ss20_beam the
# average ratio reaches 1e-5 after 40,000 steps at zeta = 0.05 and 16,000 at 0.02, and 1e-6
# after 8,000 at 0.01 (0.7: 5e-3 after 100,000).
ASM_ZETA = 0.01


class DynamicGridTest:
    """One calibration test of one grid as a pure dynamic run (host-side set-up).

    `self(values)` -> dict of the test's outputs (`keys` = grid_tests.static.OUTPUTS[test], jax
    scalars) plus diagnostics; pure in `values` (jit, grad, jvp). `values0`: the config's
    parameters.

    damping: 'viscous' | 'local' | 'none'; zeta: bodies.damping (the critical-damping ratio
    for 'viscous', alpha for 'local'; default: the grid's damp, ASM_ZETA for a viscous ASM).
    frame (viscous SRT/MAT): 'static' (default) damps the velocity relative to the pull's
    quasi-static velocity field, the linear static displacement of the config's parameters
    (grid_tests.static) per unit clamp displacement times the clamp speed, held fixed: the balls
    that follow the pull feel no viscous drag (a constant applied force c v_frame per body);
    'rest' damps the velocity itself, and the drag of the moving balls adds to the clamp
    force (+16 % on ss20_beam at zeta 0.7 and 0.1 m/s). safety: dt over the stiffness
    bound of the config's parameters. velocity: clamp speed (default tcfg.velocity).
    relax_steps (ASM): steps of the relaxation; None: measured here, the steps the config's
    parameters take to reach average_ratio < tcfg.equilibrium, times `relax_margin`,
    rounded up to a multiple of ASM_RECORDS. segments, checkpoint_steps, hoist: rollout's
    checkpointing of each sample's steps (defaults: nested, one checkpoint per step inside
    a segment, invariant leaves closed over).
    """

    def __init__(self, grid, test, tcfg=None, dtype=jnp.float64, damping="viscous", zeta=None,
                 safety=0.7, velocity=None, relax_steps=None, relax_margin=1.5,
                 segments="sqrt", checkpoint_steps=True, hoist=True, frame=None):
        V.check_choice("test", test, TESTS)
        V.check_choice("damping", damping, DAMPING)
        V.check_range("safety", safety, 0.0, 1.0, lo_open=True)
        tcfg = GridTestConfig() if tcfg is None else tcfg
        velocity = tcfg.velocity if velocity is None else float(velocity)
        V.check_positive("velocity", velocity)
        self.grid, self.test, self.tcfg, self.dtype = grid, test, tcfg, dtype
        self.damping, self.safety, self.velocity = damping, safety, velocity
        self.segments, self.keys = segments, OUTPUTS[test]
        self.checkpoint_steps, self.hoist = checkpoint_steps, hoist
        if zeta is None:
            zeta = ASM_ZETA if test == "asm" and damping == "viscous" else grid.config.damp
        self.zeta = float(zeta)
        n = grid.n_balls
        bc, fixed, presc, applied = boundary_arrays(grid, test, tcfg, lambda gauge: velocity)
        self.info = bc["info"]
        if test in ("srt", "mat"):
            moving, gauge = bc["moving"], bc["gauge"]
            self.moving, self.gauge = np.flatnonzero(moving), gauge
        else:
            self.asm = bc["asm"]
        scene, system = grid_system(grid, fixed, presc, applied,
                                    length_mode=tcfg.beam_length, dtype=dtype)
        self.scene = dataclasses.replace(scene, timestep=TimestepPolicy("fixed"),
                                         local_damping=damping == "local" and self.zeta > 0,
                                         viscous_damping=damping == "viscous" and self.zeta > 0)
        system = system.replace(bodies=system.bodies.replace(
            damping=jnp.full((n,), self.zeta, dtype)))
        self.values0 = grid_param_values(grid, dtype)
        frame = ("static" if damping == "viscous" and test != "asm" else "rest") if frame is None \
            else frame
        V.check_choice("frame", frame, ("static", "rest"))
        if frame == "static" and (test == "asm" or damping != "viscous"):
            raise V.ConfigError("frame 'static' is the quasi-static velocity of a pull (SRT, MAT) "
                                "for viscous damping")
        self.frame, self.v_frame = frame, None
        if frame == "static":
            # the quasi-static velocity field of the pull: the linear static displacement at
            # the config's parameters per unit clamp displacement, times the clamp speed
            st = StaticGridTest(grid, test, tcfg, dtype=dtype)
            sol = jax.jit(st.solve)(st.values0)
            q = np.asarray(sol.q) * (velocity / st.delta)
            q[np.asarray(fixed)] = 0.0
            self.v_frame = jnp.asarray(q, dtype)
        s0 = prepare(self.scene, system)
        self.dt_bound0 = float(stiffness_timestep(s0.bodies, s0.stiffness))
        dt = safety * self.dt_bound0
        if test in ("srt", "mat"):
            ds = tcfg.max_strain / tcfg.samples          # strain of one sample (grid_tests)
            t_sample = ds * gauge / velocity
            self.steps_per_sample = int(math.ceil(t_sample / dt))
            dt = t_sample / self.steps_per_sample
            self.n_samples = int(math.ceil(READ_AT / ds - 1e-9))
            self.strain = np.arange(self.n_samples + 1) * ds
            self.fit = (self.strain >= FIT_LO - 1e-12) & (self.strain <= FIT_HI + 1e-12)
            self.n_steps = self.n_samples * self.steps_per_sample
        self.dt = dt
        self.system0 = s0.replace(dt=jnp.asarray(dt, dtype), dt_prev=jnp.asarray(dt, dtype))
        if test == "asm":
            if relax_steps is None:
                relax_steps = self._measure_relaxation(relax_margin)
            self.steps_per_sample = int(math.ceil(relax_steps / ASM_RECORDS))
            self.n_samples = ASM_RECORDS
            self.n_steps = self.steps_per_sample * ASM_RECORDS
        self.info.update(dt_s=self.dt, steps=self.n_steps, damping=damping, zeta=self.zeta,
                         safety=safety, velocity_m_per_s=velocity)

    # -- the run ----------------------------------------------------------------------------
    def system_for(self, values):
        """The started System at t = 0 for these parameters (forces and stiffness sums at
        the undeformed grid: restart, traced)."""
        _, p = bond_params(self.grid, self.tcfg.beam_length, self.dtype, values)
        s = restart(self.scene, self.system0.replace(bond_params={GRID_BONDS: p}),
                    jnp.asarray(True))
        if self.v_frame is None:
            return s
        # viscous damping relative to the frame: -c (v - v_frame) = -c v + c v_frame, the
        # second term a constant applied force / moment (c from the stiffness sums at p)
        b = s.bodies
        c_t = 2.0 * b.damping * jnp.sqrt(b.mass * s.stiffness[:, 0])
        c_r = 2.0 * b.damping * jnp.sqrt(b.inertia * s.stiffness[:, 1])
        b = b.replace(applied_force=b.applied_force + c_t[:, None] * self.v_frame[:, :3],
                      applied_moment=b.applied_moment + c_r[:, None] * self.v_frame[:, 3:])
        return restart(self.scene, s.replace(bodies=b), jnp.asarray(True))

    def _advance(self, s, n):
        s, _ = rollout(self.scene, s, n, checkpoint_steps=self.checkpoint_steps,
                       segments=self.segments, guard=False, hoist=self.hoist)
        return s

    def _reading(self, s):
        if self.test == "asm":
            right = self.asm["right"]
            dy = s.bodies.position[right, 1] - self.system0.bodies.position[right, 1]
            return jnp.degrees(jnp.arctan(dy / self.asm["r"]))
        return -jnp.sum(s.bodies.force[self.moving, 0])

    def run(self, values):
        """(final System, readings at t = 0 and at the end of each sample (K + 1,)): the
        clamp force (SRT/MAT) or the rotation in degrees (ASM)."""
        s = self.system_for(values)
        m = self.steps_per_sample

        @jax.checkpoint
        def sample(s, _):
            s = self._advance(s, m)
            return s, self._reading(s)

        first = self._reading(s)
        s, rec = jax.lax.scan(sample, s, None, length=self.n_samples)
        return s, jnp.concatenate([first[None], rec])

    def outputs(self, s, rec):
        """The test's outputs and diagnostics from the final System and the readings."""
        bound = stiffness_timestep(s.bodies, s.stiffness)
        diag = dict(dt_ratio=self.dt / bound, kinetic_J=s.energy.kinetic,
                    damping_J=s.energy.damping)
        if self.test == "asm":
            theta = rec[-1]
            return dict(rotation_deg=theta, stiffness_Nm_per_deg=self.asm["moment"] / theta,
                        equilibrium_ratio=average_ratio(s),
                        rotation_drift=(rec[-1] - rec[-2]) / rec[-1], **diag)
        strain = jnp.asarray(self.strain, rec.dtype)
        f1 = jnp.interp(READ_AT, strain, rec)
        x = jnp.asarray(self.strain[self.fit] * self.gauge, rec.dtype)
        f = rec[self.fit]
        xc = x - jnp.mean(x)
        k = jnp.sum(xc * (f - jnp.mean(f))) / jnp.sum(xc**2)
        out = dict(force_at_1pct_N=f1, stiffness_N_per_m=k)
        if self.test == "mat":
            width = self.info["effective_width_m"]
            out["effective_modulus_Pa"] = k * self.gauge / (self.grid.config.D_n * width)
        return dict(out, **diag)

    def __call__(self, values):
        s, rec = self.run(values)
        return self.outputs(s, rec)

    def curve(self, values=None):
        """(strain (K+1,), force (K+1,)) of SRT/MAT or (time (K+1,), rotation_deg (K+1,)) of
        ASM, as numpy arrays (jit-ed run at `values`, default values0)."""
        values = self.values0 if values is None else values
        _, rec = jax.jit(self.run)(values)
        if self.test == "asm":
            x = np.arange(self.n_samples + 1) * self.steps_per_sample * self.dt
        else:
            x = self.strain
        return x, np.asarray(rec)

    # -- set-up of the ASM relaxation -------------------------------------------------------
    def _measure_relaxation(self, margin, chunk=2000, max_steps=None):
        """Steps the config's parameters take to reach average_ratio < tcfg.equilibrium on
        this path (forward only), times margin."""
        max_steps = self.tcfg.max_steps if max_steps is None else max_steps
        adv = jax.jit(lambda s: rollout(self.scene, s, chunk, checkpoint_steps=False,
                                        guard=False)[0])
        ratio = jax.jit(average_ratio)
        s = jax.jit(self.system_for)(self.values0)
        done = 0
        while float(ratio(s)) >= self.tcfg.equilibrium:
            if done >= max_steps:
                raise GridTestError(f"ASM relaxation: average ratio {float(ratio(s)):.3g} "
                                    f"above {self.tcfg.equilibrium} after {done} steps")
            s = adv(s)
            done += chunk
        self.info["relax_measured_steps"] = done
        return int(math.ceil(margin * done / ASM_RECORDS)) * ASM_RECORDS

    # -- derivatives ------------------------------------------------------------------------
    def value_and_grad(self, output, mode="reverse"):
        """jit-ed values -> (output, d output / d values (dict by name)). mode 'reverse':
        jax.value_and_grad (one run forward, one back through the checkpoints); 'forward':
        one jax.jvp run with a tangent per parameter (vmapped), the primal shared."""
        V.check_choice("mode", mode, ("reverse", "forward"))
        f = lambda v: self(v)[output]
        if mode == "reverse":
            return jax.jit(jax.value_and_grad(f))

        def fwd(values):
            flat, unravel = ravel_pytree(values)
            g = lambda x: f(unravel(x))
            eye = jnp.eye(flat.shape[0], dtype=flat.dtype)
            val, tan = jax.vmap(lambda t: jax.jvp(g, (flat,), (t,)))(eye)
            return val[0], unravel(tan)
        return jax.jit(fwd)
