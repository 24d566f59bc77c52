/* Teleop: hold-to-jog the base, the head sliders, the hand open and close. */
import { api } from "../api.js";
import { $, setEnabled } from "../dom.js";
import { onEstop } from "../estop.js";
import { isNumber } from "../format.js";
import { toast } from "../toast.js";
import { command, onClick, ui } from "./ui.js";

// -- head ---------------------------------------------------------------------------------------

function showHead() {
  $("head-yaw-value").textContent = Number($("head-yaw").value).toFixed(2);
  $("head-pitch-value").textContent = Number($("head-pitch").value).toFixed(2);
}

function sendHead() {
  ui.headTouched = true;
  return command(null, () =>
    api.call("head", {
      yaw_rad: Number($("head-yaw").value),
      pitch_rad: Number($("head-pitch").value),
      duration_s: 0.6,
    }),
  );
}

/** The head sliders follow the robot's head until the operator moves one. */
export function syncHead(state) {
  if (ui.headTouched || !state.joints_rad) return;
  if (isNumber(state.joints_rad.HeadYaw)) $("head-yaw").value = state.joints_rad.HeadYaw;
  if (isNumber(state.joints_rad.HeadPitch)) $("head-pitch").value = state.joints_rad.HeadPitch;
  showHead();
}

// -- jog: renewed every 200 ms while held; the server's deadman stops a jog nobody renews ---------

const JOG_PERIOD_MS = 200;
const jog = { timer: null, button: null, body: null, pending: null };

function speedFraction() {
  return Number($("jog-speed").value) / 100;
}

function jogBody(button) {
  const f = speedFraction();
  const part = (name) => Number(button.dataset[name] || 0) * f;
  return {
    vx_mps: part("vx") * ui.config.maxSpeed,
    vy_mps: part("vy") * ui.config.maxSpeed,
    wz_rad_s: part("wz") * ui.config.maxYaw,
  };
}

function sendJog() {
  if (jog.pending || !jog.body) return; // one at a time: a slow reply skips a beat, never piles up
  jog.pending = api
    .call("jog", jog.body, { quiet: true })
    .catch((error) => {
      if (jog.body) {
        stopJog(false);
        if (error.status !== 401) toast(error.detail, "error");
      }
    })
    .finally(() => {
      jog.pending = null;
    });
}

function startJog(button) {
  if (button.disabled) return;
  stopJog(false);
  jog.button = button;
  jog.body = jogBody(button);
  button.classList.add("active");
  sendJog();
  jog.timer = setInterval(sendJog, JOG_PERIOD_MS);
}

/** Let go of the jog held, if any; `sendStop` sends a zero jog after any still in flight. */
export function stopJog(sendStop = true) {
  if (!jog.button) return;
  clearInterval(jog.timer);
  jog.button.classList.remove("active");
  jog.timer = null;
  jog.button = null;
  jog.body = null;
  if (sendStop) {
    const zero = { vx_mps: 0, vy_mps: 0, wz_rad_s: 0 };
    // after any jog still in flight, so the stop is the last word
    Promise.resolve(jog.pending).finally(() => api.call("jog", zero, { quiet: true }).catch(() => {}));
  }
}

function wireJogPad() {
  $("jog-speed").addEventListener("input", () => {
    $("jog-speed-value").textContent = `${$("jog-speed").value} %`;
    if (jog.button) jog.body = jogBody(jog.button);
  });
  for (const button of document.querySelectorAll("#jog-pad .jog")) {
    button.addEventListener("pointerdown", (event) => {
      if (event.pointerType === "mouse" && event.button !== 0) return;
      event.preventDefault();
      startJog(button);
    });
    for (const name of ["pointerup", "pointerleave", "pointercancel", "blur"]) {
      button.addEventListener(name, () => {
        if (jog.button === button) stopJog();
      });
    }
    button.addEventListener("contextmenu", (event) => event.preventDefault());
    button.addEventListener("keydown", (event) => {
      if ((event.key === " " || event.key === "Enter") && !event.repeat) {
        event.preventDefault();
        startJog(button);
      }
    });
    button.addEventListener("keyup", (event) => {
      if (event.key === " " || event.key === "Enter") stopJog();
    });
  }
  window.addEventListener("blur", () => stopJog());
  document.addEventListener("visibilitychange", () => {
    if (document.hidden) stopJog();
  });
  onEstop(() => stopJog(false));
}

// -- the whole panel --------------------------------------------------------------------------------

/** Wire the jog pad, the head sliders and the hand buttons. */
export function wireTeleop() {
  wireJogPad();
  for (const id of ["head-yaw", "head-pitch"]) {
    $(id).addEventListener("input", () => {
      ui.headTouched = true;
      showHead();
    });
    $(id).addEventListener("change", sendHead);
  }
  $("head-center").addEventListener("click", () => {
    $("head-yaw").value = 0;
    $("head-pitch").value = 0;
    showHead();
    sendHead();
  });
  onClick("hand-open", () => api.call("hand", { side: $("hand-side").value, action: "open" }));
  onClick("hand-close", () => api.call("hand", { side: $("hand-side").value, action: "close" }));
}

/** What may be pressed: `moves` (in control of an awake robot), `busy` (a phase runs). */
export function enableTeleop(moves, busy) {
  for (const id of ["hand-open", "hand-close", "hand-side", "head-yaw", "head-pitch", "head-center"]) {
    setEnabled(id, moves && !busy);
  }
  for (const button of document.querySelectorAll("#jog-pad .jog")) button.disabled = !moves || busy;
  if (jog.button && jog.button.disabled) stopJog();
}

/** The jog speeds the app allows (GET /api/config); the defaults stay if it cannot be read. */
export async function loadConfig() {
  try {
    const config = await api.call("config", { quiet: true });
    ui.config = {
      maxSpeed: config.app?.max_jog_speed_mps ?? ui.config.maxSpeed,
      maxYaw: config.app?.max_jog_yaw_rate_rad_s ?? ui.config.maxYaw,
    };
  } catch (_) {
    // the defaults stay; the server clamps jogs anyway
  }
}
