"""The operator's app: runtime, REST API, control desk, the front door, the zenoh state bus, the 3D view."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "AppRuntime": "backend.app.runtime",
    "ControlDesk": "backend.app.control",
    "RequestGuard": "backend.app.guard",
    "StateBus": "backend.app.bus",
    "create_app": "backend.app.server",
    "serve": "backend.app.server",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
