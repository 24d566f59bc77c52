/* pepper-grasp operator pages: the entry module, loaded by every page (<script type="module">).
 *
 * Shared modules: api.js (every call, named in the server's /commands.js), auth.js (the login, which lives
 * in an httpOnly cookie: no script here holds a session token), robots.js (the robot picker), estop.js,
 * toast.js, dom.js, format.js, stream.js, drawing.js. Each page's own code is picked here by
 * <body data-page="...">: control/ (index.html), sessions.js, session.js, reports.js.
 */
import { api, apiPath } from "./api.js";
import { auth } from "./auth.js";
import { controlPage } from "./control/index.js";
import { wireEstop } from "./estop.js";
import { reportsPage } from "./reports.js";
import { robots } from "./robots.js";
import { sessionPage } from "./session.js";
import { sessionsPage } from "./sessions.js";
import { toast } from "./toast.js";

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
