/* The e-stop, on every page: the top bar's E-STOP button and the Escape key, for anyone logged in. */
import { api } from "./api.js";
import { auth } from "./auth.js";
import { $ } from "./dom.js";
import { fixed } from "./format.js";
import { toast } from "./toast.js";

const hooks = [];

/** Run `hook` first at each e-stop (the control page stops a held jog without sending its zero). */
export function onEstop(hook) {
  hooks.push(hook);
}

/** Stop the robot now. */
export async function estop() {
  for (const hook of hooks) hook();
  try {
    const reply = await api.call("estop");
    toast(`Stopped (${fixed(reply.latency_s * 1000, 0)} ms). Release the stop before moving again.`, "warn");
  } catch (_) {
    // the toast says why
  }
}

/** The button and the Escape key. */
export function wireEstop() {
  $("estop").addEventListener("click", estop);
  document.addEventListener("keydown", (event) => {
    if (event.key === "Escape" && auth.me !== null && !event.repeat) {
      event.preventDefault();
      estop();
    }
  });
}
