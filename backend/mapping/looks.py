"""What one planner look adds to the world map: the objects it placed, in the odometry frame.

The target's estimate is placed where it was measured (unless the track refused it as another object's);
the other boxes the look measured while choosing the target are look-alikes, placed too. Every other box
the detector reported is placed where its foot meets the target's surface, once that surface's height is
measured: the objects beside the target stand on the same table. (An object on the floor seen from
afar is placed on the table's plane, nearer than it is: its foot ray meets that plane first.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from backend.errors import DepthError
from backend.geometry.transforms import apply
from backend.mapping.world_map import SeenObject
from backend.perception.depth import DepthEstimate, SupportPlaneDepth
from backend.perception.detection import Detection
from backend.perception.look import iou
from backend.perception.support_plane import SupportPlane
from robot_adapters.interface import CameraFrame

SAME_BOX_IOU = 0.5


def seen_in_look(
    frame: CameraFrame,
    detections: Sequence[Detection],
    target: Detection | None,
    target_estimate: DepthEstimate | None,
    target_refused: bool,
    measured: Sequence[tuple[Detection, DepthEstimate | None]],
    support: SupportPlane,
    min_score: float,
) -> list[SeenObject]:
    """The look's objects with positions, the target first (flagged) where it was measured."""
    T_odom_base = frame.base_odometry.T_odom_base()

    def seen(box: Detection, estimate: DepthEstimate, is_target: bool) -> SeenObject:
        point = apply(T_odom_base, np.asarray(estimate.point_base_m, dtype=float))
        return SeenObject(box.label, float(box.score), point, float(estimate.uncertainty_m), is_target)

    out: list[SeenObject] = []
    placed: list[Detection] = []
    if target is not None:
        placed.append(target)
        if target_estimate is not None:  # refused by the track: another object of the target's label
            out.append(seen(target, target_estimate, not target_refused))
    for box, estimate in measured:
        if box is not target and estimate is not None:
            out.append(seen(box, estimate, False))
            placed.append(box)
    if not support.measured:
        return out
    plane = SupportPlaneDepth(support)
    for box in detections:
        # The look's confirmed boxes are rescored copies of the detector's: the same object, not another.
        if box.score < min_score or any(iou(box.box_xyxy_px, p.box_xyxy_px) >= SAME_BOX_IOU for p in placed):
            continue
        try:
            out.append(seen(box, plane.estimate(frame, box), False))
        except DepthError:
            continue  # its foot is not below the horizon, or the box is degenerate
    return out
