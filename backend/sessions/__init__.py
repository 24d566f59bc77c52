"""Every grasp session in SQLite (WAL), with its phases, events and key frames."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "SessionStore": "backend.sessions.store",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
