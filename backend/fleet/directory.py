"""The robots a console can see through its zenoh session: each one's newest state, frames, map and plan, and
whether it is reachable, fed by the robots' own bus keys (see backend/app/bus/state_bus.py).

A robot is listed once its liveliness token (`{prefix}/<id>/alive`) or a state arrives. It is reachable
while its token lives and its state is fresher than `robot_unreachable_after_s`; the router drops the token
when the robot's link has been silent for a lease, and a frozen robot stops publishing state, so either way
a console shows it unreachable within about a second. Samples are checked (size, JSON, schema) before they
are kept: a bad one is dropped and counted, never shown.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from backend.app.schemas import CameraFrameInfo, RobotStateMessage
from backend.errors import BusCommandError
from backend.pepper import CAMERAS

log = logging.getLogger(__name__)
MAX_ROBOTS = 64
MAX_JSON_BYTES = 4 * 1024 * 1024  # a map of a big room stays well under this
MAX_JPEG_BYTES = 4 * 1024 * 1024
_ROBOT_ID = re.compile(r"[A-Za-z0-9_.\-]{1,64}")
Model = TypeVar("Model", bound=BaseModel)


@dataclass
class RemoteFrame:
    jpeg: bytes | None = None
    info: CameraFrameInfo | None = None


@dataclass
class RemoteRobot:
    robot_id: str
    alive: bool = False
    state: RobotStateMessage | None = None
    state_at_s: float | None = None  # the directory's clock when the state arrived
    frames: dict[str, RemoteFrame] = field(default_factory=lambda: {c: RemoteFrame() for c in CAMERAS})
    map: dict[str, Any] | None = None  # MapSnapshot, as JSON
    plan: dict[str, Any] | None = None  # PlanInfo, as JSON
    fault: str | None = None
    seen_at_s: float = 0.0
    left_at_s: float | None = None  # when its liveliness ended


class RobotSummary(BaseModel):
    """One row of GET /api/robots."""

    robot_id: str
    local: bool  # served by this app itself
    reachable: bool
    state_age_s: float | None  # since its newest state arrived
    awake: bool | None = None
    stopped: bool | None = None
    fault: str | None = None


class RobotDirectory:
    def __init__(
        self,
        session: zenoh.Session,
        key_prefix: str,
        unreachable_after_s: float,
        command_timeout_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = session
        self.prefix = key_prefix.strip("/")
        self.unreachable_after_s = unreachable_after_s
        self.command_timeout_s = command_timeout_s
        self._clock = clock
        self._robots: dict[str, RemoteRobot] = {}
        self._lock = threading.Lock()
        self.dropped = 0  # samples refused: too big, not JSON, not the schema, an unknown robot over the cap
        self._closed = False
        p = self.prefix
        self._subscribers = [
            session.declare_subscriber(f"{p}/*/state", self._on_state),
            session.declare_subscriber(f"{p}/*/camera/*/jpeg", self._on_jpeg),
            session.declare_subscriber(f"{p}/*/camera/*/info", self._on_frame_info),
            session.declare_subscriber(f"{p}/*/map", self._on_json("map")),
            session.declare_subscriber(f"{p}/*/plan", self._on_json("plan")),
            session.declare_subscriber(f"{p}/*/fault", self._on_fault),
            session.liveliness().declare_subscriber(f"{p}/*/alive", self._on_alive, history=True),
        ]

    # -- what arrives ----------------------------------------------------------------------------

    def _robot_of(self, key: str) -> RemoteRobot | None:
        """The robot a key belongs to, listed on first sight (at most MAX_ROBOTS); None for a bad key."""
        rest = key[len(self.prefix) + 1 :] if key.startswith(self.prefix + "/") else ""
        robot_id = rest.split("/", 1)[0]
        if not _ROBOT_ID.fullmatch(robot_id):
            return None
        with self._lock:
            robot = self._robots.get(robot_id)
            if robot is None:
                if len(self._robots) >= MAX_ROBOTS:
                    return None
                robot = self._robots[robot_id] = RemoteRobot(robot_id)
            robot.seen_at_s = self._clock()
            return robot

    def _payload(self, sample: zenoh.Sample, limit: int) -> tuple[RemoteRobot, bytes] | None:
        robot = self._robot_of(str(sample.key_expr))
        payload = sample.payload.to_bytes()
        if robot is None or len(payload) > limit:
            self.dropped += 1
            return None
        return robot, payload

    def _validated(self, sample: zenoh.Sample, model: type[Model]) -> tuple[RemoteRobot, Model] | None:
        """The sample's robot and its payload as `model`; None (counted) when either is not."""
        got = self._payload(sample, MAX_JSON_BYTES)
        if got is None:
            return None
        try:
            return got[0], model.model_validate_json(got[1])
        except ValidationError:
            self.dropped += 1
            return None

    def _on_state(self, sample: zenoh.Sample) -> None:
        got = self._validated(sample, RobotStateMessage)
        if got is not None:
            with self._lock:
                got[0].state, got[0].state_at_s = got[1], self._clock()

    def _camera(self, sample: zenoh.Sample) -> str | None:
        parts = str(sample.key_expr).split("/")
        return parts[-2] if len(parts) >= 3 and parts[-2] in CAMERAS else None

    def _on_jpeg(self, sample: zenoh.Sample) -> None:
        camera = self._camera(sample)
        got = self._payload(sample, MAX_JPEG_BYTES) if camera else None
        if got is None or got[1][:2] != b"\xff\xd8":
            self.dropped += got is not None
            return
        robot, payload = got
        with self._lock:
            robot.frames[camera].jpeg = payload

    def _on_frame_info(self, sample: zenoh.Sample) -> None:
        camera = self._camera(sample)
        got = self._validated(sample, CameraFrameInfo) if camera else None
        if got is not None:
            with self._lock:
                got[0].frames[camera].info = got[1]

    def _on_json(self, topic: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            got = self._payload(sample, MAX_JSON_BYTES)
            if got is None:
                return
            robot, payload = got
            try:
                value = json.loads(payload)
            except ValueError:
                value = None
            if not isinstance(value, dict):
                self.dropped += 1
                return
            with self._lock:
                setattr(robot, topic, value)

        return on_sample

    def _on_fault(self, sample: zenoh.Sample) -> None:
        got = self._payload(sample, 64 * 1024)
        if got is None:
            return
        robot, payload = got
        try:
            fault = json.loads(payload).get("fault")
        except (ValueError, AttributeError):
            self.dropped += 1
            return
        with self._lock:
            robot.fault = fault if isinstance(fault, str) else None

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.endswith("/alive"):
            return
        robot = self._robot_of(key)
        if robot is None:
            self.dropped += 1
            return
        with self._lock:
            robot.alive = sample.kind == zenoh.SampleKind.PUT
            robot.left_at_s = None if robot.alive else self._clock()

    # -- what is asked -------------------------------------------------------------------------------

    def _reachable(self, robot: RemoteRobot, now: float) -> bool:
        fresh = robot.state_at_s is not None and now - robot.state_at_s <= self.unreachable_after_s
        return robot.alive and fresh

    def robot(self, robot_id: str) -> RemoteRobot:
        """A copy-safe view of one robot; BusCommandError(404) for one never seen."""
        with self._lock:
            robot = self._robots.get(robot_id)
        if robot is None:
            raise BusCommandError(404, f"no robot {robot_id!r} on the bus (GET /api/robots lists them)")
        return robot

    def reachable(self, robot_id: str) -> bool:
        robot = self.robot(robot_id)
        with self._lock:
            return self._reachable(robot, self._clock())

    def robots(self, local_id: str | None = None) -> list[RobotSummary]:
        now = self._clock()
        with self._lock:
            robots = sorted(self._robots.values(), key=lambda r: r.robot_id)
            return [
                RobotSummary(
                    robot_id=r.robot_id,
                    local=r.robot_id == local_id,
                    reachable=self._reachable(r, now),
                    state_age_s=None if r.state_at_s is None else round(now - r.state_at_s, 3),
                    awake=None if r.state is None else r.state.awake,
                    stopped=None if r.state is None else r.state.stopped,
                    fault=r.fault if r.fault else (None if r.state is None else r.state.fault),
                )
                for r in robots
            ]

    def state(self, robot_id: str) -> RobotStateMessage:
        """The robot's newest state; while it is unreachable, marked so (connected false, and why)."""
        robot = self.robot(robot_id)
        now = self._clock()
        with self._lock:
            state, at, reachable = robot.state, robot.state_at_s, self._reachable(robot, now)
        if state is None:
            raise BusCommandError(503, f"no state from {robot_id!r} yet")
        if reachable:
            return state
        why = "its link to the router dropped" if not robot.alive else "its state stopped arriving"
        return state.model_copy(
            update={"connected": False, "fault": f"{robot_id} is unreachable ({why}; last word {now - at:.1f} s ago)"}
        )

    def frame(self, robot_id: str, camera: str | None = None) -> RemoteFrame:
        robot = self.robot(robot_id)
        with self._lock:
            chosen = camera or (robot.state.camera if robot.state else None) or "top"
            frame = robot.frames.get(chosen)
            if frame is None or frame.jpeg is None or frame.info is None:
                raise BusCommandError(503, f"no {chosen} camera frame from {robot_id!r} yet")
            return RemoteFrame(frame.jpeg, frame.info)

    def latest(self, robot_id: str, topic: str) -> dict[str, Any]:
        robot = self.robot(robot_id)
        with self._lock:
            value = getattr(robot, topic)
        if value is None:
            raise BusCommandError(503, f"no {topic} from {robot_id!r} yet")
        return value

    # -- commands ----------------------------------------------------------------------------------

    def command(self, robot_id: str, name: str, command: dict[str, Any], session_token: str | None) -> Any:
        """One bus command to the robot; its result, or BusCommandError with the robot's status and detail
        (504 when no reply came in time)."""
        if not _ROBOT_ID.fullmatch(robot_id) or not re.fullmatch(r"[a-z_]{1,32}", name):
            raise BusCommandError(422, "no such robot or command")
        payload = json.dumps({"session_token": session_token, "command": command}, allow_nan=False)
        replies = self.session.get(
            f"{self.prefix}/{robot_id}/cmd/{name}", payload=payload, timeout=self.command_timeout_s
        )
        for reply in replies:
            sample = reply.ok if reply.ok is not None else reply.err
            try:
                body = json.loads(sample.payload.to_bytes())
            except (ValueError, AttributeError):
                raise BusCommandError(502, f"{robot_id} replied something that is not JSON") from None
            if not isinstance(body, dict):
                raise BusCommandError(502, f"{robot_id} replied something that is not a reply")
            if body.get("ok") is True:
                return body.get("result")
            status = body.get("status") if isinstance(body.get("status"), int) else 502
            raise BusCommandError(status, str(body.get("detail") or "the robot refused the command"))
        raise BusCommandError(504, f"{robot_id} did not answer cmd/{name} within {self.command_timeout_s:.0f} s")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except Exception:
                log.debug("directory: undeclaring a subscriber failed", exc_info=True)
