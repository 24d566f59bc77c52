"""The grasp-session store: sessions, their phases and events in SQLite, key frames as JPEGs beside it.

One folder holds `sessions.sqlite3` (WAL mode, every write committed at once, so a process killed
mid-session loses nothing it had recorded) and `frames/<session id>/NNNN_<name>.jpg`. Each record is
stored as its fields (dict and list fields as JSON) and validated back through its pydantic model when
read. A session still marked `running` whose process is gone is marked `interrupted` when a store is
opened.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import sqlite3
import tempfile
import threading
import time
import typing
import zipfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from backend.errors import PhaseNotFoundError, SessionNotFoundError, SessionStoreError
from backend.paths import PRIVATE_FILE_MODE, cache_dir, private_dir, write_private
from backend.planner.records import Phase, PhaseRecord, SessionEvent, SessionRecord, SessionStatus, jsonable
from backend.util.images import JPEG_MAGIC, encode_jpeg

DB_NAME = "sessions.sqlite3"
FRAMES_DIR = "frames"
SCHEMA_VERSION = 2
JPEG_QUALITY = 85
INTERRUPTED_MESSAGE = "the process ended while the session ran"
EXPORT_FORMAT = "pepper-grasp-session"

_SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    started_wall_s REAL NOT NULL,
    ended_wall_s REAL,
    mode TEXT NOT NULL,
    robot TEXT NOT NULL,
    scenario TEXT,
    seed INTEGER,
    trial INTEGER,
    parameters TEXT NOT NULL,
    status TEXT NOT NULL,
    cause TEXT,
    message TEXT NOT NULL,
    robot_time_s REAL,
    frames_dir TEXT,
    pid INTEGER,
    hostname TEXT,
    process_token TEXT,
    frame_count INTEGER NOT NULL DEFAULT 0,
    target TEXT
);
CREATE INDEX IF NOT EXISTS sessions_by_start ON sessions (started_wall_s);
CREATE INDEX IF NOT EXISTS sessions_by_status ON sessions (status);
CREATE TABLE IF NOT EXISTS phases (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    phase TEXT NOT NULL,
    attempt INTEGER NOT NULL,
    started_robot_s REAL NOT NULL,
    ended_robot_s REAL,
    started_wall_s REAL NOT NULL,
    ended_wall_s REAL,
    outcome TEXT,
    cause TEXT,
    message TEXT NOT NULL,
    inputs TEXT NOT NULL,
    observations TEXT NOT NULL,
    commands TEXT NOT NULL,
    PRIMARY KEY (session_id, seq)
);
CREATE TABLE IF NOT EXISTS events (
    event_id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    wall_time_s REAL NOT NULL,
    robot_time_s REAL,
    kind TEXT NOT NULL,
    phase TEXT,
    data TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_by_session ON events (session_id, event_id);
"""


# What each schema version adds to a store written by the one before it.
_MIGRATIONS = {2: ("ALTER TABLE sessions ADD COLUMN target TEXT",)}


def _stored_as_json(annotation: Any) -> bool:
    """Dicts, lists and records (or None) are kept as JSON text."""
    if typing.get_origin(annotation) in (dict, list):
        return True
    kinds = (annotation, *typing.get_args(annotation))
    return any(isinstance(kind, type) and issubclass(kind, pydantic.BaseModel) for kind in kinds)


def _json_fields(model: type[pydantic.BaseModel]) -> frozenset[str]:
    return frozenset(name for name, field in model.model_fields.items() if _stored_as_json(field.annotation))


_SESSION_FIELDS = tuple(SessionRecord.model_fields)
_PHASE_FIELDS = tuple(PhaseRecord.model_fields)
_EVENT_FIELDS = tuple(SessionEvent.model_fields)
_JSON_FIELDS = {model: _json_fields(model) for model in (SessionRecord, PhaseRecord, SessionEvent)}


