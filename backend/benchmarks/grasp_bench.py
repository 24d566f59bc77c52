"""`pepper-grasp bench grasp`: autonomous grasp sessions on seeded simulated worlds, and what stopped the rest.

Each trial is a fresh world (scenario seed, trial index): table, target, distractors, lighting and
a start 0.5-3 m from the target at any heading. The target is a bottle unless `--targets` names other kinds
(a can, a paper cup), one drawn per trial; each session is asked for its kind by the class the active detector
has for it (`KIND_CLASSES`), and the figures are given per kind as well. Times are simulated robot time from the
session's start to the object lifted; wall time is what the trial took on this machine.

`--robot sim` drives the simulator directly, stepped as fast as the CPU allows. `--robot virtual` runs
each trial through the NAOqi adapter against a virtual Pepper process over a real libqi socket, against
the clock like a real robot: tcp (NAOqi 2.5), and tcps with a password (2.9) every TCPS_EVERY-th trial.

Each trial's robot has cameras of its own, off the datasheet (the scenario's `camera` spread).
`--cameras uncalibrated` runs with the datasheet's; `--cameras calibrated` first calibrates both of the
trial robot's cameras from views of a simulated chessboard, as an operator would, and runs with that.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from backend.benchmarks.sim_calibration import calibrate_simulated_robot
from backend.benchmarks.sim_runs import TrialResult, run_sim_session, run_virtual_session, with_perception
from backend.config import Settings
from backend.perception.factory import detector_labels
from backend.planner.records import PHASE_ORDER, FailureCause
from backend.util.markup import html_text
from robot_adapters.sim.scenario import TARGET_KINDS, CartonSpec, ScenarioSpec, TargetSpec, generate_world

TCPS_EVERY = 10  # trials 0, 10, 20... of a virtual run go through TLS with a password
ROBOTS = ("sim", "virtual")
# uncalibrated: the software assumes the datasheet's cameras; calibrated: each trial's robot is calibrated first.
CAMERA_MODES = ("uncalibrated", "calibrated")
# What an operator asks for to fetch each kind: the first of these classes the active detector knows (a detector
# with no class for drink cans sees them as bottles: the SSD and CenterNet both box them "bottle").
KIND_CLASSES: dict[str, tuple[str, ...]] = {
    "bottle": ("bottle",),
    "can": ("tin can", "can", "bottle"),
    "cup": ("coffee cup", "cup", "mug"),
    "carton": ("box", "book"),  # asked for with the name printed on it: "Box" that says "Ibuprofen"
}
# A carton target stands among look-alikes (its size, colours and font, other names) unless the scenario has
# cartons of its own: only the name tells them apart.
LOOK_ALIKES_OF_TARGET = CartonSpec(count=(1, 2), look_alike=True)


def kind_label(kind: str, labels: list[str]) -> str:
    """The class of `labels` (a detector's label map) that names `kind`, spelt as the map spells it."""
    by_fold = {label.casefold(): label for label in labels}
    for wanted in KIND_CLASSES[kind]:
        if wanted in by_fold:
            return by_fold[wanted]
    raise ValueError(f"the detector has no class for a {kind}: it knows {sorted(set(labels))}")


def parse_targets(text: str) -> tuple[str, ...]:
    """`--targets KIND[,KIND...]` as a tuple of known kinds, or ValueError naming them."""
    kinds = tuple(dict.fromkeys(k.strip().casefold() for k in text.split(",") if k.strip()))
    unknown = [k for k in kinds if k not in TARGET_KINDS]
    if not kinds or unknown:
        raise ValueError(f"--targets takes kinds among {', '.join(TARGET_KINDS)}, got {text!r}")
    return kinds


def _quantile(values: list[float], q: float, decimals: int = 2) -> float | None:
    return round(float(np.quantile(values, q)), decimals) if values else None


def per_kind(results: list[TrialResult]) -> dict[str, dict]:
    """Success, causes and robot time for each kind of target the trials had."""
    figures = {}
    for kind in sorted({r.target_kind for r in results}):
        group = [r for r in results if r.target_kind == kind]
        done = [r.robot_time_s for r in group if r.success]
        figures[kind] = {
            "label": group[0].target_label,
            "trials": len(group),
            "successes": len(done),
            "success_rate": round(len(done) / len(group), 4),
            "failure_causes": dict(Counter(r.cause or "unknown" for r in group if not r.success)),
            "median_time_s": _quantile(done, 0.5),
            "p90_time_s": _quantile(done, 0.9),
        }
    return figures


def summarize(results: list[TrialResult], perception: str, spec: ScenarioSpec, robot: str = "sim") -> dict:
    successes = [r for r in results if r.success]
    times = [r.robot_time_s for r in successes]
    target_errors = [r.map_target_error_m for r in results if r.map_target_error_m is not None]
    phase_medians = {}
    for phase in PHASE_ORDER:
        spent = [r.phase_times_s[phase.value] for r in results if phase.value in r.phase_times_s]
        phase_medians[phase.value] = _quantile(spent, 0.5)
    return {
        "trials": len(results),
        "successes": len(successes),
        "success_rate": round(len(successes) / len(results), 4) if results else None,
        "failure_causes": dict(Counter(r.cause or "unknown" for r in results if not r.success)),
        "tipped": sum(r.cause == FailureCause.TIPPED for r in results),  # trials in which the robot fell over
        "median_time_s": _quantile(times, 0.5),
        "p90_time_s": _quantile(times, 0.9),
        "phase_median_s": phase_medians,
        "wall_s_per_trial": round(float(np.mean([r.wall_time_s for r in results])), 2) if results else None,
        "refine_moves_median": _quantile([float(r.refine_moves) for r in results], 0.5),
        "refine_moves_per_trial": [r.refine_moves for r in results],
        "approach_detours": sum(r.approach_detours for r in results),
        "approach_security_stops": sum(r.approach_security_stops for r in results),
        # The world map: the target's horizontal error where the refine left it, over the trials that mapped
        # one; and the distractors with a mapped object within 10 cm, of all the trials' distractors.
        "map_target_error_median_m": _quantile(target_errors, 0.5, 4),
        "map_target_error_p95_m": _quantile(target_errors, 0.95, 4),
        "map_trials_with_target": len(target_errors),
        "distractors_mapped_within_10cm": sum(r.distractors_mapped for r in results),
        "distractors": sum(r.distractors for r in results),
        "per_kind": per_kind(results),
        "robot": robot,
        "links": dict(Counter(r.robot for r in results)),
        "perception": perception,
        "scenario": spec.name,
        "seed": spec.seed,
        "failed_trials": [
            {"trial": r.trial, "kind": r.target_kind, "cause": r.cause, "message": r.message, "robot": r.robot}
            for r in results
            if not r.success
        ],
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
    }


def run_grasp_bench(
    spec: ScenarioSpec,
    trials: int,
    settings: Settings | None = None,
    perception: str = "embedded",
    quiet: bool = False,
    report: Path | None = None,
    store=None,
    robot: str = "sim",
    cameras: str = "uncalibrated",
    targets: tuple[str, ...] | None = None,
    click: bool = False,
) -> dict:
    if cameras not in CAMERA_MODES:
        raise ValueError(f"unknown camera mode {cameras!r}: use {' or '.join(CAMERA_MODES)}")
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}: use {' or '.join(ROBOTS)}")
    if robot == "virtual" and click:
        raise ValueError("clicks are made on the simulator's own frames: run --click with --robot sim")
    if robot == "virtual" and perception != "embedded":
        raise ValueError("the virtual Pepper is judged from outside its process: only embedded perception runs there")
    settings = with_perception(settings or Settings(), perception)
    spec = spec.model_copy(update={"trials": max(trials, 1)})
    if targets is not None:
        spec = spec.model_copy(update={"target": TargetSpec(kinds=targets)})
    if "carton" in spec.target.kinds and spec.cartons.count[1] == 0:
        spec = spec.model_copy(update={"cartons": LOOK_ALIKES_OF_TARGET})
    labels = detector_labels(settings.perception)
    results, calibrations = [], []
    with tempfile.TemporaryDirectory(prefix="pepper-grasp-cameras-") as folder:
        for trial in tqdm(range(trials), desc="trials", file=sys.stderr, disable=True if quiet else None, leave=False):
            target = generate_world(spec, trial).target
            kind = target.kind
            # A bottle of the scenario's own is fetched as configured; a kind asked for by its class, and a
            # carton by its class and the name printed on it (unless clicked: the click names it).
            configured = kind == "bottle" and targets is None
            label = settings.perception.target_label if configured else kind_label(kind, labels)
            named = {"target_label": label, "target_text": None if click else target.label_text or None}
            trial_settings = settings.model_copy(update={"perception": settings.perception.model_copy(update=named)})
            if cameras == "calibrated":
                # Each trial's robot has cameras of its own: calibrate them first, as an operator would.
                camera_file, fits = calibrate_simulated_robot(spec, trial, settings, Path(folder) / f"{trial}.json")
                calibrations.append(fits)
                trial_settings = trial_settings.model_copy(
                    update={"robot": settings.robot.model_copy(update={"camera_file": str(camera_file)})}
                )
            if robot == "virtual":
                scheme = "tcps" if trial % TCPS_EVERY == 0 else "tcp"
                result = run_virtual_session(spec, trial, trial_settings, store, scheme)
            else:
                result = run_sim_session(spec, trial, trial_settings, store, click=click)
            results.append(dataclasses.replace(result, target_kind=kind, target_label="clicked" if click else label))
    figures = summarize(results, perception, spec, robot)
    figures["cameras"] = cameras
    figures["target_given"] = "click" if click else "class"
    if calibrations:
        figures["calibration_rms_px_max"] = round(max(f["rms_px"] for fits in calibrations for f in fits.values()), 4)
    if report is not None:
        write_report(figures, results, report)
    return figures


