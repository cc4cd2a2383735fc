"""Grain size distributions (gradings) for material genesis, host side (numpy).

Source: docs/model.md §6.1 step 2 (memo §2.5) and §9.5-9.6. PFC `ball distribute` takes a
list of bins (D_lo, D_hi, φ): within bin k the diameter is uniformly distributed on
[D_lo, D_hi] ("uniform" size distribution, T_SD = 0) and φ_k is the fraction of the
*solid volume* that bin k holds; every diameter is multiplied by D_mult.

* AG [MEMO Table 4]: one bin, D ~ U(14, 20) mm, φ = 1, D_mult = 1:
  ``Grading(d_lo=0.014, d_hi=0.020)``.
* C5Q proxy [SRC fistPkg `mpParams-C5b_Hill.p3dat`, a PROP for C5Q]: ``C5Q_PROXY_BINS``.

Grain counts are deterministic (rounded expected counts, no RNG) so that an ensemble of
seeds shares one grain count (needed to vmap over seeds at a fixed array size); only the
diameters within a bin and the positions are random. SI units (m, m³).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxdem import validation as V

KINDS = ("uniform", "binned")
FRACTION_TOL = 1e-6        # Σφ_k must equal 1 within this

# fistPkg MatGen-Class5 `mpParams-C5b_Hill.p3dat` bins (m, m, volume fraction) [docs/model.md §9.6]
C5Q_PROXY_BINS = (
    (0.019, 0.023, 0.07),
    (0.0165, 0.019, 0.10),
    (0.014, 0.0165, 0.09),
    (0.012, 0.014, 0.09),
    (0.0095, 0.012, 0.09),
    (0.007, 0.0095, 0.07),
    (0.006, 0.007, 0.10),
    (0.0048, 0.006, 0.39),
)


def _mean_sphere_volume(a, b):
    """E[π D³/6] for D ~ U(a, b): π/6 (b⁴ − a⁴) / (4 (b − a)); π a³/6 when a = b.

    Written as π/6 (a + b)(a² + b²)/4, the same polynomial without the 0/0 at a = b
    and without cancellation for narrow bins.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.pi / 6.0 * 0.25 * (a + b) * (a * a + b * b)


