"""Foxglove's well-known message types as JSON Schemas (the JSON encoding Foxglove reads), and the
converters from our records to them. Frames: `odom` (the base's odometry origin), `base_link` (the base,
REP-103: x forward, z up), `camera_top`/`camera_bottom` (OpenCV optical: x right, y down, z forward).

Only the fields we fill are constrained; Foxglove reads the rest as absent.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np

ODOM_FRAME = "odom"
TARGET_COLOR = {"r": 1.0, "g": 0.6, "b": 0.0, "a": 0.8}
OBJECT_COLOR = {"r": 0.2, "g": 0.6, "b": 1.0, "a": 0.7}
BASE_FRAME = "base_link"

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_VECTOR3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_POSE = {"type": "object", "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}
_SHAPE = {"type": "object", "properties": {"pose": _POSE, "size": _VECTOR3, "color": _COLOR}}
_NUMBERS = {"type": "array", "items": {"type": "number"}}


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": properties}  # fmt: skip


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": _object(
        "foxglove.CompressedImage",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    ),
    "foxglove.CameraCalibration": _object(
        "foxglove.CameraCalibration",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "distortion_model": {"type": "string"},
            "D": _NUMBERS,
            "K": {**_NUMBERS, "minItems": 9, "maxItems": 9},
            "R": {**_NUMBERS, "minItems": 9, "maxItems": 9},
            "P": {**_NUMBERS, "minItems": 12, "maxItems": 12},
        },
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
    ),
    "foxglove.SceneUpdate": _object(
        "foxglove.SceneUpdate",
        {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "cubes": {"type": "array", "items": _SHAPE},
                        "spheres": {"type": "array", "items": _SHAPE},
                        "texts": {
                            "type": "array",
                            "items": {
                                "type": "object",
                                "properties": {
                                    "pose": _POSE,
                                    "billboard": {"type": "boolean"},
                                    "font_size": {"type": "number"},
                                    "scale_invariant": {"type": "boolean"},
                                    "color": _COLOR,
                                    "text": {"type": "string"},
                                },
                            },
                        },
                    },
                },
            },
        },
    ),
}


def our_schema(name: str) -> dict[str, Any]:
    """A record of ours (session, phase, event, state, plan, look): an object, its fields as the API's."""
    return _object(f"pepper_grasp.{name}", {})


def timestamp(seconds: float) -> dict[str, int]:
    seconds = max(0.0, float(seconds))
    sec = int(seconds)
    return {"sec": sec, "nsec": min(999_999_999, int(round((seconds - sec) * 1e9)))}


def _quaternion(rotation: np.ndarray) -> dict[str, float]:
    """A rotation matrix as a unit quaternion (Shepperd's method: the largest diagonal term first)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return {"x": x, "y": y, "z": z, "w": w}


def frame_transform(time_s: float, parent: str, child: str, transform: np.ndarray) -> dict[str, Any]:
    t = np.asarray(transform, dtype=float)
    return {
        "timestamp": timestamp(time_s),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(t[0, 3]), "y": float(t[1, 3]), "z": float(t[2, 3])},
        "rotation": _quaternion(t[:3, :3]),
    }


def base_in_odom(odometry: dict[str, float]) -> np.ndarray:
    x, y, theta = (float(odometry.get(k, 0.0)) for k in ("x_m", "y_m", "theta_rad"))
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def compressed_image(time_s: float, camera: str, jpeg: bytes) -> dict[str, Any]:
    return {
        "timestamp": timestamp(time_s),
        "frame_id": f"camera_{camera}",
        "data": base64.b64encode(jpeg).decode("ascii"),
        "format": "jpeg",
    }


def camera_calibration(time_s: float, camera: str, width: int, height: int, fx: float, fy: float,
                       cx: float, cy: float) -> dict[str, Any]:  # fmt: skip
    """Our frames are undistorted before anything reads them: no distortion, R the identity."""
    return {
        "timestamp": timestamp(time_s),
        "frame_id": f"camera_{camera}",
        "width": int(width),
        "height": int(height),
        "distortion_model": "plumb_bob",
        "D": [0.0, 0.0, 0.0, 0.0, 0.0],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def _pose(x: float, y: float, z: float) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def map_scene(time_s: float, snapshot: dict[str, Any]) -> dict[str, Any]:
    """The world map (MapSnapshot JSON) in the odometry frame: objects as spheres their uncertainty wide,
    labelled; obstacles as small red cubes on the floor; the support surface's height as a text."""
    entities = []
    for obj in snapshot.get("objects", []):
        x, y, z = (float(v) for v in obj["point_odom_m"])
        size = max(0.03, 2.0 * float(obj.get("uncertainty_m", 0.0)))
        color = (
            {"r": 1.0, "g": 0.6, "b": 0.0, "a": 0.8}
            if obj.get("is_target")
            else {"r": 0.2, "g": 0.6, "b": 1.0, "a": 0.7}
        )
        entities.append(
            {
                "timestamp": timestamp(time_s),
                "frame_id": ODOM_FRAME,
                "id": f"object-{obj['object_id']}",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "spheres": [{"pose": _pose(x, y, z), "size": {"x": size, "y": size, "z": size}, "color": color}],
                "texts": [
                    {
                        "pose": _pose(x, y, z + 0.08),
                        "billboard": True,
                        "font_size": 14.0,
                        "scale_invariant": True,
                        "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                        "text": f"#{obj['object_id']} {obj.get('label', '')}",
                    }
                ],
            }
        )
    cubes = [
        {
            "pose": _pose(float(o["point_odom_m"][0]), float(o["point_odom_m"][1]), 0.05),
            "size": {"x": 0.05, "y": 0.05, "z": 0.1},
            "color": {"r": 0.9, "g": 0.1, "b": 0.1, "a": 0.8},
        }
        for o in snapshot.get("obstacles", [])
    ]
    entities.append(
        {
            "timestamp": timestamp(time_s),
            "frame_id": ODOM_FRAME,
            "id": "obstacles",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "cubes": cubes,
        }  # fmt: skip
    )
    return {"deletions": [], "entities": entities}
