"""What one robot shows in the 3D view: the newest of its state, plan, map, depth cloud and camera frames,
from this app's runtime or from the robot's bus keys. Every browser showing the robot draws from the same
feed, so a frame is decoded and annotated once however many browsers show it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.app.live.feed import FramePacket, Topic
from backend.app.schemas import CameraFrameInfo, PlanInfo, RobotStateMessage
from backend.app.viewer.pictures import annotate, phase_markdown
from backend.mapping.world_map import MapSnapshot
from backend.perception.depth_cloud import DepthCloud
from backend.util.markup import Markdown

# Drawn in this order: the plan's target needs the base pose.
TOPICS = (Topic.STATE, Topic.PLAN, Topic.FRAME, Topic.CLOUD, Topic.MAP)


@dataclass(frozen=True)
class Picture:
    """A camera frame as the view shows it: RGB, the planner's boxes drawn."""

    info: CameraFrameInfo
    image: np.ndarray
    packet: FramePacket  # the frame it was made from


class RobotFeed:
    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        self.state: RobotStateMessage | None = None
        self.plan: PlanInfo | None = None
        self.map: MapSnapshot | None = None
        self.cloud: DepthCloud | None = None
        self.frames: dict[str, FramePacket] = {}  # the newest per camera, decoded only when someone looks
        self.latest_camera: str | None = None  # the camera of the newest frame: the one the panel shows
        self._pictures: dict[str, Picture] = {}
        self._phase_list: tuple[PlanInfo | None, Markdown] | None = None
        self._bus: dict[str, Any] = {}  # what the bus last carried, per topic: only a change is validated again
        self.preview_began = False  # the newest plan opened a reach preview the one before did not
        self._keepers: dict[Topic, Callable[[Any], bool]] = {
            Topic.STATE: self._keep_state,
            Topic.PLAN: self._keep_plan,
            Topic.FRAME: self._keep_frame,
            Topic.CLOUD: self._keep_cloud,
            Topic.MAP: self._keep_map,
        }

    def update(self, topic: Topic, message: Any) -> bool:
        """Keep the newest `message` of `topic` (one of TOPICS); False when there is nothing to draw (no plan yet)."""
        return self._keepers[topic](message)

    def _keep_state(self, state: RobotStateMessage | None) -> bool:
        if state is None:
            return False
        self.state = state
        return True

    def _keep_plan(self, plan: PlanInfo | None) -> bool:
        if plan is None:
            return False
        was_pending = self.plan is not None and self.plan.preview_pending
        self.preview_began = plan.preview_pending and not was_pending
        self.plan = plan
        return True

    def _keep_frame(self, packet: FramePacket) -> bool:
        self.frames[packet.info.camera] = packet
        self.latest_camera = packet.info.camera
        return True

    def _keep_cloud(self, cloud: DepthCloud | None) -> bool:
        self.cloud = cloud
        return True

    def _keep_map(self, snapshot: MapSnapshot | None) -> bool:
        self.map = snapshot
        return True

    def picture(self, camera: str) -> Picture | None:
        """The camera's newest frame, annotated once and then shared."""
        packet = self.frames.get(camera)
        if packet is None:
            return None
        made = self._pictures.get(camera)
        if made is None or made.packet is not packet:
            made = self._pictures[camera] = Picture(packet.info, annotate(packet), packet)
        return made

    def pictures(self) -> list[Picture]:
        return [p for p in (self.picture(c) for c in list(self.frames)) if p is not None]

    def latest_picture(self) -> Picture | None:
        return self.picture(self.latest_camera) if self.latest_camera is not None else None

    def phase_list(self) -> Markdown:
        """The plan's phase list for the panels, made once per plan."""
        if self._phase_list is None or self._phase_list[0] is not self.plan:
            self._phase_list = (self.plan, phase_markdown(self.plan))
        return self._phase_list[1]

    def pull(self, directory: Any) -> list[Topic]:
        """The robot's newest state, frame, plan and map from its bus keys (backend/fleet/directory.py): the
        topics that changed. The directory keeps each sample it validated, so an unchanged one is the same
        object and is neither validated nor drawn again."""
        from backend.errors import BusCommandError

        try:
            state = directory.state(self.robot_id)
        except BusCommandError:
            return []
        changed = [Topic.STATE] if state is not self.state and self.update(Topic.STATE, state) else []
        try:
            frame = directory.frame(self.robot_id, state.camera)
            shown = self.frames.get(frame.info.camera)
            if shown is None or shown.info.capture_time_s != frame.info.capture_time_s:
                self.update(Topic.FRAME, FramePacket(info=frame.info, jpeg=frame.jpeg))
                changed.append(Topic.FRAME)
        except BusCommandError:
            pass
        for topic, model in ((Topic.PLAN, PlanInfo), (Topic.MAP, MapSnapshot)):
            try:
                raw = directory.latest(self.robot_id, topic)
            except BusCommandError:
                continue
            if raw is self._bus.get(topic):
                continue
            self._bus[topic] = raw
            try:
                message = model.model_validate(raw)
            except ValueError:
                continue
            if self.update(topic, message):
                changed.append(topic)
        return changed
