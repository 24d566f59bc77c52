/* Numbers, times and sizes as the pages show them ("–" for a value that is missing). */

export const isNumber = (v) => typeof v === "number" && Number.isFinite(v);
export const fixed = (v, digits = 2) => (isNumber(v) ? v.toFixed(digits) : "–");
export const seconds = (v, digits = 1) => (isNumber(v) ? `${v.toFixed(digits)} s` : "–");
export const degrees = (rad) => (isNumber(rad) ? `${((rad * 180) / Math.PI).toFixed(0)}°` : "–");
export const wallTime = (s) => (isNumber(s) ? new Date(s * 1000).toLocaleString() : "–");
export const vector = (v, digits = 2) => (Array.isArray(v) ? `(${v.map((x) => fixed(x, digits)).join(", ")})` : "–");

/** A file size: "512 B", "3.2 KiB", "1.5 MiB". */
export function bytes(n) {
  if (!isNumber(n)) return "–";
  if (n < 1024) return `${n} B`;
  if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / 1024 / 1024).toFixed(1)} MiB`;
}

/** "3 days", "5 hours", "12 minutes": how long ago a calibration was made. */
export function ageText(seconds) {
  const units = [["day", 86400], ["hour", 3600], ["minute", 60]];
  for (const [name, size] of units) {
    const n = Math.floor(seconds / size);
    if (n >= 1) return `${n} ${name}${n === 1 ? "" : "s"}`;
  }
  return "moments";
}
