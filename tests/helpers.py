"""Small scene builders shared by the tests."""
import jax.numpy as jnp
import numpy as np

from jaxdem.bodies import box_walls, make_spheres
from jaxdem.procedures.packing import box_for_porosity, random_sequential
from jaxdem.contacts import hill_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system

E, NU, RHO = 29e9, 0.15, 2650.0


def two_spheres(r1, r2, gap, v_closing=0.0, law="hill", wet=False, damping=0.0, dt=None,
                fric=0.4, dtype=jnp.float64, skin=1e-3):
    x = np.array([[0.0, 0, 0], [r1 + r2 + gap, 0, 0]])
    v = np.array([[0.5 * v_closing, 0, 0], [-0.5 * v_closing, 0, 0]])
    b = make_spheres(x, [r1, r2], density=RHO, young=E, poisson=NU, velocity=v, damping=damping,
                     dtype=dtype)
    policy = TimestepPolicy("fixed") if dt else TimestepPolicy("auto")
    sc = Scene((PairInteraction("gg", law, wet=wet),), (-0.05,) * 3, (0.05,) * 3, skin=skin,
               timestep=policy, local_damping=damping > 0)
    s = make_system(sc, b, params=(hill_params(fric=fric, dtype=dtype),), dt=dt or 1e-6)
    return sc, s


def hertz_closed_form(r, v0):
    """Equal spheres radius r, closing speed v0: (delta_max, F_max, t_c) [Johnson 1985]."""
    e_star = E / (2 * (1 - NU**2))
    r_star = r / 2
    m = 4 / 3 * np.pi * r**3 * RHO
    m_star = m / 2
    d = (15 * m_star * v0**2 / (16 * e_star * np.sqrt(r_star))) ** 0.4
    return d, 4 / 3 * e_star * np.sqrt(r_star) * d**1.5, 2.9432 * d / v0


def packing(n=200, porosity=0.62, seed=0, fric=0.4, damping=0.7, velocity=0.3, walls=True,
            dtype=jnp.float64, skin=1.5e-3, dt=None, d_lo=0.014, d_hi=0.020, shrink=1.0):
    """Random polydisperse cloud in a box (radii optionally grown by `shrink` > 1 to make
    overlaps, i.e. a dense, loaded packing)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(d_lo, d_hi, n)
    size = box_for_porosity(d, porosity)
    x, r = random_sequential(d, -size / 2, size / 2, rng)
    r = r * shrink
    v = rng.normal(0, velocity, (n, 3))
    b = make_spheres(x, r, density=RHO, young=E, poisson=NU, velocity=v, damping=damping,
                     dtype=dtype)
    w = box_walls(-size / 2 * shrink, size / 2 * shrink, emod=5e8, dtype=dtype) if walls else None
    policy = TimestepPolicy("fixed") if dt else TimestepPolicy("auto")
    sc = Scene((PairInteraction("gg", "hill"),), tuple(-size), tuple(size), skin=skin,
               timestep=policy, local_damping=damping > 0)
    s = make_system(sc, b, w, params=(hill_params(fric=fric, dtype=dtype),), dt=dt or 1e-6)
    return sc, s


def stand_in_case(case_dir):
    """What a stood-in triaxial run (a study test that checks decisions only) returns and
    leaves: results.h5 with empty record groups and a minimal summary."""
    import os

    import h5py
    os.makedirs(case_dir, exist_ok=True)
    with h5py.File(os.path.join(case_dir, "results.h5"), "w") as f:
        f.create_group("history"), f.create_group("trace")
    return {"result": {"porosity": 0.4, "resilient_modulus_Pa": 1e8}, "run_time_s": 1.0,
            "material_time_s": 0.5}, None
