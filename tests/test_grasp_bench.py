"""`pepper-grasp bench grasp` and `pepper-grasp run`: their outputs, on the simulated Pepper."""

from __future__ import annotations

import json
import subprocess
import sys


def test_the_grasp_benchmark_prints_its_figures_and_writes_its_report(tmp_path):
    report = tmp_path / "grasp.html"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "backend.cli",
            "bench",
            "grasp",
            "--trials",
            "1",
            "--perception",
            "oracle",
            "--json",
            "--report",
            str(report),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    for key in (
        "trials",
        "successes",
        "success_rate",
        "failure_causes",
        "median_time_s",
        "p90_time_s",
        "phase_median_s",
        "wall_s_per_trial",
        "tipped",
    ):
        assert key in figures
    assert figures["trials"] == 1 and figures["perception"] == "oracle"
    assert figures["tipped"] == 0
    # The world map against the truth: one trial, one target mapped, to well within a bottle's width.
    assert figures["map_trials_with_target"] == 1 and figures["map_target_error_median_m"] < 0.05
    assert 0 <= figures["distractors_mapped_within_10cm"] <= figures["distractors"]
    assert set(figures["phase_median_s"]) == {"search", "approach", "refine", "reach", "grasp", "verify", "lift"}
    assert report.exists() and report.with_suffix(".png").stat().st_size > 1000
    assert "Grasp benchmark" in report.read_text()


def test_a_command_line_session_prints_a_line_per_phase_and_is_kept(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "backend.cli",
            "run",
            "--robot",
            "sim",
            "--trial",
            "1",
            "--perception",
            "oracle",
            "--store",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    lines = [line.strip() for line in result.stdout.replace("\r", "\n").splitlines() if line.strip()]
    ended = [line.split()[0] for line in lines if " succeeded " in f" {line} " and "..." not in line]
    assert ended[:7] == ["search", "approach", "refine", "reach", "grasp", "verify", "lift"]
    assert any(line.startswith("session ") and "succeeded" in line for line in lines)
    listing = subprocess.run(
        [sys.executable, "-m", "backend.cli", "sessions", "list", "--store", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    sessions = json.loads(listing.stdout)
    assert len(sessions) == 1 and sessions[0]["status"] == "succeeded"
