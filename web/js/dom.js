/* DOM helpers: look an element up, make one from data (as text, never as markup), show, enable. */

/** The element with this id (or null). */
export const $ = (id) => document.getElementById(id);

/** A link or image address made by these modules: a path on the app, or a blob of this page. Data (a
 * session id, a robot's reply) goes into one only through apiPath() or encodeURIComponent(), so an
 * address with any other scheme (`javascript:`, `data:`) or another host is a bug, refused. */
export function ownUrl(value) {
  if (new URL(String(value), document.baseURI).origin === location.origin) return String(value); // blob: too
  throw new Error(`not an address of this app: ${value}`);
}

/** An element with attributes (`class`, `text`, `dataset`, event handlers `on<event>`) and children.
 * Data goes in as text (textContent, text nodes), never as markup; handlers are functions only. */
export function el(tag, attrs = {}, ...children) {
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

/** Enable or disable the element with this id, if the page has it. */
export function setEnabled(id, enabled) {
  const node = $(id);
  if (node) node.disabled = !enabled;
}

/** Show or hide the element with this id, if the page has it. */
export function show(id, visible) {
  const node = $(id);
  if (node) node.hidden = !visible;
}

/** An outcome or status as a coloured badge ("–" for none). */
export function badge(text, kind) {
  return el("span", { class: `badge ${kind || text || ""}`, text: text || "–" });
}
