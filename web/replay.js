// Replay of a recorded flight "as if live": the gcs runs the playback clock of this console's replay session
// (WS /api/replay) and moves its ghost through the shared 3D view; this page gets the clock 15 times a second
// and feeds the live plots from the log (GET /api/logs/{name}/replay), stamped with the recorded times.
import { ApiError, consoleId, describeDetail, get, openSocket, token, wsUrl } from "./api.js";
import { $, button, input, select } from "./dom.js";
import { EPM_MIN_DISTANCE, WINDOW_MS } from "./plots.js";

/**
 * @typedef {import("./types/wire").ReplayData & { epm: (number | null)[] }} LoadedReplay the log, with energy
 *   per metre at each telemetry sample
 * @typedef {import("./types/rest").ReplayClock & { receivedMs?: number }} Clock the clock, and when it came [ms]
 * @typedef {Pick<Clock, "t" | "duration" | "playing" | "speed" | "position" | "mode" | "receivedMs" | "sent_ms">} Shown
 * @typedef {import("./types/wire").ReplayControl} ReplayControl
 * @typedef {{ plots: import("./plots.js").LivePlots; report(text: string, level?: string): void;
 *   onChange(active: boolean): void }} ReplayContext
 */

export const SPEEDS = [0.25, 0.5, 1, 2, 4, 8];
/** States and telemetry per second asked of the log: the plots sample at 10 Hz, the distance wants a few more. */
const RATE = 50;
/** The plots' window [s]. */
const WINDOW_S = WINDOW_MS / 1000;
/** A clock step backwards, or forwards by more than this [s], redraws the plots' window from the log. */
const JUMP_S = 5;
/** Seeks sent while the slider is dragged, at most one per this [ms]. */
const SEEK_THROTTLE_MS = 100;
const RECONNECT_MS = 1000;

/**
 * A 3-vector's length; null when the log holds no finite number for one of its components.
 * @param {readonly (number | null)[]} v
 * @returns {number | null}
 */
const norm = (v) => (v[0] == null || v[1] == null || v[2] == null ? null : Math.hypot(v[0], v[1], v[2]));

/**
 * Index of the first item of ``list`` (sorted by t) with t >= ``t``.
 * @param {readonly { t: number }[]} list
 * @param {number} t
 */
