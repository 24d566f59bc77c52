"""Procedural, deterministic textured meshes of tabletop objects for the simulated room.

The pybullet camera (TinyRenderer and the EGL renderer) renders these at 320x240 and a detector trained on
real photographs (an SSD on OpenImages) must recognise them, so the shapes follow real products (bottle
body, shoulder, neck, cap; cups and mugs with an inside; books and boxes with printed faces) and the
textures carry the cues a detector keys on.

Conventions: metres, z up, the object's origin at the centre of its base on the table, so every mesh spans
z from 0 to its height.

`profiles` outlines the round objects, `triangles` turns outlines and boxes into meshes, `textures` paints
them, `obj_files` writes and loads the file sets, `objects` ties the three together per kind of object and
`preview` renders them all. The public names of those modules are importable from here.
"""

from backend.util.lazy import lazy_exports

_EXPORTS = {
    "BOTTLE_SHAPES": "robot_adapters.sim.meshes.profiles",
    "BOTTLE_DEFAULT_SIZES_M": "robot_adapters.sim.meshes.profiles",
    "BOTTLE_HEIGHT_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "BOTTLE_DIAMETER_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "CAP_HEIGHT_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "NECK_RADIUS_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "CAP_OVERHANG_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "CAP_BEVEL_M": "robot_adapters.sim.meshes.profiles",
    "VESSEL_SIZE_RANGE_M": "robot_adapters.sim.meshes.profiles",
    "ARC_STEP_DEG": "robot_adapters.sim.meshes.profiles",
    "LatheProfile": "robot_adapters.sim.meshes.profiles",
    "lathe_volume_m3": "robot_adapters.sim.meshes.profiles",
    "lathe_centroid_z_m": "robot_adapters.sim.meshes.profiles",
    "bottle_profile": "robot_adapters.sim.meshes.profiles",
    "cup_profile": "robot_adapters.sim.meshes.profiles",
    "mug_profile": "robot_adapters.sim.meshes.profiles",
    "vase_profile": "robot_adapters.sim.meshes.profiles",
    "BOX_SIZE_RANGE_M": "robot_adapters.sim.meshes.triangles",
    "DEFAULT_SEGMENTS": "robot_adapters.sim.meshes.triangles",
    "SEGMENTS_RANGE": "robot_adapters.sim.meshes.triangles",
    "CREASE_ANGLE_DEG": "robot_adapters.sim.meshes.triangles",
    "BOX_FACE_UV_REGIONS": "robot_adapters.sim.meshes.triangles",
    "TriangleMesh": "robot_adapters.sim.meshes.triangles",
    "lathe_mesh": "robot_adapters.sim.meshes.triangles",
    "mug_handle_mesh": "robot_adapters.sim.meshes.triangles",
    "box_mesh": "robot_adapters.sim.meshes.triangles",
    "LABEL_FRONT_U": "robot_adapters.sim.meshes.textures",
    "BOTTLE_TEXTURE_SIZE_PX": "robot_adapters.sim.meshes.textures",
    "BOX_TEXTURE_SIZE_PX": "robot_adapters.sim.meshes.textures",
    "DEFAULT_BOTTLE_PART_V": "robot_adapters.sim.meshes.textures",
    "bottle_texture": "robot_adapters.sim.meshes.textures",
    "plain_texture": "robot_adapters.sim.meshes.textures",
    "wood_texture": "robot_adapters.sim.meshes.textures",
    "floor_texture": "robot_adapters.sim.meshes.textures",
    "book_texture": "robot_adapters.sim.meshes.textures",
    "box_texture": "robot_adapters.sim.meshes.textures",
    "MESH_FORMAT_VERSION": "robot_adapters.sim.meshes.obj_files",
    "write_mesh_obj": "robot_adapters.sim.meshes.obj_files",
    "write_lathe_obj": "robot_adapters.sim.meshes.obj_files",
    "write_box_obj": "robot_adapters.sim.meshes.obj_files",
    "load_textured_body": "robot_adapters.sim.meshes.obj_files",
    "write_bottle": "robot_adapters.sim.meshes.objects",
    "write_can": "robot_adapters.sim.meshes.objects",
    "DISTRACTOR_KINDS": "robot_adapters.sim.meshes.objects",
    "BOX_DEPTH_PER_WIDTH": "robot_adapters.sim.meshes.objects",
    "BOOK_DEPTH_PER_WIDTH": "robot_adapters.sim.meshes.objects",
    "write_distractor": "robot_adapters.sim.meshes.objects",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
