/* The control page's shared state, and its one way of running a command from a button. */
import { $ } from "../dom.js";

export const ui = {
  control: null, // the last ControlStatus
  plan: null, // the last PlanInfo
  state: null, // the last RobotStateMessage
  map: null, // the last MapSnapshot
  mapHits: [], // where the map drew each object
  frame: null, // CameraFrameInfo of the image shown
  frameUrl: null,
  click: null, // the operator's last click on the image
  config: { maxSpeed: 0.3, maxYaw: 0.8 },
  planSeen: false,
  sessionId: null,
  sessionStatus: null,
  outcomes: new Set(),
  headTouched: false,
};

let refresh = async () => {};

/** What runs after every command (the page's entry sets it: reload the plan and the control status). */
export function afterCommands(fn) {
  refresh = fn;
}

/** Run one command from a button: busy while it runs, errors shown by the API helper. */
export async function command(button, call, onDone) {
  if (button) button.setAttribute("aria-busy", "true");
  try {
    const reply = await call();
    if (onDone) onDone(reply);
    return reply;
  } catch (_) {
    return null;
  } finally {
    if (button) button.removeAttribute("aria-busy");
    refresh();
  }
}

/** The button with this id runs `call` when clicked, then `onDone` with its reply. */
export function onClick(id, call, onDone) {
  const button = $(id);
  button.addEventListener("click", () => command(button, call, onDone));
}

/** The session's last phase record, or null. */
export function lastRecord() {
  const phases = ui.plan?.phases || [];
  return phases.length ? phases[phases.length - 1] : null;
}
