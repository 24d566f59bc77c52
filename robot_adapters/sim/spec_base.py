"""What every scenario section is built from: frozen specs, [lower, upper] ranges and the draws from them."""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _range(lo: float, hi: float):
    return Field(default=(lo, hi), description="[lower, upper]")


class _Ranges(_Spec):
    @model_validator(mode="after")
    def _ordered(self):
        for name, value in self:
            if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value):
                lo, hi = value
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    raise ValueError(f"{name}: bounds must be finite, got {list(value)}")
                if lo > hi:
                    raise ValueError(f"{name}: lower bound {lo} is above upper bound {hi}")
        return self


def _uniform(rng: np.random.Generator, bounds) -> float:
    lo, hi = bounds
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def _choice(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]
