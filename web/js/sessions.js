/* The session list (sessions.html): the recorded sessions, newest first, each linking to its page. */
import { api } from "./api.js";
import { poll } from "./auth.js";
import { $, badge, el, show } from "./dom.js";
import { seconds, wallTime } from "./format.js";

export function sessionsPage() {
  async function load(quiet = true) {
    const sessions = await api.call("sessions", { query: { limit: 200 }, quiet });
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
