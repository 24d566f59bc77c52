"""Grasp sessions on prepared simulated worlds, for the phase and session tests.

The simulator runs stepped (robot time passes only while a call waits), so a session takes a few
seconds of wall time. The ground truth is for judging only; the machine sees it solely through the
sim-oracle perception, which these helpers use unless told otherwise.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from backend.benchmarks.sim_runs import with_perception
from backend.config import Settings
from backend.errors import SessionStateError
from backend.planner.machine import GraspMachine
from backend.planner.records import PhaseRecord, ReachPreview, SessionEvent
from robot_adapters.sim.scenario import NOMINAL_CAMERAS, CameraSpreadSpec, WorldSpec, generate_world, load_scenario
from robot_adapters.sim.session import SimSession
from robot_adapters.sim.world import pybullet

ORACLE = with_perception(Settings(), "oracle")
FAR_BELOW_THE_FLOOR = (0.0, 0.0, -5.0)


# Tests of planning and of the estimators' geometry run on robots whose cameras are what the software assumes
# (the datasheet's); what camera error costs is measured by `bench perception` and `bench grasp --cameras`.
DATASHEET_SCENARIO = load_scenario().model_copy(update={"camera": CameraSpreadSpec.datasheet()})


def with_datasheet_cameras(world: WorldSpec) -> WorldSpec:
    return dataclasses.replace(world, cameras=dict(NOMINAL_CAMERAS))


def stepped(settings: Settings) -> Settings:
    return settings.model_copy(update={"sim": settings.sim.model_copy(update={"realtime_factor": 0.0})})


def world_before_bottle(trial: int = 0, distance_m: float = 1.5, heading_rad: float = 0.0) -> WorldSpec:
    """World `trial` of the default scenario with the robot `distance_m` in front of the bottle.

    The table's robot-facing edge looks towards -x, so standing on the bottle's y at heading 0 faces
    the bottle square to the table; heading pi faces away from it.
    """
    world = generate_world(DATASHEET_SCENARIO, trial)
    x, y, _ = world.target.position_m
    return dataclasses.replace(world, robot_start=(x - distance_m, y, heading_rad))


@contextmanager
def grasp_sim(
    world: WorldSpec,
    settings: Settings = ORACLE,
    store: Any | None = None,
    wrap: Callable[[Any], Any] | None = None,
    **machine_kwargs: Any,
) -> Iterator[tuple[SimSession, GraspMachine]]:
    """A stepped simulator on `world` and a started machine on its adapter (passed through `wrap` if given)."""
    settings = stepped(settings)
    with SimSession(world, settings.sim, robot=settings.robot) as sim:
        sim.adapter.connect()
        adapter = wrap(sim.adapter) if wrap is not None else sim.adapter
        machine = GraspMachine.create(
            adapter,
            settings,
            store,
            truth=sim.truth,
            robot_name="sim",
            scenario=world.scenario,
            seed=world.seed,
            trial=world.trial,
            **machine_kwargs,
        )
        machine.start()
        yield sim, machine


def remove_bottle(sim: SimSession, body: int | None = None) -> None:
    """Take the bottle (or another object, `body`) out of the room: far below the floor, held there (no camera
    can see it)."""
    client, body = sim.world.client, sim.truth.target_body if body is None else body

    def away() -> None:
        pybullet.changeDynamics(body, -1, mass=0.0, physicsClientId=client)
        pybullet.resetBasePositionAndOrientation(body, FAR_BELOW_THE_FLOOR, (0, 0, 0, 1), physicsClientId=client)
        pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=client)

    with sim.lock:
        sim.world.run(away)


def last_with(record: PhaseRecord, key: str) -> dict[str, Any]:
    """The phase's last observation that has `key`."""
    found = [o for o in record.observations if key in o]
    assert found, f"the {record.phase.value} phase observed no {key!r}: {record.observations}"
    return found[-1]


class PreviewAnswerer:
    """An operator on another thread: answers each reach preview the machine shows, once."""

    def __init__(self, machine: GraspMachine, approve: bool = True) -> None:
        self.machine = machine
        self.approve = approve
        self.answered: list[ReachPreview] = []  # the previews answered
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="preview-answerer", daemon=True)

    def __enter__(self) -> PreviewAnswerer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        answered = None
        while not self._done.is_set():
            preview = self.machine.pending_preview
            if preview is not None and preview is not answered:
                try:
                    self.machine.approve_preview(self.approve)
                except SessionStateError:  # it went away between the look and the answer
                    continue
                answered = preview
                self.answered.append(preview.preview())
            time.sleep(0.01)


class EventLog:
    """A machine listener keeping the events it sees, in order."""

    def __init__(self) -> None:
        self.events: list[SessionEvent] = []

    def __call__(self, item: Any) -> None:
        if isinstance(item, SessionEvent):
            self.events.append(item)

    def of(self, kind: str) -> list[SessionEvent]:
        return [e for e in self.events if e.kind == kind]
