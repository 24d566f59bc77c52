"""Grasp sessions on the simulated Pepper: one world, one session, judged against the simulator's truth.

The phase machine never sees the truth (except through the sim-oracle perception, for ablations);
the judging here does: a session counts as a success when it says it lifted the object and the
simulator agrees that a hand holds it clear of the table.
"""

from __future__ import annotations

import secrets
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from backend.config import Settings
from backend.errors import RobotError, TargetRejected
from backend.geometry.transforms import apply, invert, planar_transform
from backend.mapping.world_map import MapSnapshot
from backend.perception.oracles import BODY_ID_MASK
from backend.planner.machine import GraspMachine, Listener
from backend.planner.records import FailureCause, Phase, RunMode, SessionStatus
from robot_adapters.factory import RobotSpec, open_robot
from robot_adapters.sim.scenario import ScenarioSpec, WorldSpec, generate_world

LIFTED_SUCCESS_M = 0.05  # the object this far above the table, in a hand, is a grasp
DISTRACTOR_MAPPED_M = 0.10
PerceptionPreset = Literal["embedded", "oracle", "oracle-boxes", "oracle-depth"]
PERCEPTION_PRESETS: dict[str, dict[str, str]] = {
    "embedded": {},  # whatever [perception] configures: the embedded SSD and geometric depth by default
    "oracle": {"detector": "sim-oracle", "depth_top": "sim-oracle", "depth_bottom": "sim-oracle"},
    "oracle-boxes": {"detector": "sim-oracle"},  # true boxes, estimated depth
    "oracle-depth": {"depth_top": "sim-oracle", "depth_bottom": "sim-oracle"},  # detected boxes, true depth
}
NOT_HELD_DESPITE_SUCCESS = "not_held"  # the session said "lifted" but no hand holds the object
WRONG_OBJECT = "wrong_object"  # the session said "lifted", and a hand holds another object than the target


@dataclass(frozen=True)
class TrialResult:
    trial: int
    success: bool
    status: str
    cause: str | None
    message: str
    robot_time_s: float
    wall_time_s: float
    phase_times_s: dict[str, float] = field(default_factory=dict)  # robot seconds per phase, retries summed
    phases_run: int = 0
    lifted_m: float = 0.0
    session_id: str = ""
    refine_moves: int = 0  # base moves the refine made (its looks' side steps included)
    approach_detours: int = 0  # approach legs round an obstacle on the map
    approach_security_stops: int = 0  # approach moves the base's security distance stopped short
    robot: str = "sim"
    # The world map against the truth: the target's horizontal error as the refine left it (the grasp's
    # aim), and how many of the world's distractors a mapped object stands within DISTRACTOR_MAPPED_M of.
    map_target_error_m: float | None = None
    distractors_mapped: int = 0
    distractors: int = 0
    target_kind: str = "bottle"  # what the world's target was (the scenario's `target.kinds`)
    target_label: str = ""  # the class the session was asked to fetch


def with_perception(settings: Settings, preset: str) -> Settings:
    if preset not in PERCEPTION_PRESETS:
        raise ValueError(f"unknown perception {preset!r}; use one of {', '.join(PERCEPTION_PRESETS)}")
    perception = settings.perception.model_copy(update=PERCEPTION_PRESETS[preset])
    return settings.model_copy(update={"perception": perception})


