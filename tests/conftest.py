from __future__ import annotations

import importlib.util
import socket
import sys
from pathlib import Path

import pytest

from backend.kinematics.ik import Kinematics
from backend.kinematics.urdf_model import RobotModel, load_urdf
from backend.pepper import REPO_ROOT, URDF_PATH


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return load_urdf(URDF_PATH)


@pytest.fixture(scope="session")
def kinematics() -> Kinematics:
    return Kinematics()


@pytest.fixture(scope="session")
def urdf_generator():
    path = REPO_ROOT / "urdf" / "generate_pepper_urdf.py"
    spec = importlib.util.spec_from_file_location("generate_pepper_urdf", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def repo_root() -> Path:
    return REPO_ROOT
