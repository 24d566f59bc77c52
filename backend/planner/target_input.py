"""An operator's target point, checked before any phase plans from it."""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.errors import TargetRejected


def checked_target(point_base_m: Any) -> np.ndarray:
    """A target point in the base frame, or TargetRejected when it is behind the robot or far out."""
    point = np.asarray(point_base_m, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise TargetRejected(f"a target must be three finite coordinates in metres, got {point_base_m!r}")
    if point[0] <= 0.05:
        raise TargetRejected(
            f"the target is behind or beside the robot (x = {point[0]:.2f} m ahead): turn towards it first"
        )
    reach = float(np.hypot(point[0], point[1]))
    if reach > 5.0 or not 0.0 <= point[2] <= 1.6:
        raise TargetRejected(
            f"the target ({reach:.2f} m away, {point[2]:.2f} m high) is outside what Pepper can get to "
            "(within 5 m, 0-1.6 m high)"
        )
    return point