def run_sim_session(
    spec: ScenarioSpec,
    trial: int,
    settings: Settings,
    store: Any | None = None,
    mode: RunMode = RunMode.AUTONOMOUS,
    listeners: Sequence[Listener] = (),
    drive: Callable[[GraspMachine], None] | None = None,
    click: bool = False,
) -> TrialResult:
    """One session in world `trial` of `spec`, stepping the simulator only while the robot works.

    `drive` runs a step-through session (it calls `run_phase` as an operator would); autonomous
    sessions run by themselves. With `click` the target is given as an operator gives an object no class
    covers: the robot turned to face it first, then a click on it in the top camera's image.
    """
    wall0 = time.perf_counter()
    with open_robot(RobotSpec("sim", spec, trial, realtime_factor=0.0), settings) as sim:
        sim.adapter.connect()
        machine = GraspMachine.create(
            sim.adapter,
            settings,
            store,
            truth=sim.truth,
            mode=mode,
            robot_name="sim",
            scenario=spec.name,
            seed=spec.seed,
            trial=trial,
            listeners=tuple(listeners),
        )
        if click:
            face_target(sim)
        machine.start()
        clicked = click_target(sim, machine) if click else None
        if clicked is not None:  # the click was refused: the session never had a target
            machine.stop(FailureCause.NOT_FOUND, clicked)
        elif drive is not None:
            drive(machine)
        else:
            machine.run()
        odometry = sim.adapter.state().base_odometry
        verdict = Verdict(
            sim.truth.target_height_above_table_m(),
            sim.truth.held_by(),
            sim.truth.robot_pose(),
            (odometry.x_m, odometry.y_m, odometry.theta_rad),
            sim.truth.holds_another_object(),
        )
    return trial_result(machine, trial, verdict, wall0, world=sim.truth.world_spec)


CLICK_HEAD_MOVE_S = 0.6


def face_target(sim) -> None:
    """What an operator does before clicking an object out of view: turn the robot to it, head aimed at it."""
    point = sim.truth.target_in_base()
    sim.adapter.move_to(0.0, 0.0, float(np.arctan2(point[1], point[0])))
    point = sim.truth.target_in_base()
    pitch = float(np.arctan2(1.1 - point[2], np.hypot(point[0], point[1])))
    sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, min(max(pitch, -0.7), 0.6)], CLICK_HEAD_MOVE_S)


def click_target(sim, machine: GraspMachine) -> str | None:
    """Click the middle of the target in a fresh top-camera frame, as an operator would; None when the session
    took it, else why not."""
    sim.adapter.select_camera("top")
    sim.adapter.camera_frame()
    rendered = sim.truth.last_segmentation()
    if rendered is None:
        return "no frame to click on"
    rows, cols = np.nonzero((rendered[2] & BODY_ID_MASK) == sim.truth.target_body)
    if len(rows) == 0:
        return "the target is not in the top camera's view"
    # The pixel of the target nearest its pixels' median: inside it, whatever its shape.
    middle = np.array([np.median(cols), np.median(rows)])
    nearest = int(np.argmin(np.hypot(cols - middle[0], rows - middle[1])))
    try:
        machine.set_target_pixel("top", (float(cols[nearest]), float(rows[nearest])))
    except (TargetRejected, RobotError) as error:  # a refused click ends the trial with the reason
        return f"the click was refused: {error}"
    return None


def run_virtual_session(
    spec: ScenarioSpec, trial: int, settings: Settings, store: Any | None = None, scheme: str = "tcp"
) -> TrialResult:
    """One autonomous session through the NAOqi adapter, against a virtual Pepper in its own process over a
    real libqi socket (tcps: behind TLS, with a password), judged by the simulator's truth over the process's
    own pipe, which the planner never sees. The robot runs against the clock, like a real one."""
    from robot_adapters.virtual_naoqi.process import judge

    wall0 = time.perf_counter()
    password = secrets.token_urlsafe(18) if scheme == "tcps" else None
    with tempfile.TemporaryDirectory(prefix="grasp-bench-") as folder:
        scenario = Path(folder) / "scenario.json"
        scenario.write_text(spec.model_dump_json())
        robot = RobotSpec(
            "virtual", scenario=str(scenario), trial=trial, password=password, virtual_scheme=scheme, judged=True
        )
        with open_robot(robot, settings) as opened:
            adapter = opened.adapter
            adapter.connect()
            adapter.wake_up()  # the bench's operator asks for it: connecting leaves Pepper in rest
            machine = GraspMachine.create(
                adapter,
                settings,
                store,
                robot_name=f"virtual ({scheme})",
                scenario=spec.name,
                seed=spec.seed,
                trial=trial,
            )
            machine.start()
            machine.run()
            verdict = Verdict(**judge(opened.virtual_process))
    return trial_result(machine, trial, verdict, wall0, robot=f"virtual-{scheme}", world=generate_world(spec, trial))


