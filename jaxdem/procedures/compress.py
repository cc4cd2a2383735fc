"""Compression of a polydisperse Hertz packing between six moving walls (no servo).

A first demonstration job: a random cloud of grains (diameters U(d_lo, d_hi)) in a cube; the
walls move inward at a prescribed speed until the box porosity reaches the target, then
stop while the packing relaxes under local damping. Reports wall pressure and porosity.
"""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.bodies import box_walls, make_spheres
from jaxdem.bodies.vessel import servo_state, vessel_volume
from jaxdem.procedures.packing import box_for_porosity, random_sequential
from jaxdem.contacts import hill_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system
from jaxdem.simulate import Simulation


@dataclasses.dataclass(frozen=True)
class CompressConfig:
    n_grains: int = 500
    d_lo: float = 0.014            # m
    d_hi: float = 0.020            # m
    density: float = 2650.0        # kg/m3
    young: float = 29e9            # Pa
    poisson: float = 0.15
    fric: float = 0.0              # grain friction while compressing (pdPkg mu_CA = 0)
    wall_emod: float = 5e8         # Pa, linear ball-facet E*
    damping: float = 0.7           # local damping
    cloud_porosity: float = 0.72
    target_porosity: float = 0.40  # box porosity at which the walls stop
    wall_speed: float = 0.2        # m/s, each wall towards the centre
    relax_steps: int = 5000
    max_steps: int = 400000
    seed: int = 10000
    precision: str = "float64"
    safety: float = 0.8

    def __post_init__(self):
        V.check_int("n_grains", self.n_grains, lo=2)
        V.check_positive("d_lo", self.d_lo)
        V.check_range("d_hi", self.d_hi, lo=self.d_lo)
        V.check_positive("density", self.density)
        V.check_positive("young", self.young)
        V.check_poisson("poisson", self.poisson)
        V.check_nonnegative("fric", self.fric)
        V.check_positive("wall_emod", self.wall_emod)
        V.check_range("damping", self.damping, 0.0, 1.0, hi_open=True)
        V.check_range("cloud_porosity", self.cloud_porosity, 0.0, 1.0, True, True)
        V.check_range("target_porosity", self.target_porosity, 0.0, self.cloud_porosity, True, True)
        V.check_positive("wall_speed", self.wall_speed)
        V.check_int("relax_steps", self.relax_steps, lo=0)
        V.check_int("max_steps", self.max_steps, lo=1)
        V.check_choice("precision", self.precision, ("float32", "float64"))

    @classmethod
    def from_dict(cls, d):
        """From a compress TOML document ({"compress": {...}}, other top-level tables are
        errors) or its [compress] table, strictly (jaxdem.config): unknown keys, wrong
        types and bad values are one ConfigError listing them all. For a file:
        jaxdem.config.load_file(path, CompressConfig.from_dict)."""
        from jaxdem import config as C
        p = C.Problems()
        t, prefix = C.section(d, "compress", p, valid=[f.name for f in dataclasses.fields(cls)])
        cfg = C.from_table(cls, t, prefix, p)
        p.raise_if_any()
        return cfg


def _box_state(walls, solid_volume):
    """(pressure Pa, box porosity) of the six-wall box: the mean of the wall-pair pressures
    over the *current* face areas (the walls themselves are 1.2x oversize, bodies/vessel.py)
    and the box volume. Used by the recorder and the host report alike."""
    return jnp.mean(servo_state(walls)[0]), 1.0 - solid_volume / vessel_volume(walls)


def _solid_volume(bodies):
    return jnp.sum(4.0 / 3.0 * jnp.pi * bodies.radius**3)


def _record(s):
    p, n = _box_state(s.walls, _solid_volume(s.bodies))
    return dict(time=s.time, pressure=p, porosity=n, kinetic=s.energy.kinetic)


