/* The robot's state: the state line, the fault, stop and rest banners, Wake up and Rest. */
import { api } from "../api.js";
import { $, show } from "../dom.js";
import { degrees, fixed, seconds } from "../format.js";
import { isStreaming } from "../stream.js";
import { toast } from "../toast.js";
import { updateButtons } from "./buttons.js";
import { syncHead } from "./teleop.js";
import { onClick, ui } from "./ui.js";

/** GET /api/state (unless the stream pushes it); a robot that does not answer shows as a fault. */
export async function loadState() {
  if (isStreaming()) return;
  let s;
  try {
    s = await api.call("state", { quiet: true });
  } catch (error) {
    if (error.status === 401) return;
    $("fault").textContent = `The robot is not answering: ${error.detail}`;
    show("fault", true);
    return;
  }
  renderState(s);
}

/** A RobotStateMessage: the state line, the fault, stop and rest banners, the head sliders, the buttons. */
export function renderState(s) {
  ui.state = s;
  const odo = s.base_odometry || {};
  const motion = s.stopped ? "STOPPED" : s.base_moving ? "base moving" : s.joints_moving ? "joints moving" : "still";
  const parts = [
    `robot time ${seconds(s.time_s)}`,
    `base x ${fixed(odo.x_m)} m, y ${fixed(odo.y_m)} m, θ ${degrees(odo.theta_rad)}`,
    motion,
    `camera ${s.camera || "–"}`,
  ];
  if (!s.awake) parts.push("RESTING (motors off)");
  const line = $("status");
  line.textContent = parts.join(" · ");
  line.dataset.stopped = String(s.stopped);
  line.dataset.awake = String(s.awake);
  line.dataset.moving = String(s.base_moving || s.joints_moving);
  const fault = s.fault || (s.connected === false ? "the robot link is down" : null);
  $("fault").textContent = fault ? `Robot fault: ${fault}` : "";
  show("fault", Boolean(fault));
  show("stopped-banner", s.stopped);
  document.body.classList.toggle("robot-stopped", s.stopped);
  show("resting-banner", !s.awake);
  show("rest", s.awake);
  document.body.classList.toggle("robot-resting", !s.awake);
  const select = $("camera-select");
  if (s.camera && document.activeElement !== select) select.value = s.camera;
  syncHead(s);
  updateButtons(); // resting or stopped changes what may be pressed
}

/** A fault the stream pushes between states. */
export function showFault(data) {
  if (!data.fault) return;
  $("fault").textContent = `Robot fault: ${data.fault}`;
  show("fault", true);
}

/** Wake up (the robot stands up) and Rest (motors off). */
export function wireRobot() {
  onClick("wake", () => api.call("wake"), (state) => {
    renderState(state);
    toast("The robot is awake and standing", "success");
  });
  onClick("rest", () => api.call("rest"), (state) => {
    renderState(state);
    toast("The robot rests: motors off until you wake it up");
  });
}
