"""Every tunable of the backend, in one place, with its unit in its name.

Values come from the defaults below, then a TOML file (path given, or
$PEPPER_GRASP_CONFIG, or ./pepper-grasp.toml), section by section. Unknown keys
are an error, so a typo cannot silently leave a default in force.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from backend.pepper import CAMERA_HFOV_DEG, CAMERA_VFOV_DEG

CONFIG_ENV = "PEPPER_GRASP_CONFIG"
DEFAULT_CONFIG_NAME = "pepper-grasp.toml"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraSettings(_Section):
    hfov_deg: float = Field(CAMERA_HFOV_DEG, gt=0, lt=180)
    vfov_deg: float = Field(CAMERA_VFOV_DEG, gt=0, lt=180)
    width_px: int = Field(320, gt=0)
    height_px: int = Field(240, gt=0)


class IkSettings(_Section):
    max_iterations: int = Field(60, ge=1)
    # A target counts as reached within these; the solver keeps going to the tighter pair.
    position_tolerance_m: float = Field(1e-3, gt=0)
    orientation_tolerance_rad: float = Field(math.radians(1.0), gt=0)
    converged_position_m: float = Field(1e-4, gt=0)
    converged_orientation_rad: float = Field(1e-3, gt=0)
    position_weight: float = Field(1.0, gt=0)
    orientation_weight: float = Field(1.0, gt=0)
    # 1e-3 avoids the stuck solves that 1e-5 gives on Pepper.
    regularization_weight: float = Field(1e-3, gt=0)
    # Stop when the error has not dropped by stall_improvement_m in stall_iterations steps.
    stall_iterations: int = Field(6, ge=1)
    stall_improvement_m: float = Field(1e-6, ge=0)
    # Range of the virtual omnidirectional base joints in one whole-body solve.
    base_translation_limit_m: float = Field(1.0, gt=0)
    base_yaw_limit_rad: float = Field(math.pi, gt=0)


class CcdSettings(_Section):
    """Cyclic coordinate descent, the reference's IK method, kept as a baseline."""

    max_sweeps: int = Field(200, ge=1)
    # Orientation error is weighed as a displacement of this lever arm (1 rad ~ 10 cm).
    orientation_lever_m: float = Field(0.1, gt=0)
    stall_sweeps: int = Field(10, ge=1)


class RobotSettings(_Section):
    """Adapter-side safety, for every robot backend."""

    # Continuing motion stops when the controlling side goes quiet this long (field practice: 0.3-0.6 s).
    watchdog_timeout_s: float = Field(0.4, ge=0.1, le=2.0)


class NaoqiSettings(_Section):
    """A real Pepper (or the virtual one) through libqi."""

    user: str = "nao"
    connect_timeout_s: float = Field(5.0, gt=0)
    call_timeout_s: float = Field(2.0, gt=0)  # a small call; motions wait as long as they need plus this
    # Long base moves go out as segments no longer than these, so a lost client leaves at most one running.
    move_segment_m: float = Field(0.5, gt=0)
    move_segment_rad: float = Field(0.8, gt=0)
    # A velocity command is sent as a move that ends by itself after this long unless renewed.
    jog_horizon_s: float = Field(0.5, gt=0, le=2.0)
    camera_fps: int = Field(15, ge=1, le=30)


class SimSettings(_Section):
    """The simulated Pepper (pybullet)."""

    physics_dt_s: float = Field(1 / 250, gt=0)
    control_dt_s: float = Field(0.02, gt=0)  # ALMotion's 50 Hz
    # 1.0 runs in step with the wall clock (the app); 0 steps only while a call waits (tests, benchmarks).
    realtime_factor: float = Field(1.0, ge=0)
    renderer: Literal["auto", "tiny", "egl"] = "auto"
    camera_fps: float = Field(15.0, gt=0)
    camera_switch_s: float = Field(0.2, ge=0)  # top and bottom cannot stream together; switching takes time
    # Joint motors: documented effort times this, to hold the arm like Pepper's geared motors do.
    joint_torque_scale: float = Field(4.0, gt=0)
    # Per paddle, squeezing. With the friction below, a friction grasp holds the scenario bottles
    # (<= 0.2 kg) and lets a 0.45 kg one slip, as Pepper's hand does.
    hand_grip_force_n: float = Field(5.0, gt=0)
    hand_payload_kg: float = Field(0.2, gt=0)  # Pepper's hand lifts about 200 g at most
    grasp_mode: Literal["attach", "friction"] = "attach"
    finger_friction: float = Field(1.5, gt=0)
    base_speed_mps: float = Field(0.35, gt=0, le=0.55)  # moveTo's cruise speed
    base_yaw_rate_rad_s: float = Field(1.0, gt=0, le=2.0)
    base_accel_mps2: float = Field(0.8, gt=0)
    base_yaw_accel_rad_s2: float = Field(3.0, gt=0)
    # Collision protection: the base refuses to come closer than this to an obstacle.
    obstacle_stop_distance_m: float = Field(0.05, ge=0)
    move_position_tolerance_m: float = Field(0.005, gt=0)
    move_yaw_tolerance_rad: float = Field(0.01, gt=0)
    joint_settled_rad: float = Field(0.01, gt=0)  # a blocking joint command is done within this
    hand_stall_s: float = Field(0.15, gt=0)  # a closing hand that has not moved for this long is done


class Settings(_Section):
    camera: CameraSettings = CameraSettings()
    ik: IkSettings = IkSettings()
    ccd: CcdSettings = CcdSettings()
    sim: SimSettings = SimSettings()
    robot: RobotSettings = RobotSettings()
    naoqi: NaoqiSettings = NaoqiSettings()


def config_path(path: str | Path | None = None) -> Path | None:
    if path is not None:
        return Path(path)
    if os.environ.get(CONFIG_ENV):
        return Path(os.environ[CONFIG_ENV])
    local = Path.cwd() / DEFAULT_CONFIG_NAME
    return local if local.exists() else None


def load_settings(path: str | Path | None = None) -> Settings:
    chosen = config_path(path)
    if chosen is None:
        return Settings()
    with open(chosen, "rb") as f:
        return Settings.model_validate(tomllib.load(f))
