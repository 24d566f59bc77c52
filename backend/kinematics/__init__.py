"""Pepper's kinematics: forward kinematics of any frame, camera poses, whole-body IK on placo."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "FullOrientation": "backend.kinematics.ik_problem",
    "IkRequest": "backend.kinematics.ik_problem",
    "IkResult": "backend.kinematics.ik_problem",
    "Kinematics": "backend.kinematics.ik",
    "RobotModel": "backend.kinematics.urdf_model",
    "SIDE_GRASP": "backend.kinematics.ik_problem",
    "T_base_camera": "backend.kinematics.cameras",
    "load_urdf": "backend.kinematics.urdf_model",
    "preliminary_posture": "backend.kinematics.ik_problem",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
