"""The simulated Pepper: a pybullet world behind the robot port, scenarios, ground truth."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "GroundTruth": "robot_adapters.sim.session",
    "ScenarioSpec": "robot_adapters.sim.scenario",
    "SimRobotAdapter": "robot_adapters.sim.adapter",
    "SimSession": "robot_adapters.sim.session",
    "generate_world": "robot_adapters.sim.scenario",
    "load_scenario": "robot_adapters.sim.scenario",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
