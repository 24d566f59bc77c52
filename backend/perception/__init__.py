"""Perception chosen by configuration: detectors, confirmed looks, depth estimators, the table edge."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "DepthEstimate": "backend.perception.depth",
    "DepthEstimator": "backend.perception.depth",
    "Detection": "backend.perception.detection",
    "Detector": "backend.perception.detection",
    "Observation": "backend.perception.depth",
    "TargetLook": "backend.perception.look",
    "TargetTrack": "backend.perception.tracking",
    "build_depth": "backend.perception.factory",
    "build_detector": "backend.perception.factory",
    "build_look": "backend.perception.factory",
    "find_support_edge": "backend.perception.support_edge",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
