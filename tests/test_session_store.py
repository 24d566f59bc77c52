"""The grasp-session store: records read back as written, frames kept and exported, crashes survived."""

from __future__ import annotations

import argparse
import json
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import zipfile

import numpy as np
import pytest

from backend.cli.sessions import add_sessions_parser, run_sessions
from backend.errors import PepperGraspError, SessionNotFoundError, SessionStoreError
from backend.pepper import REPO_ROOT
from backend.planner.records import (
    FailureCause,
    Phase,
    PhaseOutcome,
    PhaseRecord,
    RunMode,
    SessionEvent,
    SessionRecord,
    SessionStatus,
    SessionTarget,
)
from backend.sessions.store import DB_NAME, INTERRUPTED_MESSAGE, SessionStore
from backend.util.images import JPEG_MAGIC, read_image


def _session(session_id="s1", started=1000.0, **fields) -> SessionRecord:
    return SessionRecord(id=session_id, started_wall_s=started, mode=RunMode.AUTONOMOUS, robot="sim", **fields)


def _phase(session_id="s1", seq=0, phase=Phase.SEARCH, **fields) -> PhaseRecord:
    fields.setdefault("started_robot_s", 1.0 + seq)
    fields.setdefault("started_wall_s", 1001.0 + seq)
    return PhaseRecord(session_id=session_id, seq=seq, phase=phase, **fields)


def _image(height=48, width=64) -> np.ndarray:
    """A smooth picture (a JPEG keeps it close): red across, green down, blue constant."""
    rows, columns = np.mgrid[0:height, 0:width]
    red = columns * 255 // max(width - 1, 1)
    green = rows * 255 // max(height - 1, 1)
    return np.stack([red, green, np.full_like(red, 90)], axis=-1).astype(np.uint8)


@pytest.fixture
def store(tmp_path):
    with SessionStore(tmp_path / "store") as store:
        yield store


def test_a_session_reads_back_as_written_with_its_parameters_and_outcome(store):
    record = _session(
        scenario="table.json",
        seed=7,
        trial=2,
        parameters={"approach": {"standoff_m": 0.45}, "retries": [1, 2]},
        status=SessionStatus.FAILED,
        cause=FailureCause.GRASP_MISSED,
        message="fingers closed on nothing",
        robot_time_s=42.5,
        ended_wall_s=1050.0,
    )
    store.create_session(record)
    assert store.get_session("s1") == record


def test_a_sessions_target_reads_back_as_written(store):
    record = _session(target=SessionTarget(label="Coffee cup"))
    store.create_session(record)
    assert store.get_session("s1").target == SessionTarget(label="Coffee cup")


V1_SESSIONS = """CREATE TABLE sessions (id TEXT PRIMARY KEY, started_wall_s REAL NOT NULL, ended_wall_s REAL,
    mode TEXT NOT NULL, robot TEXT NOT NULL, scenario TEXT, seed INTEGER, trial INTEGER, parameters TEXT NOT NULL,
    status TEXT NOT NULL, cause TEXT, message TEXT NOT NULL, robot_time_s REAL, frames_dir TEXT, pid INTEGER,
    hostname TEXT, process_token TEXT, frame_count INTEGER NOT NULL DEFAULT 0)"""


def test_a_store_of_the_first_schema_opens_with_its_sessions_and_takes_targets_from_then_on(tmp_path):
    folder = tmp_path / "store"
    folder.mkdir()
    with sqlite3.connect(folder / DB_NAME) as db:  # as the first schema left it: sessions without targets
        db.execute(V1_SESSIONS)
        db.execute(
            "INSERT INTO sessions (id, started_wall_s, ended_wall_s, mode, robot, parameters, status, message) "
            "VALUES ('old', 1.0, 2.0, 'autonomous', 'sim', '{}', 'succeeded', 'lifted')"
        )
        db.execute("PRAGMA user_version=1")
    with SessionStore(folder) as store:
        old = store.get_session("old")
        assert old.status == SessionStatus.SUCCEEDED and old.message == "lifted" and old.target is None
        store.create_session(_session("new", target=SessionTarget(label="Mug")))
        assert store.get_session("new").target.label == "Mug"
    with sqlite3.connect(folder / DB_NAME) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 2


