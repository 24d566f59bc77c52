/* Toasts: short notices in the corner (#toasts). */
import { $, el } from "./dom.js";

const MAX_TOASTS = 5;

/** A short notice at the corner; kind: info, success, warn, error. Click to dismiss. */
export function toast(message, kind = "info", ms = kind === "error" ? 8000 : 4000) {
  const box = $("toasts");
  if (!box) return;
  const node = el("div", { class: `toast ${kind}`, role: kind === "error" ? "alert" : "status", text: message });
  node.addEventListener("click", () => node.remove());
  box.append(node);
  while (box.children.length > MAX_TOASTS) box.firstElementChild.remove();
  setTimeout(() => node.remove(), ms);
}
