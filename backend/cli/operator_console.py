"""`pepper-grasp run`: one grasp session from a terminal, a progress line per phase; `--step` asks before each.

In step-through mode the operator presses Enter to run the next phase, types a phase name to run
that one instead (a retry, or a skip ahead), `q` to stop; the reach preview is shown and must be
approved (`y`) before the arm moves.

A real Pepper rests once Autonomous Life is off, and waking it stands it up: the run wakes it only with
`--wake`, and otherwise stops (exit code 2) with a message saying so.
"""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Any, TextIO

from backend.benchmarks.sim_runs import run_sim_session, with_perception
from backend.config import Settings
from backend.errors import SessionStateError
from backend.planner.machine import GraspMachine
from backend.planner.records import PhaseRecord, RunMode, SessionEvent, SessionRecord
from robot_adapters.interface import RobotAdapter

PREVIEW_POLL_S = 0.05
RESTING = (
    "pepper-grasp: the robot is resting (motors off). Waking it stands it up: make room around it, "
    "then run again with --wake"
)


class ProgressPrinter:
    """One line per phase as it ends, and the session's end."""

    def __init__(self, out: TextIO = sys.stdout) -> None:
        self.out = out

    def __call__(self, item: SessionRecord | PhaseRecord | SessionEvent) -> None:
        if isinstance(item, SessionEvent) and item.kind == "phase_started":
            print(f"  {item.phase.value:<9} ...", end="\r", file=self.out, flush=True)
        elif isinstance(item, PhaseRecord) and item.outcome is not None:
            took = (item.ended_robot_s or item.started_robot_s) - item.started_robot_s
            why = f"  {item.cause.value}: {item.message}" if item.cause is not None else ""
            print(
                f"  {item.phase.value:<9} {item.outcome.value:<9} {took:6.1f} s (robot){why}", file=self.out, flush=True
            )
        elif isinstance(item, SessionRecord) and item.status.value != "running":
            print(
                f"session {item.id}: {item.status.value} after {item.robot_time_s or 0:.1f} s of robot time"
                + (f" ({item.message})" if item.message else ""),
                file=self.out,
                flush=True,
            )


def step_through(machine: GraspMachine, read=input, out: TextIO = sys.stdout) -> None:
    """Drive a step-through session from a terminal (or any `read` that returns the operator's lines).

    Each phase runs on a worker thread while this one answers the reach preview, if one comes.
    """
    while not machine.finished:
        nxt = machine.next_phase
        answer = read(f"[Enter] run {nxt.value if nxt else '-'}, or a phase name, or q to stop: ").strip().lower()
        if answer in ("q", "quit", "stop"):
            machine.stop()
            break
        errors: list[Exception] = []
        worker = threading.Thread(target=_run_phase, args=(machine, answer or None, errors), daemon=True)
        worker.start()
        while worker.is_alive():
            preview = machine.pending_preview
            if preview is not None:
                _ask_about(machine, preview, read, out)
            worker.join(PREVIEW_POLL_S)
        for error in errors:
            print(f"  {error}", file=out)


def _run_phase(machine: GraspMachine, phase: str | None, errors: list[Exception]) -> None:
    try:
        machine.run_phase(phase)
    except (ValueError, SessionStateError) as error:  # an unknown phase name, or a phase that cannot run now
        errors.append(error)


def _ask_about(machine: GraspMachine, preview, read, out: TextIO) -> None:
    summary = preview.preview()
    pre_mm, grasp_mm = (summary.pregrasp.residual_m * 1000, summary.grasp.residual_m * 1000)
    print(
        f"  reach preview, {summary.hand} hand to {summary.target_base_m}: "
        f"IK residual {pre_mm:.1f} mm at the pre-grasp, {grasp_mm:.1f} mm at the grasp",
        file=out,
    )
    answer = read("  approve the reach? [y/N] ").strip().lower() in ("y", "yes")
    try:
        machine.approve_preview(answer)
    except SessionStateError:  # the session stopped meanwhile
        pass


def ready_to_move(adapter: RobotAdapter, wake: bool, err: TextIO = sys.stderr) -> bool:
    """Whether the robot may run a session: woken first when the operator asked for it (`--wake`), else it
    must be awake already; a resting robot is left as it is, with the message saying how to wake it."""
    if wake:
        adapter.wake_up()
        return True
    if adapter.state().awake:
        return True
    print(RESTING, file=err)
    return False


def run_from_console(args: argparse.Namespace, settings: Settings, store: Any) -> int:
    settings = with_perception(settings, args.perception)
    mode = RunMode.STEP if args.step else RunMode.AUTONOMOUS
    progress = ProgressPrinter()
    drive = step_through if args.step else None
    if args.robot == "sim":
        from robot_adapters.sim.scenario import load_scenario

        spec = load_scenario(args.scenario)
        if args.seed is not None:
            spec = spec.model_copy(update={"seed": args.seed})
        if not 0 <= args.trial < spec.trials:
            print(f"pepper-grasp: --trial must be in 0..{spec.trials - 1}", file=sys.stderr)
            return 2
        print(f"simulated Pepper, scenario {spec.name} seed {spec.seed} trial {args.trial}, {mode.value}")
        result = run_sim_session(spec, args.trial, settings, store, mode, (progress,), drive)
        return 0 if result.success else 1
    if args.perception != "embedded":
        print("pepper-grasp: oracle perception exists only in simulation", file=sys.stderr)
        return 2
    from backend.robot_password import robot_password
    from robot_adapters.factory import RobotSpec, open_robot

    spec = RobotSpec(args.robot, password=robot_password(args.robot, args.password_file))
    with open_robot(spec, settings) as robot:
        adapter = robot.adapter
        adapter.connect()
        if not ready_to_move(adapter, args.wake):
            return 2
        machine = GraspMachine.create(
            adapter, settings, store, mode=mode, robot_name=adapter.url, listeners=(progress,)
        )
        machine.start()
        if drive is not None:
            drive(machine)
        else:
            machine.run()
        return 0 if machine.session.status.value == "succeeded" else 1
