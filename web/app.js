// The operator console: vehicle selection, the live stream and its status strip, commands, plots, events.

import { ApiError, consoleId, del, describeDetail, get, openSocket, post, streamUrl, token } from "./api.js";
import { applyInputBounds } from "./bounds.js";
import { holdToConfirm } from "./hold.js";
import { refreshLogs } from "./logs.js";
import { Instruments } from "./instruments.js";
import { Map2D } from "./map2d.js";
import { EPM_MIN_DISTANCE, LivePlots } from "./plots.js";
import { Replay } from "./replay.js";
import { initSimPanel } from "./sim.js";
import { TrajectoryPanel } from "./trajectory.js";
import { $, button, iframe, input, select } from "./dom.js";

/**
 * @typedef {import("./types/wire").State} State
 * @typedef {import("./types/wire").Telemetry} Telemetry
 * @typedef {import("./types/wire").Status} Status
 * @typedef {import("./types/wire").Event} VehicleEvent
 * @typedef {import("./types/wire").CommandReply} CommandReply
 * @typedef {import("./types/wire").ConsoleLimits} ConsoleLimits
 * @typedef {import("./types/wire").Band} Band
 * @typedef {import("./types/wire").SimControl} SimControl
 * @typedef {import("./types/wire").VehicleSummary} VehicleSummary
 * @typedef {import("./types/wire").VehicleDetail} VehicleDetail
 * @typedef {import("./types/wire").Airframe} Airframe
 * @typedef {import("./types/wire").TrimCurve} TrimCurve
 * @typedef {{ kind: "clock"; ping: number; wall: number }} ClockReply the gcs's answer to a clock ping
 * @typedef {State | Telemetry | Status | VehicleEvent | ClockReply} StreamMessage what the vehicle stream sends
 * @typedef {{ wall?: number; level?: string; topic?: string; text?: string }} LogLine an event log line: a
 *   vehicle's Event, or the console's own
 * @typedef {"ok" | "warn" | "bad" | ""} Level
 */

/** Frames per second asked of the stream: plots sample at 10 Hz, the distance integral wants a few more. */
const STREAM_RATE = 25;
const VEHICLES_PERIOD_MS = 1500;
const LOGS_PERIOD_MS = 5000;
const EVENTS_PERIOD_MS = 5000;
/** The limits are asked for again this often [ms]: a script may change the supervisor's parameters. */
const LIMITS_PERIOD_MS = 10_000;
const RENDER_PERIOD_MS = 200;
const STALE_MS = 3000;
const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 10_000;
const MAX_EVENTS = 300;
/** The age of the newest state when it reaches this page [s]: amber, then red above these (the console's own). */
const LATENCY_BAND = { warn: 0.1, bad: 0.2 };
/** The page asks the gcs for its clock this often [ms], after CLOCK_BURST pings CLOCK_BURST_MS apart when the
 * stream opens. */
const CLOCK_PING_MS = 5000;
const CLOCK_BURST = 10;
const CLOCK_BURST_MS = 300;
/** Latency samples kept for the shown p95 [ms]. */
const LATENCY_WINDOW_MS = 60_000;
/** Battery shown amber below this share, red below the other [%] (of the vehicle's cell-voltage span). */
const BATTERY_WARN_PCT = 40;
const BATTERY_BAD_PCT = 20;

/** @returns {{ armed: boolean; dist: number; e0: number | null; last: State["position"] | null; epm: number | null }} */
const newEnergy = () => ({ armed: false, dist: 0, e0: null, last: null, epm: null });

const app = {
  /** @type {"operator" | "viewer" | null} */
  role: null,
  /** @type {string | null} */
  vid: null,
  /** @type {VehicleSummary[]} */
  vehicles: [],
  /** @type {Status | null} */
  status: null,
  /** @type {State | null} */
  state: null,
  /** @type {Telemetry | null} */
  telemetry: null,
  /** @type {ConsoleLimits | null} the selected vehicle's (GET /api/vehicles/{id}/limits); null: not yet known */
  limits: null,
  /** @type {TrimCurve | null} the selected vehicle's airframe's (GET /api/airframes/{name}/trim); null: not yet known */
  trim: null,
  /** @type {number | null} smoothed age of the newest state on arrival [s], on the gcs's clock */
  latency: null,
  /** @type {{ t: number; age: number }[]} arrival time [ms, page clock] and age [s] of the states of the last minute */
  latencies: [],
  /** The gcs's clock minus this page's [ms], from the fastest clock ping (NTP's way); 0 until one came back. */
  clockOffsetMs: 0,
  /** Round trip of the ping the offset came from [ms]; Infinity: none yet. */
  clockRttMs: Infinity,
  /** @type {number | undefined} */
  pingTimer: undefined,
  lastFrameMs: 0,
  /** @type {WebSocket | null} */
  ws: null,
  wsLive: false,
  streamLost: false,  // the last stream closed on its own (not replaced): the next open renews the 3D session
  backoff: BACKOFF_MIN_MS,
  /** @type {number | undefined} */
  reconnectTimer: undefined,
  /** @type {Set<string>} */
  eventKeys: new Set(),
  /** @type {number[]} the shown events' wall times, newest first */
  events: [],
  energy: newEnergy(),
  busy: false,
};

// ---- messages and the event log ----------------------------------------------------------------------
/**
 * @param {string} text
 * @param {string} [level] info, ok or error
 */
function report(text, level = "info") {
  const m = $("message");
  m.textContent = text;
  m.className = `message ${level}`;
}