def write_report(figures: dict, results: list[TrialResult], out: Path) -> Path:
    """An HTML page (figures, failures, per-trial table) with a PNG of robot times and failure causes."""
    from backend.util.images import blank, draw_box, draw_text, write_png

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    width, height, margin = 900, 420, 50
    image = blank(width, height)
    black = (0, 0, 0)
    times = [r.robot_time_s for r in results if r.success]
    left = (margin, margin, width // 2 - 20, height - margin)
    draw_text(image, (left[0], 15), "robot time to lifted (s), successful trials", black)
    if times:
        top = max(60.0, max(times))
        bins = np.linspace(0.0, top, 13)
        counts, _ = np.histogram(times, bins)
        bar_w = (left[2] - left[0]) / len(counts)
        peak = max(int(counts.max()), 1)
        for i, c in enumerate(counts):
            h = (left[3] - left[1]) * c / peak
            bar = (left[0] + i * bar_w + 1, left[3] - h, left[0] + (i + 1) * bar_w - 1, left[3])
            draw_box(image, bar, (31, 119, 180), -1)
            if i % 3 == 0:
                draw_text(image, (left[0] + i * bar_w, left[3] + 5), f"{bins[i]:.0f}", black)
    causes = figures["failure_causes"]
    right = (width // 2 + 20, margin, width - margin, height - margin)
    failed = f"failure causes ({figures['trials'] - figures['successes']} of {figures['trials']})"
    draw_text(image, (right[0], 15), failed, black)
    if causes:
        peak = max(causes.values())
        row = (right[3] - right[1]) / max(len(causes), 1)
        for i, (cause, count) in enumerate(sorted(causes.items(), key=lambda kv: -kv[1])):
            y = right[1] + i * row
            bar = (right[2] - right[0] - 140) * count / peak
            draw_box(image, (right[0] + 140, y + 4, right[0] + 140 + bar, y + row - 4), (214, 39, 40), -1)
            draw_text(image, (right[0], y + row / 2 - 6), f"{cause} ({count})", black)
    write_png(png, image)
    rows = "\n".join(
        f"<tr><td>{r.trial}</td><td>{'yes' if r.success else 'no'}</td><td>{html_text(r.cause or '')}</td>"
        f"<td>{r.robot_time_s:.1f}</td><td>{r.wall_time_s:.1f}</td><td>{html_text(r.message)}</td></tr>"
        for r in results
    )
    shown = {k: v for k, v in figures.items() if k != "failed_trials"}
    out.write_text(
        "<!doctype html><meta charset='utf-8'><title>pepper-grasp: grasp benchmark</title>"
        "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 8px;border-bottom:1px solid #ddd}</style>"
        f"<h1>Grasp benchmark</h1><p>{figures['successes']} of {figures['trials']} grasps "
        f"({figures['success_rate']:.0%}), median {figures['median_time_s']} s, p90 {figures['p90_time_s']} s "
        f"of robot time; perception {html_text(figures['perception'])}, scenario {html_text(figures['scenario'])} "
        f"seed {figures['seed']}.</p>"
        f"<img src='{html_text(png.name)}' alt='robot times and failure causes'>"
        f"<h2>Figures</h2><pre>{html_text(json.dumps(shown, indent=2))}</pre>"
        "<h2>Trials</h2><table><tr><th>trial</th><th>grasped</th><th>cause</th><th>robot s</th><th>wall s</th>"
        f"<th>message</th></tr>{rows}</table>"
    )
    return out
