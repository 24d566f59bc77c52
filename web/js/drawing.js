/* Canvas drawing: the camera overlay (the planner's boxes, the target, the operator's click) and the
 * top-down world map (the control page's panel and the replay's). */
import { fixed } from "./format.js";

/** Draw over `image` on `canvas`: the detections and the target of `info` (a CameraFrameInfo), and the
 * operator's `click` ({u, v, camera, time}) for 4 s, if made on this camera. */
export function drawOverlay(canvas, image, info, click) {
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

const MAP_PX_PER_M = 60;

/** Draw a MapSnapshot with `view` ({x_m, y_m, theta_rad} in the odometry frame) at the canvas centre,
 * its heading up; `robot` draws the robot there. Returns where each object was drawn (canvas pixels). */
export function drawWorldMap(canvas, map, view, robot) {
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

/** One line about a map: its objects, target, table and obstacles. */
export function mapSummary(map) {
  const objects = map.objects || [], obstacles = map.obstacles || [];
  if (!objects.length && !map.surface) return "nothing mapped yet";
  const target = objects.find((o) => o.is_target);
  return `${objects.length} object${objects.length === 1 ? "" : "s"}` +
    (target ? ` · target #${target.object_id}` : "") +
    (map.surface ? ` · table ${fixed(map.surface.height_m)} m` : "") +
    (obstacles.length ? ` · ${obstacles.length} obstacle points` : "");
}
