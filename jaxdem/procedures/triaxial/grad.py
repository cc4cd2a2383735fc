"""Derivatives of the resilient modulus of a triaxial specimen with respect to grain
properties, through the differentiable dynamic path [docs/model.md §7].

A pre-made specimen (a genesis material, seated at the confinement with the forward
pipeline) is copied into a scene made for differentiation:

* smooth damping, since PFC local damping's sign(v) makes tangents through long runs
  diverge. Three kinds (GradCycleConfig.damping), all at ratio zeta:
  'frame' (the default): viscous damping of every grain's velocity relative to the
  homogeneous deformation the walls impose, F = -c (v - v_frame(x)), c = 2 zeta sqrt(m k)
  (`box_frame_velocity`, `frame_damping_force`: the engine's viscous damping -c v plus an
  applied force c v_frame set before every step); 'viscous': the engine's viscous damping
  on the absolute velocity (`Scene(viscous_damping=True)`); 'dashpot': the hill law's
  contact dashpot on each contact's relative velocity (alpha_h = zeta), no body damping.
  Measured on the ~300-grain benchmark specimen (benchmarks/results/triaxial_grad.md,
  zeta 0.3): plain viscous drags the grains that follow the deformation and MR falls by a
  third per halving of the strain rate (400, 264, 178 MPa at 1, 0.5, 0.25 /s); the frame
  form halves that but is still rate dependent (186, 152, 126, 110 MPa at 1 ... 0.125 /s:
  -18 %, -17 %, -13 % per halving), the drag on the non-affine grain motion; both give
  derivatives that central differences confirm where (almost) no contact switches
  between the +-h runs. A smaller ratio makes the frame form quasi-static (zeta 0.01: 99,
  96, 94, 92 MPa, -1.5 % and -1.9 % per halving below 0.5 /s) but the trajectory chaotic
  (zeta 0.01 and 0.03: AD off from central differences by orders of magnitude, hundreds of
  contacts switching between runs 1e-6 apart): no ratio measured gives both. The
  dashpot gave a rate-converged MR (100, 95, 96 MPa) but leaves rattlers and grain-wall
  contacts undamped, and over its 7618 steps the trajectory was chaotic: tangents of
  order 1e4 x MR / E, hundreds of contacts switching between runs 1e-6 apart, no finite
  difference agreeing with AD;
* a fixed timestep, so the step count of every phase is a static number;
* one pair list and one near-wall list, built on the host with a wide skin, kept for the
  whole cycle (`guard_ok` of jaxdem.simulate is evaluated every step and returned: False
  means some body or wall moved more than skin/2 and a contact may have been missed).

`cycle(values, system)` is then a pure function of the grain properties by name
(`{"emod": E, "fric": mu}`: the hill-law Young's modulus of every grain and the grain-grain
friction coefficient) that runs

1. the contact forces re-evaluated at the given properties (`restart`);
2. `n_seat` steps of re-seating: every servo at P_c (the specimen re-equilibrates at the
   new stiffness and friction);
3. the load-unload cycle (-c, +c) of the forward test: strains zeroed, the axial platens
   strain-controlled at the strain rate, the lateral walls either under servo at P_c
   (`lateral="servo"`, as the forward test) or held where seating left them
   (`lateral="fixed"`). The platen motion is kinematic (it depends on wall lengths only), so
   the stage boundaries fall on the same steps for every parameter value: no event in the
   schedule moves with the parameters. The lateral servo (v = clip(G (P - P_c), +-v_lim),
   G refreshed from the wall stiffness) is piecewise smooth; the run counts the steps on
   which it saturated (there its derivative is zero).

and returns the wall-based resilient modulus exactly as `triaxial.analyse` defines its
headline number (the secant over the unload branch from the peak to the interpolated zero
crossing of the deviator, `measure.response.to_zero_deviator`), the deviator at the peak,
the recoverable strain, the whole-unload-stage secant and run diagnostics. Reverse mode
(`jax.grad`) runs through nested checkpointing: the steps are scanned in segments of
`segment` steps, each segment is one `jax.checkpoint` and each step inside it another, so
the stored states number about n_steps / segment + segment instead of n_steps.

Where the derivative is not that of a smooth function: a contact that opens or closes, a
contact that starts or stops Coulomb slip, and the saturation of the servo are switches of
the dynamics. AD differentiates the branch the nominal run took; a finite difference
whose +-h runs take different branches sees the jump. `make_cycle(..., events=True)`
counts, per pair slot and per grain-wall couple, the loading steps each was touching /
slipping, and `compare_events` compares two runs for contacts that changed state between
them.

This module is longer than 400 lines because this docstring (the measured case for each
damping) takes some 70 of them and the code, under 400, is one concern: the event counting
and the specimen preparation exist only for the one cycle and share its static numbers.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies.spheres import GRAIN
from jaxdem.contacts.hill import hertz_coefficients
from jaxdem.bodies.vessel import BOX, servo_state, vessel_kind
from jaxdem.dynamics.controllers import control_strain
from jaxdem.dynamics.step import make_step, restart
from jaxdem.procedures.triaxial.actions import (_load, _seat, axial_direction, record_stage,
                                                seat_criterion, wall_response)
from jaxdem.scene import TimestepPolicy, with_params
from jaxdem.simulate import Simulation, guard_ok

PARAMETERS = ("emod", "fric")
DAMPINGS = ("frame", "viscous", "dashpot")


@dataclasses.dataclass(frozen=True)
class GradCycleConfig:
    """The differentiable load-unload cycle (SI). confinement P_c (Pa); cycle_strain c;
    strain_rate (1/s): each platen moves at 1/2 rate L0; dt (s) the fixed timestep (None:
    the seated specimen's last automatic timestep times `dt_factor`); zeta the damping
    ratio, applied as `damping`: 'frame' (viscous damping of every grain's velocity relative
    to the affine deformation the walls impose, -2 zeta sqrt(m k) (v - v_frame(x)), see
    `box_frame_velocity`; the default), 'viscous' (Scene.viscous_damping on the absolute
    velocity, -2 zeta sqrt(m k) v) or 'dashpot' (the hill law's contact dashpot at
    alpha_h = zeta on the relative velocity of each contact; no body damping); module
    docstring. n_seat re-seating steps before loading; n_hold steps after the last stage
    lands (the platens hold); lateral 'servo' or 'fixed'; segment: steps per checkpointed
    segment (reverse mode memory; 0: one checkpoint per step only); v_lim_factor: the servo
    speed limit in units of the platen speed (as TestConfig)."""
    confinement: float = 2e5
    cycle_strain: float = 5e-3
    strain_rate: float = 2.0
    dt: Optional[float] = None
    dt_factor: float = 1.0
    zeta: float = 0.3
    damping: str = "frame"
    n_seat: int = 200
    n_hold: int = 0
    lateral: str = "servo"
    segment: int = 64
    v_lim_factor: float = 20.0

    def __post_init__(self):
        if self.damping not in DAMPINGS:
            raise ValueError(f"damping must be one of {DAMPINGS}; got {self.damping!r}")
        if self.lateral not in ("servo", "fixed"):
            raise ValueError(f"lateral must be 'servo' or 'fixed'; got {self.lateral!r}")


# -- host preparation (forward pipeline, once) --------------------------------------------

def with_stage_schedule(system, n_stages=2):
    """The platens' schedule leaf sized for n_stages targets (its shape is static)."""
    p = system.control["platens"]
    p = p.replace(schedule=jnp.zeros((n_stages,), p.schedule.dtype))
    return system.replace(control={**system.control, "platens": p})


def seat_forward(scene, system, confinement, strain_rate, tol_pressure=1e-2, aratio=1e-4,
                 n_lim=50_000, every=250, v_lim_factor=20.0):
    """Host: the forward seating of the triaxial test (every servo at P_c, the scene's own
    damping and timestep, pair lists rebuilt as needed) until every servo is within
    tol_pressure and the average ratio is below `aratio`. Returns (system, steps)."""
    system = with_stage_schedule(system)
    sim = Simulation(scene, system, relist=True)
    dtype = system.dt.dtype
    sim.apply(lambda s, pc, r: _seat(s, pc, r, v_lim_factor),
              jnp.asarray([confinement], dtype), jnp.asarray([strain_rate], dtype))
    steps = sim.run_until(seat_criterion(tol_pressure, aratio), n_lim, every=every, name="seat")
    return sim.system, steps


def differentiable_specimen(scene, system, skin, cfg: GradCycleConfig, capacity_multiplier=1.5):
    """Host: (scene, system) for `make_cycle`: damping at ratio zeta (cfg.damping: viscous
    on every body, or the contact dashpot), a fixed timestep, and pair / near-wall lists
    built once with the given skin (m). The system's shapes (the list capacities) are fixed
    from here on. 'frame' and 'viscous' both switch on the scene's viscous damping; the
    frame term is added by the cycle (`make_cycle`)."""
    viscous = cfg.damping in ("frame", "viscous")
    grains = grain_contact(scene)
    inter = tuple(dataclasses.replace(i, dashpot=not viscous) if i.name == grains.name else i
                  for i in scene.interactions)
    sc = dataclasses.replace(scene, interactions=inter, local_damping=False,
                             viscous_damping=viscous, skin=float(skin),
                             timestep=TimestepPolicy("fixed"))
    dt = cfg.dt if cfg.dt is not None else float(system.dt) * cfg.dt_factor
    dtype = system.dt.dtype
    b = system.bodies.replace(damping=jnp.full_like(system.bodies.damping,
                                                    cfg.zeta if viscous else 0.0))
    s = with_params(system, grains.name, damp=0.0 if viscous else cfg.zeta)
    s = with_stage_schedule(s.replace(bodies=b, dt=jnp.asarray(dt, dtype),
                                      dt_prev=jnp.asarray(dt, dtype)))
    sim = Simulation(sc, s, relist=True, capacity_multiplier=capacity_multiplier)
    return sc, sim.system


def steps_per_stage(cfg: GradCycleConfig, dt):
    """Steps one stage of |c| takes at the platen speed, plus the landing step."""
    return int(np.ceil(cfg.cycle_strain / (cfg.strain_rate * float(dt)))) + 1


# -- the pure cycle -----------------------------------------------------------------------

def box_frame_velocity(walls, x):
    """(N, 3) velocity of the homogeneous (affine) deformation a polyaxial box imposes, at
    the points x (N, 3): along each axis k, the linear interpolation between the normal
    velocities of its lo and hi walls, v_k(x) = v_lo + (v_hi - v_lo) (x_k - p_lo) / L_k,
    i.e. v = v_c + L (x - x_c) with L = diag(eps_dot_x, eps_dot_y, eps_dot_z), the strain
    rates of the box's current lengths, and v_c, x_c the velocity and position of its centre
    (no rotation). Box vessels only (six planes in `box_walls` order)."""
    if vessel_kind(walls) != BOX:
        raise ValueError("box_frame_velocity: needs a polyaxial box (six planes)")
    cols = []
    for k in range(3):
        lo, hi = walls.point[2 * k, k], walls.point[2 * k + 1, k]
        v_lo, v_hi = walls.velocity[2 * k, k], walls.velocity[2 * k + 1, k]
        cols.append(v_lo + (v_hi - v_lo) * (x[:, k] - lo) / (hi - lo))
    return jnp.stack(cols, -1)


def frame_damping_force(bodies, stiffness, v_frame):
    """(N, 3) force c v_frame, c = 2 zeta sqrt(m k_t) per body (bodies.damping = zeta,
    stiffness (N, 2) the per-body stiffness sums; the coefficient of
    `integrate.viscous_damping`). Added as an applied force to the engine's viscous damping
    -c v, it gives viscous damping relative to a moving frame, -c (v - v_frame): a body that
    moves with the frame feels no drag. Zero for bodies with no contact stiffness."""
    k = stiffness[:, 0]
    pos = k > 0
    c_t = 2.0 * bodies.damping * jnp.where(pos, jnp.sqrt(bodies.mass * jnp.where(pos, k, 1.0)), 0.0)
    return c_t[:, None] * v_frame


def grain_contact(scene):
    """The grain-grain interaction (groups GRAIN, GRAIN), whose properties are
    differentiated."""
    for inter in scene.interactions:
        if tuple(inter.groups) == (GRAIN, GRAIN):
            return inter
    raise V.ConfigError("triaxial_grad: the scene has no grain-grain interaction")


def set_values(scene, system, values):
    """The system with the named grain properties: 'emod' the Young's modulus of every grain
    (hill law), 'fric' the grain-grain friction coefficient. Missing names keep their value."""
    b = system.bodies
    if "emod" in values:
        e = jnp.asarray(values["emod"], b.young.dtype)
        b = b.replace(young=jnp.where(b.group == GRAIN, e, b.young))
    if "fric" in values:
        system = with_params(system, grain_contact(scene).name, fric=values["fric"])
    return system.replace(bodies=b)


def _scan_steps(fn, state, n, segment):
    """lax.scan of fn (state -> (state, out)) over n steps in checkpointed segments of
    `segment` steps, each step checkpointed too (segment 0: one level, every step
    checkpointed); outputs stacked (n, ...)."""
    step = jax.checkpoint(lambda s, _: fn(s))
    n_seg, rest = divmod(n, segment) if segment else (0, n)

    @jax.checkpoint
    def seg(s, _):
        return jax.lax.scan(step, s, None, length=segment)

    outs = []
    if n_seg:
        state, out = jax.lax.scan(seg, state, None, length=n_seg)
        outs.append(jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out))
    if rest:
        state, out = jax.lax.scan(step, state, None, length=rest)
        outs.append(out)
    return state, jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *outs)


