"""Grain clouds for material genesis, host side (numpy).

* ``box_for_porosity``, ``random_sequential``: non-overlapping random sequential addition.
* ``VesselShape``, ``grain_cloud``, ``check_inside``: the overlapping grain cloud of PFC
  `ball distribute` [docs/model.md §6.1 step 2, memo §2.5]. The cloud porosity ignores
  overlaps, n_c = (V_v − V_g)/V_v; grains may overlap each other but lie fully inside
  the vessel and (with a grid) outside the grid exclusion region. SI units (m, m³).
"""
from __future__ import annotations

import dataclasses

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


# ---------------------------------------------------------------------------
# overlapping grain cloud (PFC `ball distribute`) [docs/model.md §6.1 step 2]

VESSEL_KINDS = ("box", "cylinder")


def _vec3(name, value):
    a = V.check_finite(name, V.check_shape(name, np.asarray(value, dtype=object), (3,)).astype(float))
    return tuple(float(v) for v in a)


@dataclasses.dataclass(frozen=True)
class VesselShape:
    """Host-side vessel geometry for placing the grain cloud.

    kind "box": axis-aligned, ``lo`` (3,) < ``hi`` (3,) [m].
    kind "cylinder": axis z, ``center`` (3,) the centre of the cylinder (mid-height),
    ``radius`` > 0, ``height`` > 0 [m]; it spans z in center_z ± height/2.
    Only the nominal shape is modelled (PFC's 12-sided wall polygon is not).
    """
    kind: str = "box"
    lo: tuple | None = None
    hi: tuple | None = None
    center: tuple | None = None
    radius: float | None = None
    height: float | None = None

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)   # noqa: E731 (frozen)
        V.check_choice("vessel.kind", self.kind, VESSEL_KINDS)
        used = ("lo", "hi") if self.kind == "box" else ("center", "radius", "height")
        for name in ("lo", "hi", "center", "radius", "height"):
            given = getattr(self, name) is not None
            if name in used and not given:
                raise V.ConfigError(f"vessel.{name} is required for vessel.kind = {self.kind!r}")
            if name not in used and given:
                raise V.ConfigError(f"vessel.{name} is not used by vessel.kind = {self.kind!r} "
                                    f"(it takes {', '.join(used)})")
        if self.kind == "box":
            lo, hi = _vec3("vessel.lo", self.lo), _vec3("vessel.hi", self.hi)
            if not all(h > l for l, h in zip(lo, hi)):
                raise V.ConfigError(f"vessel.hi must exceed vessel.lo = {lo} in every component; "
                                    f"got {hi}")
            put("lo", lo)
            put("hi", hi)
        else:
            put("center", _vec3("vessel.center", self.center))
            put("radius", float(V.check_positive("vessel.radius", self.radius)))
            put("height", float(V.check_positive("vessel.height", self.height)))

    @classmethod
    def box(cls, lo, hi):
        return cls(kind="box", lo=lo, hi=hi)

    @classmethod
    def cylinder(cls, center, radius, height):
        return cls(kind="cylinder", center=center, radius=radius, height=height)

    @classmethod
    def from_dict(cls, d):
        return V.dataclass_from_dict(cls, dict(d), "vessel")

    def volume(self) -> float:
        """Vessel volume V_v [m³]."""
        if self.kind == "box":
            return float(np.prod(np.subtract(self.hi, self.lo)))
        return float(np.pi * self.radius ** 2 * self.height)

    def bounds(self):
        """(lo (3,), hi (3,)) of the axis-aligned bounding box [m]."""
        if self.kind == "box":
            return np.array(self.lo), np.array(self.hi)
        c = np.array(self.center)
        half = np.array([self.radius, self.radius, 0.5 * self.height])
        return c - half, c + half

    def min_extent(self) -> float:
        """Smallest inner extent [m]: a sphere of diameter >= this cannot fit inside."""
        if self.kind == "box":
            return float(np.min(np.subtract(self.hi, self.lo)))
        return float(min(2.0 * self.radius, self.height))

    def contains(self, x, r) -> np.ndarray:
        """(K,) bool: sphere (x (K,3), r (K,)) fully inside the vessel (touching counts)."""
        x = np.atleast_2d(np.asarray(x, float))
        r = np.broadcast_to(np.asarray(r, float), x.shape[:1])
        lo, hi = self.bounds()
        if self.kind == "box":
            return np.all((x - r[:, None] >= lo) & (x + r[:, None] <= hi), axis=1)
        rho = np.hypot(x[:, 0] - self.center[0], x[:, 1] - self.center[1])
        return (rho + r <= self.radius) & (x[:, 2] - r >= lo[2]) & (x[:, 2] + r <= hi[2])

    def sample_centers(self, r, rng) -> np.ndarray:
        """(K,3) centres uniform over the region where a sphere of radius r[k] fits inside.

        Equivalent to rejection sampling in the vessel until the sphere is fully inside.
        Requires 2 r < min_extent().
        """
        r = np.asarray(r, float)
        u = rng.random((r.shape[0], 3))
        lo, hi = self.bounds()
        if self.kind == "box":
            return lo + r[:, None] + u * (hi - lo - 2.0 * r[:, None])
        # uniform in the disc of radius R − r: ρ = (R − r)√u keeps the area density flat
        rho = (self.radius - r) * np.sqrt(u[:, 0])
        phi = 2.0 * np.pi * u[:, 1]
        z = lo[2] + r + u[:, 2] * (self.height - 2.0 * r)
        return np.stack([self.center[0] + rho * np.cos(phi),
                         self.center[1] + rho * np.sin(phi), z], axis=1)


