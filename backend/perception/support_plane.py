"""The surface the target stands on, in one place: the planner and every plane-using depth estimator read
this one estimate, and the looks that measure it (two views of the target) add to it.

Until a look measures it the plane is the configured one, assumed: estimators that need it decide what an
assumption is worth (the fused estimator does not use it beside two views; the support-plane estimator,
chosen when the table's height is known, trusts it). Measurements are fused by inverse variance.
"""

from __future__ import annotations

import math

from backend.errors import DepthError

TRUSTED_PLANE_M = 0.03  # a plane measured this well is used by the plane-based estimators
MEASUREMENT_FLOOR_M = 0.005  # no single look measures the plane better than this


class SupportPlane:
    def __init__(
        self,
        assumed_height_m: float = 0.0,
        trust_m: float = TRUSTED_PLANE_M,
        measurement_floor_m: float = MEASUREMENT_FLOOR_M,
    ) -> None:
        if not math.isfinite(assumed_height_m) or assumed_height_m < 0:
            raise DepthError(
                f"the support plane height must be a finite height above the floor, got {assumed_height_m}"
            )
        self.assumed_height_m = float(assumed_height_m)
        self.trust_m = trust_m
        self.measurement_floor_m = measurement_floor_m
        self._weight_sum = 0.0
        self._weighted_heights = 0.0

    def measure(self, height_m: float, uncertainty_m: float) -> None:
        """One look's measurement of the plane's height, one standard deviation `uncertainty_m`; a height
        that is not finite or lies below the floor is no measurement."""
        if not (math.isfinite(height_m) and height_m >= 0 and math.isfinite(uncertainty_m) and uncertainty_m >= 0):
            return
        weight = 1.0 / max(uncertainty_m, self.measurement_floor_m) ** 2
        self._weight_sum += weight
        self._weighted_heights += weight * height_m

    def with_measurement(self, height_m: float, uncertainty_m: float) -> SupportPlane:
        """A copy of this estimate with one more measurement; this one is left as it is."""
        copy = SupportPlane(self.assumed_height_m, self.trust_m, self.measurement_floor_m)
        copy._weight_sum, copy._weighted_heights = self._weight_sum, self._weighted_heights
        copy.measure(height_m, uncertainty_m)
        return copy

    def reset(self) -> None:
        """Forget the measurements (a new target may stand elsewhere): back to the assumed plane."""
        self._weight_sum = 0.0
        self._weighted_heights = 0.0

    @property
    def height_m(self) -> float:
        """The measurements' mean, or the assumed height before any."""
        return self._weighted_heights / self._weight_sum if self._weight_sum > 0 else self.assumed_height_m

    @property
    def uncertainty_m(self) -> float:
        """One standard deviation of `height_m`; infinite while it is only assumed."""
        return 1.0 / math.sqrt(self._weight_sum) if self._weight_sum > 0 else math.inf

    @property
    def measured(self) -> bool:
        """Measured well enough (to `trust_m`) for the plane-based estimators to use."""
        return self.uncertainty_m <= self.trust_m

    def __repr__(self) -> str:
        return f"SupportPlane(height_m={self.height_m:.3f}, uncertainty_m={self.uncertainty_m:.3f})"
