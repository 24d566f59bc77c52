/* pepper-grasp operator pages.
 *
 * One script for every page: the shared part (API calls that show the server's `detail` on error,
 * the login state, toasts, the e-stop) and each page's own code, picked by <body data-page="...">.
 * The login lives in an httpOnly cookie that POST /api/login sets, so this script never holds a
 * session token: it asks GET /api/control whether the browser is logged in.
 *
 * API paths are written as literal templates ("/api/sessions/{id}") and filled by apiPath(), so the
 * page tests can match every call against the app's OpenAPI schema.
 */
"use strict";

(() => {
  const PHASES = ["search", "approach", "refine", "reach", "grasp", "verify", "lift"];

  // -- DOM helpers ------------------------------------------------------------------------------

  const $ = (id) => document.getElementById(id);

  /** A link or image address made by this script: a path on the app, or a blob of this page. Data (a
   * session id, a robot's reply) goes into one only through apiPath() or encodeURIComponent(), so an
   * address with any other scheme (`javascript:`, `data:`) or another host is a bug, refused. */
  function ownUrl(value) {
    if (new URL(String(value), document.baseURI).origin === location.origin) return String(value); // blob: too
    throw new Error(`not an address of this app: ${value}`);
  }

  /** An element with attributes (`class`, `text`, `dataset`, event handlers `on<event>`) and children.
   * Data goes in as text (textContent, text nodes), never as markup; handlers are functions only. */
  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs)) {
      if (value === undefined || value === null || value === false) continue;
      if (key === "class") node.className = value;
      else if (key === "text") node.textContent = value;
      else if (key === "dataset") Object.assign(node.dataset, value);
      else if (key.toLowerCase().startsWith("on")) {
        if (typeof value !== "function") throw new Error(`${key}: a handler must be a function`);
        node.addEventListener(key.slice(2), value);
      } else if (key === "href" || key === "src") node.setAttribute(key, ownUrl(value));
      else node.setAttribute(key, value === true ? "" : String(value));
    }
    for (const child of children.flat()) {
      if (child === undefined || child === null || child === false) continue;
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function setEnabled(id, enabled) {
    const node = $(id);
    if (node) node.disabled = !enabled;
  }

  function show(id, visible) {
    const node = $(id);
    if (node) node.hidden = !visible;
  }

  function badge(text, kind) {
    return el("span", { class: `badge ${kind || text || ""}`, text: text || "–" });
  }

  // -- formatting ---------------------------------------------------------------------------------

  const isNumber = (v) => typeof v === "number" && Number.isFinite(v);
  const fixed = (v, digits = 2) => (isNumber(v) ? v.toFixed(digits) : "–");
  const seconds = (v, digits = 1) => (isNumber(v) ? `${v.toFixed(digits)} s` : "–");
  const degrees = (rad) => (isNumber(rad) ? `${((rad * 180) / Math.PI).toFixed(0)}°` : "–");
  const wallTime = (s) => (isNumber(s) ? new Date(s * 1000).toLocaleString() : "–");
  const vector = (v, digits = 2) => (Array.isArray(v) ? `(${v.map((x) => fixed(x, digits)).join(", ")})` : "–");

  function bytes(n) {
    if (!isNumber(n)) return "–";
    if (n < 1024) return `${n} B`;
    if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
    return `${(n / 1024 / 1024).toFixed(1)} MiB`;
  }

  // -- toasts -----------------------------------------------------------------------------------------

  const MAX_TOASTS = 5;

  /** A short notice at the corner; kind: info, success, warn, error. Click to dismiss. */
  function toast(message, kind = "info", ms = kind === "error" ? 8000 : 4000) {
    const box = $("toasts");
    if (!box) return;
    const node = el("div", { class: `toast ${kind}`, role: kind === "error" ? "alert" : "status", text: message });
    node.addEventListener("click", () => node.remove());
    box.append(node);
    while (box.children.length > MAX_TOASTS) box.firstElementChild.remove();
    setTimeout(() => node.remove(), ms);
  }

  // -- the API ------------------------------------------------------------------------------------------

  class ApiError extends Error {
    constructor(status, detail) {
      super(detail);
      this.status = status;
      this.detail = detail;
    }
  }

  /** "/api/sessions/{id}" with {id: "x"} -> "/api/sessions/x" (each value URL-encoded). */
  function apiPath(template, params = {}) {
    return template.replace(/\{(\w+)\}/g, (_, key) => {
      if (params[key] === undefined || params[key] === null) throw new Error(`${template}: no value for {${key}}`);
      return encodeURIComponent(params[key]);
    });
  }

  async function errorDetail(response) {
    try {
      const body = await response.clone().json();
      if (typeof body.detail === "string") return body.detail;
      if (Array.isArray(body.detail)) return body.detail.map((d) => d.msg || JSON.stringify(d)).join("; ");
      if (body.detail !== undefined) return JSON.stringify(body.detail);
    } catch (_) {
      // not JSON: the text, or the status alone
    }
    const text = (await response.text().catch(() => "")).trim();
    return text && text.length < 300 ? text : `${response.status} ${response.statusText || "error"}`;
  }

  /**
   * Call the API. options: params (for the path template), query, body, quiet (no toast on error),
   * raw (the Response itself). Throws ApiError; a 401 takes the page back to the login form.
   */
  async function request(method, template, options = {}) {
    const { query, body, quiet = false, raw = false } = options;
    let { params } = options;
    if (robots.remote && !options.local && robotScoped(method, template)) {
      // Another robot, through this app's bus: the same API under /api/robots/{robot}/.
      params = { ...params, robot: robots.remote };
      template = template.replace(/^\/api\//, "/api/robots/{robot}/");
    }
    let url = apiPath(template, params);
    if (query) {
      const search = new URLSearchParams();
      for (const [key, value] of Object.entries(query)) if (value !== undefined && value !== null) search.set(key, value);
      const text = search.toString();
      if (text) url += `?${text}`;
    }
    const init = { method, credentials: "same-origin", cache: "no-store", headers: { Accept: "application/json" } };
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    let response;
    try {
      response = await fetch(url, init);
    } catch (error) {
      const failure = new ApiError(0, `the app is not answering (${error.message})`);
      if (!quiet) toast(failure.detail, "error");
      throw failure;
    }
    if (!response.ok) {
      const failure = new ApiError(response.status, await errorDetail(response));
      if (response.status === 401) auth.lost(failure.detail);
      else if (!quiet) toast(failure.detail, "error");
      throw failure;
    }
    if (raw) return response;
    const type = response.headers.get("Content-Type") || "";
    return type.includes("json") ? response.json() : response.text();
  }

  const api = {
    get: (template, options) => request("GET", template, options),
    post: (template, body = {}, options = {}) => request("POST", template, { ...options, body }),
    delete: (template, options) => request("DELETE", template, options),
  };

  // -- the robot picker: one robot at a time, this app's own or another the router joins -----------------

  const ROBOT_PATHS = /^\/api\/(state|camera|camera\/latest\.jpg|map|plan|control|estop(\/release)?|teleop\/\w+|phases\/run|session\/[\w-]+|preview|target\/\w+|robot\/\w+)$/;

  /** Whether a call is about the robot (then it goes to the picked one); GET /api/sessions lists this app's. */
  function robotScoped(method, template) {
    return ROBOT_PATHS.test(template) || (template === "/api/sessions" && method === "POST");
  }

  const robots = {
    remote: null, // the picked robot's id when it is not this app's own
    list: [],

    /** GET /api/robots; the picker shows when there is more than one robot, or none of this app's own. */
    async load() {
      let reply;
      try {
        reply = await api.get("/api/robots", { quiet: true, local: true });
      } catch (_) {
        return; // an app that joins no router: its own robot only
      }
      this.list = reply.robots;
      const saved = localStorage.getItem("pepper-grasp.robot");
      const known = (id) => reply.robots.some((r) => r.robot_id === id);
      let chosen = saved && known(saved) ? saved : reply.local || (reply.robots[0] && reply.robots[0].robot_id);
      this.remote = chosen && chosen !== reply.local ? chosen : null;
      const picker = $("robot-picker");
      if (!picker) return;
      picker.replaceChildren(
        ...reply.robots.map((r) =>
          el("option", { value: r.robot_id, text: `${r.robot_id}${r.local ? " (here)" : ""}${r.reachable ? "" : " · unreachable"}` }),
        ),
      );
      picker.value = chosen || "";
      show("robot-picker", reply.robots.length > 1 || !reply.local);
      picker.onchange = () => {
        localStorage.setItem("pepper-grasp.robot", picker.value);
        location.reload(); // every poller, the stream and the panels start over for the robot picked
      };
      show("robot-login", Boolean(this.remote));
    },

    /** Log in to the picked robot with its own control token (its session token stays in this app). */
    async login(token) {
      const name = $("login-name").value.trim() || localStorage.getItem("pepper-grasp.name") || "operator";
      await api.post("/api/robots/{robot}/login", { token, name }, { params: { robot: this.remote }, local: true });
      toast(`Logged in to ${this.remote}`, "success");
    },
  };

  /** Run fn every periodMs (never two at once) while this login lasts. */
  function poll(generation, periodMs, fn) {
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

  // -- login -------------------------------------------------------------------------------------------

  const auth = {
    me: null, // the last ControlStatus: {controller, you, you_control}
    generation: 0, // changes at each login and logout: pollers of an older one stop
    onReady: () => {},
    onLost: () => {},

    async start(onReady, onLost = () => {}) {
      this.onReady = onReady;
      this.onLost = onLost;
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
        this.enter(await api.get("/api/control", { quiet: true, local: true }));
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
        await api.post("/api/login", { token, name }, { quiet: true, local: true });
        localStorage.setItem("pepper-grasp.name", name);
        $("login-token").value = "";
        await robots.load();
        this.enter(await api.get("/api/control", { quiet: true, local: true }));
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

    update(status) {
      this.me = status;
      const who = $("whoami");
      if (who) who.textContent = status ? `${status.you || "?"}${status.you_control ? " · in control" : " · watching"}` : "";
    },

    async logout() {
      try {
        await api.post("/api/logout", {}, { quiet: true, local: true });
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

  // -- the e-stop (every page) --------------------------------------------------------------------------

  const estopHooks = [];

  async function estop() {
    for (const hook of estopHooks) hook();
    try {
      const reply = await api.post("/api/estop");
      toast(`Stopped (${fixed(reply.latency_s * 1000, 0)} ms). Release the stop before moving again.`, "warn");
    } catch (_) {
      // the toast says why
    }
  }

  function wireEstop() {
    $("estop").addEventListener("click", estop);
    document.addEventListener("keydown", (event) => {
      if (event.key === "Escape" && auth.me !== null && !event.repeat) {
        event.preventDefault();
        estop();
      }
    });
  }

  // == the control page ==================================================================================

  // == the world map, top down (the control page's panel and the replay's) ================================

  const MAP_PX_PER_M = 60;

  /** Draw a MapSnapshot with `view` ({x_m, y_m, theta_rad} in the odometry frame) at the canvas centre,
   * its heading up; `robot` draws the robot there. Returns where each object was drawn (canvas pixels). */
  function drawWorldMap(canvas, map, view, robot) {
    const g = canvas.getContext("2d");
    const c = Math.cos(-view.theta_rad), s = Math.sin(-view.theta_rad);
    const pixel = (x, y) => {
      const dx = x - view.x_m, dy = y - view.y_m;
      const ahead = c * dx - s * dy, left = s * dx + c * dy; // x ahead, y left of the view
      return [canvas.width / 2 - left * MAP_PX_PER_M, canvas.height / 2 - ahead * MAP_PX_PER_M];
    };
    g.fillStyle = "#fafaf7";
    g.fillRect(0, 0, canvas.width, canvas.height);
    g.strokeStyle = "#e2e2dc";
    g.lineWidth = 1;
    for (let i = -4; i <= 4; i++) { // a metre grid about the view's centre
      const w = canvas.width / 2 + i * MAP_PX_PER_M, h = canvas.height / 2 + i * MAP_PX_PER_M;
      g.beginPath(); g.moveTo(w, 0); g.lineTo(w, canvas.height); g.stroke();
      g.beginPath(); g.moveTo(0, h); g.lineTo(canvas.width, h); g.stroke();
    }
    const surface = map.surface;
    if (surface && surface.seen_min_xy_m && surface.seen_max_xy_m) {
      const [x0, y0] = surface.seen_min_xy_m, [x1, y1] = surface.seen_max_xy_m;
      g.fillStyle = "rgba(200, 170, 120, 0.55)";
      g.beginPath();
      [[x0, y0], [x1, y0], [x1, y1], [x0, y1]].map(([x, y]) => pixel(x, y)).forEach(([u, v], i) => (i ? g.lineTo(u, v) : g.moveTo(u, v)));
      g.closePath();
      g.fill();
    }
    g.fillStyle = "#5a5a5a";
    for (const o of map.obstacles || []) {
      const [u, v] = pixel(o.point_odom_m[0], o.point_odom_m[1]);
      g.fillRect(u - 3, v - 3, 6, 6);
    }
    const hits = [];
    for (const o of map.objects || []) {
      const [u, v] = pixel(o.point_odom_m[0], o.point_odom_m[1]);
      g.fillStyle = o.is_target ? "#e02828" : "#3c78e6";
      g.beginPath();
      g.arc(u, v, Math.max(4, 2 * o.uncertainty_m * MAP_PX_PER_M), 0, 2 * Math.PI);
      g.fill();
      g.fillStyle = "#222";
      g.font = "11px sans-serif";
      g.fillText(`${o.label} #${o.object_id}`, u + 7, v - 5);
      hits.push({ id: o.object_id, u, v });
    }
    if (robot) { // a triangle pointing ahead
      const cx = canvas.width / 2, cy = canvas.height / 2;
      g.fillStyle = "#2a9d5c";
      g.beginPath(); g.moveTo(cx, cy - 10); g.lineTo(cx - 7, cy + 7); g.lineTo(cx + 7, cy + 7); g.closePath(); g.fill();
    }
    canvas.dataset.objects = JSON.stringify(hits); // where each object is drawn, in canvas pixels
    return hits;
  }

  function mapSummary(map) {
    const objects = map.objects || [], obstacles = map.obstacles || [];
    if (!objects.length && !map.surface) return "nothing mapped yet";
    const target = objects.find((o) => o.is_target);
    return `${objects.length} object${objects.length === 1 ? "" : "s"}` +
      (target ? ` · target #${target.object_id}` : "") +
      (map.surface ? ` · table ${fixed(map.surface.height_m)} m` : "") +
      (obstacles.length ? ` · ${obstacles.length} obstacle points` : "");
  }

  function controlPage() {
    const ui = {
      control: null,
      plan: null,
      state: null,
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

    // -- commands ---------------------------------------------------------------------------

    async function refreshNow() {
      await Promise.allSettled([loadPlan(), loadControl()]);
    }

    /** Run one command from a button: busy while it runs, errors shown by the API helper. */
    async function command(button, call, onDone) {
      if (button) button.setAttribute("aria-busy", "true");
      try {
        const reply = await call();
        if (onDone) onDone(reply);
        return reply;
      } catch (_) {
        return null;
      } finally {
        if (button) button.removeAttribute("aria-busy");
        refreshNow();
      }
    }

    function onClick(id, call, onDone) {
      const button = $(id);
      button.addEventListener("click", () => command(button, call, onDone));
    }

    function lastRecord() {
      const phases = ui.plan?.phases || [];
      return phases.length ? phases[phases.length - 1] : null;
    }

    onClick("take-control", () => api.post("/api/control", { takeover: false }), renderControl);
    onClick("release-control", () => api.delete("/api/control"), renderControl);
    $("take-over").addEventListener("click", () => {
      const holder = ui.control?.controller || "another operator";
      if (!window.confirm(`${holder} controls the robot. Take control away from them?`)) return;
      command($("take-over"), () => api.post("/api/control", { takeover: true }), (reply) => {
        renderControl(reply);
        toast(`You took control over from ${holder}`, "warn");
      });
    });

    onClick("start-step", () => api.post("/api/sessions", { mode: "step" }), (s) =>
      toast(`Session ${s.id} started: step through it with “Run next phase”`, "success"),
    );
    onClick("start-autonomous", () => api.post("/api/sessions", { mode: "autonomous" }), (s) =>
      toast(`Session ${s.id} started autonomously`, "success"),
    );
    onClick("run-next", () => api.post("/api/phases/run", {}), (r) => toast(`Running ${r.running}…`));
    onClick(
      "retry",
      () => {
        const last = lastRecord();
        if (!last) {
          toast("No phase has run yet", "warn");
          throw new ApiError(0, "no phase has run yet");
        }
        return api.post("/api/phases/run", { phase: last.phase });
      },
      (r) => toast(`Running ${r.running} again…`),
    );
    onClick("pause", () => api.post("/api/session/pause"), () => toast("Pausing after the current phase"));
    onClick("resume", () => api.post("/api/session/resume"), () => toast("Resumed"));
    onClick("session-step", () => api.post("/api/session/take-over"), () =>
      toast("Step-through: the run waits after the current phase"),
    );
    onClick("session-autonomous", () => api.post("/api/session/autonomous"), () => toast("Continuing autonomously"));
    onClick("approve", () => api.post("/api/preview", { approved: true }), () => toast("Reach approved", "success"));
    onClick("reject", () => api.post("/api/preview", { approved: false }), () => toast("Reach rejected", "warn"));
    onClick("release", () => api.post("/api/estop/release"), () => toast("Stop released: the robot may move", "success"));
    onClick("wake", () => api.post("/api/robot/wake"), (state) => {
      renderState(state);
      toast("The robot is awake and standing", "success");
    });
    onClick("rest", () => api.post("/api/robot/rest"), (state) => {
      renderState(state);
      toast("The robot rests: motors off until you wake it up");
    });
    onClick("hand-open", () => api.post("/api/teleop/hand", { side: $("hand-side").value, action: "open" }));
    onClick("hand-close", () => api.post("/api/teleop/hand", { side: $("hand-side").value, action: "close" }));

    $("camera-select").addEventListener("change", (event) =>
      command(null, () => api.post("/api/camera", { camera: event.target.value })),
    );

    // -- head ---------------------------------------------------------------------------------

    function showHead() {
      $("head-yaw-value").textContent = Number($("head-yaw").value).toFixed(2);
      $("head-pitch-value").textContent = Number($("head-pitch").value).toFixed(2);
    }

    function sendHead() {
      ui.headTouched = true;
      return command(null, () =>
        api.post("/api/teleop/head", {
          yaw_rad: Number($("head-yaw").value),
          pitch_rad: Number($("head-pitch").value),
          duration_s: 0.6,
        }),
      );
    }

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

    // -- jog: renewed every 200 ms while held; the server's deadman stops a jog nobody renews ---------

    const JOG_PERIOD_MS = 200;
    const jog = { timer: null, button: null, body: null, pending: null };

    function speedFraction() {
      return Number($("jog-speed").value) / 100;
    }

    $("jog-speed").addEventListener("input", () => {
      $("jog-speed-value").textContent = `${$("jog-speed").value} %`;
      if (jog.button) jog.body = jogBody(jog.button);
    });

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
        .post("/api/teleop/jog", jog.body, { quiet: true })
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

    function stopJog(sendStop = true) {
      if (!jog.button) return;
      clearInterval(jog.timer);
      jog.button.classList.remove("active");
      jog.timer = null;
      jog.button = null;
      jog.body = null;
      if (sendStop) {
        const zero = { vx_mps: 0, vy_mps: 0, wz_rad_s: 0 };
        // after any jog still in flight, so the stop is the last word
        Promise.resolve(jog.pending).finally(() => api.post("/api/teleop/jog", zero, { quiet: true }).catch(() => {}));
      }
    }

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
    estopHooks.push(() => stopJog(false));

    // -- camera --------------------------------------------------------------------------------

    const image = $("camera");

    function cameraNote(text) {
      $("camera-note").textContent = text || "";
      show("camera-note", Boolean(text));
    }

    async function loadCamera() {
      if (document.hidden || ui.streaming) return;
      let info;
      let response;
      try {
        [info, response] = await Promise.all([
          api.get("/api/camera", { quiet: true }),
          api.get("/api/camera/latest.jpg", { quiet: true, raw: true }),
        ]);
      } catch (error) {
        cameraNote(error.status === 503 ? "no camera frame yet" : error.detail);
        return;
      }
      await showCamera(info, await response.blob());
    }

    /** A frame on the page: swapped in once decoded (no flicker), its boxes drawn over it. */
    async function showCamera(info, blob) {
      const url = URL.createObjectURL(blob);
      const next = new Image();
      next.src = url;
      try {
        await next.decode(); // swap only a decoded image: no flicker
      } catch (_) {
        URL.revokeObjectURL(url);
        return;
      }
      image.src = url;
      if (ui.frameUrl) URL.revokeObjectURL(ui.frameUrl);
      ui.frameUrl = url;
      ui.frame = info;
      image.dataset.camera = info.camera;
      image.dataset.captureTimeS = info.capture_time_s; // which frame this is (the caption rounds it)
      image.dataset.widthPx = info.width_px;
      image.dataset.heightPx = info.height_px;
      cameraNote("");
      $("camera-info").textContent =
        `${info.camera} · ${info.width_px}×${info.height_px} px · ${seconds(info.capture_time_s)}` +
        (info.look_age_s === null || info.look_age_s === undefined
          ? " · no planner look"
          : ` · ${info.detections.length} detection${info.detections.length === 1 ? "" : "s"}` +
            ` (the planner's look ${fixed(info.look_age_s, 1)} s ago)`);
      drawOverlay();
    }

    function drawOverlay() {
      const canvas = $("camera-overlay");
      const info = ui.frame;
      const ratio = window.devicePixelRatio || 1;
      const width = image.clientWidth;
      const height = image.clientHeight;
      canvas.width = Math.max(1, Math.round(width * ratio));
      canvas.height = Math.max(1, Math.round(height * ratio));
      const ctx = canvas.getContext("2d");
      ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
      ctx.clearRect(0, 0, width, height);
      if (!info) return;
      const sx = width / info.width_px;
      const sy = height / info.height_px;

      function box(d, colour, lineWidth, label) {
        const [x0, y0, x1, y1] = d.box_xyxy_px;
        ctx.strokeStyle = colour;
        ctx.lineWidth = lineWidth;
        ctx.strokeRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
        ctx.font = "12px system-ui, sans-serif";
        const textWidth = ctx.measureText(label).width + 8;
        const top = Math.max(0, y0 * sy - 16);
        ctx.fillStyle = colour;
        ctx.fillRect(x0 * sx, top, textWidth, 16);
        ctx.fillStyle = "#000000";
        ctx.fillText(label, x0 * sx + 4, top + 12);
      }

      for (const d of info.detections || []) box(d, "#36d46b", 2, `${d.label} ${fixed(d.score * 100, 0)}%`);
      if (info.target) box(info.target, "#ff9f1a", 3, `target ${fixed(info.target.score * 100, 0)}%`);
      const click = ui.click;
      if (click && click.camera === info.camera && performance.now() - click.time < 4000) {
        const x = click.u * sx;
        const y = click.v * sy;
        ctx.strokeStyle = "#ff3df2";
        ctx.lineWidth = 2;
        ctx.beginPath();
        ctx.arc(x, y, 9, 0, 2 * Math.PI);
        ctx.moveTo(x - 14, y);
        ctx.lineTo(x + 14, y);
        ctx.moveTo(x, y - 14);
        ctx.lineTo(x, y + 14);
        ctx.stroke();
      }
    }

    window.addEventListener("resize", drawOverlay);

    image.addEventListener("click", (event) => {
      const info = ui.frame;
      if (!info) {
        toast("No camera frame yet", "warn");
        return;
      }
      const rect = image.getBoundingClientRect();
      const clamp = (v, hi) => Math.min(Math.max(v, 0), hi);
      const u = clamp(((event.clientX - rect.left) * info.width_px) / rect.width, info.width_px - 1);
      const v = clamp(((event.clientY - rect.top) * info.height_px) / rect.height, info.height_px - 1);
      ui.click = { u, v, camera: info.camera, time: performance.now() };
      drawOverlay();
      const body = { camera: info.camera, u_px: Math.round(u * 10) / 10, v_px: Math.round(v * 10) / 10 };
      command(null, () => api.post("/api/target/pixel", body), (reply) =>
        toast(`Target set at ${vector(reply.point_base_m)} m (robot frame)`, "success"),
      );
    });

    // -- control status -------------------------------------------------------------------------

    async function loadControl() {
      renderControl(await api.get("/api/control", { quiet: true }));
    }

    function renderControl(status) {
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

    function updateButtons() {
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
      for (const id of ["hand-open", "hand-close", "hand-side", "head-yaw", "head-pitch", "head-center"]) {
        setEnabled(id, moves && !busy);
      }
      for (const id of ["wake", "rest"]) setEnabled(id, mine && !busy && !stopped); // both move the whole body
      for (const button of document.querySelectorAll("#jog-pad .jog")) button.disabled = !moves || busy;
      if (jog.button && jog.button.disabled) stopJog();
      $("run-next").textContent = p.next_phase && live ? `Run next phase (${p.next_phase})` : "Run next phase";
      $("retry").textContent = last && live ? `Retry ${last.phase}` : "Retry last phase";
    }

    // -- plan ------------------------------------------------------------------------------------------

    async function loadPlan() {
      if (ui.streaming) return;
      showPlan(await api.get("/api/plan", { quiet: true }));
    }

    function showPlan(plan) {
      noteOutcomes(plan);
      ui.plan = plan;
      renderPlan(plan);
      updateButtons();
    }

    /** Toasts for phases that ended and sessions that finished since the last look. */
    function noteOutcomes(plan) {
      const announce = ui.planSeen;
      ui.planSeen = true;
      if (!plan.session_id) return;
      if (plan.session_id !== ui.sessionId) {
        ui.sessionId = plan.session_id;
        ui.sessionStatus = null;
        ui.outcomes = new Set();
      }
      for (const record of plan.phases || []) {
        if (!record.outcome || ui.outcomes.has(record.seq)) continue;
        ui.outcomes.add(record.seq);
        if (!announce) continue;
        if (record.outcome === "succeeded") toast(`${record.phase}: succeeded`, "success");
        else {
          const why = [record.cause, record.message].filter(Boolean).join(" — ");
          toast(`${record.phase}: ${record.outcome}${why ? `: ${why}` : ""}`, record.outcome === "failed" ? "error" : "warn");
        }
      }
      if (announce && ui.sessionStatus === "running" && plan.status !== "running") {
        toast(`Session ${plan.status}`, plan.status === "succeeded" ? "success" : "warn", 8000);
      }
      ui.sessionStatus = plan.status;
    }

    function renderPlan(p) {
      const info = $("session-info");
      const rows = [];
      const add = (term, ...value) => rows.push(el("dt", { text: term }), el("dd", {}, ...value));
      if (p.session_id) {
        add("session", el("a", { href: `session.html?id=${encodeURIComponent(p.session_id)}`, id: "session-id", text: p.session_id }));
        add("status", badge(p.status), " ", p.mode ? `${p.mode === "step" ? "step-through" : "autonomous"}` : "");
        add("phase", p.running_phase ? `${p.running_phase} (running)` : p.next_phase ? `next: ${p.next_phase}` : "–");
        add("target", p.target_base_m ? `${vector(p.target_base_m)} m ± ${fixed(p.target_uncertainty_m, 3)} m` : "not found yet");
        add("hand", p.hand || "–");
      } else {
        add("session", el("span", { id: "session-id", text: "none: start one" }));
      }
      info.replaceChildren(...rows);

      const list = $("phase-list");
      const records = p.phases || [];
      list.replaceChildren(
        ...PHASES.map((name) => {
          const tries = records.filter((r) => r.phase === name);
          const last = tries[tries.length - 1];
          const running = p.running_phase === name;
          const next = !running && p.status === "running" && p.next_phase === name;
          const state = running ? "running" : next ? "next" : last?.outcome || "";
          const detail = last && !running ? [last.cause, last.message].filter(Boolean).join(" — ") : "";
          return el(
            "li",
            { id: `phase-${name}`, class: state, dataset: { phase: name, state } },
            el("span", { class: "name", text: name }),
            el("span", {}, state ? badge(state) : "", tries.length > 1 ? el("span", { class: "muted", text: ` ×${tries.length}` }) : ""),
            el("span", { class: "detail", text: detail }),
          );
        }),
      );

      $("phase-count").textContent = String(records.length);
      $("phase-history").replaceChildren(
        ...records.map((r) =>
          el(
            "tr",
            {},
            el("td", { class: "num", text: r.seq }),
            el("td", { text: r.phase }),
            el("td", { class: "num", text: r.attempt }),
            el("td", {}, badge(r.outcome || "running")),
            el("td", { text: r.cause || "" }),
            el("td", { text: r.message || "" }),
          ),
        ),
      );

      show("preview", Boolean(p.preview_pending));
      const summary = $("preview-summary");
      if (p.preview_pending && p.preview) {
        const pv = p.preview;
        const pose = (name) => {
          const solution = pv[name];
          if (!solution) return "–";
          return `${solution.reached ? "reached" : "NOT reached"}, off by ${fixed(solution.residual_m * 1000, 1)} mm`;
        };
        summary.replaceChildren(
          el("dt", { text: "hand" }),
          el("dd", { text: pv.hand || "–" }),
          el("dt", { text: "target" }),
          el("dd", { text: `${vector(pv.target_base_m, 3)} m` }),
          ...["pregrasp", "grasp", "lift"].flatMap((name) => [el("dt", { text: name }), el("dd", { text: pose(name) })]),
        );
      } else {
        summary.replaceChildren();
      }
    }

    // -- robot state -----------------------------------------------------------------------------------

    async function loadState() {
      if (ui.streaming) return;
      let s;
      try {
        s = await api.get("/api/state", { quiet: true });
      } catch (error) {
        if (error.status === 401) return;
        $("fault").textContent = `The robot is not answering: ${error.detail}`;
        show("fault", true);
        return;
      }
      renderState(s);
    }

    /** A RobotStateMessage: the state line, the fault, stop and rest banners, the head sliders, the buttons. */
    function renderState(s) {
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
      if (!ui.headTouched && s.joints_rad) {
        if (isNumber(s.joints_rad.HeadYaw)) $("head-yaw").value = s.joints_rad.HeadYaw;
        if (isNumber(s.joints_rad.HeadPitch)) $("head-pitch").value = s.joints_rad.HeadPitch;
        showHead();
      }
      updateButtons(); // resting or stopped changes what may be pressed
    }

    /** "3 days", "5 hours", "12 minutes": how long ago a calibration was made. */
    function ageText(seconds) {
      const units = [["day", 86400], ["hour", 3600], ["minute", 60]];
      for (const [name, size] of units) {
        const n = Math.floor(seconds / size);
        if (n >= 1) return `${n} ${name}${n === 1 ? "" : "s"}`;
      }
      return "moments";
    }

    // -- the top-down map: robot-centred, heading up ---------------------------------------------------

    async function loadMap() {
      if (ui.streaming) return;
      try {
        ui.map = await api.get("/api/map", { quiet: true });
      } catch (_) {
        return;
      }
      drawMap();
    }

    function drawMap() {
      const map = ui.map || { objects: [], obstacles: [], surface: null };
      const odo = (ui.state && ui.state.base_odometry) || { x_m: 0, y_m: 0, theta_rad: 0 };
      ui.mapHits = drawWorldMap($("map"), map, odo, true);
      $("map-info").textContent = mapSummary(map);
    }

    async function pickMapped(event) {
      const canvas = $("map");
      const rect = canvas.getBoundingClientRect();
      const u = ((event.clientX - rect.left) * canvas.width) / rect.width;
      const v = ((event.clientY - rect.top) * canvas.height) / rect.height;
      const near = (ui.mapHits || [])
        .map((h) => ({ ...h, d: Math.hypot(h.u - u, h.v - v) }))
        .filter((h) => h.d <= 12)
        .sort((a, b) => a.d - b.d)[0];
      if (!near) return;
      command(null, () => api.post("/api/target/mapped", { object_id: near.id }), (reply) => {
        toast(`Target: mapped object #${near.id} at ${vector(reply.point_base_m)} m (robot frame)`, "success");
        loadMap();
      });
    }
    $("map").addEventListener("click", pickMapped);

    // -- the live stream: state, frames, plan and map pushed as the robot makes them ---------------------

    /** One websocket for this login; while it is open the pollers above stand aside. It reopens after a
     * drop (the pollers carry on meanwhile) and ends with the login. */
    function openStream(generation) {
      if (generation !== auth.generation || !window.WebSocket || robots.remote) return;
      const scheme = location.protocol === "https:" ? "wss" : "ws";
      const socket = new WebSocket(`${scheme}://${location.host}/api/stream`);
      socket.binaryType = "arraybuffer";
      let painting = false;
      let latest = null; // the newest frame not painted yet: stale frames are dropped, never queued
      ui.stream = { frames: 0, states: 0, glassMs: [], open: false };
      window.__pepperGraspStream = ui.stream; // what the serve bench reads: frames painted, states, delays
      socket.onopen = () => {
        if (generation !== auth.generation) return socket.close();
        ui.streaming = ui.stream.open = true;
      };
      socket.onmessage = async (message) => {
        if (generation !== auth.generation) return socket.close();
        if (typeof message.data === "string") {
          const { topic, data } = JSON.parse(message.data);
          if (topic === "state") {
            ui.stream.states += 1;
            renderState(data);
            drawMap();
          } else if (topic === "plan") {
            showPlan(data);
          } else if (topic === "map") {
            ui.map = data;
            drawMap();
          } else if (topic === "fault" && data.fault) {
            $("fault").textContent = `Robot fault: ${data.fault}`;
            show("fault", true);
          }
          return;
        }
        if (document.hidden) return;
        latest = message.data; // a frame that comes while the last is painted replaces any waiting one
        if (painting) return;
        painting = true;
        try {
          while (latest) {
            const data = latest;
            latest = null;
            const bytes = new DataView(data);
            const length = bytes.getUint32(0);
            const info = JSON.parse(new TextDecoder().decode(new Uint8Array(data, 4, length)));
            await showCamera(info, new Blob([new Uint8Array(data, 4 + length)], { type: "image/jpeg" }));
            ui.stream.frames += 1;
            if (info.captured_wall_s) ui.stream.glassMs.push(Date.now() - info.captured_wall_s * 1000);
            if (ui.stream.glassMs.length > 200) ui.stream.glassMs.shift();
          }
        } finally {
          painting = false;
        }
      };
      socket.onclose = () => {
        ui.streaming = ui.stream.open = false;
        if (generation === auth.generation) setTimeout(() => openStream(generation), 2000);
      };
    }

    async function loadCalibration() {
      const line = $("calibration-info");
      try {
        const status = await api.get("/api/cameras", { quiet: true });
        const parts = Object.entries(status.cameras).map(([name, c]) =>
          c.calibrated
            ? `${name} calibrated ${ageText(c.age_s)} ago (fx ${c.fx_px} px, RMS ${c.rms_px} px, ${c.views} views)`
            : `${name} on the datasheet's figures (not calibrated)`,
        );
        line.textContent = `Calibration: ${parts.join("; ")}${status.error ? ` (camera file: ${status.error})` : ""}`;
        line.dataset.calibrated = String(Object.values(status.cameras).some((c) => c.calibrated));
      } catch (_) {
        line.textContent = "Calibration: unknown";
      }
    }

    async function loadConfig() {
      try {
        const config = await api.get("/api/config", { quiet: true });
        ui.config = {
          maxSpeed: config.app?.max_jog_speed_mps ?? ui.config.maxSpeed,
          maxYaw: config.app?.max_jog_yaw_rate_rad_s ?? ui.config.maxYaw,
        };
      } catch (_) {
        // the defaults stay; the server clamps jogs anyway
      }
    }

    return {
      start(generation) {
        ui.planSeen = false;
        ui.headTouched = false;
        loadConfig();
        poll(generation, 60000, loadCalibration); // its age ticks on; a new calibration shows within a minute
        poll(generation, 2000, loadControl);
        poll(generation, 700, loadPlan);
        poll(generation, 500, loadState);
        poll(generation, 200, loadCamera); // about 5 frames a second
        poll(generation, 1000, loadMap);
        openStream(generation);
      },
      stop() {
        stopJog(false);
      },
    };
  }

  // == the session list ===================================================================================

  function sessionsPage() {
    async function load(quiet = true) {
      const sessions = await api.get("/api/sessions", { query: { limit: 200 }, quiet });
      $("session-list").replaceChildren(
        ...sessions.map((s) =>
          el(
            "tr",
            { dataset: { sessionId: s.id } },
            el("td", {}, el("a", { href: `session.html?id=${encodeURIComponent(s.id)}`, text: s.id })),
            el("td", { class: "num", text: wallTime(s.started_wall_s) }),
            el("td", { text: s.mode }),
            el("td", {}, badge(s.status)),
            el("td", { text: s.cause || "" }),
            el("td", { class: "num", text: seconds(s.robot_time_s) }),
            el("td", { text: s.message || "" }),
          ),
        ),
      );
      show("sessions-empty", sessions.length === 0);
      $("session-count").textContent = `${sessions.length} session${sessions.length === 1 ? "" : "s"}, newest first`;
    }

    $("refresh").addEventListener("click", () => load(false).catch(() => {}));
    return {
      start(generation) {
        poll(generation, 5000, () => load(true));
      },
    };
  }

  // == one session: phases and replay ========================================================================

  function sessionPage() {
    const id = new URLSearchParams(window.location.search).get("id");
    const view = { session: null, phases: [], events: [], frames: [], index: 0, t0: 0, span: 1, player: null, loaded: false };

    function fail(message) {
      $("session-error").textContent = message;
      show("session-error", true);
    }

    const frameName = (event) => String(event.data.path).split(/[\\/]/).pop();
    const relative = (t) => (isNumber(t) ? t - view.t0 : null);

    /** The phase a frame was kept in: its event's, else the phase running at its time, else its name's. */
    function framePhase(frame) {
      if (frame.phase) return frame.phase;
      const t = frame.robot_time_s;
      if (isNumber(t)) {
        const during = view.phases.filter(
          (p) => t >= p.started_robot_s - 1e-6 && (!isNumber(p.ended_robot_s) || t <= p.ended_robot_s + 1e-6),
        );
        if (during.length) return during[during.length - 1].phase;
      }
      const prefix = String(frame.data.name || "").split("-")[0];
      return PHASES.includes(prefix) ? prefix : null;
    }

    async function load() {
      if (!id) {
        fail("No session chosen: pick one from the list.");
        return;
      }
      let detail;
      let events;
      try {
        [detail, events] = await Promise.all([
          api.get("/api/sessions/{id}", { params: { id }, quiet: true }),
          api.get("/api/sessions/{id}/events", { params: { id }, quiet: true }),
        ]);
      } catch (error) {
        if (error.status !== 401) fail(`Cannot show session ${id}: ${error.detail}`);
        throw error;
      }
      show("session-error", false);
      const atEnd = view.index >= view.frames.length - 1;
      view.session = detail.session;
      view.phases = detail.phases;
      view.events = events;
      view.frames = events.filter((e) => e.kind === "frame" && e.data && e.data.path);
      const started = events.find((e) => e.kind === "session_started");
      view.t0 = started?.robot_time_s ?? detail.phases[0]?.started_robot_s ?? events.find((e) => isNumber(e.robot_time_s))?.robot_time_s ?? 0;
      const times = [
        ...detail.phases.flatMap((p) => [p.started_robot_s, p.ended_robot_s]),
        ...events.map((e) => e.robot_time_s),
      ].filter(isNumber);
      const end = isNumber(detail.session.robot_time_s) ? view.t0 + detail.session.robot_time_s : Math.max(view.t0, ...times);
      view.span = Math.max(end - view.t0, 1e-3);
      renderSummary();
      renderPhases();
      renderTimeline();
      renderEvents();
      // A running session grows: follow its newest frame unless the operator went back.
      const index = !view.loaded || atEnd ? (view.loaded ? view.frames.length - 1 : 0) : view.index;
      view.loaded = true;
      showFrame(index);
    }

    function renderSummary() {
      const s = view.session;
      $("session-title").textContent = s.id;
      document.title = `pepper-grasp · session ${s.id}`;
      const rows = [];
      const add = (term, ...value) => rows.push(el("dt", { text: term }), el("dd", {}, ...value));
      add("status", badge(s.status));
      add("mode", s.mode === "step" ? "step-through" : s.mode);
      add("started", wallTime(s.started_wall_s));
      add("ended", wallTime(s.ended_wall_s));
      add("robot time", seconds(s.robot_time_s));
      if (s.cause) add("cause", s.cause);
      if (s.message) add("message", s.message);
      add("robot", s.robot + (s.scenario ? ` · scenario ${s.scenario}` : "") + (isNumber(s.trial) ? ` · trial ${s.trial}` : ""));
      add("key frames", String(view.frames.length));
      if (s.parameters && Object.keys(s.parameters).length) {
        add("parameters", el("details", {}, el("summary", { text: "[grasp] settings" }), el("pre", { text: JSON.stringify(s.parameters, null, 2) })));
      }
      $("session-summary").replaceChildren(...rows);
    }

    function renderPhases() {
      $("phase-rows").replaceChildren(
        ...view.phases.map((p) => {
          const took = isNumber(p.ended_robot_s) ? p.ended_robot_s - p.started_robot_s : null;
          return el(
            "tr",
            { dataset: { phase: p.phase, seq: p.seq } },
            el("td", { class: "num", text: p.seq }),
            el("td", { text: p.phase }),
            el("td", { class: "num", text: p.attempt }),
            el("td", {}, badge(p.outcome || "running")),
            el("td", { text: p.cause || "" }),
            el("td", { text: p.message || "" }),
            el("td", { class: "num", text: `+${seconds(relative(p.started_robot_s))}` }),
            el("td", { class: "num", text: seconds(took) }),
          );
        }),
      );
    }

    const percent = (t) => `${Math.min(100, Math.max(0, ((t - view.t0) / view.span) * 100)).toFixed(3)}%`;

    function renderTimeline() {
      const line = $("timeline");
      const end = view.t0 + view.span;
      const segments = view.phases.map((p) => {
        const stop = isNumber(p.ended_robot_s) ? p.ended_robot_s : end;
        const width = Math.max(0, ((stop - p.started_robot_s) / view.span) * 100);
        const outcome = p.outcome || "running";
        const why = [p.cause, p.message].filter(Boolean).join(" — ");
        return el("button", {
          type: "button",
          class: `segment ${outcome}`,
          style: `left: ${percent(p.started_robot_s)}; width: ${width.toFixed(3)}%`,
          title: `${p.phase} (try ${p.attempt}): ${outcome}${why ? ` — ${why}` : ""}, ${seconds(stop - p.started_robot_s)}`,
          text: p.phase,
          dataset: { phase: p.phase, seq: p.seq },
          onclick: () => jumpTo(p),
        });
      });
      const ticks = view.frames.filter((f) => isNumber(f.robot_time_s)).map((f) => el("span", { class: "tick", style: `left: ${percent(f.robot_time_s)}` }));
      line.replaceChildren(...segments, ...ticks, el("span", { class: "marker", id: "timeline-marker", hidden: true }));
      $("timeline-scale").textContent = `0 to ${seconds(view.span)} of robot time`;
    }

    function jumpTo(phase) {
      const stop = isNumber(phase.ended_robot_s) ? phase.ended_robot_s : Infinity;
      let index = view.frames.findIndex(
        (f) => framePhase(f) === phase.phase && isNumber(f.robot_time_s) && f.robot_time_s >= phase.started_robot_s - 1e-6 && f.robot_time_s <= stop + 1e-6,
      );
      if (index < 0) index = view.frames.findIndex((f) => isNumber(f.robot_time_s) && f.robot_time_s >= phase.started_robot_s);
      if (index < 0) {
        toast(`No key frame from ${phase.phase}`, "warn");
        return;
      }
      showFrame(index);
    }

    function renderEvents() {
      $("event-count").textContent = String(view.events.length);
      $("event-list").replaceChildren(
        ...view.events.map((e) => {
          const data = JSON.stringify(e.data);
          return el(
            "tr",
            { dataset: { kind: e.kind } },
            el("td", { class: "num", text: `+${seconds(relative(e.robot_time_s), 2)}` }),
            el("td", { text: e.kind }),
            el("td", { text: e.phase || "" }),
            el("td", {}, el("code", { text: data.length > 400 ? `${data.slice(0, 400)}…` : data })),
          );
        }),
      );
    }

    function frameUrl(frame) {
      return apiPath("/api/sessions/{id}/frames/{name}", { id: view.session.id, name: frameName(frame) });
    }

    function showFrame(index) {
      const count = view.frames.length;
      const slider = $("replay-slider");
      slider.max = String(Math.max(0, count - 1));
      for (const control of ["replay-prev", "replay-next", "replay-play", "replay-slider"]) setEnabled(control, count > 1);
      show("replay-empty", count === 0);
      show("replay-image", count > 0);
      if (count === 0) {
        $("replay-caption").textContent = "";
        showMap(null);
        return;
      }
      view.index = Math.min(Math.max(0, index), count - 1);
      slider.value = String(view.index);
      const frame = view.frames[view.index];
      const img = $("replay-image");
      img.src = frameUrl(frame);
      img.dataset.index = String(view.index);
      if (view.index + 1 < count) new Image().src = frameUrl(view.frames[view.index + 1]); // preload
      const camera = frame.data.camera ? ` · ${frame.data.camera} camera` : "";
      $("replay-caption").textContent =
        `frame ${view.index + 1} of ${count} · ${framePhase(frame) || "–"} · ${frame.data.name || frameName(frame)}${camera}` +
        ` · +${seconds(relative(frame.robot_time_s), 2)}`;
      const marker = $("timeline-marker");
      if (marker && isNumber(frame.robot_time_s)) {
        marker.style.left = percent(frame.robot_time_s);
        marker.hidden = false;
      }
      showMap(frame.robot_time_s);
    }

    /** The map as the phases up to `t` left it (the first map after the session's start if none), centred
     * on its target, or on what it holds; the odometry frame's x up. */
    function showMap(t) {
      const maps = view.events.filter((e) => e.kind === "map" && e.data);
      const upTo = maps.filter((e) => !isNumber(t) || !isNumber(e.robot_time_s) || e.robot_time_s <= t + 1e-6);
      const chosen = upTo.length ? upTo[upTo.length - 1] : maps[0];
      const map = chosen ? chosen.data : { objects: [], obstacles: [], surface: null };
      const objects = map.objects || [];
      const centre = objects.find((o) => o.is_target) || null;
      const xs = objects.map((o) => o.point_odom_m[0]), ys = objects.map((o) => o.point_odom_m[1]);
      const mean = (v) => (v.length ? v.reduce((a, b) => a + b, 0) / v.length : 0);
      const view_ = centre
        ? { x_m: centre.point_odom_m[0], y_m: centre.point_odom_m[1], theta_rad: 0 }
        : { x_m: mean(xs), y_m: mean(ys), theta_rad: 0 };
      drawWorldMap($("replay-map"), map, view_, false);
      $("replay-map-info").textContent =
        (chosen ? `after ${chosen.phase || "the start"} · ` : "no map kept · ") + mapSummary(map);
    }

    function stopPlaying() {
      clearInterval(view.player);
      view.player = null;
      $("replay-play").textContent = "▶ play";
    }

    $("replay-prev").addEventListener("click", () => {
      stopPlaying();
      showFrame(view.index - 1);
    });
    $("replay-next").addEventListener("click", () => {
      stopPlaying();
      showFrame(view.index + 1);
    });
    $("replay-slider").addEventListener("input", (event) => {
      stopPlaying();
      showFrame(Number(event.target.value));
    });
    $("replay-play").addEventListener("click", () => {
      if (view.player) {
        stopPlaying();
        return;
      }
      if (view.index >= view.frames.length - 1) showFrame(0);
      $("replay-play").textContent = "❚❚ pause";
      view.player = setInterval(() => {
        if (view.index >= view.frames.length - 1) stopPlaying();
        else showFrame(view.index + 1);
      }, 800);
    });
    document.addEventListener("keydown", (event) => {
      if (event.target instanceof HTMLInputElement || event.target instanceof HTMLSelectElement) return;
      if (event.key === "ArrowLeft") $("replay-prev").click();
      if (event.key === "ArrowRight") $("replay-next").click();
    });

    return {
      start(generation) {
        view.loaded = false;
        // Reload while the session runs; a finished one is read once.
        const again = async () => {
          if (generation !== auth.generation) return;
          await load();
          if (view.session && view.session.status === "running") setTimeout(() => again().catch(() => {}), 3000);
        };
        again().catch(() => {});
      },
    };
  }

  // == reports ================================================================================================

  function reportsPage() {
    async function load() {
      const reports = await api.get("/api/reports");
      reports.sort((a, b) => b.modified_s - a.modified_s);
      $("report-list").replaceChildren(
        ...reports.map((r) => {
          const url = apiPath("/api/reports/{name}", { name: r.name });
          const kind = r.name.split(".").pop().toLowerCase();
          const meta = el("p", { class: "hint", text: `${bytes(r.size_bytes)} · ${wallTime(r.modified_s)}` });
          const open = el("a", { href: url, target: "_blank", rel: "noopener", text: kind === "html" ? "Open the report" : "Open" });
          const body = kind === "png" ? el("a", { href: url, target: "_blank", rel: "noopener" }, el("img", { src: url, alt: r.name, loading: "lazy" })) : null;
          return el("article", { class: "card", dataset: { report: r.name, kind } }, el("h3", { text: r.name }), meta, open, body);
        }),
      );
      show("reports-empty", reports.length === 0);
    }

    $("refresh").addEventListener("click", () => load().catch(() => {}));
    return {
      start() {
        load().catch(() => {});
      },
    };
  }

  // -- start ------------------------------------------------------------------------------------------------

  const PAGES = { control: controlPage, sessions: sessionsPage, session: sessionPage, reports: reportsPage };

  function main() {
    wireEstop();
    const make = PAGES[document.body.dataset.page];
    const page = make ? make() : { start() {} };
    auth.start(
      (generation) => page.start(generation),
      () => page.stop && page.stop(),
    );
  }

  // For browser tests and the console: the helpers, not the state.
  window.pepperGrasp = { api, apiPath, toast, auth, robots };

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", main);
  else main();
})();
