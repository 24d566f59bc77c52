/* The top-down map: robot-centred, heading up; a click on an object makes it the target. */
import { api } from "../api.js";
import { $ } from "../dom.js";
import { drawWorldMap, mapSummary } from "../drawing.js";
import { vector } from "../format.js";
import { isStreaming } from "../stream.js";
import { toast } from "../toast.js";
import { command, ui } from "./ui.js";

/** GET /api/map (unless the stream pushes it). */
export async function loadMap() {
  if (isStreaming()) return;
  try {
    ui.map = await api.call("map", { quiet: true });
  } catch (_) {
    return;
  }
  drawMap();
}

/** The last map about where the robot is now. */
export function drawMap() {
  const map = ui.map || { objects: [], obstacles: [], surface: null };
  const odo = (ui.state && ui.state.base_odometry) || { x_m: 0, y_m: 0, theta_rad: 0 };
  ui.mapHits = drawWorldMap($("map"), map, odo, true);
  $("map-info").textContent = mapSummary(map);
}

function pickMapped(event) {
  const canvas = $("map");
  const rect = canvas.getBoundingClientRect();
  const u = ((event.clientX - rect.left) * canvas.width) / rect.width;
  const v = ((event.clientY - rect.top) * canvas.height) / rect.height;
  const near = (ui.mapHits || [])
    .map((h) => ({ ...h, d: Math.hypot(h.u - u, h.v - v) }))
    .filter((h) => h.d <= 12)
    .sort((a, b) => a.d - b.d)[0];
  if (!near) return;
  command(null, () => api.call("target_mapped", { object_id: near.id }), (reply) => {
    toast(`Target: mapped object #${near.id} at ${vector(reply.point_base_m)} m (robot frame)`, "success");
    loadMap();
  });
}

/** A click on the map picks the object drawn nearest it (within 12 px). */
export function wireMap() {
  $("map").addEventListener("click", pickMapped);
}
