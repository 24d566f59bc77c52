/* The plan: the session's summary, the phase list (running, next, each outcome), every attempt, the reach
 * preview waiting for approval, and a toast for each phase that ends. */
import { PHASES } from "/commands.js";
import { api } from "../api.js";
import { $, badge, el, show } from "../dom.js";
import { fixed, vector } from "../format.js";
import { isStreaming } from "../stream.js";
import { toast } from "../toast.js";
import { updateButtons } from "./buttons.js";
import { ui } from "./ui.js";

/** GET /api/plan (unless the stream pushes it). */
export async function loadPlan() {
  if (isStreaming()) return;
  showPlan(await api.call("plan", { quiet: true }));
}

/** A PlanInfo: its toasts, the session card, the buttons. */
export function showPlan(plan) {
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
    const named = p.target ? (p.target.text ? `${p.target.label} that says “${p.target.text}”` : p.target.label) : "–";
    const fetching = { click: "the object clicked", operator: "the point given" }[p.target_source] ?? named;
    add("fetching", el("span", { id: "session-target", text: fetching }));
    add("phase", p.running_phase ? `${p.running_phase} (running)` : p.next_phase ? `next: ${p.next_phase}` : "–");
    add("target", p.target_base_m ? `${vector(p.target_base_m)} m ± ${fixed(p.target_uncertainty_m, 3)} m` : "not found yet");
    add("hand", p.hand || "–");
  } else {
    add("session", el("span", { id: "session-id", text: "none: start one" }));
  }
  info.replaceChildren(...rows);
  renderPhaseList(p);
  renderPreview(p);
}

function renderPhaseList(p) {
  const records = p.phases || [];
  $("phase-list").replaceChildren(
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
}

function renderPreview(p) {
  show("preview", Boolean(p.preview_pending));
  const summary = $("preview-summary");
  if (!p.preview_pending || !p.preview) {
    summary.replaceChildren();
    return;
  }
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
}
