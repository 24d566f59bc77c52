"""The 3D view: a viser scene of the robot, its cameras, the target and the reach preview, with the
operator's controls beside it, served through the app's own port at /view/.

    viewer = start_viewer(app, runtime, settings)   # called by the server's lifespan
    viewer.describe()                                # {"viewer_port": ..., "path": "/view/"}
    viewer.close()                                   # stops the viewer's server; idempotent

What it shows, in the odometry frame (z up): Pepper's model posed from the state feed (joints and base
pose), both camera frustums placed by the camera's pose in the base frame with the latest image (the
planner's detection boxes and scores drawn on it, the target's box highlighted), the target and the
estimated object, the planned base path on the floor, the dense depth as a point cloud when the
camera's depth estimator makes one, and, while a reach preview waits for approval, a translucent second
Pepper in the preview's grasp posture. The panel lists the session's phases and their outcomes;
notifications tell of phase outcomes and robot faults.

Each browser's view is its own: its scene is drawn into its own viser client (`client_scene.py`), its panel
holds its own choice of robot (this app's, or another the router joins), its pick marker and its controls,
so one browser picking another robot changes nothing in any other. A robot's feeds are kept once
(`feeds.py`) and drawn into every scene that shows it. Text from elsewhere (plans, messages, names, labels)
reaches viser's markdown and notifications only through backend.util.markup, as text, never as markup.

Who may see and command it: the 3D view shows the robot's cameras and drives the robot, so both need
the app's login. Browsers reach it only through the app's proxy (backend.app.viewer_proxy), which serves
its page to a live login only and upgrades its websocket only for a live login from the app's own origin.
viser's own server listens on loopback, where any local process could reach it; a gate on it closes
every websocket that does not carry a one-time ticket minted by the proxy for that upgrade, before viser
sends it anything (no scene, no camera image, no panel). The ticket names the session the browser's socket
was authenticated with, and that session is the panel's only authority: nothing hands an operator's login
to another socket. Every command from a panel is checked with the control desk (the e-stop, as in the API,
needs a login only; everything else needs control), so a logout or an expired login stops them at once,
and the proxy closes the socket within a second of it.

The gate uses viser's websocket server's internals (its connect callbacks, which run before any message
is sent, and its live connections): `install_ticket_gate` checks they are there and fails closed with
ViewerGateError otherwise, and then the 3D view does not start (the app serves without it). The viser
versions it was tested with are bounded in pyproject.toml and checked at start (`TESTED_VISER`).

Picking a target: with "pick by clicking the 3D view" ticked, a click on a camera frustum's image
picks that pixel of that camera; a click elsewhere picks the point where the click's ray meets the
support plane (the current target's height, else 0.75 m). viser does not report where an image in
the GUI panel was clicked, so the panel's camera image has a u/v form beside it instead.
"""

from backend.app.viewer.client_scene import ClientScene
from backend.app.viewer.geometry import (
    base_pose_matrix,
    frustum_extent,
    pixel_on_frustum,
    ray_meets_height,
    vertical_fov,
    wxyz_of,
)
from backend.app.viewer.layout import FRUSTUM_SCALE, VIEW_PATH
from backend.app.viewer.pictures import annotate, phase_markdown
from backend.app.viewer.scene import Viewer, start_viewer
from backend.app.viewer.viser_gate import install_ticket_gate, start_viser_server, stop_viser_server
from backend.errors import ViewerGateError

__all__ = [
    "ClientScene",
    "FRUSTUM_SCALE",
    "VIEW_PATH",
    "Viewer",
    "ViewerGateError",
    "annotate",
    "base_pose_matrix",
    "frustum_extent",
    "install_ticket_gate",
    "phase_markdown",
    "pixel_on_frustum",
    "ray_meets_height",
    "start_viewer",
    "start_viser_server",
    "stop_viser_server",
    "vertical_fov",
    "wxyz_of",
]
