"""Bounded parameters as unconstrained variables (never a clip inside the physics).

    lo > 0, no hi      p = lo + exp(z)                  (a log: z ~ log p far above lo)
    lo > 0, hi         p = exp(a + (b - a) sigmoid(z)),  a = log lo, b = log hi
                       (a logit of log p scaled to the bounds: bounds decades apart stay
                       well scaled)
    lo <= 0, hi        p = lo + (hi - lo) sigmoid(z)     (a linear scaled logit)

Every map is smooth and strictly increasing, so p stays strictly inside its bounds for any
finite z and the optimiser works on an unbounded, roughly logarithmic, scale.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import jax
import jax.numpy as jnp

from jaxdem.validation import ConfigError


@dataclass(frozen=True)
class Bounded:
    """One free parameter `name` with bounds lo (required) and hi (None: unbounded above)."""
    name: str
    lo: float
    hi: Optional[float] = None

    def __post_init__(self):
        lo, hi = self.lo, self.hi
        if not math.isfinite(lo):
            raise ConfigError(f"{self.name}.lo must be finite; got {lo}")
        if hi is None:
            if not lo > 0:
                raise ConfigError(f"{self.name}.lo must be > 0 when hi is absent (log map); got {lo}")
        elif not (math.isfinite(hi) and hi > lo):
            raise ConfigError(f"{self.name}.hi must be finite and > lo = {lo}; got {hi}")

    @property
    def kind(self):
        return "log" if self.hi is None else ("log-logit" if self.lo > 0 else "logit")

    def to_param(self, z):
        """Unconstrained z -> p (jax-traceable)."""
        if self.hi is None:
            return self.lo + jnp.exp(z)
        s = jax.nn.sigmoid(z)
        if self.lo > 0:
            a, b = math.log(self.lo), math.log(self.hi)
            return jnp.exp(a + (b - a) * s)
        return self.lo + (self.hi - self.lo) * s

    def to_free(self, p):
        """p (strictly inside the bounds) -> z; a value on or outside a bound is a ConfigError."""
        p = float(p)
        if not (p > self.lo and (self.hi is None or p < self.hi)):
            raise ConfigError(f"{self.name}: value {p:g} is not strictly inside its bounds "
                              f"({self.lo:g}, {self.hi if self.hi is not None else 'inf'})")
        if self.hi is None:
            return math.log(p - self.lo)
        if self.lo > 0:
            a, b = math.log(self.lo), math.log(self.hi)
            s = (math.log(p) - a) / (b - a)
        else:
            s = (p - self.lo) / (self.hi - self.lo)
        return math.log(s) - math.log1p(-s)