def _row_of(record: pydantic.BaseModel) -> dict[str, Any]:
    """The record's fields as SQLite values: enums by value, dicts and lists as JSON text."""
    json_fields = _JSON_FIELDS[type(record)]
    row = {}
    for name in type(record).model_fields:
        value = getattr(record, name)
        if name in json_fields:
            value = json.dumps(jsonable(value), allow_nan=False)
        elif value is not None:
            value = jsonable(value)
        row[name] = value
    return row


def _process_token(pid: int) -> str | None:
    """What tells this process from a later one given the same pid: boot id and start time (Linux)."""
    try:
        boot_id = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()
    return f"{boot_id}:{fields[19]}" if len(fields) > 19 else None


def _process_alive(pid: int, token: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        pass
    except OSError:
        return False
    if token is None:
        return True
    current = _process_token(pid)
    return current is None or current == token


def _sanitise_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:64]
    return cleaned or "frame"


class SessionStore:
    """Grasp sessions on disk; safe to share between threads, and between processes on one host."""

    def __init__(self, folder: Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else cache_dir("sessions")
        self.path = self.folder / DB_NAME
        self._lock = threading.Lock()
        self._pid = os.getpid()
        self._hostname = socket.gethostname()
        self._token = _process_token(self._pid)
        try:
            private_dir(self.folder)
            # Created 0600 before SQLite opens it: its -wal and -shm files take the database's mode.
            os.close(os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, PRIVATE_FILE_MODE))
            for existing in (self.path, *(self.path.with_name(self.path.name + s) for s in ("-wal", "-shm"))):
                if existing.exists() and existing.stat().st_uid == os.getuid():
                    os.chmod(existing, PRIVATE_FILE_MODE)
        except OSError as error:
            raise SessionStoreError(f"cannot make the session store {self.path}: {error}") from error
        self._db: sqlite3.Connection | None = None
        try:
            self._db = sqlite3.connect(self.path, timeout=10.0, isolation_level=None, check_same_thread=False)
            self._db.row_factory = sqlite3.Row
            self._open()
            self.mark_interrupted()
        except sqlite3.DatabaseError as error:
            self.close()
            raise SessionStoreError(f"{self.path} is not a usable session store: {error}") from error
        except SessionStoreError:
            self.close()
            raise

    def _open(self) -> None:
        db = self._db
        assert db is not None
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise SessionStoreError(
                f"{self.path} was written by a newer pepper-grasp (schema {version}, this one reads {SCHEMA_VERSION})"
            )
        self.journal_mode = str(db.execute("PRAGMA journal_mode=WAL").fetchone()[0]).lower()
        db.execute("PRAGMA synchronous=NORMAL")
        db.execute("PRAGMA foreign_keys=ON")
        db.execute("BEGIN IMMEDIATE")
        try:
            if version > 0:  # a store of an earlier schema: brought up to this one, nothing lost
                for step in range(version + 1, SCHEMA_VERSION + 1):
                    for statement in _MIGRATIONS[step]:
                        db.execute(statement)
            for statement in filter(str.strip, _SCHEMA.split(";")):
                db.execute(statement)
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    # -- plumbing ----------------------------------------------------------------------------------

    @contextmanager
    def _connection(self, transaction: bool = False) -> Iterator[sqlite3.Connection]:
        """The connection under the lock; database failures become SessionStoreError naming the file."""
        with self._lock:
            if self._db is None:
                raise SessionStoreError(f"the session store {self.path} is closed")
            db = self._db
            try:
                if transaction:
                    db.execute("BEGIN IMMEDIATE")
                    try:
                        yield db
                        db.execute("COMMIT")
                    except BaseException:
                        if db.in_transaction:
                            db.execute("ROLLBACK")
                        raise
                else:
                    yield db
            except sqlite3.DatabaseError as error:
                raise SessionStoreError(f"session store {self.path}: {error}") from error

    def _read(self, model: type[pydantic.BaseModel], row: sqlite3.Row) -> Any:
        json_fields = _JSON_FIELDS[model]
        try:
            values = {
                name: json.loads(row[name]) if name in json_fields and row[name] is not None else row[name]
                for name in model.model_fields
            }
            return model.model_validate(values)
        except (ValueError, TypeError) as error:  # pydantic.ValidationError and bad JSON are ValueErrors
            raise SessionStoreError(f"a {model.__name__} in {self.path} does not read back: {error}") from error

    def _require_session(self, db: sqlite3.Connection, session_id: str) -> sqlite3.Row:
        row = db.execute("SELECT * FROM sessions WHERE id = ?", (session_id,)).fetchone()
        if row is None:
            raise SessionNotFoundError(f"no session {session_id!r} in the session store {self.path}")
        return row

    # -- sessions ----------------------------------------------------------------------------------

    def create_session(self, record: SessionRecord) -> None:
        """Store a new session, with this process's pid and hostname (to tell later if it was cut off)."""
        row = _row_of(record)
        row.update(pid=self._pid, hostname=self._hostname, process_token=self._token)
        columns = ", ".join(row)
        with self._connection() as db:
            try:
                db.execute(
                    f"INSERT INTO sessions ({columns}) VALUES ({', '.join('?' * len(row))})", tuple(row.values())
                )
            except sqlite3.IntegrityError as error:
                raise SessionStoreError(f"a session {record.id!r} is already in {self.path}") from error

    def update_session(self, record: SessionRecord) -> None:
        """Store the whole record by id, inserting it if new. A record without frames_dir keeps the stored one."""
        row = _row_of(record)
        updates = ", ".join(
            f"{name} = COALESCE(excluded.{name}, sessions.{name})"
            if name == "frames_dir"
            else f"{name} = excluded.{name}"
            for name in _SESSION_FIELDS
            if name != "id"
        )
        row.update(pid=self._pid, hostname=self._hostname, process_token=self._token)  # kept when it exists
        columns = ", ".join(row)
        with self._connection() as db:
            db.execute(
                f"INSERT INTO sessions ({columns}) VALUES ({', '.join('?' * len(row))}) "
                f"ON CONFLICT (id) DO UPDATE SET {updates}",
                tuple(row.values()),
            )

    def get_session(self, session_id: str) -> SessionRecord:
        with self._connection() as db:
            row = self._require_session(db, session_id)
        return self._read(SessionRecord, row)

    def list_sessions(self, limit: int | None = 50, status: SessionStatus | str | None = None) -> list[SessionRecord]:
        """Sessions newest first (by start time), at most `limit` (None: all), optionally of one status."""
        if limit is not None and limit < 0:
            raise ValueError(f"limit must be 0 or more, got {limit}")
        query, params = "SELECT * FROM sessions", []
        if status is not None:
            query += " WHERE status = ?"
            params.append(SessionStatus(status).value)
        query += " ORDER BY started_wall_s DESC, rowid DESC"
        if limit is not None:
            query += " LIMIT ?"
            params.append(limit)
        with self._connection() as db:
            rows = db.execute(query, params).fetchall()
        return [self._read(SessionRecord, row) for row in rows]

    # -- phases ------------------------------------------------------------------------------------

    def begin_phase(self, record: PhaseRecord) -> None:
        row = _row_of(record)
        with self._connection() as db:
            self._require_session(db, record.session_id)
            try:
                db.execute(
                    f"INSERT INTO phases ({', '.join(row)}) VALUES ({', '.join('?' * len(row))})", tuple(row.values())
                )
            except sqlite3.IntegrityError as error:
                raise SessionStoreError(
                    f"session {record.session_id!r} already has a phase with seq {record.seq} in {self.path}"
                ) from error

    def end_phase(self, record: PhaseRecord) -> None:
        """Store the whole phase record over the one begun with the same (session_id, seq)."""
        row = _row_of(record)
        key = (row.pop("session_id"), row.pop("seq"))
        with self._connection() as db:
            self._require_session(db, record.session_id)
            cursor = db.execute(
                f"UPDATE phases SET {', '.join(f'{name} = ?' for name in row)} WHERE session_id = ? AND seq = ?",
                (*row.values(), *key),
            )
            if cursor.rowcount == 0:
                raise PhaseNotFoundError(
                    f"session {record.session_id!r} has no phase with seq {record.seq} in {self.path}; "
                    "begin_phase it first"
                )

    def phases(self, session_id: str) -> list[PhaseRecord]:
        with self._connection() as db:
            self._require_session(db, session_id)
            rows = db.execute("SELECT * FROM phases WHERE session_id = ? ORDER BY seq", (session_id,)).fetchall()
        return [self._read(PhaseRecord, row) for row in rows]

    # -- events and frames -------------------------------------------------------------------------

    def add_event(self, event: SessionEvent) -> None:
        with self._connection() as db:
            self._insert_event(db, event)

    def _insert_event(self, db: sqlite3.Connection, event: SessionEvent) -> None:
        self._require_session(db, event.session_id)
        row = _row_of(event)
        db.execute(f"INSERT INTO events ({', '.join(row)}) VALUES ({', '.join('?' * len(row))})", tuple(row.values()))

    def events(self, session_id: str, kinds: Iterable[str] | None = None) -> list[SessionEvent]:
        """The session's events in the order they were added, optionally only those of some kinds."""
        query, params = "SELECT * FROM events WHERE session_id = ?", [session_id]
        if kinds is not None:
            kinds = [kinds] if isinstance(kinds, str) else list(kinds)
            query += f" AND kind IN ({', '.join('?' * len(kinds))})"
            params.extend(kinds)
        with self._connection() as db:
            self._require_session(db, session_id)
            rows = db.execute(query + " ORDER BY event_id", params).fetchall()
        return [self._read(SessionEvent, row) for row in rows]

    def frames_folder(self, session_id: str) -> Path:
        if not _SAFE_ID.fullmatch(session_id):
            raise SessionStoreError(
                f"session id {session_id!r} cannot name a frames folder: use letters, digits, '_', '-' and '.'"
            )
        return self.folder / FRAMES_DIR / session_id

    def save_frame(
        self,
        session_id: str,
        name: str,
        image_rgb: np.ndarray,
        robot_time_s: float | None,
        data: dict | None = None,
        *,
        phase: Phase | None = None,
    ) -> Path:
        """Keep a key frame as a JPEG and log a `frame` event whose data holds its path (relative to the folder)."""
        height, width = np.asarray(image_rgb).shape[:2]
        jpeg = encode_jpeg(image_rgb, JPEG_QUALITY)
        return self.save_jpeg(session_id, name, jpeg, (int(width), int(height)), robot_time_s, data, phase=phase)

    def save_jpeg(
        self,
        session_id: str,
        name: str,
        jpeg: bytes,
        size_px: tuple[int, int],
        robot_time_s: float | None,
        data: dict | None = None,
        *,
        phase: Phase | None = None,
    ) -> Path:
        """Keep a frame already coded as JPEG (the live feed's), as `save_frame` does."""
        if jpeg[:2] != JPEG_MAGIC:
            raise SessionStoreError("a frame to keep must be JPEG bytes")
        width, height = size_px
        folder = self.frames_folder(session_id)
        relative_dir = f"{FRAMES_DIR}/{session_id}"
        with self._connection(transaction=True) as db:
            self._require_session(db, session_id)
            count = db.execute(
                "UPDATE sessions SET frame_count = frame_count + 1, frames_dir = COALESCE(frames_dir, ?) "
                "WHERE id = ? RETURNING frame_count",
                (relative_dir, session_id),
            ).fetchone()[0]
            filename = f"{count:04d}_{_sanitise_name(name)}.jpg"
            path = folder / filename
            try:
                private_dir(folder)
                write_private(path, jpeg)
            except OSError as error:
                raise SessionStoreError(f"cannot write the frame {path}: {error}") from error
            event_data = {**jsonable(data or {}), "path": f"{relative_dir}/{filename}", "name": name}
            event_data.update(width=int(width), height=int(height))
            event = SessionEvent(
                session_id=session_id,
                wall_time_s=time.time(),
                robot_time_s=robot_time_s,
                kind="frame",
                phase=phase,
                data=event_data,
            )
            self._insert_event(db, event)
        return path

    # -- sessions cut off --------------------------------------------------------------------------

    def mark_interrupted(self) -> list[str]:
        """Mark `interrupted` every running session whose process (on this host) has ended; their ids.

        Sessions of another host cannot be checked and are left as they are. The session's end is its
        last recorded event or phase time; phases still open get that end time and no outcome.
        """
        marked = []
        with self._connection(transaction=True) as db:
            rows = db.execute(
                "SELECT id, started_wall_s, pid, hostname, process_token FROM sessions WHERE status = ?",
                (SessionStatus.RUNNING.value,),
            ).fetchall()
            for row in rows:
                if row["hostname"] != self._hostname or row["pid"] is None:
                    continue
                if _process_alive(row["pid"], row["process_token"]):
                    continue
                last = db.execute(
                    "SELECT MAX(t) FROM ("
                    " SELECT MAX(wall_time_s) AS t FROM events WHERE session_id = :id"
                    " UNION ALL SELECT MAX(MAX(started_wall_s), COALESCE(MAX(ended_wall_s), 0))"
                    " FROM phases WHERE session_id = :id)",
                    {"id": row["id"]},
                ).fetchone()[0]
                ended = max(last if last is not None else row["started_wall_s"], row["started_wall_s"])
                db.execute(
                    "UPDATE sessions SET status = ?, ended_wall_s = ?, message = ? WHERE id = ? AND status = ?",
                    (
                        SessionStatus.INTERRUPTED.value,
                        ended,
                        INTERRUPTED_MESSAGE,
                        row["id"],
                        SessionStatus.RUNNING.value,
                    ),
                )
                db.execute(
                    "UPDATE phases SET ended_wall_s = ? "
                    "WHERE session_id = ? AND outcome IS NULL AND ended_wall_s IS NULL",
                    (ended, row["id"]),
                )
                marked.append(row["id"])
        return marked

    # -- export ------------------------------------------------------------------------------------

    def export(self, session_id: str, out: Path) -> Path:
        """`session.json` (session, phases, events) and the frames, in a folder or, for `*.zip`, a zip.

        The layout mirrors the store's, so the frame paths in the events resolve from the export's root.
        """
        out = Path(out)
        session = self.get_session(session_id)
        document = {
            "format": EXPORT_FORMAT,
            "version": SCHEMA_VERSION,
            "session": jsonable(session.model_dump(mode="json")),
            "phases": [jsonable(p.model_dump(mode="json")) for p in self.phases(session_id)],
            "events": [jsonable(e.model_dump(mode="json")) for e in self.events(session_id)],
        }
        text = json.dumps(document, indent=2, allow_nan=False)
        frames_folder = self.frames_folder(session_id)
        frames = sorted(p for p in frames_folder.iterdir() if p.is_file()) if frames_folder.is_dir() else []
        relative = f"{FRAMES_DIR}/{session_id}"
        if out.exists() and not (out.is_dir() and not any(out.iterdir())):
            raise SessionStoreError(f"{out} already exists; export to a new path")
        try:
            if out.suffix.lower() == ".zip":
                out.parent.mkdir(parents=True, exist_ok=True)
                with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", delete=False) as temporary:
                    pass
                try:
                    with zipfile.ZipFile(temporary.name, "w", zipfile.ZIP_DEFLATED) as archive:
                        archive.writestr("session.json", text)
                        for frame in frames:  # JPEGs do not compress further
                            archive.write(frame, f"{relative}/{frame.name}", compress_type=zipfile.ZIP_STORED)
                    os.replace(temporary.name, out)
                finally:
                    Path(temporary.name).unlink(missing_ok=True)
            else:
                out.mkdir(parents=True, exist_ok=True)
                if frames:
                    (out / relative).mkdir(parents=True, exist_ok=True)
                for frame in frames:
                    shutil.copy2(frame, out / relative / frame.name)
                (out / "session.json").write_text(text)
        except OSError as error:
            raise SessionStoreError(f"cannot export session {session_id!r} to {out}: {error}") from error
        return out

    # -- lifetime ----------------------------------------------------------------------------------

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    def __enter__(self) -> SessionStore:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SessionStore({str(self.folder)!r})"