def test_update_session_replaces_the_whole_record_and_inserts_a_new_one(store):
    store.create_session(_session())
    done = _session(status=SessionStatus.SUCCEEDED, robot_time_s=30.0, ended_wall_s=1031.0, message="lifted")
    store.update_session(done)
    assert store.get_session("s1") == done
    fresh = _session("s2", started=2000.0)
    store.update_session(fresh)
    assert store.get_session("s2") == fresh


def test_a_phase_begun_then_ended_reads_back_in_seq_order_with_its_logs(store):
    store.create_session(_session())
    second = _phase(seq=1, phase=Phase.APPROACH, inputs={"target_m": [2.0, 0.5, 0.8]})
    first = _phase(seq=0)
    store.begin_phase(second)
    store.begin_phase(first)
    ended = second.model_copy(
        update={
            "ended_robot_s": 5.5,
            "ended_wall_s": 1006.0,
            "outcome": PhaseOutcome.FAILED,
            "cause": FailureCause.COLLISION_BLOCKED,
            "message": "chair in the way",
            "observations": [{"range_m": np.float64(1.2), "seen": True}],
            "commands": [{"move_to": (0.3, 0.0, 0.1)}],
        }
    )
    store.end_phase(ended)
    phases = store.phases("s1")
    assert [p.seq for p in phases] == [0, 1]
    assert phases[0] == first
    assert phases[1].outcome is PhaseOutcome.FAILED and phases[1].cause is FailureCause.COLLISION_BLOCKED
    assert phases[1].observations == [{"range_m": 1.2, "seen": True}]  # numpy and tuples stored as JSON
    assert phases[1].commands == [{"move_to": [0.3, 0.0, 0.1]}]
    assert phases[1].inputs == {"target_m": [2.0, 0.5, 0.8]}


def test_ending_a_phase_never_begun_is_an_error(store):
    store.create_session(_session())
    with pytest.raises(SessionStoreError, match="seq 3"):
        store.end_phase(_phase(seq=3))


def test_events_read_back_in_the_order_added_and_filter_by_kind(store):
    store.create_session(_session())
    events = [
        SessionEvent(session_id="s1", wall_time_s=1001.0, kind="session_started"),
        SessionEvent(session_id="s1", wall_time_s=1002.0, robot_time_s=1.0, kind="phase_started", phase=Phase.SEARCH),
        SessionEvent(session_id="s1", wall_time_s=1001.5, kind="operator", data={"action": "pause", "by": "ui"}),
        SessionEvent(session_id="s1", wall_time_s=1003.0, kind="note", data={"text": "bright room"}),
    ]
    for event in events:
        store.add_event(event)
    assert store.events("s1") == events
    assert store.events("s1", kinds=["operator", "note"]) == events[2:]
    assert store.events("s1", kinds=[]) == []


def test_the_store_file_is_in_wal_mode_with_foreign_keys_on(store):
    assert store.journal_mode == "wal"
    with sqlite3.connect(store.path) as other:
        assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with store._connection() as db:
        assert db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert db.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL


def test_every_write_is_visible_at_once_to_another_connection(store):
    store.create_session(_session())
    store.add_event(SessionEvent(session_id="s1", wall_time_s=1001.0, kind="note"))
    with sqlite3.connect(store.path) as other:
        assert other.execute("SELECT COUNT(*) FROM events").fetchone()[0] == 1


def test_sessions_list_newest_first_with_a_limit_and_a_status_filter(store):
    for index, status in enumerate([SessionStatus.SUCCEEDED, SessionStatus.FAILED, SessionStatus.SUCCEEDED]):
        store.create_session(_session(f"s{index}", started=1000.0 + index, status=status))
    assert [s.id for s in store.list_sessions()] == ["s2", "s1", "s0"]
    assert [s.id for s in store.list_sessions(limit=2)] == ["s2", "s1"]
    assert [s.id for s in store.list_sessions(status=SessionStatus.SUCCEEDED)] == ["s2", "s0"]
    assert [s.id for s in store.list_sessions(status="failed")] == ["s1"]
    assert store.list_sessions(status=SessionStatus.STOPPED) == []


