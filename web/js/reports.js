/* The reports page (reports.html): the benchmark and perception reports, PNGs inline, HTML in a new tab. */
import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { bytes, wallTime } from "./format.js";

export function reportsPage() {
  async function load() {
    const reports = await api.call("reports");
    reports.sort((a, b) => b.modified_s - a.modified_s);
    $("report-list").replaceChildren(
      ...reports.map((r) => {
        const url = api.url("report", { params: { name: r.name } });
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