/**
 * @param {string} what
 * @param {Error} err an ApiError carries the server's detail
 */
function refused(what, err) {
  const detail = err instanceof ApiError ? err.detail : null;
  const status = err instanceof ApiError && err.status ? ` (HTTP ${err.status})` : "";
  let text = `${what} refused${status}: ${detail ? describeDetail(detail) : err.message.replace(/^HTTP \d+: /, "")}`;
  if (detail && detail.code === "controlled_by_other") text += " — press “Take control” to take over";
  report(text, "error");
  logEvent({ wall: Date.now() / 1000, level: "error", topic: "console", text });
}

/** @param {LogLine} e */
function eventKey(e) {
  return `${e.wall}|${e.topic}|${e.text}`;
}

/** @param {LogLine} e */
function logEvent(e) {
  const key = eventKey(e);
  if (app.eventKeys.has(key)) return;
  app.eventKeys.add(key);
  const li = document.createElement("li");
  li.className = e.level || "info";
  const t = document.createElement("span");
  t.className = "t";
  t.textContent = new Date((e.wall || Date.now() / 1000) * 1000).toLocaleTimeString([], { hour12: false });
  const topic = document.createElement("span");
  topic.className = "topic";
  topic.textContent = e.topic || "event";
  li.append(t, topic, document.createTextNode(e.text || ""));
  const list = $("event-log");
  // Newest first; the GET history can arrive after live events, so insert by time.
  const wall = e.wall || 0;
  let i = 0;
  while (i < app.events.length && app.events[i] > wall) i++;
  list.insertBefore(li, list.children[i] || null);
  app.events.splice(i, 0, wall);
  while (app.events.length > MAX_EVENTS) {
    app.events.pop();
    list.lastElementChild?.remove();
  }
}

function clearEvents() {
  $("event-log").replaceChildren();
  app.events = [];
  app.eventKeys.clear();
}

/** @param {string} vid */
async function loadEvents(vid) {
  try {
    /** @type {VehicleEvent[]} */
    const events = await get(`/api/vehicles/${encodeURIComponent(vid)}/events?limit=200`);
    if (vid === app.vid) events.forEach(logEvent);
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 404)) refused("events", err);
  }
}

// ---- role ---------------------------------------------------------------------------------------
async function loadRole() {
  try {
    /** @type {import("./types/wire").WhoAmI} */
    const who = await get("/api/whoami");
    app.role = who.role;
  } catch {
    app.role = null;
  }
  const operator = app.role === "operator";
  const badge = $("role");
  badge.textContent = operator ? "operator" : `read-only (${app.role === "viewer" ? "viewer token" : "no token"})`;
  badge.className = `badge ${operator ? "ok" : "warn"}`;
  badge.title = operator ? `operator; this tab's console id is ${consoleId}`
    : "open the console with ?token=OPERATOR_TOKEN to command vehicles";
  $("readonly-note").hidden = operator;
  applyEnabled();
}

/** Command controls: only for an operator; the airframe switch also only while disarmed. */
function applyEnabled() {
  const operator = app.role === "operator";
  const have = Boolean(app.vid);
  /** @type {NodeListOf<HTMLButtonElement | HTMLInputElement | HTMLSelectElement>} */
  const controls = document.querySelectorAll("button.cmd, .op, #btn-takeover, #btn-release, #sim-motor, #panel-sim input");
  controls.forEach((el) => { el.disabled = !operator || !have || app.busy; });
  const st = app.status;
  const disarmed = st && st.mode === "disarmed" && !st.armed;
  button("btn-airframe").disabled = !operator || !have || !disarmed || app.busy;
  select("airframe-select").disabled = !operator || !have || app.busy;
  $("btn-airframe").title = disarmed ? "the vehicle's processes restart with the chosen airframe"
    : "only when the vehicle is disarmed";
}

// ---- vehicles -----------------------------------------------------------------------------------
async function refreshVehicles() {
  /** @type {VehicleSummary[]} */
  let list;
  try {
    list = await get("/api/vehicles");
  } catch {
    return;
  }
  app.vehicles = list;
  const sel = select("vehicle-select");
  const sig = list.map((v) => `${v.id}:${v.mode}:${v.online}`).join(",");
  if (sel.dataset.sig !== sig) {
    sel.dataset.sig = sig;
    const keep = app.vid;
    const opts = list.map((v) => new Option(`${v.id} — ${v.mode || "?"}${v.online ? "" : " (offline)"}`, v.id));
    if (keep && !list.some((v) => v.id === keep)) opts.push(new Option(`${keep} — gone`, keep));
    if (!opts.length) opts.push(new Option("(no vehicles)", ""));
    sel.replaceChildren(...opts);
    sel.value = keep || (list[0] ? list[0].id : "");
  }
  if (!app.vid && list.length) selectVehicle(list[0].id);
  const v = list.find((x) => x.id === app.vid);
  if (v && app.vid) {
    $("vehicle-summary").textContent = `${v.airframe || "?"} · ${v.controller || "?"}${v.online ? "" : " · offline"}`;
    const ctl = $("st-control");
    ctl.textContent = v.controlled_by == null ? "free" : v.controlled_by === consoleId ? "this console" : v.controlled_by;
    ctl.className = `v ${v.controlled_by && v.controlled_by !== consoleId ? "warn-text" : ""}`;
    if (!app.wsLive) {
      // No live stream (no token, or reconnecting): fall back on the REST snapshot.
      try {
        /** @type {VehicleDetail} */
        const d = await get(`/api/vehicles/${encodeURIComponent(app.vid)}`);
        if (d.status) onStatus(d.status);
        if (d.state) onState(d.state);
        if (d.telemetry) onTelemetry(d.telemetry);
      } catch {
        // the next poll tries again
      }
    }
  }
}

