"""Calibrating a simulated robot's cameras as an operator would calibrate a real one's, for the benches
that compare the datasheet's cameras with calibrated ones."""

from __future__ import annotations

import math
from pathlib import Path

from backend.config import Settings
from backend.errors import CalibrationError
from backend.geometry.camera_file import save_camera_calibration
from backend.pepper import CAMERAS
from backend.perception.board_views import board_views_from
from backend.perception.camera_calibration import Board, calibrate
from robot_adapters.factory import RobotSpec, open_robot
from robot_adapters.sim.scenario import ScenarioSpec

CALIBRATION_BOARD = Board(9, 6, 0.025)


def calibrate_simulated_robot(spec: ScenarioSpec, trial: int, settings: Settings, out: Path) -> tuple[Path, dict]:
    """Both cameras of trial `trial`'s simulated robot, calibrated from board views into the camera file `out`."""
    fits = {}
    with open_robot(RobotSpec("sim", spec, trial, realtime_factor=0.0), settings) as robot:
        robot.adapter.connect()
        for camera in CAMERAS:
            report = _calibrated_in_the_open(robot, camera)
            save_camera_calibration(out, f"sim seed {spec.seed} trial {trial}", camera, report.as_calibration())
            fits[camera] = {"rms_px": report.rms_px, "views": len(report.views_used)}
    return out, fits


def _calibrated_in_the_open(robot, camera: str, turns: int = 3):
    """Calibrate facing where the robot stands; with the board hidden (a table or a wall in the way), turn a
    quarter and try again, as an operator would lead the robot into open space."""
    for turn in range(turns + 1):
        images, _ = board_views_from(robot, camera, CALIBRATION_BOARD, ask=lambda pose: None)
        try:
            return calibrate(images, CALIBRATION_BOARD)
        except CalibrationError:
            if turn == turns:
                raise
            robot.adapter.move_to(0.0, 0.0, math.pi / 2)