def pair_state(scene, system):
    """Per pair slot of the grain-grain interaction: (touching, slipping) at the current
    state. Slipping: touching with the stored shear force at the Coulomb limit mu F^h
    (within 1e-9 relative; the law scales a slipping trial force exactly onto the limit)."""
    grains = grain_contact(scene)
    b, plist = system.bodies, system.pairs[grains.name]
    n = b.n
    i, j = plist.idx[0], plist.idx[1]
    valid = (i < n) & (j < n)
    ic, jc = jnp.clip(i, 0, n - 1), jnp.clip(j, 0, n - 1)
    d = jnp.linalg.norm(b.position[jc] - b.position[ic], axis=-1)
    delta = b.radius[ic] + b.radius[jc] - d
    touching = valid & (delta > 0)
    hn, _ = hertz_coefficients(b.radius[ic], b.radius[jc], b.young[ic], b.young[jc],
                               b.poisson[ic], b.poisson[jc])
    limit = system.params[grains.name].fric * hn * jnp.maximum(delta, 0.0) ** 1.5
    fs = jnp.linalg.norm(plist.history.shear, axis=-1)
    slipping = touching & (limit > 0) & (fs >= limit * (1.0 - 1e-9))
    return touching, slipping


def wall_touching(system):
    """(N, P) grain-plane contacts at the current state (centre within the plane's extent and
    closer than the radius)."""
    b, w = system.bodies, system.walls
    rel = b.position[:, None, :] - w.point[None]
    dist = jnp.sum(rel * w.normal[None], -1)
    u = jnp.abs(jnp.sum(rel * w.axis_u[None], -1))
    v = jnp.abs(jnp.sum(rel * w.axis_v[None], -1))
    return (dist < b.radius[:, None]) & (u <= w.half_u[None]) & (v <= w.half_v[None])