/** @param {string} vid "" for none */
function selectVehicle(vid) {
  if (vid === app.vid) return;
  app.vid = vid || null;
  select("vehicle-select").value = vid || "";
  app.status = app.state = app.telemetry = null;
  app.limits = null;
  app.trim = null;
  app.latency = null;
  app.latencies = [];
  app.energy = newEnergy();
  for (const other of app.vehicles) map.remove(other.id);
  instruments.clear();
  plots.clear();
  replay.refill();
  clearEvents();
  applyEnabled();
  connect();
  if (vid) {
    loadEvents(vid);
    loadLimits(vid);
  }
}

/**
 * The numbers the status strip colours the vehicle's readings by, from the gcs (its airframe's cells, its
 * supervisor's limits); until they come, the strip shows the readings without colours or a percentage.
 * @param {string} vid
 * @param {boolean} [quiet] a refresh: a failure keeps the limits the strip has and says nothing
 */
async function loadLimits(vid, quiet = false) {
  try {
    /** @type {ConsoleLimits} */
    const lim = await get(`/api/vehicles/${encodeURIComponent(vid)}/limits`);
    if (vid !== app.vid) return;
    app.limits = lim;
    map.setHall(lim.geofence);
    const span = `${lim.cell_empty}-${lim.cell_full} V per cell`;
    $("st-battery-cell").title = lim.cells
      ? `% estimated from the pack voltage: ${lim.cells}S, linear between ${span}; it reads low under load`
      : "no percentage: the gcs does not know this vehicle's airframe (its cell count)";
    $("st-link-cell").title = `age of the last FC heartbeat seen by the vehicle (status fc_link_age; lost after ${lim.fc_link_age.bad} s)`;
    $("st-mocap-cell").title = `age of the last mocap pose on the vehicle (estimate lost after ${lim.mocap_age.bad} s)`;
    $("st-gcs-cell").title = `age of the last gcs heartbeat on the vehicle (hold after ${lim.gcs_age.bad} s)`;
    $("st-indi-cell").title = "norm of the INDI moment residual (telemetry indi_residual) [N m]; hover ~0.7, "
      + `3 g circle ~1.6; amber above ${lim.indi_residual.warn}, red above ${lim.indi_residual.bad}`;
  } catch (err) {
    if (!quiet && !(err instanceof ApiError && err.status === 404)) refused("limits", err);
  }
}

/**
 * The trim's power against speed for the vehicle's airframe, drawn beside the measured power.
 * @param {string} vid
 * @param {string} airframe
 */
async function loadTrim(vid, airframe) {
  try {
    /** @type {TrimCurve} */
    const curve = await get(`/api/airframes/${encodeURIComponent(airframe)}/trim`);
    if (vid === app.vid) app.trim = curve;
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 404)) refused("trim", err);
  }
}

/**
 * The trim at a speed, linear between the curve's points; null outside it or where no trim exists.
 * @param {number} speed [m/s]
 * @returns {{ power: number; branch: string } | null}
 */
function trimAt(speed) {
  const pts = app.trim ? app.trim.points : null;
  if (!pts || !(speed >= 0)) return null;
  const i = Math.floor(speed);
  if (i >= pts.length) return null;
  const a = pts[i];
  const b = pts[Math.min(i + 1, pts.length - 1)];
  if (!a || !b) return null;
  const f = speed - i;
  // Across a change of branch the power jumps: no line through the gap, the nearer point's.
  if (a.branch !== b.branch) return f < 0.5 ? { power: a.power, branch: a.branch } : { power: b.power, branch: b.branch };
  return { power: a.power + f * (b.power - a.power), branch: a.branch };
}

/**
 * The branch the vehicle is on, from what it measures: hover, quad-like, or wing-borne from 70 % lift.
 * @param {Telemetry} tel
 * @param {number} speed horizontal [m/s]
 */
function branchOf(tel, speed) {
  // The threshold is the gcs's (its trim curves' branch names use the same), once the limits are known.
  const borne = app.limits ? app.limits.wing_lift_share_borne : Infinity;
  if (tel.wing_lift_share != null && tel.wing_lift_share >= borne) return "wing-borne";
  return speed < 1 ? "hover" : "quad-like";
}

// ---- the live stream ----------------------------------------------------------------------------
/**
 * @param {string} text
 * @param {Level} [level]
 */
function setConn(text, level) {
  const c = $("conn-state");
  c.textContent = text;
  c.className = `badge ${level || ""}`;
}

