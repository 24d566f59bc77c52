/* One session (session.html?id=...): its summary, phases (outcome, cause, message, robot time), a replay
 * of its key frames (slider, prev/next, play, arrow keys) with the map as each phase left it, the phase
 * timeline (click a phase to jump to its first frame), and the event log. A running session is reloaded
 * every 3 s; a finished one is read once. */
import { PHASES } from "/commands.js";
import { api } from "./api.js";
import { auth } from "./auth.js";
import { $, badge, el, setEnabled, show } from "./dom.js";
import { drawWorldMap, mapSummary } from "./drawing.js";
import { isNumber, seconds, wallTime } from "./format.js";
import { toast } from "./toast.js";

export function sessionPage() {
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
        api.call("session_detail", { params: { id }, quiet: true }),
        api.call("session_events", { params: { id }, quiet: true }),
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
    return api.url("session_frame", { params: { id: view.session.id, name: frameName(frame) } });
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
