"""A recorded session as an MCAP file, read back with the `mcap` reader as Foxglove would open it."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader

from backend.cli.sessions import run_sessions
from backend.foxglove.mcap_export import export_mcap
from backend.mapping.world_map import MappedObjectRecord, MappedObstacleRecord, MapSnapshot
from backend.planner.records import Phase, PhaseRecord, RunMode, SessionEvent, SessionRecord
from backend.sessions.store import SessionStore
from backend.util.images import encode_jpeg

T_BASE_TOP = [[0, 0, 1, 0.09], [-1, 0, 0, 0.0], [0, -1, 0, 1.1], [0, 0, 0, 1]]


@pytest.fixture
def recorded(tmp_path):
    """A session with the rows a grasp session writes: two phases, looks, a preview, maps, frames."""
    store = SessionStore(tmp_path / "store")
    sid = "s1"
    store.create_session(SessionRecord(id=sid, started_wall_s=100.0, mode=RunMode.STEP, robot="sim"))
    odometry = {"x_m": 0.5, "y_m": -0.2, "theta_rad": 0.3}
    for seq, phase in enumerate((Phase.SEARCH, Phase.APPROACH)):
        record = PhaseRecord(session_id=sid, seq=seq, phase=phase, attempt=1, started_robot_s=seq * 5.0,
                             started_wall_s=101.0 + seq * 5, inputs={"base_odometry": odometry})  # fmt: skip
        store.begin_phase(record)
        store.end_phase(record.model_copy(update={"ended_robot_s": seq * 5.0 + 4, "ended_wall_s": 105.0 + seq * 5}))
    image = np.full((240, 320, 3), 90, np.uint8)
    state = {"time_s": 3.0, "base_odometry": odometry, "joints_rad": {"HeadYaw": 0.1}, "stopped": False}
    live = {"camera": "top", "live": True, "fx_px": 300.0, "fy_px": 300.0, "cx_px": 160.0, "cy_px": 120.0,
            "T_base_camera": T_BASE_TOP, "state": state}  # fmt: skip
    store.save_jpeg(sid, "live-top", encode_jpeg(image, 80), (320, 240), 3.0, live, phase=Phase.SEARCH)
    store.save_jpeg(sid, "live-top", encode_jpeg(image, 80), (320, 240), 3.5, live, phase=Phase.SEARCH)
    store.save_frame(sid, "search-target-bottom", image, 4.0, phase=Phase.SEARCH)  # a key frame
    snapshot = MapSnapshot(
        time_s=4.0,
        objects=[MappedObjectRecord(object_id=1, label="cup", point_odom_m=[1.2, 0.1, 0.75], uncertainty_m=0.02,
                                    first_seen_s=1, last_seen_s=4, score=0.9, looks=2, misses=0, is_target=True)],
        obstacles=[MappedObstacleRecord(point_odom_m=[0.8, 0.4], source="lasers", time_s=3.9)],
    )  # fmt: skip
    events = [
        ("session_started", {"mode": "step"}),
        ("observation", {"look": {"camera": "top", "capture_time_s": 2.0, "boxes": []}}),
        ("map", snapshot.model_dump(mode="json")),
        ("preview", {"hand": "right", "ok": True}),
        ("operator", {"action": "stop"}),
    ]
    for i, (kind, data) in enumerate(events):
        store.add_event(SessionEvent(session_id=sid, wall_time_s=102.0 + i, kind=kind, data=data))
    yield store, sid
    store.close()


def read_back(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        messages = [(channel.topic, schema.name, json.loads(message.data))
                    for schema, channel, message in reader.iter_messages()]  # fmt: skip
    return summary, messages


def test_every_row_becomes_a_message_on_a_channel_with_its_schema(recorded, tmp_path):
    store, sid = recorded
    out = tmp_path / "s1.mcap"
    counts = export_mcap(store, sid, out)
    summary, messages = read_back(out)
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schema_of == {
        "/session": "pepper_grasp.SessionRecord",
        "/phases": "pepper_grasp.PhaseRecord",
        "/events": "pepper_grasp.SessionEvent",
        "/camera/top/image": "foxglove.CompressedImage",
        "/camera/bottom/image": "foxglove.CompressedImage",
        "/camera/top/calibration": "foxglove.CameraCalibration",
        "/tf": "foxglove.FrameTransform",
        "/state": "pepper_grasp.RobotState",
        "/map": "foxglove.SceneUpdate",
        "/plan": "pepper_grasp.ReachPreview",
        "/detections": "pepper_grasp.Look",
    }
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    per_topic = Counter(topic for topic, _, _ in messages)
    rows_events = store.events(sid)
    assert per_topic["/session"] == 1 and per_topic["/phases"] == len(store.phases(sid)) == 2
    assert per_topic["/events"] == len(rows_events) == 8  # 5 events and 3 frames
    assert per_topic["/camera/top/image"] == 2 and per_topic["/camera/bottom/image"] == 1
    assert per_topic["/camera/top/calibration"] == 2 and per_topic["/state"] == 2
    assert per_topic["/tf"] == 2 + 2 * 2  # a base pose per phase; a base pose and a camera pose per live frame
    assert per_topic["/map"] == per_topic["/plan"] == per_topic["/detections"] == 1
    assert dict(per_topic) == counts
    assert summary.statistics.message_count == sum(counts.values())


def test_the_images_calibration_transforms_and_map_read_as_foxglove_expects(recorded, tmp_path):
    import base64

    store, sid = recorded
    export_mcap(store, sid, tmp_path / "s1.mcap")
    _, messages = read_back(tmp_path / "s1.mcap")
    by_topic: dict[str, list[dict]] = {}
    for topic, _, message in messages:
        by_topic.setdefault(topic, []).append(message)
    image = by_topic["/camera/top/image"][0]
    assert image["format"] == "jpeg" and image["frame_id"] == "camera_top"
    assert base64.b64decode(image["data"])[:2] == b"\xff\xd8"
    calibration = by_topic["/camera/top/calibration"][0]
    assert calibration["K"] == [300.0, 0.0, 160.0, 0.0, 300.0, 120.0, 0.0, 0.0, 1.0]
    assert (calibration["width"], calibration["height"]) == (320, 240)
    camera_pose = next(t for t in by_topic["/tf"] if t["child_frame_id"] == "camera_top")
    assert camera_pose["parent_frame_id"] == "base_link" and camera_pose["translation"]["z"] == pytest.approx(1.1)
    q = camera_pose["rotation"]
    assert sum(v * v for v in q.values()) == pytest.approx(1.0)
    base = next(t for t in by_topic["/tf"] if t["child_frame_id"] == "base_link")
    assert base["parent_frame_id"] == "odom" and base["translation"]["x"] == pytest.approx(0.5)
    assert base["rotation"]["z"] == pytest.approx(np.sin(0.15)) and base["rotation"]["w"] == pytest.approx(np.cos(0.15))
    entities = {e["id"]: e for e in by_topic["/map"][0]["entities"]}
    assert entities["object-1"]["frame_id"] == "odom" and "cup" in entities["object-1"]["texts"][0]["text"]
    assert len(entities["obstacles"]["cubes"]) == 1


def test_sessions_export_to_mcap_from_the_command_line_and_never_over_a_file(recorded, tmp_path, capsys):
    from tests.test_session_store import _args

    store, sid = recorded
    out = tmp_path / "cli.mcap"
    assert run_sessions(_args("sessions", "export", sid, str(out), "--store", str(store.folder))) == 0
    assert "/camera/top/image 2" in capsys.readouterr().out and out.is_file()
    assert run_sessions(_args("sessions", "export", sid, str(out), "--store", str(store.folder))) == 2
    assert "already exists" in capsys.readouterr().err


def test_a_frame_path_outside_the_store_is_not_read(recorded, tmp_path):
    store, sid = recorded
    secret = tmp_path / "secret.jpg"
    secret.write_bytes(b"\xff\xd8 not for export")
    store.add_event(SessionEvent(session_id=sid, wall_time_s=200.0, kind="frame",
                                 data={"camera": "top", "path": "../secret.jpg"}))  # fmt: skip
    counts = export_mcap(store, sid, tmp_path / "s1.mcap")
    assert counts["/camera/top/image"] == 2  # the two live frames; not the file outside