function connect() {
  clearTimeout(app.reconnectTimer);
  if (app.ws) {
    const old = app.ws;
    app.ws = null;
    old.close();
  }
  app.wsLive = false;
  if (!app.vid) {
    setConn("no vehicle", "");
    return;
  }
  if (!token) {
    setConn("no live stream without a token (REST every 1.5 s)", "warn");
    return;
  }
  const vid = app.vid;
  app.clockRttMs = Infinity;  // a new connection measures its own offset
  const ws = openSocket(streamUrl(vid, STREAM_RATE));
  app.ws = ws;
  setConn("connecting…", "warn");
  ws.onopen = () => {
    if (app.ws !== ws) return;
    setConn("stream open", "ok");
    const ping = () => {
      if (app.ws === ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ ping: performance.now() }));
    };
    clearInterval(app.pingTimer);
    // A burst first (a busy page answers some late: the fastest round trip is the one to trust), then slower.
    let burst = CLOCK_BURST;
    ping();
    app.pingTimer = setInterval(() => {
      ping();
      if (--burst === 0) {
        clearInterval(app.pingTimer);
        app.pingTimer = setInterval(ping, CLOCK_PING_MS);
      }
    }, CLOCK_BURST_MS);
    // Back after a lost stream: the gcs may have restarted and forgotten the 3D view's session cookie.
    if (app.streamLost) renewView3dSession();
    app.streamLost = false;
  };
  ws.onmessage = (e) => {
    if (app.ws !== ws) return;
    if (!app.wsLive) {
      app.wsLive = true;
      app.backoff = BACKOFF_MIN_MS;  // only a stream that delivers counts as recovered
    }
    app.lastFrameMs = Date.now();
    /** @type {StreamMessage} */
    let msg;
    try {
      msg = JSON.parse(e.data);
    } catch {
      return;
    }
    dispatch(msg);
  };
  ws.onclose = (e) => {
    if (app.ws !== ws) return;
    app.ws = null;
    app.wsLive = false;
    clearInterval(app.pingTimer);
    const wait = app.backoff;
    app.backoff = Math.min(app.backoff * 2, BACKOFF_MAX_MS);
    app.streamLost = true;
    const why = e.reason ? `: ${e.reason}` : e.code ? ` (${e.code})` : "";
    setConn(`stream closed${why}; reconnecting in ${(wait / 1000).toFixed(1)} s`, "bad");
    app.reconnectTimer = setTimeout(() => {
      if (app.vid === vid) connect();
    }, wait);
  };
}

/** @param {StreamMessage} msg */
function dispatch(msg) {
  switch (msg.kind) {
    case "clock": onClock(msg); break;
    case "state": onState(msg); break;
    case "telemetry": onTelemetry(msg); break;
    case "status": onStatus(msg); break;
    case "event": logEvent(msg); break;
    default: break;
  }
}

/** @param {readonly number[]} v */
const norm = (v) => Math.hypot(v[0], v[1], v[2]);
/** The selected vehicle's horizontal speed [m/s] (its estimate; the trim's airspeed in still air). */
const hspeed = () => (app.state ? Math.hypot(app.state.velocity[0], app.state.velocity[1]) : 0);

/**
 * A clock ping came back: the gcs's clock read ``wall`` half-way through the round trip (within half of it).
 * The fastest round trip of the stream gives the offset; a link that got slower keeps the better estimate.
 * @param {ClockReply} c
 */
function onClock(c) {
  const back = performance.now();
  const rtt = back - c.ping;
  if (!(rtt >= 0) || rtt > app.clockRttMs) return;
  app.clockRttMs = rtt;
  // performance.now() counts from the page's timeOrigin (UNIX ms): both ends on the UNIX time line.
  app.clockOffsetMs = c.wall * 1000 - (performance.timeOrigin + (c.ping + back) / 2);
}

/** This page's estimate of the gcs's UNIX time [ms]. */
const gcsNowMs = () => performance.timeOrigin + performance.now() + app.clockOffsetMs;

/** The 95th percentile of the last minute's state ages [s], null before the first. */
function latencyP95() {
  const ages = app.latencies.map((x) => x.age).sort((a, b) => a - b);
  return ages.length ? ages[Math.min(ages.length - 1, Math.floor(0.95 * ages.length))] : null;
}

/** @param {State} st */
function onState(st) {
  if (app.state && st.seq === app.state.seq && st.t === app.state.t) return;
  app.state = st;
  // The state's age as it arrives: its wall stamp (the vehicle's clock, which the gcs shares in SITL and on a
  // synchronised hall network) against the gcs's clock as this page estimates it.
  const lat = gcsNowMs() / 1000 - st.wall;
  app.latency = app.latency == null ? lat : 0.9 * app.latency + 0.1 * lat;
  const now = performance.now();
  app.latencies.push({ t: now, age: lat });
  while (app.latencies.length && app.latencies[0].t < now - LATENCY_WINDOW_MS) app.latencies.shift();
  const en = app.energy;
  if (en.armed && en.last) {
    en.dist += Math.hypot(st.position[0] - en.last[0], st.position[1] - en.last[1], st.position[2] - en.last[2]);
  }
  en.last = st.position;
  if (app.vid) map.update(app.vid, st.position, st.q_wxyz, true);
  feedInstruments();
  if (replay.active) return;  // the plots show the replay; the status strip stays live
  const x = st.wall * 1000;
  plots.add("poserr", x, [st.position_error]);
  plots.add("altitude", x, [st.position[2], st.ref_position[2]]);
  plots.add("speed", x, [norm(st.velocity), norm(st.ref_velocity)]);
}

/** @param {Telemetry} tel */
function onTelemetry(tel) {
  if (app.telemetry && tel.seq === app.telemetry.seq && tel.t === app.telemetry.t) return;
  app.telemetry = tel;
  const en = app.energy;
  if (en.armed && en.e0 == null) en.e0 = tel.energy;
  en.epm = en.armed && en.e0 != null && en.dist >= EPM_MIN_DISTANCE ? (tel.energy - en.e0) / en.dist : en.epm;
  if (replay.active) return;
  const x = tel.wall * 1000;
  plots.add("thrust", x, tel.motor_thrust);
  plots.add("battery", x, [tel.battery_voltage, tel.battery_current]);
  const trim = trimAt(hspeed());
  plots.add("power", x, [tel.power, trim ? trim.power : null]);
  plots.add("epm", x, [en.armed ? en.epm : null]);
  plots.add("lift", x, [tel.wing_lift_share == null ? null : 100 * tel.wing_lift_share]);
  plots.add("indi", x, [norm(tel.indi_residual)]);
}

