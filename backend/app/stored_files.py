"""What the app hands out from disk: a session's records and key frames from the session store, and the
benchmark reports. Names from a URL are checked against strict patterns and resolved inside their folder."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.errors import NotFoundError
from backend.paths import cache_dir, file_inside
from backend.planner.records import PhaseRecord, SessionEvent, SessionRecord

# Names a URL may give for a stored file: no separators, no leading dot, at most one dot (the suffix).
SESSION_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,99}")
FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,150}\.[a-z0-9]{1,8}")
REPORT_TYPES = {".html": "text/html", ".png": "image/png", ".json": "application/json"}


@dataclass(frozen=True)
class FileReply:
    """A reply that is a file's bytes, not JSON."""

    content: bytes
    media_type: str
    no_store: bool = False  # a live picture: no cache keeps it


def reports_dir() -> Path:
    """Where `bench ... --report` pages are looked for: $PEPPER_GRASP_CACHE/reports."""
    return cache_dir("reports")


def _store_of(store: Any | None) -> Any:
    if store is None:
        raise NotFoundError("this app keeps no session store")
    return store


def sessions(store: Any | None, limit: int) -> list[SessionRecord]:
    return [] if store is None else store.list_sessions(limit=limit)


def session_detail(store: Any | None, session_id: str) -> tuple[SessionRecord, list[PhaseRecord]]:
    store = _store_of(store)
    try:
        return store.get_session(session_id), store.phases(session_id)
    except KeyError as error:
        raise NotFoundError(str(error.args[0] if error.args else error)) from None


def session_events(store: Any | None, session_id: str, kind: str | None) -> list[SessionEvent]:
    store = _store_of(store)
    try:
        store.get_session(session_id)
        return store.events(session_id, [kind] if kind else None)
    except KeyError as error:
        raise NotFoundError(str(error.args[0] if error.args else error)) from None


def session_frame(store: Any | None, session_id: str, name: str) -> FileReply:
    if store is None or not SESSION_ID.fullmatch(session_id) or not FILE_NAME.fullmatch(name):
        raise NotFoundError("no such frame")
    path = file_inside(store.folder / "frames", session_id, name)
    if path is None or path.suffix != ".jpg":
        raise NotFoundError("no such frame")
    return FileReply(path.read_bytes(), "image/jpeg")


def reports() -> list[dict]:
    """Benchmark and perception reports (HTML and PNG) kept in the reports folder."""
    folder = reports_dir()
    found = (file_inside(folder, p.name) for p in sorted(folder.glob("*")) if FILE_NAME.fullmatch(p.name))
    return [
        {"name": p.name, "size_bytes": p.stat().st_size, "modified_s": p.stat().st_mtime}
        for p in found
        if p is not None and p.suffix in REPORT_TYPES
    ]


def report(name: str) -> FileReply:
    path = file_inside(reports_dir(), name) if FILE_NAME.fullmatch(name) else None
    if path is None or path.suffix not in REPORT_TYPES:
        raise NotFoundError("no such report")
    return FileReply(path.read_bytes(), REPORT_TYPES[path.suffix])
