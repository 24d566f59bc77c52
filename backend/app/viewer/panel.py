"""One browser's panel in the 3D view: its controls, its notifications, the robot it shows, and the login its
socket came with. Nothing here is shared with another browser's panel."""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.app.schemas import (
    BaseJogCommand,
    CameraFrameInfo,
    HandAction,
    HeadCommand,
    TargetPixelCommand,
)
from backend.app.viewer.layout import ERROR_REPEAT_S, HEAD_MOVE_S, JOG_HOLD_HZ, LOGIN_ENDED, SLIDER_STEP_RAD
from backend.app.viewer.pictures import fmt_point, phase_markdown
from backend.errors import PepperGraspError, ViewerCommandError
from backend.pepper import CAMERAS, HEAD_PITCH_LIMITS_RAD, HEAD_YAW_LIMITS_RAD
from backend.planner.records import RunMode
from backend.util.markup import Markdown, add_markdown, markdown, notify, set_markdown

if TYPE_CHECKING:
    from backend.app.viewer.scene import Viewer

log = logging.getLogger(__name__)


def _said(action: Callable[[], Any], message: str) -> Callable[[], str]:
    """The action, then a line for the operator's notification."""

    def run() -> str:
        action()
        return message

    return run


class _Panel:
    """One browser's controls, acting with the session its socket was let in with, and its notifications."""

    def __init__(self, viewer: Viewer, client: Any, session_token: str) -> None:
        import viser

        self.viewer = viewer
        self.client = client
        self.runtime = viewer.runtime
        self._last_error: tuple[str, float] = ("", 0.0)
        self._controls: list[Any] = []
        self._session = session_token  # fixed for the socket's life: nothing can change whose panel this is
        self.robot_id = viewer.own_robot  # the robot this browser shows: its own pick, no one else's
        self.ready = False  # the worker draws on it once it is built
        with viewer._panels_lock:
            viewer._panels[client.client_id] = self
        Icon = viser.Icon
        gui = client.gui
        self.who = add_markdown(gui, markdown(""))
        choices = viewer.robot_choices()
        self.robot = gui.add_dropdown("robot", choices, initial_value=self.robot_id, hint="The robot this view shows")
        self.robot.visible = len(choices) > 1
        self._offered = tuple(choices)
        self.robot.on_update(lambda _event: self._pick_robot())

        def button(label: str, need: str, action: Callable[[], Any], **kwargs: Any) -> Any:
            handle = gui.add_button(label, disabled=True, **kwargs)
            handle.on_click(lambda _event: self.run(label, need, action))
            self._controls.append(handle)
            return handle

        self.estop = button("E-STOP", "login", self._estop, color="red", icon=Icon.HAND_STOP)
        release = _said(self.runtime.safety.release_stop, "the robot may move again")
        button("release stop", "control", release, icon=Icon.LOCK_OPEN)
        button("take control", "login", self._take_control, icon=Icon.KEY)

        with gui.add_folder("Session"):
            self.phases = add_markdown(gui, phase_markdown(None))
            button("start step-through session", "control", self._start_step, icon=Icon.PLAYER_PLAY)
            button("run next phase", "control", lambda: self._ran(self.runtime.sessions.run_phase(None)))
            button("retry last phase", "control", self._retry, icon=Icon.REFRESH)
            approve = _said(lambda: self.runtime.sessions.approve(True), "the reach goes ahead")
            button("approve preview", "control", approve, color="green", icon=Icon.CHECK)
            button(
                "reject preview",
                "control",
                _said(lambda: self.runtime.sessions.approve(False), "rejected"),
                icon=Icon.X,
            )
            button("run autonomously", "control", self._autonomous, icon=Icon.PLAYER_TRACK_NEXT)
            button("pause", "control", _said(self.runtime.sessions.pause, "paused"), icon=Icon.PLAYER_PAUSE)
            button("resume", "control", _said(self.runtime.sessions.resume, "resumed"), icon=Icon.PLAYER_PLAY)

        with gui.add_folder("Target"):
            self.image = gui.add_image(np.zeros((24, 32, 3), dtype=np.uint8), label="camera (no frame yet)")
            self.pick_by_click = gui.add_checkbox(
                "pick by clicking the 3D view",
                False,
                disabled=True,
                hint="A click on a camera image or the table picks the target",
            )
            self._controls.append(self.pick_by_click)
            self.pick_camera = gui.add_dropdown("camera", CAMERAS, initial_value=self.runtime.camera or "top")
            self.pick_u = gui.add_number("u (px)", 160.0, min=0.0, max=4096.0, step=1.0)
            self.pick_v = gui.add_number("v (px)", 120.0, min=0.0, max=4096.0, step=1.0)
            button("pick pixel", "control", self._pick_pixel, icon=Icon.TARGET)

        with gui.add_folder("Teleop"):
            self.jog_speed = gui.add_slider("jog speed (m/s)", 0.05, 0.3, 0.01, 0.15)
            for label, (vx, vy, wz), icon in (
                ("forward", (1, 0, 0), Icon.ARROW_UP),
                ("back", (-1, 0, 0), Icon.ARROW_DOWN),
                ("left", (0, 1, 0), Icon.ARROW_LEFT),
                ("right", (0, -1, 0), Icon.ARROW_RIGHT),
                ("turn left", (0, 0, 1), Icon.ROTATE_2),
                ("turn right", (0, 0, -1), Icon.ROTATE_CLOCKWISE),
            ):
                handle = gui.add_button(label, disabled=True, icon=icon, hint="Hold to keep moving")
                handle.on_hold(self._jogger(label, vx, vy, wz), callback_hz=JOG_HOLD_HZ)
                self._controls.append(handle)
            state = viewer.own_state
            joints = state.joints_rad if state is not None else {}
            yaw_range = slider_range(HEAD_YAW_LIMITS_RAD, SLIDER_STEP_RAD)
            pitch_range = slider_range(HEAD_PITCH_LIMITS_RAD, SLIDER_STEP_RAD)
            self.head_yaw = gui.add_slider(
                "head yaw (rad)", *yaw_range, SLIDER_STEP_RAD, round(joints.get("HeadYaw", 0.0), 2)
            )
            self.head_pitch = gui.add_slider(
                "head pitch (rad)", *pitch_range, SLIDER_STEP_RAD, round(joints.get("HeadPitch", 0.0), 2)
            )
            for slider in (self.head_yaw, self.head_pitch):
                slider.disabled = True
                slider.on_update(lambda event: self._head(event))
                self._controls.append(slider)
            for side in ("right", "left"):
                for action in ("open", "close"):
                    button(f"{side} hand {action}", "control", self._hand(side, action), icon=Icon.HAND_GRAB)

        self._show_login()
        self.ready = True

    # -- authority -----------------------------------------------------------------------------

    def session_token(self) -> str:
        """The session this browser's socket was authenticated with at its upgrade."""
        return self._session

    def authorize(self, need: str) -> Any:
        """Asked again for every command: a logout or an expired login refuses it."""
        desk = self.viewer.desk
        return desk.who(self._session) if need == "login" else desk.require_control(self._session)

    def run(self, label: str, need: str, action: Callable[[], Any]) -> Any:
        """One command from this browser: checked with the control desk, then carried out; failures notified.
        While this browser shows another robot, only the e-stop acts (on both robots)."""
        try:
            self.authorize(need)
            shown = self.remote
            if shown is not None and action != self._estop:
                raise ViewerCommandError(
                    f"this view commands {self.viewer.own_robot} only: command {shown} from the pages (their "
                    f"robot picker), or pick {self.viewer.own_robot} here"
                )
            result = action()
        except (PepperGraspError, ValueError) as error:
            self.error(label, error)
            return None
        except Exception as error:  # a command's bug must reach the operator, not vanish in viser's pool
            log.exception("viewer command %s failed", label)
            self.error(label, error)
            return None
        if isinstance(result, str):
            self.notify(label, result, "blue", auto_close_s=4.0)
        return result

    def _show_login(self) -> None:
        operator = self.viewer.desk.peek(self._session)
        if operator is None:  # ended in the instant since the upgrade: the proxy closes this socket
            self._enable(False)
            set_markdown(self.who, markdown(LOGIN_ENDED))
            return
        self._show_who(operator)
        self._enable(True)

    def _show_who(self, operator: Any) -> None:
        holder = self.viewer.desk.controller()
        if holder is not None and holder.session_token == operator.session_token:
            text = markdown("Logged in as **{you}**; you control the robot.", you=operator.name)
        elif holder is None:
            text = markdown("Logged in as **{you}**; nobody controls the robot: take control.", you=operator.name)
        else:
            text = markdown(
                "Logged in as **{you}**; **{holder}** controls the robot.", you=operator.name, holder=holder.name
            )
        set_markdown(self.who, text)

    def _enable(self, enabled: bool) -> None:
        for handle in self._controls:
            handle.disabled = not enabled

    def notify(self, title: str, body: str, color: str, auto_close_s: float | None = 6.0) -> None:
        try:
            notify(self.client, title, body, color, auto_close_s)
        except Exception:  # the browser went away
            pass

    def error(self, label: str, error: Exception) -> None:
        text = f"{error}" or type(error).__name__
        now = time.monotonic()
        if self._last_error[0] == text and now - self._last_error[1] < ERROR_REPEAT_S:
            return
        self._last_error = (text, now)
        self.notify(f"{label}: refused", text, "red", auto_close_s=8.0)

    # -- what the panel shows -------------------------------------------------------------------

    def show_plan(self, text: Markdown) -> None:
        set_markdown(self.phases, text)

    def show_image(self, camera: str, picture: np.ndarray, info: CameraFrameInfo) -> None:
        self.image.image = picture
        self.image.label = f"{camera} camera, {info.width_px}x{info.height_px} (u right, v down)"

    # -- commands --------------------------------------------------------------------------------

    def _estop(self) -> str | None:
        """This app's robot always stops; the robot on show too, over the bus, when it is another one."""
        shown = self.remote
        try:
            latency = self.runtime.safety.estop()
        except PepperGraspError:
            if shown is not None:
                with contextlib.suppress(PepperGraspError):  # still stop it; the local failure is what to tell
                    self._stop_remote(shown)
            raise
        said = f"stopped in {latency * 1000:.0f} ms"
        if shown is None:
            return said
        try:
            self._stop_remote(shown)
        except PepperGraspError as error:  # this app's robot did stop: say so beside what failed
            text = f"{self.viewer.own_robot} {said}, but {shown} did not confirm its stop: {error}"
            self.notify("E-STOP", text, "red", auto_close_s=10.0)
            return None
        return f"{self.viewer.own_robot} {said}; {shown} stopped"

    def _stop_remote(self, robot_id: str) -> None:
        directory = self.viewer.directory
        if directory is None:
            raise ViewerCommandError(f"{robot_id} cannot be reached: this app joins no router")
        directory.command(robot_id, "estop", {}, None)

    # -- the robot on show ---------------------------------------------------------------------

    @property
    def remote(self) -> str | None:
        """The robot this browser shows when it is not this app's own."""
        return None if self.robot_id == self.viewer.own_robot else self.robot_id

    def _pick_robot(self) -> None:
        chosen = str(self.robot.value)
        current = self.robot_id
        if chosen == current:
            return
        try:
            self.authorize("login")
            self.viewer.show_robot(self.client.client_id, chosen)
        except (PepperGraspError, ValueError) as error:
            self.robot.value = current
            self.error("robot", error)
            return
        own = self.viewer.own_robot
        note = "its panel commands it" if chosen == own else f"watch only; the E-STOP stops it and {own}"
        self.notify("robot", f"this view shows {chosen} ({note})", "blue", auto_close_s=5.0)

    def offer_robots(self, choices: list[str]) -> None:
        if tuple(choices) == self._offered:
            return
        self._offered = tuple(choices)
        shown = self.robot_id
        self.robot.options = choices if shown in choices else [*choices, shown]
        self.robot.visible = len(choices) > 1

    def _take_control(self) -> str:
        operator = self.viewer.desk.take(self._session)
        self._show_who(operator)
        return f"{operator.name} controls the robot"

    def _start_step(self) -> str:
        session = self.runtime.sessions.start_session(RunMode.STEP)
        return f"session {session.id} started: run its phases one by one"

    def _ran(self, phase: Any) -> str:
        return f"running {phase.value}"

    def _retry(self) -> str:
        plan = self.runtime.sessions.plan()
        if not plan.phases:
            raise ViewerCommandError("no phase has run yet in this session")
        return self._ran(self.runtime.sessions.run_phase(plan.phases[-1].phase))

    def _autonomous(self) -> str:
        machine = self.runtime.machine
        if machine is None or machine.finished:
            session = self.runtime.sessions.start_session(RunMode.AUTONOMOUS)
            return f"session {session.id} runs by itself"
        self.runtime.sessions.continue_autonomously()
        return "the session goes on by itself"

    def _pick_pixel(self) -> str:
        command = TargetPixelCommand(camera=self.pick_camera.value, u_px=self.pick_u.value, v_px=self.pick_v.value)
        point = self.runtime.sessions.set_target_pixel(command.camera, (command.u_px, command.v_px))
        self.viewer.mark_pick(self.client.client_id, point)
        return f"{command.camera} pixel ({command.u_px:.0f}, {command.v_px:.0f}) → {fmt_point(point)} m (base frame)"

    def _jogger(self, label: str, vx: float, vy: float, wz: float) -> Callable[[Any], None]:
        def jog(_event: Any) -> None:
            speed = float(self.jog_speed.value)
            yaw_rate = speed / 0.3 * self.viewer.settings.app.max_jog_yaw_rate_rad_s

            def send() -> dict:
                command = BaseJogCommand(vx_mps=vx * speed, vy_mps=vy * speed, wz_rad_s=wz * yaw_rate)
                return self.runtime.teleop.jog(command.vx_mps, command.vy_mps, command.wz_rad_s)

            self.run(label, "control", send)

        return jog

    def _head(self, event: Any) -> None:
        if event.client is None:  # set from here, not by the operator
            return

        def send() -> dict:
            command = HeadCommand(yaw_rad=self.head_yaw.value, pitch_rad=self.head_pitch.value, duration_s=HEAD_MOVE_S)
            return self.runtime.teleop.head(command.yaw_rad, command.pitch_rad, command.duration_s)

        self.run("head", "control", send)

    def _hand(self, side: str, action: str) -> Callable[[], str]:
        def move() -> str:
            command = HandAction(side=side, action=action)  # type: ignore[arg-type]
            sent = self.runtime.teleop.hand(command.side, command.action)
            return f"{side} hand {action}: opening {sent['opening']:.2f}"

        return move


def slider_range(limits: tuple[float, float], step: float) -> tuple[float, float]:
    """A joint's limits rounded inwards to a slider's step: the slider never offers an angle outside them."""
    return round(math.ceil(limits[0] / step) * step, 6), round(math.floor(limits[1] / step) * step, 6)