/** The instruments take the newest state with the newest telemetry, once per state: a redraw per telemetry
 * too doubled their cost on the page's thread for bars at most one telemetry period (40 ms) fresher. */
function feedInstruments() {
  const st = app.state;
  if (!st) return;
  const tel = app.telemetry;
  instruments.update({
    q_wxyz: st.q_wxyz, position: st.position, velocity: st.velocity,
    wing_lift_share: tel ? tel.wing_lift_share : null, motor_thrust: tel ? tel.motor_thrust : null,
    thrust_max: app.limits ? app.limits.max_thrust_per_motor : null,
    wing_borne: app.limits ? app.limits.wing_lift_share_borne : null,
  });
}

/** @param {Status} st */
function onStatus(st) {
  const prev = app.status;
  app.status = st;
  const en = app.energy;
  if (st.armed && !en.armed) {
    // A new flight: energy and distance count from the arming.
    en.dist = 0;
    en.epm = null;
    en.e0 = app.telemetry ? app.telemetry.energy : null;
  }
  en.armed = st.armed;
  if (!prev || prev.mode !== st.mode || prev.armed !== st.armed) applyEnabled();
  if (!prev || prev.airframe !== st.airframe) {
    // Show the airframe the vehicle flies, unless the operator is choosing another one.
    const sel = select("airframe-select");
    if (document.activeElement !== sel && [...sel.options].some((o) => o.value === st.airframe)) {
      sel.value = st.airframe;
      sel.dispatchEvent(new Event("change"));
    }
    // Another airframe (another battery), or the first status: ask for its limits again.
    if (prev && app.vid) loadLimits(app.vid);
    if (app.vid) loadTrim(app.vid, st.airframe);
  }
}

// ---- the status strip (redrawn with the plots, not per frame) ---------------------------------------------
/**
 * @param {string} id
 * @param {string} text
 * @param {Level} level
 */
function setCell(id, text, level) {
  const el = $(id);
  el.textContent = text;
  el.className = `v ${level ? `${level}-text` : ""}`;
}

/**
 * Red above the band's ``bad``, amber above its ``warn``; no colour without a band (the limits not yet known).
 * @param {number} x
 * @param {Band | null | undefined} band
 * @returns {Level}
 */
function bandLevel(x, band) {
  if (!band) return "";
  return x > band.bad ? "bad" : x > band.warn ? "warn" : "ok";
}

/**
 * @param {string} id
 * @param {number | null} age [s]; null: never received
 * @param {Band | null | undefined} band
 */
function ageCell(id, age, band) {
  if (age == null) return setCell(id, "–", "warn");
  const text = age < 1 ? `${Math.round(age * 1000)} ms` : `${age.toFixed(1)} s`;
  setCell(id, text, bandLevel(age, band));
}

function renderStatus() {
  const st = app.status;
  const tel = app.telemetry;
  const lim = app.limits;
  if (app.wsLive && Date.now() - app.lastFrameMs > STALE_MS) setConn("stream open, no data for 3 s", "warn");
  else if (app.wsLive) setConn("live", "ok");
  if (st) {
    const failsafe = st.mode.startsWith("failsafe") || st.mode === "killed";
    setCell("st-mode", st.mode, failsafe ? "bad" : st.mode === "disarmed" ? "" : "ok");
    setCell("st-armed", st.armed ? "ARMED" : "disarmed", st.armed ? "warn" : "");
    ageCell("st-link", st.fc_link_age, lim && lim.fc_link_age);
    ageCell("st-mocap", st.mocap_age, lim && lim.mocap_age);
    ageCell("st-gcs", st.gcs_age, lim && lim.gcs_age);
    setCell("st-traj", st.trajectory || "none", "");
    renderReadiness(st);
  }
  if (tel) {
    const v = tel.battery_voltage;
    if (lim && lim.cells) {
      const share = (v / lim.cells - lim.cell_empty) / (lim.cell_full - lim.cell_empty);
      const pct = Math.max(0, Math.min(1, share)) * 100;
      setCell("st-battery", `${v.toFixed(2)} V · ~${pct.toFixed(0)} %`,
        pct < BATTERY_BAD_PCT ? "bad" : pct < BATTERY_WARN_PCT ? "warn" : "ok");
    } else {
      setCell("st-battery", `${v.toFixed(2)} V`, "");
    }
    const r = norm(tel.indi_residual);
    setCell("st-indi", `${r.toFixed(2)} N m`, bandLevel(r, lim && lim.indi_residual));
    const speed = hspeed();
    const trim = trimAt(speed);
    setCell("st-branch", `${branchOf(tel, speed)}${trim ? ` · trim ${trim.power.toFixed(0)} W (${trim.branch})` : ""}`, "");
  }
  if (app.latency != null) {
    ageCell("st-latency", app.latency, LATENCY_BAND);
    const cell = $("st-latency");
    const p95 = latencyP95();
    cell.dataset.value = String(app.latency);
    cell.dataset.p95 = p95 == null ? "" : String(p95);
    cell.dataset.offsetMs = String(app.clockOffsetMs);
    cell.dataset.rttMs = String(app.clockRttMs);
    cell.title = `p95 over the last minute ${p95 == null ? "–" : `${Math.round(p95 * 1000)} ms`}; clock offset to the gcs ` +
      `${app.clockOffsetMs.toFixed(1)} ms (round trip ${Number.isFinite(app.clockRttMs) ? app.clockRttMs.toFixed(1) : "–"} ms)`;
  }
}

