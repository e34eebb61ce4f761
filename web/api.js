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
 * The gcs's error detail (every 4xx and 5xx of the API: ``{"detail": {code, message, ...}}``, gcs/api/errors.py):
 * ``code`` for the page, ``message`` for the operator, and what applies of reason, mode, failing, holder,
 * violations, report and errors.
 * @typedef {import("./types/wire").ErrorDetail} ErrorDetail
 */

export class ApiError extends Error {
  /**
   * @param {number} status HTTP status (0: no answer)
   * @param {ErrorDetail | string} detail the gcs's error detail, or the text of an answer that is not one (no
   *   answer at all, a page of something between the console and the gcs)
   * @param {string} method
   * @param {string} path
   */
  constructor(status, detail, method, path) {
    super(`HTTP ${status}: ${describeDetail(detail)}`);
    this.status = status;
    /** @type {ErrorDetail | null} */
    this.detail = typeof detail === "string" ? null : detail;
    /** @type {ErrorDetail["code"] | null} */
    this.code = this.detail ? this.detail.code : null;
    this.method = method;
    this.path = path;
  }
}

/**
 * A refusal in a line (or a few): the message, then the vehicle's mode, every failing check and every violation.
 * @param {ErrorDetail | string | null | undefined} detail
 */
export function describeDetail(detail) {
  if (detail == null) return "no detail";
  if (typeof detail === "string") return detail;
  const parts = [detail.message || detail.code];
  if (detail.mode) parts.push(`mode ${detail.mode}`);
  if (detail.failing && detail.failing.length) parts.push("failing: " + detail.failing.join("; "));
  if (detail.violations && detail.violations.length) {
    parts.push("violations: " + detail.violations.map((v) => v.message || v.check).join("; "));
  }
  return parts.join(" — ");
}

/**
 * The error detail of a refused request's parsed body: the gcs's ``detail`` when it has the one shape, else the
 * body's text (or the status line).
 * @param {unknown} data
 * @param {string} statusText
 * @returns {ErrorDetail | string}
 */
function errorDetail(data, statusText) {
  if (data && typeof data === "object" && "detail" in data) {
    const d = /** @type {{ detail: unknown }} */ (data).detail;
    if (d && typeof d === "object" && "code" in d && "message" in d) return /** @type {ErrorDetail} */ (d);
    return JSON.stringify(d);
  }
  return typeof data === "string" && data ? data.trim() : statusText;
}

/**
 * A request to the gcs: the parsed JSON answer, or ApiError with the refusal's detail.
 * @param {string} method
 * @param {string} path
 * @param {unknown} [body] sent as JSON
 * @returns {Promise<any>} the route's answer (its type is the caller's: see types/wire.d.ts)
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
  if (!r.ok) throw new ApiError(r.status, errorDetail(data, r.statusText), method, path);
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
