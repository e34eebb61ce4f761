// REST and WebSocket plumbing: the token, this tab's console id, requests, and readable refusals.

const TOKEN_KEY = "xwing.token";
const CONSOLE_KEY = "xwing.console";

/** The token from ?token= (then removed from the address bar so it is not shared or bookmarked) or this tab's. */
function readToken() {
  const url = new URL(window.location.href);
  if (url.searchParams.has("token")) {
    const t = url.searchParams.get("token");
    if (t) sessionStorage.setItem(TOKEN_KEY, t);
    else sessionStorage.removeItem(TOKEN_KEY);
    url.searchParams.delete("token");
    history.replaceState(history.state, "", url.pathname + url.search + url.hash);
  }
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

/** A random id per tab; kept in sessionStorage so a reload keeps this tab's control of a vehicle. */
function readConsoleId() {
  let id = sessionStorage.getItem(CONSOLE_KEY);
  if (!id) {
    // getRandomValues works on plain-HTTP LAN addresses too, where crypto.randomUUID is unavailable.
    const b = crypto.getRandomValues(new Uint8Array(6));
    id = "web-" + Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
    sessionStorage.setItem(CONSOLE_KEY, id);
  }
  return id;
}

export const token = readToken();
export const consoleId = readConsoleId();

/**
 * A refusal's ``detail``: a string, an object ({reason, failing, mode, violations, holder, report}) or pydantic's
 * list of {loc, msg}.
 * @typedef {string | RefusalDetail | { loc?: (string | number)[]; msg: string }[] | null} Detail
 * @typedef {{ reason?: string; mode?: string | null; failing?: string[]; holder?: string;
 *   violations?: import("./types/rest").Violation[]; report?: import("./types/rest").Report }} RefusalDetail
 */

export class ApiError extends Error {
  /**
   * @param {number} status HTTP status (0: no answer)
   * @param {Detail} detail
   * @param {string} method
   * @param {string} path
   */
  constructor(status, detail, method, path) {
    super(`HTTP ${status}: ${describeDetail(detail)}`);
    this.status = status;
    this.detail = detail;
    this.method = method;
    this.path = path;
  }
}

/**
 * One line (or a few) from a 4xx body's detail: a string, {reason, failing, mode, violations}, or pydantic's list.
 * @param {Detail | undefined} detail
 */
export function describeDetail(detail) {
  if (detail == null) return "no detail";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((e) => `${(e.loc || []).filter((x) => x !== "body").join(".") || "body"}: ${e.msg}`).join("; ");
  }
  const parts = [detail.reason || "refused"];
  if (detail.mode) parts.push(`mode ${detail.mode}`);
  if (detail.failing && detail.failing.length) parts.push("failing: " + detail.failing.join("; "));
  if (detail.violations && detail.violations.length) {
    parts.push("violations: " + detail.violations.map((v) => v.message || v.check).join("; "));
  }
  return parts.join(" — ");
}

/**
 * A request to the gcs: the parsed JSON answer, or ApiError with the refusal's detail.
 * @param {string} method
 * @param {string} path
 * @param {unknown} [body] sent as JSON
 * @returns {Promise<any>} the route's answer (its type is the caller's: see types/wire.d.ts and types/rest.d.ts)
 */
export async function api(method, path, body) {
  /** @type {Record<string, string>} */
  const headers = { "X-Xwing-Console": consoleId };
  if (token) headers.Authorization = `Bearer ${token}`;
  /** @type {RequestInit} */
  const init = { method, headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let r;
  try {
    r = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, `the gcs did not answer (${err.message})`, method, path);
  }
  let data = null;
  const text = await r.text();
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!r.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : (data || r.statusText);
    throw new ApiError(r.status, detail, method, path);
  }
  return data;
}

/** @param {string} path */
export const get = (path) => api("GET", path);
/**
 * @param {string} path
 * @param {unknown} [body]
 */
export const post = (path, body) => api("POST", path, body);
/** @param {string} path */
export const del = (path) => api("DELETE", path);

/**
 * ws:// or wss:// URL of a path on this gcs (no token in it: the token travels as a subprotocol).
 * @param {string} path
 */
export function wsUrl(path) {
  const scheme = window.location.protocol === "https:" ? "wss" : "ws";
  return `${scheme}://${window.location.host}${path}`;
}

/**
 * @param {string} vid
 * @param {number} rate state and telemetry frames per second, at most
 */
export function streamUrl(vid, rate) {
  return wsUrl(`/api/vehicles/${encodeURIComponent(vid)}/stream?rate=${rate}`);
}

/**
 * A WebSocket to the gcs with this tab's token. A browser cannot set headers on a WebSocket, so the token goes
 * as an offered subprotocol "xwing-token.TOKEN" beside "xwing", the one the gcs accepts (never in the URL,
 * which ends up in logs and histories).
 * @param {string} url
 */
export function openSocket(url) {
  return new WebSocket(url, token ? ["xwing", `xwing-token.${token}`] : ["xwing"]);
}