/** @param {Status} st */
function renderReadiness(st) {
  const badge = $("readiness");
  const list = $("arming-failures");
  const sig = `${st.mode}|${st.armed}|${st.arming_failures.join("|")}|${st.latched.join("|")}`;
  if (list.dataset.sig === sig) return;
  list.dataset.sig = sig;
  const items = st.arming_failures.map((f) => {
    // Supervisor reasons read "check: why"; the check name leads.
    const i = f.indexOf(": ");
    const li = document.createElement("li");
    if (i > 0) {
      const b = document.createElement("b");
      b.textContent = f.slice(0, i);
      li.append(b, document.createTextNode(` ${f.slice(i + 2)}`));
    } else {
      li.textContent = f;
    }
    return li;
  });
  for (const l of st.latched) {
    const li = document.createElement("li");
    li.textContent = `latched failsafe: ${l}`;
    items.push(li);
  }
  list.replaceChildren(...items);
  if (st.armed) {
    badge.textContent = "armed";
    badge.className = "badge warn";
  } else if (st.arming_failures.length) {
    badge.textContent = `not ready (${st.arming_failures.length})`;
    badge.className = "badge bad";
  } else {
    badge.textContent = "ready";
    badge.className = "badge ok";
  }
}

// ---- commands -----------------------------------------------------------------------------------
/** @param {string} verb */
async function command(verb) {
  const vid = app.vid;
  if (!vid) return;
  try {
    /** @type {CommandReply} */
    const r = await post(`/api/vehicles/${encodeURIComponent(vid)}/${verb}`);
    report(`${verb}: ${r.reason || "accepted"} (mode ${r.mode})`, "ok");
  } catch (err) {
    refused(verb, err);
  }
}

function initCommands() {
  /** @type {NodeListOf<HTMLButtonElement>} */
  const buttons = document.querySelectorAll("button.cmd");
  for (const btn of buttons) {
    const verb = btn.dataset.verb || "";
    if (btn.classList.contains("hold")) {
      holdToConfirm(btn, () => command(verb),
        (ms) => report(`${verb}: not sent — hold the button for 1 s to confirm (held ${(ms / 1000).toFixed(1)} s)`,
          "info"));
    } else {
      btn.addEventListener("click", () => command(verb));
    }
  }
  $("btn-takeover").addEventListener("click", async () => {
    if (!app.vid) return;
    try {
      /** @type {import("./types/wire").ControlReply} */
      const r = await post(`/api/vehicles/${encodeURIComponent(app.vid)}/control`,
        /** @type {import("./types/wire").ControlRequest} */ ({ takeover: true }));
      report(`control of ${r.vehicle}: this console (${r.controlled_by})`, "ok");
    } catch (err) {
      refused("take control", err);
    }
  });
  $("btn-release").addEventListener("click", async () => {
    if (!app.vid) return;
    try {
      /** @type {import("./types/wire").ReleaseReply} */
      const r = await del(`/api/vehicles/${encodeURIComponent(app.vid)}/control`);
      report(r.released ? `released control of ${r.vehicle}` : `this console did not hold ${r.vehicle}`, "info");
    } catch (err) {
      refused("release control", err);
    }
  });
}

/** @type {import("./sim.js").SimSend} */
async function simSend(body, what, error, quiet) {
  if (error || !body) {
    report(`sim ${what}: ${error || "nothing to send"}`, "error");
    return false;
  }
  if (!app.vid) return false;
  try {
    /** @type {CommandReply} */
    const r = await post(`/api/vehicles/${encodeURIComponent(app.vid)}/sim`, body);
    // The simulator answers 200 with accepted false when it refuses (e.g. a bad motor number).
    if (r && r.accepted === false) {
      refused(`sim ${what}`, new ApiError(200, r.reason, "POST", "sim"));
      return false;
    }
    if (!quiet) report(`sim ${what}: applied`, "ok");
    return true;
  } catch (err) {
    refused(`sim ${what}`, err);
    return false;
  }
}

async function initAirframes() {
  /** @type {Airframe[]} */
  let list = [];
  try {
    list = await get("/api/airframes");
  } catch (err) {
    refused("airframes", err);
  }
  const sel = select("airframe-select");
  sel.replaceChildren(...list.map((a) => new Option(a.name, a.name)));
  if (app.status) sel.value = app.status.airframe;
  const describe = () => {
    const a = list.find((x) => x.name === sel.value);
    $("airframe-info").textContent = a ? `${a.description}` : "";
  };
  sel.addEventListener("change", describe);
  describe();
  $("btn-airframe").addEventListener("click", async () => {
    const vid = app.vid;
    if (!vid) return;
    const airframe = /** @type {import("./types/wire").SourceRequest["airframe"]} */ (sel.value);
    app.busy = true;
    applyEnabled();
    report(`switching ${vid} to ${airframe}: its processes restart…`, "info");
    try {
      /** @type {import("./types/wire").SourceReply} */
      const r = await post(`/api/vehicles/${encodeURIComponent(vid)}/source`,
        /** @type {import("./types/wire").SourceRequest} */ ({ airframe }));
      report(`${vid} now flies ${r.airframe} (${r.controller})`, "ok");
      logEvent({ wall: Date.now() / 1000, level: "info", topic: "console", text: `airframe switched to ${r.airframe}` });
    } catch (err) {
      refused("airframe switch", err);
    } finally {
      app.busy = false;
      applyEnabled();
    }
  });
}

