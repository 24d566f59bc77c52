"""Robot backends behind one port (`RobotAdapter`), built by `open_robot`."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "BasePose": "robot_adapters.interface",
    "CameraFrame": "robot_adapters.interface",
    "OpenedRobot": "robot_adapters.factory",
    "RobotAdapter": "robot_adapters.interface",
    "RobotSpec": "robot_adapters.factory",
    "RobotState": "robot_adapters.interface",
    "open_robot": "robot_adapters.factory",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
