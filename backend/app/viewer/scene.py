"""The 3D view: viser's server, its gate and proxy, and the worker that keeps every browser's scene in step
with the robot that browser shows.

Each browser (viser client) has its own panel (`panel.py`), its own scene (`client_scene.py`) and its own
choice of robot: this app's, or another the router joins. Robots are fed once (`feeds.py`): the runtime's
feed hands this app's over, the bus's keys give the others', and the worker draws each change
into the scenes of the browsers showing that robot."""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.app.live.feed import Fault, Topic
from backend.app.live.runtime import AppRuntime
from backend.app.logins.control import ControlDesk
from backend.app.schemas import PlanInfo, TargetPixelCommand
from backend.app.viewer.client_scene import ClientScene, SceneAssets
from backend.app.viewer.feeds import TOPICS, RobotFeed
from backend.app.viewer.geometry import base_pose_matrix
from backend.app.viewer.layout import PLAN_REFRESH_S, REMOTE_POLL_S, VIEW_PATH
from backend.app.viewer.panel import _Panel
from backend.app.viewer.pictures import fmt_point
from backend.app.viewer.viser_gate import install_ticket_gate, start_viser_server, stop_viser_server
from backend.app.viewer_proxy import TicketBook, ViewerProxy
from backend.config import Settings
from backend.errors import ViewerCommandError, ViewerGateError
from backend.geometry.transforms import apply, invert
from backend.planner.records import PhaseRecord, SessionRecord, SessionStatus

log = logging.getLogger(__name__)


