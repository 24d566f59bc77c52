"""`pepper-grasp sim --snapshot` and `pepper-grasp bench sim --json`, run as a user would."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from backend.util.images import read_image


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_a_snapshot_shows_both_cameras_and_an_overview(tmp_path):
    out = tmp_path / "world.png"
    result = _cli("sim", "--seed", "3", "--trial", "1", "--snapshot", str(out))
    assert result.returncode == 0, result.stderr
    image = read_image(out)
    assert image.shape == (480, 3 * 640, 3)
    for panel in np.split(image, 3, axis=1):
        assert panel.std() > 10  # a furnished scene in each panel, not a blank


def test_an_impossible_scenario_is_refused_with_the_field_named(tmp_path):
    spec = tmp_path / "bad.json"
    spec.write_text(json.dumps({"bottle": {"mass_kg": [0.3, 0.1]}}))
    result = _cli("sim", "--scenario", str(spec), "--snapshot", str(tmp_path / "x.png"))
    assert result.returncode == 2
    assert "bottle" in result.stderr and "mass_kg" in result.stderr
    assert "Traceback" not in result.stderr


def test_the_simulator_benchmark_prints_its_figures_as_json():
    result = _cli("bench", "sim", "--episodes", "2", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["render_ms_median"] > 0
    assert report["render_ms_median_by_renderer"]["tiny"] > 0
    assert report["physics_steps_per_s"] > 0
    for key in ("scripted_grasp", "scripted_grasp_friction"):
        assert report[key]["episodes"] == 2
        assert 0.0 <= report[key]["success_rate"] <= 1.0


def test_a_settings_file_with_a_typo_is_refused_without_a_traceback(tmp_path):
    config = tmp_path / "pepper-grasp.toml"
    config.write_text("[sim]\nrealtime_factr = 0\n")
    result = _cli("--config", str(config), "sim", "--snapshot", str(tmp_path / "x.png"))
    assert result.returncode == 2
    assert "realtime_factr" in result.stderr and "Traceback" not in result.stderr