@dataclass(frozen=True)
class Verdict:
    lifted_m: float
    held_by: str | None
    # Where the robot truly stands in the world and where its odometry says it is, when judged: together
    # they place the odometry frame (and the map) in the world.
    robot_pose_world: tuple[float, float, float] | None = None
    odometry: tuple[float, float, float] | None = None
    holds_another_object: bool = False

    def T_world_odom(self) -> NDArray[np.float64] | None:
        if self.robot_pose_world is None or self.odometry is None:
            return None
        return planar_transform(*self.robot_pose_world) @ invert(planar_transform(*self.odometry))


def map_figures(
    snapshot: MapSnapshot | None, T_world_odom: NDArray[np.float64] | None, world: WorldSpec | None
) -> tuple[float | None, int]:
    """The mapped target's horizontal error from the bottle, and the distractors with a mapped object beside them."""
    if snapshot is None or T_world_odom is None or world is None:
        return None, 0
    placed = [(o, apply(T_world_odom, np.asarray(o.point_odom_m, dtype=float))[:2]) for o in snapshot.objects]
    bottle = np.asarray(world.target.position_m[:2], dtype=float)
    target = next((xy for o, xy in placed if o.is_target), None)
    error = None if target is None else round(float(np.linalg.norm(target - bottle)), 4)
    others = [xy for o, xy in placed if not o.is_target]
    mapped = sum(
        1
        for d in world.distractors
        if any(float(np.linalg.norm(xy - np.asarray(d.position_m[:2]))) <= DISTRACTOR_MAPPED_M for xy in others)
    )
    return error, mapped


def judged(said_success: bool, session_cause: str | None, verdict: Verdict) -> tuple[bool, str | None]:
    """(success, cause) of a trial: what the session said, checked against the simulator's truth."""
    success = said_success and verdict.held_by is not None and verdict.lifted_m >= LIFTED_SUCCESS_M
    if not said_success or success:
        return success, session_cause
    if verdict.held_by is None and verdict.holds_another_object:
        return False, WRONG_OBJECT
    return False, NOT_HELD_DESPITE_SUCCESS


def trial_result(
    machine: GraspMachine,
    trial: int,
    verdict: Verdict,
    wall0: float,
    robot: str = "sim",
    world: WorldSpec | None = None,
) -> TrialResult:
    session = machine.session
    said_success = session.status == SessionStatus.SUCCEEDED
    success, cause = judged(said_success, session.cause.value if session.cause is not None else None, verdict)
    times: dict[str, float] = defaultdict(float)
    for record in machine.phases:
        if record.ended_robot_s is not None:
            times[record.phase.value] += record.ended_robot_s - record.started_robot_s
    refine_moves = sum(
        1
        for record in machine.phases
        if record.phase == Phase.REFINE
        for command in record.commands
        if command.get("command") == "move_to"
    )
    approach = [o for r in machine.phases if r.phase == Phase.APPROACH for o in r.observations]
    refined = machine.maps_after.get(Phase.REFINE)
    target_error, mapped = map_figures(refined or machine.map_snapshot(), verdict.T_world_odom(), world)
    return TrialResult(
        trial=trial,
        success=success,
        status=session.status.value,
        cause=cause,
        message=session.message,
        robot_time_s=session.robot_time_s or 0.0,
        wall_time_s=time.perf_counter() - wall0,
        phase_times_s=dict(times),
        phases_run=len(machine.phases),
        lifted_m=verdict.lifted_m,
        session_id=session.id,
        refine_moves=refine_moves,
        approach_detours=sum("waypoint_base_m" in o for o in approach),
        approach_security_stops=sum("obstacle_base_m" in o for o in approach),
        robot=robot,
        map_target_error_m=target_error,
        distractors_mapped=mapped,
        distractors=len(world.distractors) if world else 0,
    )