def build(cfg: CompressConfig):
    dtype = jnp.float64 if cfg.precision == "float64" else jnp.float32
    rng = np.random.default_rng(cfg.seed)
    d = rng.uniform(cfg.d_lo, cfg.d_hi, cfg.n_grains)
    size = box_for_porosity(d, cfg.cloud_porosity)
    x, r = random_sequential(d, -size / 2, size / 2, rng)
    bodies = make_spheres(x, r, density=cfg.density, young=cfg.young, poisson=cfg.poisson,
                          damping=cfg.damping, dtype=dtype)
    walls = box_walls(-size / 2, size / 2, emod=cfg.wall_emod, dtype=dtype)
    scene = Scene((PairInteraction("grain-grain", "hill"),), tuple(-0.6 * size), tuple(0.6 * size),
                  skin=0.1 * cfg.d_lo, timestep=TimestepPolicy("auto", safety=cfg.safety),
                  local_damping=True)
    # 'half': the cloud is at rest half a step before its start (keeps the job bit-exact)
    system = make_system(scene, bodies, walls, (hill_params(fric=cfg.fric, dtype=dtype),),
                         velocity_time="half")
    return scene, system, size


def run(cfg: CompressConfig, out_dir=None, progress=True):
    t0 = time.time()
    scene, system, size = build(cfg)
    v = cfg.wall_speed
    walls = system.walls.replace(velocity=jnp.asarray(np.asarray(system.walls.normal) * v,
                                                      system.walls.point.dtype))
    system = system.replace(walls=walls)
    sim = Simulation(scene, system, record=_record, chunk=500)
    vs = float(_solid_volume(system.bodies))
    # walls move along their inward normals and stop when the cube gives the target porosity
    t_move = float(size[0] - np.cbrt(vs / (1.0 - cfg.target_porosity))) / (2.0 * v)
    hist, done = [], 0
    while float(sim.system.time) < t_move:
        if done >= cfg.max_steps:
            from jaxdem.simulate import ConvergenceError
            raise ConvergenceError(f"compression did not reach porosity {cfg.target_porosity} "
                                   f"within max_steps={cfg.max_steps}")
        # stop the walls on time: the remaining travel in steps of the current dt
        left = (t_move - float(sim.system.time)) / float(sim.system.dt)
        k = int(max(1, min(1000, np.ceil(left))))
        rec = sim.run(k, progress=False)
        hist.append(rec)
        done += k
        if progress and (done % 2000 < k or float(sim.system.time) >= t_move):
            p, n = measure(sim.system)
            print(f"step {done:7d}  t={float(sim.system.time):.4f}s  pressure={p/1e3:9.2f} kPa  "
                  f"porosity={n:.4f}", flush=True)
    sim.systems = sim.systems.replace(walls=sim.systems.walls.replace(
        velocity=jnp.zeros_like(sim.systems.walls.velocity)))
    hist.append(sim.run(cfg.relax_steps))
    p, n = measure(sim.system)
    rec = jax.tree_util.tree_map(lambda *a: np.concatenate(a, 0)[:, 0], *[h for h in hist if h])
    summary = dict(n_grains=cfg.n_grains, pressure_Pa=p, porosity_box=n, steps=int(sim.system.step),
                   simulated_time_s=float(sim.system.time), rebuilds=sim.rebuilds,
                   reallocations=sim.reallocations, run_time_s=time.time() - t0,
                   config=dataclasses.asdict(cfg))
    if out_dir:
        _write(out_dir, sim, rec, summary)
    return summary, sim, rec


def measure(s):
    """(pressure Pa, box porosity) of a single system, on the host."""
    p, n = _box_state(s.walls, _solid_volume(s.bodies))
    return float(p), float(n)


def _write(out_dir, sim, rec, summary):
    from jaxdem.io.atomic import atomic_path, write_json
    from jaxdem.io.hdf5 import save_records
    with atomic_path(os.path.join(out_dir, "state.h5")) as tmp:
        sim.save(tmp)
        save_records(tmp, rec)
    write_json(os.path.join(out_dir, "summary.json"), summary)


def write_figure(rec, summary, out_dir):
    """Wall pressure against simulated time (and against box porosity)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    t = rec["time"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(t, np.maximum(rec["pressure"], 1.0) / 1e3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean wall pressure on the current faces (kPa)")
    ax.set_title(f"{summary['n_grains']} Hertz grains: final {summary['pressure_Pa']/1e3:.0f} kPa, "
                 f"porosity {summary['porosity_box']:.3f}")
    from jaxdem.io.atomic import finish_figure
    path = finish_figure(fig, os.path.join(out_dir, "pressure.png"))
    return path
