"""`pepper-grasp sessions list|show|export`: recorded grasp sessions from the command line."""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from collections.abc import Collection, Sequence
from pathlib import Path

from backend.errors import PepperGraspError
from backend.planner.records import PhaseRecord, SessionRecord, SessionStatus, jsonable
from backend.sessions.store import DB_NAME, SessionStore


def add_sessions_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `sessions` with its actions to the top-level COMMAND sub-parsers; dispatch to `run_sessions`."""
    store = argparse.ArgumentParser(add_help=False)
    store.add_argument("--store", metavar="DIR", help="session store folder (default: the cache's sessions folder)")

    sessions = subparsers.add_parser("sessions", help="recorded grasp sessions: list, show, export")
    actions = sessions.add_subparsers(dest="sessions_action", required=True, metavar="ACTION")

    listing = actions.add_parser("list", parents=[store], help="sessions, newest first")
    listing.add_argument("--limit", type=int, default=50, metavar="N", help="at most N sessions (default 50)")
    listing.add_argument("--status", choices=[s.value for s in SessionStatus], help="only sessions of this status")
    listing.add_argument("--json", action="store_true", help="print one JSON array")

    show = actions.add_parser("show", parents=[store], help="one session with its phases and event counts")
    show.add_argument("id", metavar="ID")
    show.add_argument("--json", action="store_true", help="print one JSON object (session, phases, events)")

    export = actions.add_parser(
        "export",
        parents=[store],
        help="write session.json and the frames to a folder or zip, or an MCAP file (OUT.mcap) for Foxglove",
    )
    export.add_argument("id", metavar="ID")
    export.add_argument("out", metavar="OUT", help="a new folder, a file ending in .zip, or one ending in .mcap")
    return sessions


def run_sessions(args: argparse.Namespace) -> int:
    """Run a parsed `sessions` command; errors end with their message on stderr and exit code 2."""
    try:
        if args.store is not None and not (Path(args.store) / DB_NAME).is_file():
            print(f"pepper-grasp: no session store in {args.store} (no {DB_NAME})", file=sys.stderr)
            return 2
        if getattr(args, "limit", 1) < 1:
            print("pepper-grasp: --limit must be at least 1", file=sys.stderr)
            return 2
        with SessionStore(Path(args.store) if args.store is not None else None) as store:
            if args.sessions_action == "list":
                return _list(store, args)
            if args.sessions_action == "show":
                return _show(store, args)
            out = Path(args.out)
            if out.suffix.lower() == ".mcap":  # for Foxglove
                from backend.foxglove.mcap_export import export_mcap

                counts = export_mcap(store, args.id, out)
                print(f"wrote {out}: " + ", ".join(f"{topic} {n}" for topic, n in sorted(counts.items())))
                return 0
            path = store.export(args.id, out)
            print(f"wrote {path}")
            return 0
    except (PepperGraspError, OSError) as error:
        print(f"pepper-grasp: {error}", file=sys.stderr)
        return 2


def _dump(value: object) -> str:
    return json.dumps(jsonable(value), allow_nan=False)


def _list(store: SessionStore, args: argparse.Namespace) -> int:
    sessions = store.list_sessions(limit=args.limit, status=args.status)
    if args.json:
        print(_dump([s.model_dump(mode="json") for s in sessions]))
        return 0
    if not sessions:
        print("no sessions" + (f" with status {args.status}" if args.status else ""))
        return 0
    headers = ("ID", "STARTED", "STATUS", "CAUSE", "MODE", "ROBOT", "SCENARIO", "ROBOT TIME", "MESSAGE")
    rows = [
        (
            s.id,
            _when(s.started_wall_s),
            s.status.value,
            _or_dash(s.cause),
            s.mode.value,
            s.robot,
            _scenario(s),
            _seconds(s.robot_time_s),
            _one_line(s.message),
        )
        for s in sessions
    ]
    print(_table(headers, rows))
    return 0


def _show(store: SessionStore, args: argparse.Namespace) -> int:
    session = store.get_session(args.id)
    phases = store.phases(args.id)
    events = store.events(args.id)
    if args.json:
        document = {
            "session": session.model_dump(mode="json"),
            "phases": [p.model_dump(mode="json") for p in phases],
            "events": [e.model_dump(mode="json") for e in events],
        }
        print(_dump(document))
        return 0
    status = session.status.value + (f" ({session.cause.value})" if session.cause else "")
    fields = [
        ("session", session.id),
        ("status", status),
        ("message", _one_line(session.message) or "-"),
        ("mode", session.mode.value),
        ("robot", session.robot),
        ("scenario", _scenario(session)),
        ("started", _when(session.started_wall_s)),
        ("ended", _when(session.ended_wall_s)),
        ("robot time", _seconds(session.robot_time_s)),
        ("frames", session.frames_dir or "-"),
        ("parameters", _dump(session.parameters) if session.parameters else "-"),
    ]
    width = max(len(name) for name, _ in fields)
    for name, value in fields:
        print(f"{name:<{width}}  {value}")
    print()
    if phases:
        headers = ("SEQ", "PHASE", "ATTEMPT", "OUTCOME", "CAUSE", "DURATION", "MESSAGE")
        print(_table(headers, [_phase_row(p) for p in phases], right={0, 2, 5}))
    else:
        print("no phases")
    print()
    counts = collections.Counter(e.kind for e in events)
    listed = ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()))
    print(f"events: {len(events)}" + (f" ({listed})" if listed else ""))
    return 0


def _phase_row(phase: PhaseRecord) -> tuple[str, ...]:
    duration = None if phase.ended_robot_s is None else phase.ended_robot_s - phase.started_robot_s
    return (
        str(phase.seq),
        phase.phase.value,
        str(phase.attempt),
        phase.outcome.value if phase.outcome else ("running" if phase.ended_wall_s is None else "-"),
        _or_dash(phase.cause),
        _seconds(duration),
        _one_line(phase.message),
    )


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Collection[int] = ()) -> str:
    """A plain table: columns padded to their widest cell, numbers (columns in `right`) right-aligned."""
    widths = [max(len(str(cell)) for cell in column) for column in zip(headers, *rows, strict=True)]
    lines = []
    for row in (headers, *rows):
        cells = [
            str(cell).rjust(width) if index in right else str(cell).ljust(width)
            for index, (cell, width) in enumerate(zip(row, widths, strict=True))
        ]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def _when(wall_s: float | None) -> str:
    if wall_s is None:
        return "-"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(wall_s))


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} s"


def _or_dash(value: object) -> str:
    return "-" if value is None else str(getattr(value, "value", value))


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _scenario(session: SessionRecord) -> str:
    if session.scenario is None and session.seed is None and session.trial is None:
        return "-"
    parts = [session.scenario or "built-in"]
    if session.seed is not None:
        parts.append(f"seed {session.seed}")
    if session.trial is not None:
        parts.append(f"trial {session.trial}")
    return " ".join(parts)
