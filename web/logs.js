// The recorded flights and process logs of the gcs (GET /api/logs), newest first, each a download link.
import { get } from "./api.js";

const FLIGHT = /\.(mcap|xwlog)$/;

function size(bytes) {
  return bytes >= 1e6 ? `${(bytes / 1e6).toFixed(1)} MB` : `${Math.max(1, Math.round(bytes / 1e3))} kB`;
}

export async function refreshLogs(list, onError) {
  let logs;
  try {
    logs = await get("/api/logs");
  } catch (err) {
    onError(err);
    return;
  }
  logs.sort((a, b) => b.modified - a.modified);
  list.replaceChildren(...logs.map((entry) => {
    const li = document.createElement("li");
    li.dataset.testid = "log-entry";
    const a = document.createElement("a");
    a.href = `/api/logs/${encodeURIComponent(entry.name)}`;
    a.textContent = entry.name;
    a.download = entry.name;
    const meta = document.createElement("span");
    meta.className = "muted";
    const kind = entry.name.endsWith(".mcap") ? "flight (MCAP)" : entry.name.endsWith(".xwlog") ? "onboard log"
      : "process log";
    meta.textContent = ` ${kind}, ${size(entry.size)}, ${new Date(1000 * entry.modified).toLocaleTimeString()}`;
    li.append(a, meta);
    if (FLIGHT.test(entry.name)) li.classList.add("flight");
    return li;
  }));
}
