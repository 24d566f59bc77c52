"""What the 3D view draws and how: paths, sizes, colours and rates."""

from __future__ import annotations

VIEW_PATH = "/view/"

FRUSTUM_SCALE = 0.08
DEFAULT_SUPPORT_HEIGHT_M = 0.75
OBJECT_RADIUS_M = 0.035  # the estimated object: a bottle-sized cylinder about the target
OBJECT_HEIGHT_M = 0.20
GHOST_RGBA = (0.35, 0.65, 1.0, 0.35)
PATH_RGB = (40, 200, 120)
# The preview's balance: the CoM on the floor (green with its margin, red without) and the margin's triangle.
COM_BALANCED_RGB = (40, 200, 120)
COM_UNBALANCED_RGB = (230, 40, 40)
SUPPORT_RGB = (250, 200, 40)
COM_MARK_RADIUS_M = 0.015
PATH_HEIGHT_M = 0.01  # just above the floor grid
PATH_THICKNESS_M = 0.02
CLOUD_POINT_M = 0.012
# The world map: objects as cylinders (the target red, others blue) in a translucent 2-sigma sphere, the
# target's surface as a slab over the extent seen on it, obstacles as posts.
MAP_TARGET_RGB = (230, 40, 40)
MAP_OBJECT_RGB = (60, 120, 230)
MAP_SURFACE_RGB = (200, 170, 120)
MAP_OBSTACLE_RGB = (90, 90, 90)
MAP_SURFACE_THICKNESS_M = 0.02
MAP_OBSTACLE_HEIGHT_M = 0.3  # an obstacle point is drawn as a post of points this tall
MAP_OBSTACLE_POST_POINTS = 6
MAP_OBSTACLE_POINT_M = 0.03
JOG_HOLD_HZ = 5.0  # a held jog button renews the jog this often; the runtime's deadman ends it after release
HEAD_MOVE_S = 0.4
SLIDER_STEP_RAD = 0.01  # the head sliders' step
PLAN_REFRESH_S = 1.0  # while a session exists, the plan is re-read this often
REMOTE_POLL_S = 1.0 / 15  # another robot's newest state and frame, from the bus, this often
STILL_JOINT_RAD = 1e-4  # a state this close to the one drawn last is not drawn again
STILL_BASE_M = 1e-4
ERROR_REPEAT_S = 2.0  # the same error is not notified again this soon (held buttons repeat)
LOGIN_ENDED = "_This view's login has ended: log in again on the app page, then reload this view._"
TESTED_VISER = "1.1."  # the versions whose websocket internals the ticket gate was tested against
GATE_REFUSAL = "a ticket from the app's proxy is needed"
