"""Grain clouds: random non-overlapping placement (random sequential addition) in a box."""
from __future__ import annotations

import numpy as np

from jaxdem import validation as V


def box_for_porosity(diameters, porosity, aspect=(1.0, 1.0, 1.0)):
    """Box size (3,) whose volume gives the requested porosity for these grains."""
    V.check_range("porosity", porosity, 0.0, 1.0, lo_open=True, hi_open=True)
    vs = np.sum(np.pi / 6.0 * np.asarray(diameters) ** 3)
    vol = vs / (1.0 - porosity)
    a = np.asarray(aspect, float)
    return a * (vol / np.prod(a)) ** (1.0 / 3.0)


def random_sequential(diameters, lo, hi, rng, max_tries=2000):
    """Place spheres largest-first at random, fully inside [lo, hi], without overlap.
    Raises ConfigError when the box is too full to place one (cloud porosity too low)."""
    d = np.sort(np.asarray(diameters, float))[::-1]
    r = 0.5 * d
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    cell = d[0]
    shape = np.maximum(((hi - lo) / cell).astype(int), 1)
    grid = {}
    pos = np.zeros((len(d), 3))
    for k, rk in enumerate(r):
        if np.any(hi - lo <= 2 * rk):
            raise V.ConfigError(f"box {hi - lo} is too small for a sphere of radius {rk}")
        for _ in range(max_tries):
            p = rng.uniform(lo + rk, hi - rk)
            c = np.minimum(((p - lo) / cell).astype(int), shape - 1)
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        for q in grid.get((c[0] + dx, c[1] + dy, c[2] + dz), ()):
                            if np.sum((pos[q] - p) ** 2) < (r[q] + rk) ** 2:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[k] = p
                grid.setdefault(tuple(c), []).append(k)
                break
        else:
            raise V.ConfigError(f"cloud porosity too low: could not place grain {k} of {len(d)} "
                                f"without overlap after {max_tries} tries; raise the porosity")
    return pos, r
