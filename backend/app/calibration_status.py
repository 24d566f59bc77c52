"""GET /api/cameras: each camera's calibration as the robot's camera file holds it, for the page."""

from __future__ import annotations

import time
from typing import Any

from backend.errors import CalibrationError
from backend.geometry.camera_file import load_camera_file
from backend.pepper import CAMERAS


def camera_calibration_status(camera_file: str | None) -> dict[str, Any]:
    """Per camera, calibrated (fx, fy, cx, cy, RMS, views, age) or on the datasheet's figures."""
    status: dict[str, Any] = {"camera_file": camera_file, "error": None, "cameras": {}}
    try:
        calibrations = load_camera_file(camera_file) if camera_file else {}
    except CalibrationError as error:
        status["error"] = str(error)
        calibrations = {}
    now = time.time()
    for name in CAMERAS:
        c = calibrations.get(name)
        if c is None:
            status["cameras"][name] = {"calibrated": False}
            continue
        k = c.camera
        status["cameras"][name] = {
            "calibrated": True,
            "size_px": [k.width_px, k.height_px],
            "fx_px": round(k.fx_px, 2),
            "fy_px": round(k.fy_px, 2),
            "cx_px": round(k.cx_px, 2),
            "cy_px": round(k.cy_px, 2),
            "rms_px": round(c.rms_px, 3),
            "views": c.views,
            "age_s": round(max(0.0, now - c.calibrated_wall_s), 1),
        }
    return status
