"""Pure geometry: rigid transforms, the pinhole camera, viewing rays, pixel + depth <-> base point."""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "PinholeCamera": "backend.geometry.camera",
    "Ray": "backend.geometry.rays",
    "apply": "backend.geometry.transforms",
    "base_to_image_px": "backend.geometry.mapping",
    "camera_to_image_px": "backend.geometry.mapping",
    "image_point_at_range": "backend.geometry.mapping",
    "image_ray": "backend.geometry.mapping",
    "image_to_camera_px": "backend.geometry.mapping",
    "intersect_plane": "backend.geometry.rays",
    "invert": "backend.geometry.transforms",
    "make_transform": "backend.geometry.transforms",
    "planar_transform": "backend.geometry.transforms",
    "triangulate": "backend.geometry.rays",
    "wrap_angle": "backend.geometry.transforms",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