def grain_cloud(grading, vessel, porosity, rng, exclusion=None, mode="drop", max_tries=1000,
                exclusion_volume=None):
    """Overlapping grain cloud (PFC `ball distribute`) [docs/model.md §6.1 step 2].

    grading: ``Grading``; vessel: ``VesselShape``; porosity: cloud porosity n_c in (0, 1),
    n_c = (V_v − V_g)/V_v with V_v the vessel volume and overlaps ignored, so the solid
    volume is V_s = (1 − n_c) V_v and the diameters are ``grading.draw(V_s, rng)``.
    rng: ``np.random.Generator`` (diameters are drawn first, then positions).
    exclusion: None, a callable (x (K,3), r (K,)) -> (K,) bool "intrudes", or an object with
    ``exclusion_contains`` (e.g. a ``GridSet``).
    mode "drop": a grain whose first random position intrudes into the exclusion region is
    removed. [PROP] This mimics PFC distributing over the whole vessel and then deleting the
    grains in the excluded range; it is why the memo lowers n_c for the grid material
    (0.427 for AG_SS20 vs 0.58 for AG) to keep a similar grain count.
    mode "resample": an intruding grain's position is redrawn (up to max_tries rounds), so
    the grain count equals the no-exclusion count (fixed count for vmapped ensembles).
    exclusion_volume: optional volume [m³] of the exclusion region, used only for the
    "cannot be reached" check against V_v − exclusion_volume.

    Positions are independent uniform samples; grains overlap each other freely but lie
    fully inside the vessel. Vectorized: only the failures are redrawn, one round at a time.

    Returns positions (n,3), radii (n,) (sorted by decreasing radius), and ``info`` with
    n_drawn, n_dropped, n_grains, cloud_porosity_actual (1 − Σ V_g/V_v over the kept
    grains, overlaps ignored), solid_volume (target V_s), solid_volume_kept, vessel_volume,
    porosity, rounds (redraw rounds used, resample mode).
    """
    if not isinstance(vessel, VesselShape):
        raise V.ConfigError(f"vessel must be a VesselShape; got {type(vessel).__name__}")
    n_c = float(V.check_range("porosity", porosity, 0.0, 1.0, lo_open=True, hi_open=True))
    V.check_choice("mode", mode, ("drop", "resample"))
    max_tries = V.check_int("max_tries", max_tries, lo=1)
    vv = vessel.volume()
    vs = (1.0 - n_c) * vv
    v_open = vv
    if exclusion_volume is not None:
        v_ex = float(V.check_range("exclusion_volume", exclusion_volume, 0.0, vv, hi_open=True))
        v_open = vv - v_ex
    if not vs < v_open:
        raise V.ConfigError(f"porosity: cloud porosity {n_c!r} cannot be reached: its solid volume "
                            f"{vs:.6g} m³ is not below the vessel volume open to grains "
                            f"{v_open:.6g} m³ (vessel {vv:.6g} m³ minus exclusion region)")
    counts = grading.counts(vs)
    rows = grading.rows()
    used = counts > 0
    d_big = float(rows[used, 1].max())
    if d_big >= vessel.min_extent():
        raise V.ConfigError(f"grading: the largest grain diameter {d_big:.6g} m (multiplier "
                            f"applied) is >= the smallest vessel extent {vessel.min_extent():.6g} m; "
                            f"such a grain cannot be placed fully inside the vessel")

    d = grading.draw(vs, rng)
    r = 0.5 * d
    x = vessel.sample_centers(r, rng)
    n_drawn = r.shape[0]
    keep = np.ones(n_drawn, bool)
    rounds = 0
    if exclusion is not None:
        intrudes = getattr(exclusion, "exclusion_contains", exclusion)
        bad = np.asarray(intrudes(x, r), bool)
        if mode == "drop":
            keep = ~bad
        else:
            idx = np.flatnonzero(bad)
            while idx.size and rounds < max_tries:
                rounds += 1
                x[idx] = vessel.sample_centers(r[idx], rng)
                idx = idx[np.asarray(intrudes(x[idx], r[idx]), bool)]
            if idx.size:
                raise V.ConfigError(
                    f"max_tries: {idx.size} of {n_drawn} grains (largest diameter {d[idx].max():.6g} m) "
                    f"still intrude into the exclusion region after {max_tries} redraws; the "
                    f"vessel leaves no room outside it for such grains (use mode='drop', a "
                    f"larger vessel or smaller grains)")
    x, r = x[keep], r[keep]
    vs_kept = float(np.sum(4.0 / 3.0 * np.pi * r ** 3))
    info = dict(n_drawn=int(n_drawn), n_dropped=int(n_drawn - r.shape[0]), n_grains=int(r.shape[0]),
                cloud_porosity_actual=1.0 - vs_kept / vv, solid_volume=vs,
                solid_volume_kept=vs_kept, vessel_volume=vv, porosity=n_c, rounds=rounds)
    return x, r, info


