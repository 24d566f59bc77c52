/* Who controls (take control, release, take over) and the session's buttons: start, run next, retry,
 * pause, resume, switch modes, approve or reject the reach preview, release the stop; and what each of
 * the page's buttons may do now. */
import { ApiError, api } from "../api.js";
import { auth } from "../auth.js";
import { $, el, setEnabled, show } from "../dom.js";
import { toast } from "../toast.js";
import { enableTeleop } from "./teleop.js";
import { command, lastRecord, onClick, ui } from "./ui.js";

/** GET /api/control: who controls the robot. */
export async function loadControl() {
  renderControl(await api.call("control_status", { quiet: true }));
}

/** A ControlStatus: the control bar, whoami, and the buttons. */
export function renderControl(status) {
  if (!status) return;
  ui.control = status;
  auth.update(status);
  const mine = status.you_control;
  const other = !mine && status.controller;
  $("control-status").textContent = mine
    ? `You (${status.you}) control the robot`
    : other
      ? `${status.controller} controls the robot; you are watching`
      : "Nobody controls the robot";
  $("control-status").dataset.controller = status.controller || "";
  document.body.classList.toggle("in-control", mine);
  show("take-control", !mine && !other);
  show("take-over", Boolean(other));
  show("release-control", mine);
  updateButtons();
}

/** Enable what may be pressed now: by control, the robot's state (resting, stopped) and the session's. */
export function updateButtons() {
  const mine = Boolean(ui.control?.you_control);
  // Until the first state arrives the robot counts as awake: the server refuses what it cannot do anyway.
  const resting = ui.state ? !ui.state.awake : false;
  const stopped = Boolean(ui.state?.stopped);
  const p = ui.plan || {};
  const live = Boolean(p.session_id) && p.status === "running";
  const busy = Boolean(p.running_phase);
  const step = p.mode === "step";
  const auto = p.mode === "autonomous";
  const last = lastRecord();
  const moves = mine && !resting; // what would move the robot waits for a wake-up
  setEnabled("start-step", moves && !live);
  setEnabled("start-autonomous", moves && !live);
  setEnabled("run-next", moves && live && step && !busy && Boolean(p.next_phase));
  setEnabled("retry", moves && live && step && !busy && Boolean(last));
  setEnabled("pause", mine && live && auto);
  setEnabled("resume", moves && live && auto);
  setEnabled("session-step", mine && live && auto);
  setEnabled("session-autonomous", moves && live && step && !busy);
  setEnabled("approve", mine);
  setEnabled("reject", mine);
  for (const id of ["release", "camera-select"]) setEnabled(id, mine && !busy);
  for (const id of ["wake", "rest"]) setEnabled(id, mine && !busy && !stopped); // both move the whole body
  enableTeleop(moves, busy);
  $("run-next").textContent = p.next_phase && live ? `Run next phase (${p.next_phase})` : "Run next phase";
  $("retry").textContent = last && live ? `Retry ${last.phase}` : "Retry last phase";
}

/** A session's start: its mode, the class typed in "Fetch" and the text in "that says" (none: the server's
 * configured ones). */
function sessionRequest(mode) {
  const request = { mode };
  const label = $("target-label").value.trim();
  const text = $("target-text").value.trim();
  if (label) request.target_label = label;
  if (text) request.target_text = text;
  return request;
}

/** The detector's classes, offered as the "Fetch" field's completions. */
export async function loadTargetClasses() {
  try {
    const classes = await api.call("targets", { quiet: true });
    $("target-classes").replaceChildren(...classes.labels.map((label) => el("option", { value: label })));
    $("target-label").placeholder = classes.default;
  } catch (_) {
    // no completions: the field still takes a class, and the server names the ones there are
  }
}

/** Wire the control bar's and the session card's buttons, and the stop's release. */
export function wireButtons() {
  onClick("take-control", () => api.call("control", { takeover: false }), renderControl);
  onClick("release-control", () => api.call("release_control"), renderControl);
  $("take-over").addEventListener("click", () => {
    const holder = ui.control?.controller || "another operator";
    if (!window.confirm(`${holder} controls the robot. Take control away from them?`)) return;
    command($("take-over"), () => api.call("control", { takeover: true }), (reply) => {
      renderControl(reply);
      toast(`You took control over from ${holder}`, "warn");
    });
  });

  onClick("start-step", () => api.call("session", sessionRequest("step")), (s) =>
    toast(`Session ${s.id} started for ${s.target?.label ?? "its target"}: step through it with “Run next phase”`, "success"),
  );
  onClick("start-autonomous", () => api.call("session", sessionRequest("autonomous")), (s) =>
    toast(`Session ${s.id} started autonomously for ${s.target?.label ?? "its target"}`, "success"),
  );
  onClick("run-next", () => api.call("phase", {}), (r) => toast(`Running ${r.running}…`));
  onClick(
    "retry",
    () => {
      const last = lastRecord();
      if (!last) {
        toast("No phase has run yet", "warn");
        throw new ApiError(0, "no phase has run yet");
      }
      return api.call("phase", { phase: last.phase });
    },
    (r) => toast(`Running ${r.running} again…`),
  );
  onClick("pause", () => api.call("pause"), () => toast("Pausing after the current phase"));
  onClick("resume", () => api.call("resume"), () => toast("Resumed"));
  onClick("session-step", () => api.call("take_over"), () =>
    toast("Step-through: the run waits after the current phase"),
  );
  onClick("session-autonomous", () => api.call("autonomous"), () => toast("Continuing autonomously"));
  onClick("approve", () => api.call("approve", { approved: true }), () => toast("Reach approved", "success"));
  onClick("reject", () => api.call("approve", { approved: false }), () => toast("Reach rejected", "warn"));
  onClick("release", () => api.call("release"), () => toast("Stop released: the robot may move", "success"));
}