def make_cycle(scene, system, cfg: GradCycleConfig, events=False):
    """The pure cycle: (values, system) -> dict (module docstring), one scan over n_seat +
    n_load steps. `scene` and `system` come from `differentiable_specimen`; the system given
    here fixes the static numbers (the timestep, hence the step counts, and the axis), the
    one passed to `cycle` is the state it runs from (normally the same one: passing it as an
    argument keeps it out of the compiled program's constants). events: also count per-pair
    / per-wall-couple touching and slipping steps of the loading (for comparing runs;
    integer outputs, forward only).

    With cfg.damping 'frame' every step first sets the grains' applied force to the
    system's own applied force plus `frame_damping_force` at `box_frame_velocity` of the
    current positions and wall velocities (the walls move with those velocities during the
    step), so the engine's viscous damping -c v becomes -c (v - v_frame).

    Output: mr (Pa) the wall-based secant to zero deviator, q_peak (Pa), eps_peak and
    eps_recoverable (compression +), mr_stage (Pa) the secant over the whole unload stage,
    crossed (whether the deviator reached zero on the unload), guard_ok, max_displacement
    (m, the largest body displacement from where the lists were built; the guard allows
    skin/2), servo_saturated (lateral servo-steps at the speed limit or without wall
    contact, during loading), n_steps, n_load; with events: touch_steps,
    slip_steps (P,), touch_stamp, slip_stamp (P,) the sums of the step indices, wall_steps
    (N, planes)."""
    step = make_step(scene)
    axis = axial_direction(system.walls)
    dt = float(system.dt)
    n_stage = steps_per_stage(cfg, dt)
    n_load = 2 * n_stage + cfg.n_hold
    dtype = system.dt.dtype
    c = cfg.cycle_strain
    schedule = jnp.asarray([-c, 0.0], dtype)
    tol = jnp.asarray(1e-4 * c, dtype)
    lateral = jnp.arange(system.control["servo"].active.shape[0]) != axis
    frame = cfg.damping == "frame"
    if frame and vessel_kind(system.walls) != BOX:
        raise ValueError("damping 'frame' needs a polyaxial box (box_frame_velocity)")

    def saturated(s):
        ctl = s.control["servo"]
        p, kn, _ = servo_state(s.walls)
        v = ctl.gain * (p - ctl.target)
        return jnp.sum(ctl.active & lateral & ((jnp.abs(v) >= ctl.v_lim) | ~(kn > 0)))

    def start_loading(s):
        s = _load(s, schedule, tol, axis)
        if cfg.lateral == "fixed":
            ctl = s.control["servo"]
            ctl = ctl.replace(active=jnp.zeros_like(ctl.active))
            s = s.replace(control={**s.control, "servo": ctl},
                          walls=s.walls.replace(velocity=jnp.zeros_like(s.walls.velocity)))
        return s

    def with_frame(s, f0):
        """The applied force f0 plus the frame damping term at the current state."""
        if not frame:
            return s
        b = s.bodies
        f = f0 + frame_damping_force(b, s.stiffness, box_frame_velocity(s.walls, b.position))
        return s.replace(bodies=b.replace(applied_force=f))

    def cycle(values, system):
        f0 = system.bodies.applied_force

        def one_step(carry):
            """Seating until step n_seat, then (the switch applied before that step)
            loading: one scan body for both phases, so the step is compiled once per mode."""
            s, k, acc = carry
            s = jax.lax.cond(k == cfg.n_seat, start_loading, lambda s: s, s)
            ok = guard_ok(scene, s)
            s, _ = step(with_frame(s, f0))
            disp = jnp.sqrt(jnp.max(jnp.sum((s.bodies.position - s.x_ref) ** 2, -1)))
            rec = dict(ok=ok, stage=record_stage(s), sat=saturated(s), disp=disp,
                       **wall_response(s))
            if events:
                loading = (k >= cfg.n_seat).astype(jnp.int32)
                t, sl = pair_state(scene, s)
                wt = wall_touching(s)
                ti, si = t.astype(jnp.int32) * loading, sl.astype(jnp.int32) * loading
                acc = dict(touch_steps=acc["touch_steps"] + ti, slip_steps=acc["slip_steps"] + si,
                           touch_stamp=acc["touch_stamp"] + ti * k,
                           slip_stamp=acc["slip_stamp"] + si * k,
                           wall_steps=acc["wall_steps"] + wt.astype(jnp.int32) * loading)
            return (s, k + 1, acc), rec

        s = set_values(scene, system, values)
        s = restart(scene, s, jnp.zeros((), bool))
        s = _seat(s, jnp.asarray(cfg.confinement, dtype), jnp.asarray(cfg.strain_rate, dtype),
                  cfg.v_lim_factor)
        acc = {}
        if events:
            p = s.pairs[grain_contact(scene).name].idx.shape[-1]
            z = jnp.zeros((p,), jnp.int32)
            acc = dict(touch_steps=z, slip_steps=z, touch_stamp=z, slip_stamp=z,
                       wall_steps=jnp.zeros((s.bodies.n, s.walls.n_planes), jnp.int32))
        n = cfg.n_seat + n_load
        (s, _, acc), rec = _scan_steps(one_step, (s, jnp.zeros((), jnp.int32), acc), n,
                                       cfg.segment)
        out = unload_modulus(rec["eps_a"], rec["sigma_d"], rec["stage"])
        out.update(guard_ok=jnp.all(rec["ok"]), max_displacement=jnp.max(rec["disp"]),
                   servo_saturated=jnp.sum(rec["sat"][cfg.n_seat:]),
                   n_steps=jnp.asarray(n), n_load=jnp.asarray(n_load),
                   final_strain=-control_strain(s)[axis])
        out.update(acc)
        return out

    return cycle