def check_inside(grid_bounds_lo, grid_bounds_hi, vessel):
    """Raise ConfigError unless the box [lo, hi] (e.g. ``GridSet.bounds()``) lies inside
    the vessel (touching allowed). Cylinder: the four xy corners' radial distance and z."""
    lo = np.asarray(_vec3("grid_bounds_lo", grid_bounds_lo))
    hi = np.asarray(_vec3("grid_bounds_hi", grid_bounds_hi))
    vlo, vhi = vessel.bounds()
    tol = 1e-12 * float(np.max(vhi - vlo))          # round-off on a flush fit
    ok = bool(np.all(lo >= vlo - tol) and np.all(hi <= vhi + tol))
    if ok and vessel.kind == "cylinder":
        cx, cy = vessel.center[0], vessel.center[1]
        corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
        ok = bool(np.all(np.hypot(corners[:, 0] - cx, corners[:, 1] - cy) <= vessel.radius + tol))
    if not ok:
        where = (f"box lo={tuple(vlo)}, hi={tuple(vhi)}" if vessel.kind == "box" else
                 f"cylinder center={vessel.center}, radius={vessel.radius}, height={vessel.height}")
        raise V.ConfigError(f"grid: the grid set (bounds lo={tuple(lo)}, hi={tuple(hi)}) does not "
                            f"fit inside the vessel ({where}); enlarge the vessel or shrink/move "
                            f"the grid set")


def grid_exclusion_volume(grid, vessel) -> float:
    """Volume [m³] of a grid set's exclusion region inside the vessel [docs/model.md §6.1 step 2].

    n_g slabs of thickness D_n, over the footprint rectangle (C_e = 0) or the vessel's
    cross-section (C_e = 1); overlaps between slabs are ignored (s_z >= D_n).
    """
    cfg = grid.config
    if cfg.lat_extent == 0:
        lo, hi = grid.footprint()
        area = float(np.prod(hi - lo))
    else:
        vlo, vhi = vessel.bounds()
        area = (float(np.prod((vhi - vlo)[:2])) if vessel.kind == "box"
                else float(np.pi * vessel.radius ** 2))
    return float(cfg.n_g * cfg.D_n * area)
