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


class Settings(_Section):
    camera: CameraSettings = CameraSettings()
    ik: IkSettings = IkSettings()
    ccd: CcdSettings = CcdSettings()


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
