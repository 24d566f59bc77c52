"""The grasp phase machine (search, approach, refine, reach, grasp, verify, lift) and its records."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "FailureCause": "backend.planner.records",
    "GraspMachine": "backend.planner.machine",
    "LookRecord": "backend.planner.records",
    "Phase": "backend.planner.records",
    "PhaseRecord": "backend.planner.records",
    "ReachPreview": "backend.planner.records",
    "RunMode": "backend.planner.records",
    "SessionEvent": "backend.planner.records",
    "SessionRecord": "backend.planner.records",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