def test_an_unknown_session_id_is_a_clear_key_error(store):
    with pytest.raises(SessionNotFoundError, match="no session 'nope'") as error:
        store.get_session("nope")
    assert isinstance(error.value, KeyError) and isinstance(error.value, PepperGraspError)
    assert str(error.value).startswith("no session 'nope'")  # not quoted like a bare KeyError
    for call in (store.phases, store.events):
        with pytest.raises(SessionNotFoundError):
            call("nope")
    with pytest.raises(SessionNotFoundError):
        store.begin_phase(_phase("nope"))
    with pytest.raises(SessionNotFoundError):
        store.add_event(SessionEvent(session_id="nope", wall_time_s=1.0, kind="note"))


def test_creating_a_session_twice_is_refused(store):
    store.create_session(_session())
    with pytest.raises(SessionStoreError, match="already"):
        store.create_session(_session())


def test_a_saved_frame_is_a_numbered_jpeg_logged_as_a_frame_event(store):
    store.create_session(_session())
    image = _image()
    first = store.save_frame("s1", "top camera/../x", image, 3.25, {"camera": "top"})
    second = store.save_frame("s1", "bottom", image, None)
    assert first == store.folder / "frames" / "s1" / "0001_top_camera_x.jpg"
    assert second.name == "0002_bottom.jpg"
    assert first.read_bytes()[:2] == JPEG_MAGIC
    jpeg = read_image(first)
    assert jpeg.shape == (48, 64, 3)
    assert np.abs(jpeg.astype(float) - image).mean() < 4  # lossy, but the same picture
    events = store.events("s1", kinds=["frame"])
    assert [e.data["path"] for e in events] == ["frames/s1/0001_top_camera_x.jpg", "frames/s1/0002_bottom.jpg"]
    assert events[0].robot_time_s == 3.25 and events[0].data["camera"] == "top"
    assert (store.folder / events[1].data["path"]).is_file()
    assert store.get_session("s1").frames_dir == "frames/s1"
    store.update_session(_session(status=SessionStatus.SUCCEEDED))  # a record without frames_dir keeps it
    assert store.get_session("s1").frames_dir == "frames/s1"