class Viewer:
    def __init__(self, app: Any, runtime: AppRuntime, settings: Settings, directory: Any | None = None) -> None:
        self.app = app
        self.runtime = runtime
        self.settings = settings
        # The robots the router joins (backend/fleet/directory.py), when this app joins one: a browser can show
        # one of them instead of this app's own, watch-only but for the e-stop.
        self.directory = directory
        self._closed = False
        self._close_lock = threading.Lock()
        self.tickets = TicketBook()
        self._sessions: dict[int, str] = {}  # viser's client id -> the session its socket was let in with
        self._panels: dict[int, _Panel] = {}
        self._panels_lock = threading.Lock()  # also guards _sessions, which the gate fills from viser's loop
        # The worker's own: only its thread reads or changes these.
        self._scenes: dict[int, ClientScene] = {}
        self._own = RobotFeed(settings.app.robot_id)
        self._remote: dict[str, RobotFeed] = {}  # the other robots some browser shows
        self._notified: set[tuple] = set()
        # Handed to the worker, under _cond.
        self._cond = threading.Condition()
        self._pending: dict[Topic, Any] = {}  # this app's feeds: only the newest of each counts
        self._notes: deque[tuple[Callable[[Any], None], Any]] = deque(maxlen=100)  # (how to tell, what)
        self._picks: list[tuple[int, list[float]]] = []  # (client id, the point it picked, base frame)
        self._woken = False  # a browser picked a robot: draw it now
        self.server = start_viser_server(settings.app.viewer_port)
        try:
            install_ticket_gate(self.server, self._admit, self._forget)
            self.server.gui.set_panel_label("pepper-grasp")
            scene = self.server.scene  # what every browser sees alike: the up axis, the camera, the floor
            scene.set_up_direction("+z")
            self.server.initial_camera.position = (-1.6, -1.8, 1.9)
            self.server.initial_camera.look_at = (0.6, 0.0, 0.6)
            scene.add_grid("/floor", width=8.0, height=8.0, plane="xy", cell_size=0.25, section_size=1.0)
            self.assets = SceneAssets.load(settings.camera)
            self.server.on_client_connect(self._on_connect)
            self.server.on_client_disconnect(self._on_disconnect)
            scene.on_click()(self._on_scene_click)
            self._unsubscribe = runtime.feed.subscribe_each(self._feed_handlers())
            self._pending[Topic.PLAN] = runtime.sessions.plan()
            self._pending[Topic.MAP] = runtime.sessions.world_map()
            self._worker = threading.Thread(target=self._work, name="viewer", daemon=True)
            self._worker.start()
            self.proxy = ViewerProxy(
                self.server.get_port(),
                self.tickets,
                VIEW_PATH,
                max_message_bytes=settings.app.max_websocket_message_bytes,
            )
            self.proxy.install(app)
        except BaseException:
            stop_viser_server(self.server)
            raise

    # -- the extra's interface ---------------------------------------------------------------

    @property
    def port(self) -> int:
        return self.server.get_port()

    def describe(self) -> dict:
        return {"viewer_port": self.port, "path": VIEW_PATH}

    def close(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._unsubscribe()
        with self._cond:
            self._cond.notify_all()
        self._worker.join(timeout=3.0)
        try:
            self.proxy.uninstall(self.app)
        finally:
            stop_viser_server(self.server)

    def scene_of(self, client_id: int) -> ClientScene | None:
        """The scene a connected browser is drawn, once the worker has built it."""
        return self._scenes.get(client_id)

    # -- feeds: the runtime's feed hands over, the worker draws ---------------------------

    def _feed_handlers(self) -> dict[Topic, Callable[[Any], None]]:
        """The drawn topics' newest for the worker; phase and session outcomes and faults, told to every browser."""
        notes = {Topic.PHASE: self._notify_phase, Topic.SESSION: self._notify_session, Topic.FAULT: self._notify_fault}
        return {
            **{topic: functools.partial(self._keep, topic) for topic in TOPICS},
            **{topic: functools.partial(self._note, notify) for topic, notify in notes.items()},
        }

    def _keep(self, topic: Topic, message: Any) -> None:
        """The newest of one of the drawn TOPICS, for the worker to draw."""
        with self._cond:
            self._pending[topic] = message
            self._cond.notify()

    def _note(self, notify: Callable[[Any], None], message: Any) -> None:
        with self._cond:
            self._notes.append((notify, message))
            self._cond.notify()

    def _wake(self) -> None:
        with self._cond:
            self._woken = True
            self._cond.notify()

    def _work(self) -> None:
        next_refresh = 0.0
        while True:
            with self._cond:
                if not (self._closed or self._pending or self._notes or self._picks or self._woken):
                    self._cond.wait(timeout=REMOTE_POLL_S if self._remote else PLAN_REFRESH_S)
                if self._closed:
                    return
                pending, self._pending = self._pending, {}
                notes = list(self._notes)
                self._notes.clear()
                picks, self._picks = self._picks, []
                self._woken = False
            if time.monotonic() > next_refresh:
                next_refresh = time.monotonic() + PLAN_REFRESH_S
                self._guard(self._refresh_robot_choices)
                if Topic.PLAN not in pending and self.runtime.machine is not None:
                    pending[Topic.PLAN] = self._guarded_plan()  # the machine does not publish every change
            self._guard(self._draw, pending)
            for client_id, point in picks:
                scene = self._scenes.get(client_id)
                if scene is not None:
                    self._guard(scene.mark_pick, point)
            for notify, message in notes:
                self._guard(notify, message)

    def _draw(self, pending: dict[Topic, Any]) -> None:
        """This app's new feeds and the other robots' newest, into the scenes of the browsers that show them."""
        panels = {p.client.client_id: p for p in self._panel_list()}
        for client_id in [c for c in self._scenes if c not in panels]:
            del self._scenes[client_id]  # gone: nothing of its scene needs removing
        changed = {self._own.robot_id: [t for t in TOPICS if t in pending and self._own.update(t, pending[t])]}
        wanted = {p.robot_id for p in panels.values()} - {self._own.robot_id}
        self._remote = {r: self._remote.get(r) or RobotFeed(r) for r in wanted}
        for robot_id, feed in self._remote.items():
            changed[robot_id] = feed.pull(self.directory) if self.directory is not None else []
        for client_id, panel in panels.items():
            feed = self._feed(panel.robot_id)
            scene = self._scenes.get(client_id)
            if scene is None:
                try:
                    scene = self._scenes[client_id] = ClientScene(panel.client, self.assets, self._map_clicked)
                except Exception:  # the browser left while its scene was being built
                    log.debug("3D view: a scene could not be built", exc_info=True)
                    continue
            if scene.robot_id != feed.robot_id:
                self._guard(self._show_whole, scene, panel, feed)
            else:
                self._guard(self._show_changes, scene, panel, feed, changed.get(feed.robot_id, []))

    def _show_whole(self, scene: ClientScene, panel: _Panel, feed: RobotFeed) -> None:
        scene.show_feed(feed)
        panel.show_plan(feed.phase_list())
        picture = feed.latest_picture()
        if picture is not None:
            panel.show_image(picture.info.camera, picture.image, picture.info)

    def _show_changes(self, scene: ClientScene, panel: _Panel, feed: RobotFeed, topics: list[Topic]) -> None:
        for topic in topics:
            scene.show(topic, feed)
        if Topic.PLAN in topics:
            panel.show_plan(feed.phase_list())
            if feed.preview_began:
                text = "The translucent arm shows the grasp posture: approve or reject."
                panel.notify("Reach preview", text, "yellow")
        picture = feed.latest_picture() if Topic.FRAME in topics else None
        if picture is not None:
            panel.show_image(picture.info.camera, picture.image, picture.info)

    def _feed(self, robot_id: str) -> RobotFeed:
        return self._remote.get(robot_id) or self._own

    # -- robots: this app's and the others the router joins ---------------------------------------

    @property
    def own_robot(self) -> str:
        return self.settings.app.robot_id

    def robot_choices(self) -> list[str]:
        """This app's robot first, then the others the router joins."""
        others = [r.robot_id for r in self.directory.robots()] if self.directory is not None else []
        return [self.own_robot, *(r for r in others if r != self.own_robot)]

    def show_robot(self, client_id: int, robot_id: str) -> None:
        """Draw `robot_id` (this app's own, or one the router joins) in one browser's view only."""
        if robot_id not in self.robot_choices():
            raise ViewerCommandError(f"no robot {robot_id!r} here or on the router")
        panel = self.panel(client_id)
        if panel is None:
            raise ViewerCommandError("this view has closed")
        panel.robot_id = robot_id
        self._wake()

    def _refresh_robot_choices(self) -> None:
        choices = self.robot_choices()
        for panel in self.panels():
            panel.offer_robots(choices)

    def panels(self) -> list[_Panel]:
        with self._panels_lock:
            return [p for p in self._panels.values() if p.ready]

    def _guarded_plan(self) -> PlanInfo | None:
        try:
            return self.runtime.sessions.plan()
        except Exception:  # the robot is not answering: the fault says so
            return None

    def _guard(self, call: Callable[..., None], *args: Any) -> None:
        try:
            call(*args)
        except Exception:  # drawing must not stop the view
            log.exception("viewer: %s failed", getattr(call, "__name__", call))

    # -- notifications about this app's robot, to every browser ----------------------------------------

    def _notify_fault(self, fault: Fault) -> None:
        if fault.message is None:
            self._broadcast("Robot answering again", "The state feed is back.", "green")
        else:
            self._broadcast("Robot fault", str(fault.message), "red")

    def _notify_phase(self, message: PhaseRecord) -> None:
        key = ("phase", message.session_id, message.seq)
        if message.outcome is None or key in self._notified:
            return
        self._notified.add(key)
        body = message.outcome.value
        if message.cause is not None:
            body += f" ({message.cause.value})"
        if message.message:
            body += f": {message.message}"
        color = {"succeeded": "green", "failed": "red"}.get(message.outcome.value, "gray")
        self._broadcast(f"{message.phase.value} {message.outcome.value}", body, color)

    def _notify_session(self, message: SessionRecord) -> None:
        key = ("session", message.id, message.status.value)
        if message.status == SessionStatus.RUNNING or key in self._notified:
            return
        self._notified.add(key)
        body = message.message or message.status.value
        if message.cause is not None:
            body = f"{message.cause.value}: {body}"
        color = "green" if message.status == SessionStatus.SUCCEEDED else "red"
        self._broadcast(f"Session {message.status.value}", body, color)

    def _broadcast(self, title: str, body: str, color: str) -> None:
        for panel in self._panel_list():
            panel.notify(title, body, color)

    # -- clients ---------------------------------------------------------------------------------

    def _panel_list(self) -> list[_Panel]:
        connected = self.server.get_clients()  # a browser that has just gone may still have its panel
        with self._panels_lock:
            return [p for client_id, p in self._panels.items() if client_id in connected and p.ready]

    def panel(self, client_id: int) -> _Panel | None:
        with self._panels_lock:
            panel = self._panels.get(client_id)
        return panel if panel is not None and panel.ready else None

    def _admit(self, client_id: int, ticket: str | None) -> bool:
        """The gate's question, in viser's loop: a ticket minted by the proxy, unused, for a live login."""
        session_token = self.tickets.redeem(ticket)
        if session_token is None or self.desk.peek(session_token) is None:
            return False
        with self._panels_lock:
            self._sessions[client_id] = session_token
        return True

    def _forget(self, client_id: int) -> None:
        with self._panels_lock:
            self._sessions.pop(client_id, None)

    def session_of(self, client_id: int) -> str | None:
        """The session a connected browser's socket was let in with (its panel's authority)."""
        with self._panels_lock:
            return self._sessions.get(client_id)

    def _on_connect(self, client: Any) -> None:
        session_token = self.session_of(client.client_id)
        if session_token is None:  # closed at the gate: a message it sent first must not build a panel
            return
        _Panel(self, client, session_token)
        self._wake()  # its scene is built and drawn by the worker

    async def _on_disconnect(self, client: Any) -> None:  # in viser's loop: it runs even while viser stops
        with self._panels_lock:
            self._panels.pop(client.client_id, None)

    @property
    def desk(self) -> ControlDesk:
        return self.app.state.desk

    @property
    def own_state(self) -> Any:
        """This app's robot's newest state the view has (None before the first)."""
        return self._own.state

    # -- picking -----------------------------------------------------------------------------------

    def _on_scene_click(self, event: Any) -> None:
        panel = self.panel(event.client_id)
        if panel is None or not panel.pick_by_click.value:
            return
        origin = np.asarray(event.ray_origin, dtype=float)
        direction = np.asarray(event.ray_direction, dtype=float)
        panel.run("pick target", "control", lambda: self.pick_from_ray(event.client_id, origin, direction))

    def _map_clicked(self, client_id: int, object_id: int) -> None:
        panel = self.panel(client_id)
        if panel is not None:
            panel.run("pick target", "control", lambda: self.pick_mapped(client_id, object_id))

    def pick_mapped(self, client_id: int, object_id: int) -> str:
        """Make a mapped object the target."""
        result = self.runtime.sessions.set_target_mapped(object_id)
        self.mark_pick(client_id, result)
        return f"mapped object #{object_id} → {fmt_point(result)} m (base frame)"

    def pick_from_ray(self, client_id: int, origin: np.ndarray, direction: np.ndarray) -> str:
        """Pick the target under a browser's click: a camera image's pixel, else the support plane's point."""
        scene = self.scene_of(client_id)
        if scene is None or (hit := scene.hit(origin, direction)) is None:
            raise ViewerCommandError("the click's ray meets neither a camera image nor the support plane")
        what, where, height = hit
        if what == "plane":
            point_base = apply(invert(base_pose_matrix(scene.state)), where)
            result = self.runtime.sessions.set_target_point(tuple(float(v) for v in point_base))
            label = f"point on the {height:.2f} m plane"
        else:
            command = TargetPixelCommand(camera=what, u_px=where[0], v_px=where[1])
            result = self.runtime.sessions.set_target_pixel(command.camera, (command.u_px, command.v_px))
            label = f"{what} camera pixel ({where[0]:.0f}, {where[1]:.0f})"
        self.mark_pick(client_id, result)
        return f"{label} → {fmt_point(result)} m (base frame)"

    def mark_pick(self, client_id: int, point_base: list[float]) -> None:
        """Mark the pick in that browser's scene, and draw the plan it changed."""
        with self._cond:
            self._picks.append((client_id, point_base))
        self._keep(Topic.PLAN, self.runtime.sessions.plan())


def start_viewer(app: Any, runtime: AppRuntime, settings: Settings, directory: Any | None = None) -> Viewer | None:
    """The 3D view (with the other robots of `directory`, when the app joins routers), or None (logged as an
    error) when viser's server cannot be gated: an ungated viewer would show the robot to, and take commands
    from, anything on this machine."""
    try:
        return Viewer(app, runtime, settings, directory)
    except ViewerGateError as error:
        log.error("the 3D view is not served: %s", error)
        return None