const VIEW3D_KEY = "xwing.view3d";
/** The 3D view's session cookie lives 12 h; a page open longer asks for a new one this often [ms]. */
const VIEW3D_SESSION_MS = 3600 * 1000;

/**
 * The 3D view's session cookie (POST /api/viser/session with this tab's token; the /viser proxy refuses
 * anything without one) and where the view is: ``{src}``, its address, or ``{note}`` to show instead of it.
 */
/** @type {Promise<{src: string} | {note: string}> | null} */
let view3dSession = null;  // the promise of the first session cookie, asked for once the view is first shown

/** @param {string} query the view's own query (e.g. ?darkMode) */
async function openView3dSession(query) {
  if (!token) return { note: "3D view: open the console with the viewer or operator token (?token=...) to see it" };
  try {
    /** @type {import("./types/wire").ViewSession} */
    const at = await post("/api/viser/session");
    // Its own port is another origin: the browser draws it in a process of its own (docs/console.md).
    const origin = at.port ? `${location.protocol}//${location.hostname}:${at.port}` : "";
    return { src: `${origin}${at.path}${query}` };
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) return { note: "3D view off (the gcs runs with --no-3d)" };
    return { note: `3D view refused: ${err.message}` };
  }
}

/** A fresh session cookie for a page open long, or back after the gcs restarted (its sessions live in memory). */
function renewView3dSession() {
  if (view3dSession && token) post("/api/viser/session").catch(() => {});
}

/** The 3D view's frame rate under which the 2D map takes over [fps]; ``?min3dfps=N`` in the console's address
 * sets another (a test forces the switch with a rate no renderer reaches). */
const MIN_3D_FPS = Number(new URLSearchParams(location.search).get("min3dfps")) || 10;
/** The console's own thread may be held up this long (p95 over VIEW3D_SLOW_MS) by the 3D view drawing on it [ms]:
 * beyond, the 2D map takes over, however many frames the view draws (the state shown would be late). ``?max3dlag=N``
 * sets another. */
const MAX_3D_LAG_MS = Number(new URLSearchParams(location.search).get("max3dlag")) || 40;
/** The page's timer that measures how late its own thread runs [ms]. */
const LAG_PERIOD_MS = 50;
/** The 3D view gets this long after it loads before its rate counts [ms]: the first frames compile shaders. */
const VIEW3D_WARMUP_MS = 5000;
/** A frame that has not reported for 2 s counts as drawing nothing only this long after it loaded [ms]: its first
 * frames compile shaders and take its scene in, holding its thread for seconds (on this 2-core machine without a
 * GPU, 5-12 s in a process of its own beside a flying vehicle), and a frame with no viser page in it never reports. */
const VIEW3D_SILENT_MS = 15000;
/** ... and must stay below MIN_3D_FPS this long [ms] before the map takes over. */
const VIEW3D_SLOW_MS = 5000;
/**
 * What the 3D view's frame says once a second (web/view3d-agent.js, through postMessage): the frames it was
 * granted per second and whether viser drew in software.
 * @typedef {{xwing: "view3d", fps: number, software: boolean}} View3dReport
 */

/** @type {number[]} how late the page's lag timer fired [ms], over the last VIEW3D_SLOW_MS */
const lags = [];

/** The page's own thread, measured: a timer every LAG_PERIOD_MS notes how late it fires (a frame of the 3D view,
 * or anything else, holding the thread up). */
function watchLag() {
  let due = performance.now() + LAG_PERIOD_MS;
  setInterval(() => {
    const now = performance.now();
    lags.push(Math.max(0, now - due));
    due = now + LAG_PERIOD_MS;
    while (lags.length > VIEW3D_SLOW_MS / LAG_PERIOD_MS) lags.shift();
  }, LAG_PERIOD_MS);
}

/** The p95 of the page's lag over the last VIEW3D_SLOW_MS [ms]. */
function lagP95() {
  const sorted = [...lags].sort((a, b) => a - b);
  return sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(0.95 * sorted.length))] : 0;
}