def test_frames_of_many_threads_get_distinct_numbers(store):
    store.create_session(_session())
    image = _image(8, 8)
    threads = [threading.Thread(target=store.save_frame, args=("s1", f"t{i}", image, None)) for i in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    names = sorted(p.name[:4] for p in (store.folder / "frames" / "s1").iterdir())
    assert names == [f"{n:04d}" for n in range(1, 9)]
    assert len(store.events("s1", kinds=["frame"])) == 8


def test_a_frame_that_is_not_an_image_is_refused(store):
    store.create_session(_session())
    with pytest.raises(ValueError, match="shape"):
        store.save_frame("s1", "bad", np.zeros((4, 4, 4), np.uint8), None)
    assert store.events("s1") == []


def _filled_session(store: SessionStore) -> None:
    store.create_session(_session())
    store.begin_phase(_phase())
    store.add_event(SessionEvent(session_id="s1", wall_time_s=1001.0, kind="session_started"))
    store.save_frame("s1", "top", _image(), 1.5)


def test_an_export_folder_holds_session_json_and_the_frames(store, tmp_path):
    _filled_session(store)
    out = store.export("s1", tmp_path / "export")
    document = json.loads((out / "session.json").read_text())
    assert SessionRecord.model_validate(document["session"]) == store.get_session("s1")
    assert [PhaseRecord.model_validate(p) for p in document["phases"]] == store.phases("s1")
    assert [SessionEvent.model_validate(e) for e in document["events"]] == store.events("s1")
    frame_event = document["events"][-1]
    assert (out / frame_event["data"]["path"]).read_bytes() == (store.folder / frame_event["data"]["path"]).read_bytes()


def test_an_export_zip_holds_the_same_and_an_existing_path_is_not_overwritten(store, tmp_path):
    _filled_session(store)
    out = store.export("s1", tmp_path / "s1.zip")
    with zipfile.ZipFile(out) as archive:
        assert sorted(archive.namelist()) == ["frames/s1/0001_top.jpg", "session.json"]
        assert json.loads(archive.read("session.json"))["session"]["id"] == "s1"
    with pytest.raises(SessionStoreError, match="already exists"):
        store.export("s1", out)
    with pytest.raises(SessionNotFoundError):
        store.export("nope", tmp_path / "nope.zip")


def test_a_file_that_is_not_a_database_is_an_error_naming_it(tmp_path):
    (tmp_path / DB_NAME).write_bytes(b"this is not a database, only some bytes " * 200)
    with pytest.raises(SessionStoreError, match=DB_NAME) as error:
        SessionStore(tmp_path)
    assert str(tmp_path) in str(error.value)


def test_a_damaged_database_is_an_error_naming_it(tmp_path):
    with SessionStore(tmp_path) as store:
        for index in range(200):
            store.create_session(_session(f"s{index}", parameters={"pad": "x" * 400}))
    path = tmp_path / DB_NAME
    data = bytearray(path.read_bytes())
    data[4096:] = b"\xff" * (len(data) - 4096)  # keep the header, wreck every page after the first
    path.write_bytes(bytes(data))
    with pytest.raises(SessionStoreError, match=DB_NAME):
        with SessionStore(tmp_path) as store:
            store.list_sessions(limit=None)


def test_a_closed_store_says_so(tmp_path):
    store = SessionStore(tmp_path)
    store.close()
    store.close()
    with pytest.raises(SessionStoreError, match="closed"):
        store.list_sessions()


_CRASHING_SESSION = textwrap.dedent(
    """
    import os, signal, sys
    from backend.planner.records import Phase, PhaseRecord, RunMode, SessionEvent, SessionRecord
    from backend.sessions.store import SessionStore

    store = SessionStore(sys.argv[1])
    store.create_session(SessionRecord(id="crash", started_wall_s=1000.0, mode=RunMode.STEP, robot="sim"))
    store.add_event(SessionEvent(session_id="crash", wall_time_s=1000.5, kind="session_started"))
    store.begin_phase(PhaseRecord(
        session_id="crash", seq=0, phase=Phase.SEARCH, started_robot_s=0.0, started_wall_s=1001.0
    ))
    store.add_event(SessionEvent(session_id="crash", wall_time_s=1001.0, kind="phase_started", phase=Phase.SEARCH))
    store.add_event(SessionEvent(session_id="crash", wall_time_s=1004.0, kind="note", data={"text": "looking"}))
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_a_session_whose_process_was_killed_reads_back_interrupted_with_all_it_recorded(tmp_path):
    result = subprocess.run(
        [sys.executable, "-c", _CRASHING_SESSION, str(tmp_path)], cwd=REPO_ROOT, capture_output=True, timeout=120
    )
    assert result.returncode == -signal.SIGKILL, result.stderr.decode()
    with SessionStore(tmp_path) as store:
        session = store.get_session("crash")
        assert session.status is SessionStatus.INTERRUPTED
        assert session.message == INTERRUPTED_MESSAGE
        assert session.ended_wall_s == 1004.0  # its last recorded moment
        (phase,) = store.phases("crash")
        assert phase.phase is Phase.SEARCH and phase.outcome is None and phase.ended_wall_s == 1004.0
        assert [e.kind for e in store.events("crash")] == ["session_started", "phase_started", "note"]
        assert store.mark_interrupted() == []  # once only


def test_a_running_session_of_a_live_process_or_another_host_is_left_running(tmp_path):
    with SessionStore(tmp_path) as store:
        store.create_session(_session("mine"))
        store.create_session(_session("elsewhere"))
        with store._connection() as db:  # a process that is gone, but on another machine: not checkable
            db.execute("UPDATE sessions SET hostname = 'another-host', pid = 999999999 WHERE id = 'elsewhere'")
        with SessionStore(tmp_path) as second:
            assert second.mark_interrupted() == []
        assert store.get_session("mine").status is SessionStatus.RUNNING
        assert store.get_session("elsewhere").status is SessionStatus.RUNNING


def test_a_later_process_given_the_same_pid_does_not_keep_a_dead_session_running(tmp_path):
    with SessionStore(tmp_path) as store:
        store.create_session(_session("old"))
        with store._connection() as db:  # as if written by an earlier process that had this pid
            db.execute("UPDATE sessions SET process_token = 'another-boot:1' WHERE id = 'old'")
        if store._token is None:
            pytest.skip("no process start times on this platform")
        assert store.mark_interrupted() == ["old"]
        assert store.get_session("old").status is SessionStatus.INTERRUPTED


# -- the `sessions` command ------------------------------------------------------------------------


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pepper-grasp")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_sessions_parser(commands)
    return parser.parse_args(argv)


@pytest.fixture
def filled(tmp_path):
    folder = tmp_path / "store"
    with SessionStore(folder) as store:
        store.create_session(_session("ok", started=1000.0, status=SessionStatus.SUCCEEDED, robot_time_s=31.0))
        store.create_session(
            _session("bad", started=2000.0, status=SessionStatus.FAILED, cause=FailureCause.NOT_FOUND, seed=3)
        )
        store.begin_phase(_phase("bad", 0, started_robot_s=1.0))
        store.end_phase(
            _phase(
                "bad",
                0,
                started_robot_s=1.0,
                ended_robot_s=13.5,
                outcome=PhaseOutcome.FAILED,
                cause=FailureCause.NOT_FOUND,
                message="nothing\non the table",
            )
        )
        store.begin_phase(_phase("bad", 1, phase=Phase.SEARCH, attempt=2, started_robot_s=14.0))
        store.add_event(SessionEvent(session_id="bad", wall_time_s=2000.0, kind="note"))
        store.save_frame("bad", "top", _image(), 2.0)
    return folder


def test_sessions_list_prints_an_aligned_table_newest_first(filled, capsys):
    assert run_sessions(_args("sessions", "list", "--store", str(filled))) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:3] == ["ID", "STARTED", "STATUS"]
    assert [line.split()[0] for line in lines[1:]] == ["bad", "ok"]
    status_column = lines[0].index("STATUS")
    assert lines[1][status_column:].startswith("failed") and lines[2][status_column:].startswith("succeeded")


def test_sessions_list_as_json_with_a_status_and_a_limit(filled, capsys):
    assert run_sessions(_args("sessions", "list", "--store", str(filled), "--status", "succeeded", "--json")) == 0
    (only,) = json.loads(capsys.readouterr().out)
    assert SessionRecord.model_validate(only).id == "ok"
    assert run_sessions(_args("sessions", "list", "--store", str(filled), "--limit", "1", "--json")) == 0
    assert [s["id"] for s in json.loads(capsys.readouterr().out)] == ["bad"]


def test_sessions_show_prints_the_session_one_line_per_phase_and_event_counts(filled, capsys):
    assert run_sessions(_args("sessions", "show", "bad", "--store", str(filled))) == 0
    out = capsys.readouterr().out
    assert "failed (not_found)" in out and "seed 3" in out
    phase_lines = [line.split() for line in out.splitlines() if line.split()[:1] in (["0"], ["1"])]
    assert phase_lines[0][:7] == ["0", "search", "1", "failed", "not_found", "12.50", "s"]
    assert " ".join(phase_lines[0][7:]) == "nothing on the table"
    assert phase_lines[1][:4] == ["1", "search", "2", "running"]
    assert "events: 2 (frame 1, note 1)" in out


def test_sessions_show_as_json_holds_the_session_phases_and_events(filled, capsys):
    assert run_sessions(_args("sessions", "show", "bad", "--store", str(filled), "--json")) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["session"]["status"] == "failed"
    assert [p["seq"] for p in document["phases"]] == [0, 1]
    assert [e["kind"] for e in document["events"]] == ["note", "frame"]


def test_sessions_export_writes_the_zip_and_says_where(filled, tmp_path, capsys):
    out = tmp_path / "bad.zip"
    assert run_sessions(_args("sessions", "export", "bad", str(out), "--store", str(filled))) == 0
    assert str(out) in capsys.readouterr().out
    with zipfile.ZipFile(out) as archive:
        assert "session.json" in archive.namelist()


def test_sessions_errors_end_with_a_message_and_exit_code_2(filled, tmp_path, capsys):
    assert run_sessions(_args("sessions", "show", "nope", "--store", str(filled))) == 2
    assert "no session 'nope'" in capsys.readouterr().err
    assert run_sessions(_args("sessions", "list", "--store", str(tmp_path / "missing"))) == 2
    assert "no session store" in capsys.readouterr().err
    assert run_sessions(_args("sessions", "list", "--store", str(filled), "--limit", "0")) == 2


def test_sessions_uses_the_cache_folder_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PEPPER_GRASP_CACHE", str(tmp_path))
    assert run_sessions(_args("sessions", "list")) == 0
    assert capsys.readouterr().out.strip() == "no sessions"
    assert (tmp_path / "sessions" / DB_NAME).is_file()
