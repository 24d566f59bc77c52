"""A real Pepper through libqi: NAOqi 2.5 (tcp://IP:9559) or 2.9 (tcps://IP:9503 and a password)."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "NaoqiRobotAdapter": "robot_adapters.naoqi.adapter",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