function initView3d() {
  const frame = iframe("view3d");
  const toggle = input("view3d-toggle");
  const note = $("view3d-off");
  const paused = $("view3d-paused");
  const fpsBadge = $("view3d-fps");
  let src = "";
  let loadedAt = 0;
  let slowSince = 0;
  /** The map stands in whenever the 3D view is not drawing; the frame draws nothing while paused. */
  const showMap = (/** @type {boolean} */ on, /** @type {string} */ why) => {
    map.root.hidden = !on;
    paused.hidden = !on;
    paused.textContent = why;
  };
  // Software WebGL (no GPU) can take a whole core: the operator may pause the view; the choice is kept. Too slow
  // a view is paused for the operator (not kept: the next page tries 3D again).
  /** @param {boolean} on @param {boolean} [keep] */
  const show = async (on, keep = true) => {
    toggle.checked = on;
    if (keep) localStorage.setItem(VIEW3D_KEY, on ? "on" : "off");
    fpsBadge.textContent = "";
    loadedAt = 0;  // the frame's rate counts again once its page has loaded
    if (on && !view3dSession) {
      view3dSession = openView3dSession(new URL(frame.dataset.src || "/", location.href).search);
      setInterval(renewView3dSession, VIEW3D_SESSION_MS);
    }
    const at = on && view3dSession ? await view3dSession : { note: "" };
    if (toggle.checked !== on) return;  // toggled again while the session was asked for
    const ready = "src" in at;
    if ("src" in at) src = at.src;
    else if (at.note) note.textContent = at.note;
    note.hidden = !on || ready;
    frame.hidden = !on || !ready;
    showMap(!on || !ready, on ? "" : keep ? "3D view paused: the 2D map shows the vehicles" : paused.textContent);
    const want = on && ready ? src : "about:blank";
    if (frame.getAttribute("src") !== want) frame.setAttribute("src", want);
  };
  toggle.addEventListener("change", () => show(toggle.checked));
  show(localStorage.getItem(VIEW3D_KEY) !== "off");
  frame.addEventListener("load", () => {
    if (!toggle.checked || !src || frame.getAttribute("src") !== src) return;
    loadedAt = performance.now();
    slowSince = 0;
  });
  // The frame's agent reports once a second; a frame that never reports (no viser page in it) never counts as
  // drawing, and after the warm-up and the slow period the map takes over.
  let heardAt = 0;
  window.addEventListener("message", (event) => {
    if (event.source !== frame.contentWindow || event.data?.xwing !== "view3d") return;
    heardAt = performance.now();
    judge(/** @type {View3dReport} */ (event.data));
  });
  setInterval(() => {
    const now = performance.now();
    if (toggle.checked && loadedAt && now - loadedAt > VIEW3D_SILENT_MS && now - heardAt > 2000) {
      judge({ xwing: "view3d", fps: 0, software: false });
    }
  }, 1000);
  const judge = (/** @type {View3dReport} */ r) => {
    if (!toggle.checked || !loadedAt) return;
    const now = performance.now();
    fpsBadge.textContent = `${r.fps.toFixed(0)} fps${r.software ? " · software WebGL" : ""}`;
    fpsBadge.dataset.fps = String(r.fps);
    fpsBadge.className = `small-text ${r.fps < MIN_3D_FPS ? "warn-text" : "muted"}`;
    const lag = lagP95();
    fpsBadge.dataset.lagMs = String(lag);
    if (now - loadedAt < VIEW3D_WARMUP_MS || document.hidden) return;
    if (r.fps >= MIN_3D_FPS && lag <= MAX_3D_LAG_MS) {
      slowSince = 0;
      return;
    }
    if (!slowSince) slowSince = now;
    if (now - slowSince < VIEW3D_SLOW_MS) return;
    const why = r.fps < MIN_3D_FPS ? `it drew ${r.fps.toFixed(1)} fps (below ${MIN_3D_FPS})`
      : `it held this page up by ${lag.toFixed(0)} ms (p95, above ${MAX_3D_LAG_MS})`;
    paused.textContent = `3D view paused: ${why}; the 2D map stands in (tick show to try 3D again)`;
    paused.dataset.wall = String(Date.now() / 1000);  // when it handed over (a test reads it)
    logEvent({ wall: Date.now() / 1000, level: "warning", topic: "console", text: paused.textContent });
    loadedAt = 0;
    show(false, false);
  };
}

// ---- start ----------------------------------------------------------------------------------------
const plots = new LivePlots($("live-plots"));
const map = new Map2D($("map2d-host"));
const instruments = new Instruments($("instruments-host"));
// For browser tests and the devtools console: what the page shows, read where it is drawn.
Object.assign(window, { xwing: { app, map, instruments, plots } });
const replay = new Replay({
  plots,
  report,
  onChange: (on) => {
    logEvent({ wall: Date.now() / 1000, level: "info", topic: "console",
      text: on ? `replay of ${replay.name}: the plots and the cyan 3D ghost show the log` : "back to live" });
    refreshLogList();
  },
});
let refreshLogList = () => {};
const trajectory = new TrajectoryPanel({
  post,
  vehicle: () => app.vid,
  position: () => {
    if (!app.state) return null;
    const [x, y, z] = app.state.position.map((c) => Math.round(c * 1e4) / 1e4);
    return [x, y, z];
  },
  airframe: () => (app.status ? app.status.airframe : null),
  onPath: (points) => { if (app.vid) map.setPath(app.vid, points); },
  report,
  refused,
});

async function main() {
  watchLag();
  map.start();
  instruments.start();
  initView3d();
  initCommands();
  initSimPanel({ send: simSend });
  applyInputBounds().catch((err) => refused("input bounds", err));
  const vehicleSelect = select("vehicle-select");
  vehicleSelect.addEventListener("change", () => selectVehicle(vehicleSelect.value));
  applyEnabled();
  await loadRole();
  get("/api/builtins").then((c) => trajectory.setCatalog(c)).catch((err) => refused("built-ins", err));
  initAirframes();
  await refreshVehicles();
  setInterval(refreshVehicles, VEHICLES_PERIOD_MS);
  // Process events (restarts, exits) reach only the gcs's history, not the stream: poll it too.
  setInterval(() => app.vid && loadEvents(app.vid), EVENTS_PERIOD_MS);
  setInterval(() => app.vid && loadLimits(app.vid, true), LIMITS_PERIOD_MS);
  setInterval(() => {
    if (!document.hidden) renderStatus();
  }, RENDER_PERIOD_MS);
  const logList = $("log-list");
  const logs = () => refreshLogs(logList, (err) => refused("logs", err), {
    start: (name) => replay.start(name),
    canReplay: () => Boolean(token),
    current: () => replay.name,
  });
  refreshLogList = logs;
  logs();
  setInterval(logs, LOGS_PERIOD_MS);
  plots.start((hz) => {
    $("live-rate").textContent = `${hz.toFixed(1)} Hz`;
  });
}

main();
