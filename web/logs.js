// The recorded flights and process logs of the gcs (GET /api/logs), newest first, each a download link; each
// flight (.mcap) also has a Replay button.
import { get } from "./api.js";

const FLIGHT = /\.(mcap|xwlog)$/;

/** @param {number} bytes */
function size(bytes) {
  return bytes >= 1e6 ? `${(bytes / 1e6).toFixed(1)} MB` : `${Math.max(1, Math.round(bytes / 1e3))} kB`;
}

/**
 * The list is rebuilt only when it changed, so a button is not swapped away under the pointer.
 * @param {HTMLElement} list
 * @param {(err: Error) => void} onError
 * @param {{ start(name: string): void; canReplay(): boolean; current(): string | null }} replay
 */
export async function refreshLogs(list, onError, replay) {
  /** @type {import("./types/wire").LogEntry[]} */
  let logs;
  try {
    logs = await get("/api/logs");
  } catch (err) {
    onError(err);
    return;
  }
  logs.sort((a, b) => b.modified - a.modified);
  const can = replay.canReplay();
  const current = replay.current();
  const sig = `${can}|${current}|${logs.map((e) => `${e.name}:${e.size}:${e.modified}`).join(",")}`;
  if (list.dataset.sig === sig) return;
  list.dataset.sig = sig;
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
    if (entry.name.endsWith(".mcap")) {
      const btn = document.createElement("button");
      btn.className = "small replay-btn";
      btn.dataset.testid = "replay-btn";
      btn.dataset.log = entry.name;
      btn.textContent = entry.name === current ? "Replaying" : "Replay";
      btn.disabled = !can;
      btn.title = can ? "play this flight back in the 3D view and the plots"
        : "replay needs the viewer or operator token (open the console with ?token=...)";
      btn.addEventListener("click", () => replay.start(entry.name));
      li.append(btn, document.createTextNode(" "));
    }
    li.append(a, meta);
    if (FLIGHT.test(entry.name)) li.classList.add("flight");
    if (entry.name === current) li.classList.add("replaying");
    return li;
  }));
}