function lowerBound(list, t) {
  let lo = 0;
  let hi = list.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (list[mid].t < t) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

function replayUrl() {
  return wsUrl(`/api/replay?console=${encodeURIComponent(consoleId)}`);
}

/**
 * Energy per metre at each telemetry sample, from the energy since the first sample over the distance flown.
 * @param {import("./types/wire").ReplayState[]} states
 * @param {import("./types/wire").ReplayTelemetry[]} telemetry
 */
function energyPerMetre(states, telemetry) {
  /** @type {(number | null)[]} */
  const out = [];
  let i = 0;
  let dist = 0;
  const e0 = telemetry.length ? telemetry[0].energy : null;
  for (const tel of telemetry) {
    while (i + 1 < states.length && states[i + 1].t <= tel.t) {
      const a = states[i].p;
      const b = states[i + 1].p;
      dist += Math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
      i++;
    }
    out.push(dist >= EPM_MIN_DISTANCE && e0 != null && tel.energy != null ? (tel.energy - e0) / dist : null);
  }
  return out;
}

export class Replay {
  /** @param {ReplayContext} ctx */
  constructor(ctx) {
    this.ctx = ctx;
    /** @type {string | null} the log replayed */
    this.name = null;
    /** @type {LoadedReplay | null} */
    this.data = null;
    /** @type {WebSocket | null} */
    this.ws = null;
    /** @type {Clock | null} */
    this.clock = null;
    this.fedT = -Infinity;
    this.iS = 0;
    this.iT = 0;
    this.lastSeekMs = 0;
    this.dragging = false;
    /** @type {number | undefined} */
    this.reconnectTimer = undefined;
    this.initControls();
  }

  get active() {
    return this.name != null;
  }

  initControls() {
    const speed = select("replay-speed");
    speed.replaceChildren(...SPEEDS.map((s) => new Option(`${s}x`, String(s))));
    speed.value = "1";
    speed.addEventListener("change", () => this.send({ speed: Number(speed.value) }));
    $("btn-replay-play").addEventListener("click", () => {
      this.send({ playing: !(this.clock && this.clock.playing) });
    });
    $("btn-replay-live").addEventListener("click", () => this.stop());
    const seek = input("replay-seek");
    seek.addEventListener("pointerdown", () => { this.dragging = true; });
    seek.addEventListener("pointerup", () => { this.dragging = false; });
    seek.addEventListener("input", () => {
      const now = Date.now();
      if (now - this.lastSeekMs < SEEK_THROTTLE_MS) return;
      this.lastSeekMs = now;
      this.send({ t: Number(seek.value) });
    });
    seek.addEventListener("change", () => {
      this.dragging = false;
      this.send({ t: Number(seek.value) });
    });
  }

  /**
   * Replay the flight log ``name``: load its data, open (or reuse) the session, show the replay bar paused at 0.
   * @param {string} name
   */
  async start(name) {
    if (!token) {
      this.ctx.report("replay needs the viewer or operator token, like the live stream", "error");
      return;
    }
    /** @type {LoadedReplay} */
    let data;
    try {
      data = await get(`/api/logs/${encodeURIComponent(name)}/replay?rate=${RATE}`);
    } catch (err) {
      this.ctx.report(`replay of ${name} refused: ${err instanceof ApiError && err.detail ? describeDetail(err.detail) : err.message}`, "error");
      return;
    }
    data.epm = energyPerMetre(data.states, data.telemetry);
    this.data = data;
    this.name = name;
    this.clock = null;
    this.fedT = -Infinity;
    const seek = input("replay-seek");
    seek.max = String(data.duration);
    seek.value = "0";
    $("replay-name").textContent = name;
    $("replay-info").textContent = `${data.vehicle} · ${data.airframe || "?"} · ${data.controller || "?"} · `
      + `${data.duration.toFixed(1)} s${data.complete ? "" : " · file cut by a crash"}`;
    $("replay-bar").hidden = false;
    $("replay-flag").hidden = false;
    $("replay-flag").textContent = `REPLAY · ${name}`;
    document.body.classList.add("replaying");
    $("plots-title").textContent = "Replay";
    this.ctx.onChange(true);
    this.ctx.plots.clear();
    this.render({ t: 0, duration: data.duration, playing: false, speed: Number(select("replay-speed").value),
      position: data.states.length ? data.states[0].p : [0, 0, 0], mode: data.states.length ? data.states[0].mode : "" });
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.send({ log: name });
    else this.connect({ log: name, speed: Number(select("replay-speed").value) });
  }

  /** Back to live: the session ends (the gcs removes the ghost), the plots follow the stream again. */
  stop() {
    clearTimeout(this.reconnectTimer);
    const ws = this.ws;
    this.ws = null;
    if (ws) ws.close();
    this.name = null;
    this.data = null;
    this.clock = null;
    $("replay-bar").hidden = true;
    $("replay-flag").hidden = true;
    document.body.classList.remove("replaying");
    $("plots-title").textContent = "Live";
    this.ctx.plots.clear();
    this.ctx.onChange(false);
  }

  /** @param {ReplayControl} first what the new session starts with */
  connect(first) {
    const ws = openSocket(replayUrl());
    this.ws = ws;
    $("replay-link").textContent = "connecting…";
    ws.onopen = () => {
      if (this.ws !== ws) return;
      $("replay-link").textContent = "";
      ws.send(JSON.stringify(first));
    };
    ws.onmessage = (e) => {
      if (this.ws !== ws) return;
      /** @type {Clock | import("./types/rest").ReplayError} */
      let msg;
      try {
        msg = JSON.parse(e.data);
      } catch {
        return;
      }
      if (msg.kind === "error") {
        this.ctx.report(`replay refused (${msg.status}): ${msg.detail}`, "error");
      } else if (msg.kind === "replay" && msg.log === this.name) {
        this.onClock(msg);
      }
    };
    ws.onclose = (e) => {
      if (this.ws !== ws) return;
      this.ws = null;
      const why = e.reason ? `: ${e.reason}` : ` (${e.code})`;
      $("replay-link").textContent = `replay link closed${why}; reconnecting`;
      // The session ended with the socket: a new one resumes where this one was.
      const c = this.clock;
      /** @type {ReplayControl} */
      const resume = { log: this.name, speed: Number(select("replay-speed").value) };
      if (c) Object.assign(resume, { t: c.t, playing: c.playing });
      this.reconnectTimer = setTimeout(() => {
        if (this.active && !this.ws) this.connect(resume);
      }, RECONNECT_MS);
    };
  }

  /** @param {ReplayControl} msg */
  send(msg) {
    if (!this.active) return;
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) {
      this.ctx.report("replay: not connected to the gcs yet", "error");
      return;
    }
    this.ws.send(JSON.stringify(msg));
  }

  /** @param {Clock} msg */
  onClock(msg) {
    msg.receivedMs = Date.now();
    this.clock = msg;
    this.render(msg);
    this.feed(msg.t);
  }

  /** @param {Shown} c */
  render(c) {
    const time = $("replay-time");
    time.textContent = `${c.t.toFixed(1)} / ${c.duration.toFixed(1)} s`;
    time.dataset.t = String(c.t);
    time.dataset.duration = String(c.duration);
    time.dataset.playing = String(Boolean(c.playing));
    if (c.receivedMs) time.dataset.receivedMs = String(c.receivedMs);  // when this page got the clock
    if (c.sent_ms) time.dataset.sentMs = String(c.sent_ms);  // when the gcs sent it
    if (!this.dragging) input("replay-seek").value = String(c.t);  // not under the operator's finger
    const play = button("btn-replay-play");
    play.textContent = c.playing ? "Pause" : "Play";
    play.classList.toggle("playing", Boolean(c.playing));
    if (c.speed != null && document.activeElement !== $("replay-speed")) select("replay-speed").value = String(c.speed);
    const pose = $("replay-pose");
    const [x, y, z] = c.position;
    pose.textContent = `${x.toFixed(2)}, ${y.toFixed(2)}, ${z.toFixed(2)} m`;
    pose.dataset.x = String(x);
    pose.dataset.y = String(y);
    pose.dataset.z = String(z);
    $("replay-mode").textContent = c.mode || "–";
    const ev = this.data ? this.data.events : [];
    const k = lowerBound(ev, c.t + 1e-9) - 1;
    $("replay-event").textContent = k >= 0 ? `${ev[k].t.toFixed(1)} s ${ev[k].level}: ${ev[k].text}` : "–";
  }

  /**
   * The plots' samples up to replay time ``t``; a jump redraws the last 30 s before it.
   * @param {number} t [s]
   */
  feed(t) {
    const d = this.data;
    if (!d) return;
    if (t < this.fedT || t - this.fedT > JUMP_S) {
      this.ctx.plots.clear();
      this.iS = lowerBound(d.states, t - WINDOW_S);
      this.iT = lowerBound(d.telemetry, t - WINDOW_S);
    }
    const plots = this.ctx.plots;
    /** @param {number} s replay time [s] */
    const ms = (s) => (d.t0 + s) * 1000;
    for (; this.iS < d.states.length && d.states[this.iS].t <= t; this.iS++) {
      const s = d.states[this.iS];
      const x = ms(s.t);
      plots.add("poserr", x, [s.err]);
      plots.add("altitude", x, [s.p[2], s.p_ref[2]]);
      plots.add("speed", x, [norm(s.v), norm(s.v_ref)]);
    }
    for (; this.iT < d.telemetry.length && d.telemetry[this.iT].t <= t; this.iT++) {
      const m = d.telemetry[this.iT];
      const x = ms(m.t);
      plots.add("thrust", x, m.thrust);
      plots.add("battery", x, [m.voltage, m.current]);
      plots.add("power", x, [m.power]);
      plots.add("epm", x, [d.epm[this.iT]]);
      plots.add("lift", x, [m.lift == null ? null : 100 * m.lift]);
      plots.add("indi", x, [norm(m.indi)]);
    }
    this.fedT = t;
  }

  /** After something else cleared the plots (another vehicle selected): draw the window again. */
  refill() {
    if (!this.active) return;
    this.fedT = -Infinity;
    this.feed(this.clock ? this.clock.t : 0);
  }
}