def unload_modulus(eps_a, sigma_d, stage):
    """Traced MR of one load-unload cycle from the per-step wall-based record (tension +, as
    `wall_response`; stage as `record_stage`): the peak is the last step of stage 0; the
    unload branch runs from it to the first step of stage 1 with deviator <= 0, that
    crossing linearly interpolated (as `measure.response.to_zero_deviator`), or to the end
    of the record if the deviator stays positive. Returns dict of mr, q_peak, eps_peak,
    eps_recoverable, mr_stage, crossed (compression +, Pa)."""
    eps, q = -eps_a, -sigma_d
    n = eps.shape[0]
    idx = jnp.arange(n)
    i_p = jnp.max(jnp.where(stage == 0, idx, -1))
    below = (idx > i_p) & (stage == 1) & (q <= 0.0)
    crossed = jnp.any(below)
    k = jnp.where(crossed, jnp.argmax(below), n - 1)
    km = jnp.maximum(k - 1, 0)
    den = q[km] - q[k]
    t = jnp.where(crossed, q[km] / jnp.where(crossed & (den != 0), den, 1.0), 1.0)
    e0 = eps[km] + t * (eps[k] - eps[km])
    q_end = jnp.where(crossed, 0.0, q[n - 1])
    q_p, e_p = q[i_p], eps[i_p]
    rec = e_p - e0
    return dict(mr=(q_p - q_end) / rec, q_peak=q_p, eps_peak=e_p, eps_recoverable=rec,
                mr_stage=(q_p - q[n - 1]) / (e_p - eps[n - 1]), crossed=crossed)