@dataclasses.dataclass(frozen=True)
class Grading:
    """Grain size distribution: uniform-in-diameter bins with solid-volume fractions.

    kind "uniform": one bin (d_lo, d_hi, 1.0); d_lo, d_hi [m], 0 < d_lo <= d_hi.
    kind "binned": ``bins`` rows (d_lo, d_hi, φ) [m, m, -], 0 < d_lo <= d_hi (equal = one
    size), φ >= 0, Σφ = 1 within 1e-6; d_lo/d_hi fields must then be left unset.
    multiplier: PFC D_mult (> 0); every drawn diameter is multiplied by it.
    """
    kind: str = "uniform"
    d_lo: float | None = None
    d_hi: float | None = None
    bins: tuple = ()
    multiplier: float = 1.0

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)   # noqa: E731 (frozen)
        V.check_choice("grading.kind", self.kind, KINDS)
        put("multiplier", float(V.check_positive("grading.multiplier", self.multiplier)))
        if self.kind == "uniform":
            if len(self.bins):
                raise V.ConfigError("grading.bins is only used with grading.kind = 'binned'; "
                                    "for kind 'uniform' give grading.d_lo and grading.d_hi")
            for name in ("d_lo", "d_hi"):
                if getattr(self, name) is None:
                    raise V.ConfigError(f"grading.{name} is required for grading.kind = "
                                        f"'uniform' (diameter in m, > 0)")
                put(name, float(V.check_positive(f"grading.{name}", getattr(self, name))))
            if self.d_lo > self.d_hi:
                raise V.ConfigError(f"grading.d_lo must be <= grading.d_hi = {self.d_hi!r}; "
                                    f"got {self.d_lo!r}")
            return
        # binned
        if self.d_lo is not None or self.d_hi is not None:
            raise V.ConfigError("grading.d_lo / grading.d_hi are only used with grading.kind = "
                                "'uniform'; for kind 'binned' give the sizes in grading.bins")
        if len(self.bins) == 0:
            raise V.ConfigError("grading.bins must hold at least one row (d_lo, d_hi, "
                                "volume_fraction) for grading.kind = 'binned'")
        rows = []
        for k, row in enumerate(self.bins):
            name = f"grading.bins[{k}]"
            try:
                lo, hi, phi = row
            except (TypeError, ValueError):
                raise V.ConfigError(f"{name} must be a row (d_lo, d_hi, volume_fraction); "
                                    f"got {row!r}") from None
            lo = float(V.check_positive(f"{name} d_lo", lo))
            hi = float(V.check_positive(f"{name} d_hi", hi))
            phi = float(V.check_range(f"{name} volume_fraction", phi, 0.0, 1.0))
            if lo > hi:
                raise V.ConfigError(f"{name}: d_lo must be <= d_hi = {hi!r}; got {lo!r}")
            rows.append((lo, hi, phi))
        total = math.fsum(r[2] for r in rows)
        if abs(total - 1.0) > FRACTION_TOL:
            raise V.ConfigError(f"grading.bins volume fractions must sum to 1 (within "
                                f"{FRACTION_TOL:g}); got sum {total!r}")
        put("bins", tuple(rows))

    @classmethod
    def from_dict(cls, d):
        """Build from a mapping (TOML table); bin rows may be lists. Unknown keys raise."""
        d = dict(d)
        if "bins" in d:
            d["bins"] = tuple(tuple(r) if isinstance(r, (list, tuple)) else r for r in d["bins"])
        return V.dataclass_from_dict(cls, d, "grading")

    # ------------------------------------------------------------------ derived

    def rows(self) -> np.ndarray:
        """(nbins, 3): d_lo, d_hi [m] (multiplier applied), volume fraction."""
        raw = (np.array([[self.d_lo, self.d_hi, 1.0]]) if self.kind == "uniform"
               else np.array(self.bins, float))
        raw[:, :2] *= self.multiplier
        return raw

    def mean_volume_per_bin(self) -> np.ndarray:
        """(nbins,) E[π D³/6] [m³] of a grain in each bin (multiplier applied)."""
        r = self.rows()
        return _mean_sphere_volume(r[:, 0], r[:, 1])

    def counts(self, solid_volume) -> np.ndarray:
        """(nbins,) int grains per bin: n_k = round(φ_k V_s / E_k[V]) (no RNG).

        Deterministic so the grain count does not depend on the seed. Round half up.
        """
        vs = float(V.check_positive("solid_volume", solid_volume))
        n = np.floor(self.rows()[:, 2] * vs / self.mean_volume_per_bin() + 0.5).astype(np.int64)
        if n.sum() == 0:
            raise V.ConfigError(f"solid_volume {vs!r} m³ holds no grain of this grading (mean "
                                f"grain volumes {self.mean_volume_per_bin()} m³ per bin)")
        return n

    def draw(self, solid_volume, rng) -> np.ndarray:
        """(n,) diameters [m], sorted descending: counts(V_s)[k] values uniform in bin k."""
        n = self.counts(solid_volume)
        r = self.rows()
        a = np.repeat(r[:, 0], n)
        b = np.repeat(r[:, 1], n)
        d = a + rng.random(a.shape[0]) * (b - a)     # one RNG call: reproducible per seed
        return np.sort(d)[::-1].copy()

    def expected_mean_diameter(self) -> float:
        """Number-weighted mean diameter [m] in the large-volume limit.

        The grains per bin scale as φ_k / E_k[V] (the unrounded counts), each bin's mean
        diameter is (d_lo + d_hi)/2. This is the mean of the drawn diameters, not the
        volume-fraction-weighted mean Σ φ_k D̄_k (which overweights coarse bins).
        AG: 17 mm.
        """
        r = self.rows()
        w = r[:, 2] / self.mean_volume_per_bin()
        return float(np.sum(w * 0.5 * (r[:, 0] + r[:, 1])) / np.sum(w))

    def d_max(self) -> float:
        """Largest possible diameter [m] over the bins with a positive fraction."""
        r = self.rows()
        return float(r[r[:, 2] > 0, 1].max())
