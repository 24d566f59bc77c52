"""`pepper-grasp models list|fetch`: the manifest as a user sees it."""

from __future__ import annotations

import subprocess
import sys


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", "models", *args], capture_output=True, text=True, timeout=120
    )


def test_the_list_names_the_embedded_detector_with_its_licence():
    result = _cli("list")
    assert result.returncode == 0
    assert "ssd-oidv4" in result.stdout and "Apache-2.0" in result.stdout


def test_fetching_an_unknown_model_names_the_known_ones():
    result = _cli("fetch", "yolov99")
    assert result.returncode == 2
    assert "ssd-oidv4" in result.stderr and "Traceback" not in result.stderr


def test_fetch_needs_a_name():
    assert _cli("fetch").returncode == 2
