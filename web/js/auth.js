/* The login: an httpOnly cookie that POST /api/login sets, so no script here ever holds a session token;
 * whether this browser is logged in is what GET /api/control says (the control state: who controls, who
 * you are, whether you do). The top bar's whoami, log-out and e-stop show while logged in. */
import { api, onLoginLost } from "./api.js";
import { $, show } from "./dom.js";
import { robots } from "./robots.js";
import { toast } from "./toast.js";

export const auth = {
  me: null, // the last ControlStatus: {controller, you, you_control}
  generation: 0, // changes at each login and logout: pollers of an older one stop
  onReady: () => {},
  onLost: () => {},

  /** Wire the login form, log-out and the robot login; show the panel if this browser is logged in. */
  async start(onReady, onLost = () => {}) {
    this.onReady = onReady;
    this.onLost = onLost;
    onLoginLost((detail) => this.lost(detail));
    $("login-form").addEventListener("submit", (event) => {
      event.preventDefault();
      this.login();
    });
    $("logout").addEventListener("click", () => this.logout());
    const robotLogin = $("robot-login");
    if (robotLogin) {
      robotLogin.addEventListener("submit", async (event) => {
        event.preventDefault();
        try {
          await robots.login($("robot-token").value);
          $("robot-token").value = "";
        } catch (_) {
          // the toast says why
        }
      });
    }
    const remembered = localStorage.getItem("pepper-grasp.name");
    if (remembered) $("login-name").value = remembered;
    try {
      await robots.load();
      this.enter(await api.call("control_status", { quiet: true, local: true }));
    } catch (error) {
      this.showLogin(error.status === 401 ? "" : error.detail);
    }
  },

  async login() {
    const button = $("login-button");
    const token = $("login-token").value;
    const name = $("login-name").value.trim() || "operator";
    $("login-error").textContent = "";
    button.disabled = true;
    try {
      await api.post("/api/login", { token, name }, { quiet: true });
      localStorage.setItem("pepper-grasp.name", name);
      $("login-token").value = "";
      await robots.load();
      this.enter(await api.call("control_status", { quiet: true, local: true }));
      toast(`Logged in as ${name}`, "success");
    } catch (error) {
      $("login-error").textContent = error.detail;
    } finally {
      button.disabled = false;
    }
  },

  enter(status) {
    this.generation += 1;
    this.update(status);
    show("login", false);
    show("panel", true);
    show("estop", true);
    show("logout", true);
    document.body.classList.add("logged-in");
    this.onReady(this.generation);
  },

  /** A new control status: kept, and shown in the top bar's whoami. */
  update(status) {
    this.me = status;
    const who = $("whoami");
    if (who) who.textContent = status ? `${status.you || "?"}${status.you_control ? " · in control" : " · watching"}` : "";
  },

  async logout() {
    try {
      await api.post("/api/logout", {}, { quiet: true });
    } catch (_) {
      // already gone (expired, or the app restarted): the login form is what remains either way
    }
    this.generation += 1;
    const wasIn = this.me !== null;
    this.me = null;
    if (wasIn) this.onLost();
    this.showLogin("Logged out.");
  },

  showLogin(message) {
    show("panel", false);
    show("estop", false);
    show("logout", false);
    show("login", true);
    document.body.classList.remove("logged-in");
    $("login-error").textContent = message || "";
    if ($("whoami")) $("whoami").textContent = "";
    $("login-token").focus();
  },

  lost(detail) {
    // A poll of a login that has already ended (logged out here) must not overwrite what the form says.
    if (this.me === null) return;
    this.generation += 1;
    this.me = null;
    this.onLost();
    this.showLogin(`Your login ended: ${detail}. (Idle too long, logged out elsewhere, or the app restarted.) Log in again.`);
  },
};

/** Run fn every periodMs (never two at once) while this login lasts. */
export function poll(generation, periodMs, fn) {
  const tick = async () => {
    if (generation !== auth.generation) return;
    const started = performance.now();
    try {
      await fn();
    } catch (_) {
      // shown by the API helper, or handled by fn
    }
    if (generation !== auth.generation) return;
    setTimeout(tick, Math.max(0, periodMs - (performance.now() - started)));
  };
  tick();
}
