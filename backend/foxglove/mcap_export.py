"""`pepper-grasp sessions export ID OUT.mcap`: a recorded session as an MCAP file Foxglove opens.

Channels (JSON encoding, JSON Schema):

    /session                  pepper_grasp.SessionRecord      the session row
    /phases                   pepper_grasp.PhaseRecord        one per phase row
    /events                   pepper_grasp.SessionEvent       one per event row, every kind
    /camera/{cam}/image       foxglove.CompressedImage        one per kept frame (key frames and live ones)
    /camera/{cam}/calibration foxglove.CameraCalibration      one per frame that recorded its intrinsics
    /tf                       foxglove.FrameTransform         odom->base_link per recorded state and phase
                                                              start; base_link->camera per recorded frame pose
    /state                    pepper_grasp.RobotState         the robot's state kept with each live frame
    /map                      foxglove.SceneUpdate            one per map event (after every phase)
    /plan                     pepper_grasp.ReachPreview       one per reach preview
    /detections               pepper_grasp.Look               one per look the planner observed

Log times are the rows' wall clock. Frame files are read only from inside the store's folder.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from backend.errors import SessionStoreError
from backend.foxglove import schemas as fx
from backend.pepper import CAMERAS
from backend.sessions.store import SessionStore

LIBRARY = "pepper-grasp"


def _ns(seconds: float) -> int:
    return max(0, int(round(float(seconds) * 1e9)))


class _Channels:
    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()

    def write(self, topic: str, schema: str, time_s: float, message: dict[str, Any]) -> None:
        if schema not in self._schemas:
            body = fx.SCHEMAS.get(schema) or fx.our_schema(schema.removeprefix("pepper_grasp."))
            self._schemas[schema] = self.writer.register_schema(
                name=schema, encoding="jsonschema", data=json.dumps(body).encode()
            )
        if topic not in self._channels:
            self._channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[schema]
            )
        data = json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
        self.writer.add_message(
            channel_id=self._channels[topic],
            log_time=_ns(time_s),
            publish_time=_ns(time_s),
            sequence=self.counts[topic],
            data=data,
        )
        self.counts[topic] += 1


def _camera_of(data: dict[str, Any]) -> str | None:
    camera = data.get("camera")
    if camera in CAMERAS:
        return camera
    name = str(data.get("name", ""))
    for camera in CAMERAS:
        if name.endswith(f"-{camera}"):
            return camera
    return None


def _frame_bytes(store: SessionStore, relative: Any) -> bytes | None:
    """The JPEG at a path the store recorded, only when it resolves inside the store's folder."""
    if not isinstance(relative, str):
        return None
    root = store.folder.resolve()
    path = (root / relative).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        return None
    return path.read_bytes()


def export_mcap(store: SessionStore, session_id: str, out: Path) -> dict[str, int]:
    """Write the session to `out` (a new .mcap file); the messages written per topic."""
    out = Path(out)
    if out.exists():
        raise SessionStoreError(f"{out} already exists; export to a new path")
    session = store.get_session(session_id)
    phases = store.phases(session_id)
    events = store.events(session_id)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    try:
        with os.fdopen(fd, "wb") as stream:
            writer = Writer(stream)
            writer.start(profile="", library=LIBRARY)
            channels = _Channels(writer)
            channels.write("/session", "pepper_grasp.SessionRecord", session.started_wall_s,
                           session.model_dump(mode="json"))  # fmt: skip
            for phase in phases:
                channels.write(
                    "/phases", "pepper_grasp.PhaseRecord", phase.started_wall_s, phase.model_dump(mode="json")
                )
                odometry = phase.inputs.get("base_odometry") if isinstance(phase.inputs, dict) else None
                if isinstance(odometry, dict):
                    _write_base(channels, phase.started_wall_s, odometry)
            for event in events:
                _write_event(store, channels, event)
            writer.finish()
        os.replace(temporary, out)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return dict(channels.counts)


def _write_base(channels: _Channels, time_s: float, odometry: dict[str, Any]) -> None:
    transform = fx.base_in_odom(odometry)
    channels.write("/tf", "foxglove.FrameTransform", time_s,
                   fx.frame_transform(time_s, fx.ODOM_FRAME, fx.BASE_FRAME, transform))  # fmt: skip


def _write_event(store: SessionStore, channels: _Channels, event: Any) -> None:
    t = event.wall_time_s
    data = event.data if isinstance(event.data, dict) else {}
    channels.write("/events", "pepper_grasp.SessionEvent", t, event.model_dump(mode="json"))
    if event.kind == "frame":
        camera = _camera_of(data)
        jpeg = _frame_bytes(store, data.get("path")) if camera else None
        if jpeg is None:
            return
        channels.write(f"/camera/{camera}/image", "foxglove.CompressedImage", t, fx.compressed_image(t, camera, jpeg))
        intrinsics = [data.get(k) for k in ("fx_px", "fy_px", "cx_px", "cy_px")]
        if all(isinstance(v, int | float) for v in intrinsics) and data.get("width") and data.get("height"):
            calibration = fx.camera_calibration(t, camera, data["width"], data["height"], *intrinsics)
            channels.write(f"/camera/{camera}/calibration", "foxglove.CameraCalibration", t, calibration)
        pose = data.get("T_base_camera")
        if isinstance(pose, list) and np.asarray(pose, dtype=float).shape == (4, 4):
            channels.write("/tf", "foxglove.FrameTransform", t,
                           fx.frame_transform(t, fx.BASE_FRAME, f"camera_{camera}", np.asarray(pose)))  # fmt: skip
        state = data.get("state")
        if isinstance(state, dict):
            channels.write("/state", "pepper_grasp.RobotState", t, state)
            if isinstance(state.get("base_odometry"), dict):
                _write_base(channels, t, state["base_odometry"])
    elif event.kind == "map":
        channels.write("/map", "foxglove.SceneUpdate", t, fx.map_scene(t, data))
    elif event.kind == "preview":
        channels.write("/plan", "pepper_grasp.ReachPreview", t, data)
    elif event.kind == "observation" and isinstance(data.get("look"), dict):
        channels.write("/detections", "pepper_grasp.Look", t, data["look"])