def scalar_outputs(out):
    """The float outputs that have a derivative (for jvp / grad of several at once)."""
    return {k: out[k] for k in ("mr", "q_peak", "eps_recoverable", "mr_stage")}


def compare_events(a, b):
    """Counts of contacts whose state history differs between two event runs (host):
    pair slots with a different number of touching steps or touching at other steps
    (open/close), the same for slipping, grain-wall couples with a different number of
    touching steps; and how many pair slots touched / slipped at all in run a."""
    a = jax.tree_util.tree_map(np.asarray, a)
    b = jax.tree_util.tree_map(np.asarray, b)
    touch = (a["touch_steps"] != b["touch_steps"]) | (a["touch_stamp"] != b["touch_stamp"])
    slip = (a["slip_steps"] != b["slip_steps"]) | (a["slip_stamp"] != b["slip_stamp"])
    return dict(pairs_open_close_differ=int(touch.sum()), pairs_slip_differ=int(slip.sum()),
                wall_contacts_differ=int((a["wall_steps"] != b["wall_steps"]).sum()),
                pairs_touching=int((a["touch_steps"] > 0).sum()),
                pairs_slipping=int((a["slip_steps"] > 0).sum()))


def contact_changes(out, n_load):
    """Host, one event run: pair slots that opened or closed during the loading (touching on
    some but not all of its n_load steps) and slots that slipped on at least one step."""
    ts, ss = np.asarray(out["touch_steps"]), np.asarray(out["slip_steps"])
    return dict(pairs_touching=int((ts > 0).sum()),
                pairs_open_or_close=int(((ts > 0) & (ts < n_load)).sum()),
                pairs_slipping=int((ss > 0).sum()))
