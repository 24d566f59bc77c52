/* The live camera: the image (polled, or pushed by the stream) with the planner's boxes and target drawn
 * over it, a click on it to pick the target, the camera picker, and the calibration line. */
import { CAMERAS } from "/commands.js";
import { api } from "../api.js";
import { $, el, show } from "../dom.js";
import { drawOverlay } from "../drawing.js";
import { ageText, fixed, seconds, vector } from "../format.js";
import { isStreaming } from "../stream.js";
import { toast } from "../toast.js";
import { command, ui } from "./ui.js";

const image = () => $("camera");

function cameraNote(text) {
  $("camera-note").textContent = text || "";
  show("camera-note", Boolean(text));
}

function redraw() {
  drawOverlay($("camera-overlay"), image(), ui.frame, ui.click);
}

/** GET /api/camera and its image (unless hidden, or the stream pushes frames). */
export async function loadCamera() {
  if (document.hidden || isStreaming()) return;
  let info;
  let response;
  try {
    [info, response] = await Promise.all([
      api.call("camera_info", { quiet: true }),
      api.call("camera_jpeg", { quiet: true, raw: true }),
    ]);
  } catch (error) {
    cameraNote(error.status === 503 ? "no camera frame yet" : error.detail);
    return;
  }
  await showCamera(info, await response.blob());
}

/** A frame on the page: swapped in once decoded (no flicker), its boxes drawn over it. */
export async function showCamera(info, blob) {
  const url = URL.createObjectURL(blob);
  const next = new Image();
  next.src = url;
  try {
    await next.decode(); // swap only a decoded image: no flicker
  } catch (_) {
    URL.revokeObjectURL(url);
    return;
  }
  const shown = image();
  shown.src = url;
  if (ui.frameUrl) URL.revokeObjectURL(ui.frameUrl);
  ui.frameUrl = url;
  ui.frame = info;
  shown.dataset.camera = info.camera;
  shown.dataset.captureTimeS = info.capture_time_s; // which frame this is (the caption rounds it)
  shown.dataset.widthPx = info.width_px;
  shown.dataset.heightPx = info.height_px;
  cameraNote("");
  $("camera-info").textContent =
    `${info.camera} · ${info.width_px}×${info.height_px} px · ${seconds(info.capture_time_s)}` +
    (info.look_age_s === null || info.look_age_s === undefined
      ? " · no planner look"
      : ` · ${info.detections.length} detection${info.detections.length === 1 ? "" : "s"}` +
        ` (the planner's look ${fixed(info.look_age_s, 1)} s ago)`);
  redraw();
}

/** A click on the image: that pixel's object becomes the target (POST /api/target/pixel). */
function pickPixel(event) {
  const info = ui.frame;
  if (!info) {
    toast("No camera frame yet", "warn");
    return;
  }
  const rect = image().getBoundingClientRect();
  const clamp = (v, hi) => Math.min(Math.max(v, 0), hi);
  const u = clamp(((event.clientX - rect.left) * info.width_px) / rect.width, info.width_px - 1);
  const v = clamp(((event.clientY - rect.top) * info.height_px) / rect.height, info.height_px - 1);
  ui.click = { u, v, camera: info.camera, time: performance.now() };
  redraw();
  const body = { camera: info.camera, u_px: Math.round(u * 10) / 10, v_px: Math.round(v * 10) / 10 };
  command(null, () => api.call("target_pixel", body), (reply) =>
    toast(`Target set at ${vector(reply.point_base_m)} m (robot frame)`, "success"),
  );
}

/** The camera picker (the robot's cameras, from /commands.js), the image's clicks, the overlay's resize. */
export function wireCamera() {
  const select = $("camera-select");
  select.replaceChildren(...CAMERAS.map((name) => el("option", { value: name, text: name })));
  select.addEventListener("change", (event) =>
    command(null, () => api.call("camera", { camera: event.target.value })),
  );
  window.addEventListener("resize", redraw);
  image().addEventListener("click", pickPixel);
}

/** The calibration line: each camera calibrated how long ago, or on the datasheet's figures. */
export async function loadCalibration() {
  const line = $("calibration-info");
  try {
    const status = await api.call("calibration", { quiet: true });
    const parts = Object.entries(status.cameras).map(([name, c]) =>
      c.calibrated
        ? `${name} calibrated ${ageText(c.age_s)} ago (fx ${c.fx_px} px, RMS ${c.rms_px} px, ${c.views} views)`
        : `${name} on the datasheet's figures (not calibrated)`,
    );
    line.textContent = `Calibration: ${parts.join("; ")}${status.error ? ` (camera file: ${status.error})` : ""}`;
    line.dataset.calibrated = String(Object.values(status.cameras).some((c) => c.calibrated));
  } catch (_) {
    line.textContent = "Calibration: unknown";
  }
}
