/* The API: one fetch helper for every call, that shows the server's `detail` in a toast on error and takes
 * the page back to the login form on a 401.
 *
 * The calls are named in the server's command table, /commands.js (made from the backend's one table):
 * api.call("jog", body), api.call("session_detail", {params: {id}}). A command marked `robot` goes to the
 * picked robot: for another robot than this app's own, the same path under /api/robots/{robot}/. The front
 * door (log in and out, the robot list, a robot's login) is called by its literal path: api.get, api.post
 * (which, from the console, send a robot's command to the picked robot all the same).
 * Paths are templates (/api/sessions/{id}) filled by apiPath(), each value URL-encoded.
 */
import { COMMANDS } from "/commands.js";
import { toast } from "./toast.js";

/** A call that failed: its HTTP status (0: no answer) and the server's detail. */
export class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
    this.detail = detail;
  }
}

/** /api/sessions/{id} with {id: "x"} -> /api/sessions/x (each value URL-encoded). */
export function apiPath(template, params = {}) {
  return template.replace(/\{(\w+)\}/g, (_, key) => {
    if (params[key] === undefined || params[key] === null) throw new Error(`${template}: no value for {${key}}`);
    return encodeURIComponent(params[key]);
  });
}

/** `url` with `query`'s set values as its search part. */
function withQuery(url, query) {
  if (!query) return url;
  const search = new URLSearchParams();
  for (const [key, value] of Object.entries(query)) if (value !== undefined && value !== null) search.set(key, value);
  const text = search.toString();
  return text ? `${url}?${text}` : url;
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

let loginLost = () => {};

/** What a 401 does: auth.js sets it (the login ended: back to the login form). */
export function onLoginLost(handler) {
  loginLost = handler;
}

/**
 * Call the API. options: params (for the path template), query, body, quiet (no toast on error),
 * raw (the Response itself). Throws ApiError; a 401 takes the page back to the login form.
 */
async function request(method, template, options = {}) {
  const { params, query, body, quiet = false, raw = false } = options;
  const url = withQuery(apiPath(template, params), query);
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
    if (response.status === 401) loginLost(failure.detail);
    else if (!quiet) toast(failure.detail, "error");
    throw failure;
  }
  if (raw) return response;
  const type = response.headers.get("Content-Type") || "";
  return type.includes("json") ? response.json() : response.text();
}

/** The entry of /commands.js named `name`: {method, path, access, robot}; an unknown name is a bug. */
function command(name) {
  const entry = Object.hasOwn(COMMANDS, name) ? COMMANDS[name] : null;
  if (!entry) throw new Error(`${name}: not a command of /commands.js`);
  return entry;
}

// The calls about the robot ("GET /api/state"): they go to the picked robot.
const ROBOT_CALLS = new Set(Object.values(COMMANDS).filter((c) => c.robot).map((c) => `${c.method} ${c.path}`));

/** The path template and params of a call: a robot's goes to the picked robot unless options.local (this
 * app's own, e.g. whether this browser is logged in here at all). */
function route(method, template, options = {}) {
  if (!api.robot || options.local || !ROBOT_CALLS.has(`${method} ${template}`)) return { template, params: options.params };
  // Another robot, through this app's bus: the same API under /api/robots/{robot}/.
  return {
    template: template.replace(/^\/api\//, "/api/robots/{robot}/"),
    params: { ...options.params, robot: api.robot },
  };
}

/** Call the API by method and path, sent to the picked robot if the command table marks it the robot's. */
function send(method, template, options = {}) {
  const { template: path, params } = route(method, template, options);
  return request(method, path, { ...options, params });
}

const WITH_BODY = new Set(["POST", "PUT", "PATCH"]);

export const api = {
  robot: null, // the picked robot's id when it is not this app's own (robots.js picks it)

  /** A command by name: call(name, body = {}, options) where it takes a body (POST, PATCH), else call(name, options). */
  call(name, ...args) {
    const { method, path } = command(name);
    const options = WITH_BODY.has(method) ? { ...args[1], body: args[0] === undefined ? {} : args[0] } : { ...args[0] };
    return send(method, path, options);
  },

  /** The address a GET command is read from (an image's src, a link), for the robot it goes to. */
  url(name, options = {}) {
    const { method, path } = command(name);
    const { template, params } = route(method, path, options);
    return withQuery(apiPath(template, params), options.query);
  },

  // By literal path: the front door (log in and out, the robot list), and the console's calls.
  get: (template, options) => send("GET", template, options),
  post: (template, body = {}, options = {}) => send("POST", template, { ...options, body }),
  delete: (template, options) => send("DELETE", template, options),
};
