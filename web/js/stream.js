/* The live stream (/api/stream): state, frames, plan and map pushed as the robot makes them. */
import { api } from "./api.js";
import { auth } from "./auth.js";

let streaming = false;

/** Whether a stream is open: the pollers of what it pushes stand aside meanwhile. */
export const isStreaming = () => streaming;

/** One websocket for this login (this app's own robot only). It reopens after a drop (the pollers carry on
 * meanwhile) and ends with the login. handlers: `state`, `plan`, `map`, `fault`, each given its topic's
 * data, and `frame(info, blob)`, awaited: stale frames are dropped, never queued. */
export function openStream(generation, handlers) {
  if (generation !== auth.generation || !window.WebSocket || api.robot) return;
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/api/stream`);
  socket.binaryType = "arraybuffer";
  let painting = false;
  let latest = null; // the newest frame not painted yet
  const stats = { frames: 0, states: 0, glassMs: [], open: false };
  window.__pepperGraspStream = stats; // what the serve bench reads: frames painted, states, delays
  socket.onopen = () => {
    if (generation !== auth.generation) return socket.close();
    streaming = stats.open = true;
  };
  socket.onmessage = async (message) => {
    if (generation !== auth.generation) return socket.close();
    if (typeof message.data === "string") {
      const { topic, data } = JSON.parse(message.data);
      if (topic === "state") stats.states += 1;
      if (topic !== "frame" && Object.hasOwn(handlers, topic)) handlers[topic](data);
      return;
    }
    if (document.hidden) return;
    latest = message.data; // a frame that comes while the last is painted replaces any waiting one
    if (painting) return;
    painting = true;
    try {
      while (latest) {
        const data = latest;
        latest = null;
        const bytes = new DataView(data);
        const length = bytes.getUint32(0);
        const info = JSON.parse(new TextDecoder().decode(new Uint8Array(data, 4, length)));
        await handlers.frame(info, new Blob([new Uint8Array(data, 4 + length)], { type: "image/jpeg" }));
        stats.frames += 1;
        if (info.captured_wall_s) stats.glassMs.push(Date.now() - info.captured_wall_s * 1000);
        if (stats.glassMs.length > 200) stats.glassMs.shift();
      }
    } finally {
      painting = false;
    }
  };
  socket.onclose = () => {
    streaming = stats.open = false;
    if (generation === auth.generation) setTimeout(() => openStream(generation, handlers), 2000);
  };
}
