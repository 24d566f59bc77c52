"""`pepper-grasp bench ik --json` prints one JSON object with the figures for placo and both baselines."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from backend.benchmarks.ik_bench import make_targets


def test_targets_are_seeded_and_in_the_table_edge_box():
    targets = make_targets(200, seed=3)
    assert targets == make_targets(200, seed=3)
    assert targets != make_targets(200, seed=4)
    for t in targets:
        x, y, z = t.point_m
        assert 0.25 <= x <= 0.60 and -0.35 <= y <= 0.35 and 0.60 <= z <= 0.85
        assert t.hand == ("right" if y < 0 else "left")


@pytest.fixture(scope="module")
def report() -> dict:
    command = shutil.which("pepper-grasp")
    argv = [command] if command else [sys.executable, "-m", "backend.cli"]
    out = subprocess.run(
        [*argv, "bench", "ik", "--targets", "12", "--seed", "5", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout)


def test_the_report_has_the_headline_figures(report):
    for key in ("targets", "reachable_targets", "success_rate", "median_ms", "p95_ms", "max_residual_mm"):
        assert key in report
    assert report["targets"] == 12
    assert report["joint_set"] == "arm_hip_knee"
    assert 0 < report["reachable_targets"] <= 12
    assert report["joint_limits_respected"] is True


def test_both_baselines_are_reported_beside_it(report):
    for name in ("pybullet", "ccd"):
        figures = report["baselines"][name]
        assert {"success_rate", "median_ms", "p95_ms", "max_residual_mm"} <= set(figures)
        assert figures["median_ms"] > 0


def test_placo_reaches_what_is_reachable(report):
    # Not a timing check: every reachable target of this small seeded set is reached within 1 mm.
    assert report["success_rate"] == 1.0
    assert report["max_residual_mm"] <= 1.0


def test_a_bad_target_count_is_refused():
    out = subprocess.run(
        [sys.executable, "-m", "backend.cli", "bench", "ik", "--targets", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "--targets" in out.stderr
