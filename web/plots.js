// Live plots: a rolling window of the selected vehicle's stream, drawn on one canvas.
//
// Drawn here, not by a plotting library: nine subplots of ~300 points redraw in about a millisecond on a
// canvas, where one plotly redraw of the same figure cost 55-100 ms on a fast machine (0.2 Hz on a slow one
// beside the 3D view). Why no streaming plot library instead: none installs through the project's pip install
// (docs/dependencies.md). The previews of a planned trajectory (web/trajectory.js) stay plotly figures: they are
// drawn once per plan, not per frame.

export const WINDOW_MS = 30_000;
/** Fastest redraw period [ms] (20 Hz). */
export const MIN_PERIOD_MS = 50;
/** A redraw is due this much before its period ends [ms]: half a 60 Hz frame. */
const FRAME_SLACK_MS = 8;
/** Share of the page's main thread the redraws may take; a slow machine gets fewer redraws, not a frozen page. */
export const REDRAW_BUDGET = 0.2;
/** Plotted sample spacing per plot [ms]: the 25 Hz stream's every second frame, ~400 points a trace. */
export const SAMPLE_MS = 75;
/** The shown redraw rate counts the redraws over this long [ms]. */
const RATE_WINDOW_MS = 2000;
/** Distance flown before energy per metre is shown [m]: below it the ratio is dominated by hover energy. */
export const EPM_MIN_DISTANCE = 1.0;

const COLORS = ["#58a6ff", "#f0883e", "#3fb950", "#d2a8ff"];
const COLUMNS = 3;
const ROW_PX = 190;
const GAP_X_PX = 64; // between columns: the left column's y2 labels and the next one's y labels
const GAP_TOP = 34; // px above each subplot for its HTML title and legend
const GAP_BOTTOM = 18; // px below for the time ticks
const MARGIN = { l: 44, r: 36, t: 4, b: 4 };
const Y_TICKS = 5;
const X_TICK_MS = 10_000;
const FONT = "10px sans-serif";

export const THEME = {
  paper_bgcolor: "#161b22",
  plot_bgcolor: "#0d1117",
  font: { color: "#c9d1d9", size: 10 },
  gridcolor: "#21262d",
  zerolinecolor: "#30363d",
};

/** Plotly's config of the console's other (static) figures. */
export const PLOT_CONFIG = { displayModeBar: false, responsive: true };

/**
 * @typedef {"poserr" | "altitude" | "speed" | "thrust" | "battery" | "power" | "epm" | "lift" | "indi"} PlotId
 * @typedef {{ name: string; dash?: boolean; y2?: boolean }} TraceSpec
 * @typedef {{ id: PlotId; title: string; traces: TraceSpec[] }} PlotSpec
 * @typedef {{ uid: string; name: string; x: number[]; y: (number | null)[]; color: string; dash: boolean;
 *   y2: boolean }} Trace
 * @typedef {{ x: number; y: number; w: number; h: number }} Box a subplot's drawing area [CSS px]
 * @typedef {{ rangeEnd: number; drawnUntil: Record<string, number>; draws: number; drawMs: number }} View
 *   what was last drawn: the window's end [UNIX ms], per trace uid the x of its newest drawn point, the
 *   number of redraws and the last one's cost [ms] (browser tests read it from the figure's ``view``)
 */

/** @type {PlotSpec[]} */
export const SPECS = [
  { id: "poserr", title: "position error [m]", traces: [{ name: "|p - p_ref|" }] },
  { id: "altitude", title: "altitude [m]", traces: [{ name: "z" }, { name: "z ref", dash: true }] },
  { id: "speed", title: "speed [m/s]", traces: [{ name: "|v|" }, { name: "|v ref|", dash: true }] },
  { id: "thrust", title: "motor thrust [N]", traces: [{ name: "1" }, { name: "2" }, { name: "3" }, { name: "4" }] },
  { id: "battery", title: "battery [V | A]", traces: [{ name: "V" }, { name: "A", y2: true }] },
  { id: "power", title: "electrical power [W]", traces: [{ name: "P" }, { name: "trim at this speed", dash: true }] },
  { id: "epm", title: `energy per metre since arming [J/m] (from ${EPM_MIN_DISTANCE} m flown)`, traces: [{ name: "J/m" }] },
  { id: "lift", title: "wing lift share [%] (none: not estimated)", traces: [{ name: "lift" }] },
  { id: "indi", title: "INDI residual |r| [N m]", traces: [{ name: "|r|" }] },
];

/**
 * Round tick values covering [lo, hi]: about ``n`` of them at 1, 2 or 5 times a power of ten.
 * @param {number} lo
 * @param {number} hi
 * @param {number} n
 * @returns {{ lo: number; hi: number; ticks: number[] }} the range widened to whole ticks
 */
export function niceTicks(lo, hi, n) {
  if (!(hi > lo)) {
    const pad = Math.abs(lo) > 1e-9 ? Math.abs(lo) * 0.1 : 1;
    lo -= pad;
    hi += pad;
  }
  const raw = (hi - lo) / Math.max(1, n - 1);
  const p = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) || 10 * p;
  const first = Math.floor(lo / step) * step;
  const last = Math.ceil(hi / step) * step;
  const ticks = [];
  for (let v = first; v <= last + step * 1e-6; v += step) ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return { lo: first, hi: last, ticks };
}

/** @param {number} v @param {number} step */
function tickLabel(v, step) {
  const digits = Math.max(0, Math.min(4, -Math.floor(Math.log10(step) + 1e-9)));
  return v.toFixed(digits);
}

/** @param {number} ms UNIX [ms] */
function clock(ms) {
  const d = new Date(ms);
  const two = (/** @type {number} */ k) => String(k).padStart(2, "0");
  return `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`;
}

/**
 * Min and max of the finite y values of ``traces`` with x in [x0, x1].
 * @param {Trace[]} traces
 * @param {number} x0
 * @param {number} x1
 */
function extent(traces, x0, x1) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const tr of traces) {
    for (let i = 0; i < tr.x.length; i++) {
      const y = tr.y[i];
      if (y == null || tr.x[i] < x0 || tr.x[i] > x1) continue;
      if (y < lo) lo = y;
      if (y > hi) hi = y;
    }
  }
  return Number.isFinite(lo) ? { lo, hi } : null;
}

export class LivePlots {
  /**
   * One canvas in ``parent``, with each subplot's title and legend as HTML above it; traces carry uid
   * ``<plot id>-<trace index>`` (e.g. ``poserr-0``). The canvas element is ``#live-figure``; its ``data``
   * (the traces) and ``view`` (what was last drawn) are there for browser tests.
   * @param {HTMLElement} parent
   */
  constructor(parent) {
    this.rows = Math.ceil(SPECS.length / COLUMNS);
    this.height = this.rows * ROW_PX;
    this.canvas = document.createElement("canvas");
    this.canvas.id = "live-figure";
    this.canvas.style.width = "100%";
    this.canvas.style.height = `${this.height}px`;
    this.canvas.style.display = "block";
    /** @type {Trace[]} */
    this.data = [];
    this.plots = /** @type {Record<PlotId, { spec: PlotSpec; traces: Trace[]; lastX: number }>} */ ({});
    SPECS.forEach((spec) => {
      const traces = spec.traces.map((t, i) => ({
        uid: `${spec.id}-${i}`, name: t.name, x: [], y: [], color: COLORS[i % COLORS.length],
        dash: Boolean(t.dash), y2: Boolean(t.y2),
      }));
      this.data.push(...traces);
      this.plots[spec.id] = { spec, traces, lastX: -Infinity };
    });
    /** @type {View} */
    this.view = { rangeEnd: -Infinity, drawnUntil: {}, draws: 0, drawMs: 0 };
    Object.assign(this.canvas, { data: this.data, view: this.view });
    /** @type {HTMLElement[]} */
    this.heads = SPECS.map((spec) => this.header(spec));
    parent.append(this.canvas, ...this.heads);
    this.width = 0;
    const ctx = this.canvas.getContext("2d");
    if (!ctx) throw new Error("no 2D canvas");
    this.ctx = ctx;
    /** redraws per second over the last RATE_WINDOW_MS */
    this.rate = 0;
    this.latest = -Infinity;
    this.dirty = true;
    new ResizeObserver(() => {
      this.width = 0;  // sized again at the next redraw
      this.dirty = true;
    }).observe(parent);
  }

  /**
   * Subplot ``k``'s drawing area [CSS px] on a canvas ``width`` wide.
   * @param {number} k
   * @param {number} width
   * @returns {Box}
   */
  box(k, width) {
    const r = Math.floor(k / COLUMNS);
    const c = k % COLUMNS;
    const inner = width - MARGIN.l - MARGIN.r - (COLUMNS - 1) * GAP_X_PX;
    const w = inner / COLUMNS;
    const rowH = (this.height - MARGIN.t - MARGIN.b) / this.rows;
    return { x: MARGIN.l + c * (w + GAP_X_PX), y: MARGIN.t + r * rowH + GAP_TOP, w, h: rowH - GAP_TOP - GAP_BOTTOM };
  }

  /** @param {PlotSpec} spec */
  header(spec) {
    const k = SPECS.indexOf(spec);
    const r = Math.floor(k / COLUMNS);
    const c = k % COLUMNS;
    const h = document.createElement("div");
    h.className = "plot-head";
    h.dataset.testid = `plot-${spec.id}`;
    const rowH = (this.height - MARGIN.t - MARGIN.b) / this.rows;
    const inner = `(100% - ${MARGIN.l + MARGIN.r + (COLUMNS - 1) * GAP_X_PX}px)`;
    h.style.left = `calc(${MARGIN.l + c * GAP_X_PX}px + ${c / COLUMNS} * ${inner})`;
    h.style.width = `calc(${1 / COLUMNS} * ${inner})`;
    h.style.top = `${MARGIN.t + r * rowH}px`;
    h.style.height = `${GAP_TOP - 4}px`;
    const title = document.createElement("span");
    title.className = "plot-title";
    title.textContent = spec.title;
    h.append(title);
    if (spec.traces.length > 1) {
      const legend = document.createElement("span");
      legend.className = "plot-legend";
      spec.traces.forEach((t, i) => {
        const item = document.createElement("span");
        item.className = `swatch${t.dash ? " dashed" : ""}`;
        item.style.setProperty("--c", COLORS[i % COLORS.length]);
        item.textContent = t.name;
        legend.append(item);
      });
      h.append(legend);
    }
    return h;
  }

  /**
   * One sample per trace of plot ``id`` at UNIX time ``tMs`` [ms]; null leaves a gap. At most every SAMPLE_MS.
   * @param {PlotId} id
   * @param {number} tMs
   * @param {readonly (number | null)[]} values one per trace
   */
  add(id, tMs, values) {
    const p = this.plots[id];
    if (tMs - p.lastX < SAMPLE_MS && tMs >= p.lastX) return;
    p.lastX = tMs;
    this.latest = Math.max(this.latest, tMs);
    const cutoff = tMs - WINDOW_MS;
    values.forEach((v, i) => {
      const tr = p.traces[i];
      if (!tr) return;
      tr.x.push(tMs);
      tr.y.push(v == null || !Number.isFinite(v) ? null : v);
      let n = 0;
      while (n < tr.x.length && tr.x[n] < cutoff) n++;
      if (n) {
        tr.x.splice(0, n);
        tr.y.splice(0, n);
      }
    });
    this.dirty = true;
  }

  /**
   * Redraw whenever there is news, every MIN_PERIOD_MS or slower if a redraw costs more than the budget, in an
   * animation frame: the map and the instruments draw in the frame of the state that moved them, and a redraw
   * of the plots in that frame too costs the compositor no frame of its own (a timer's redraw did: on a machine
   * without a GPU each composited frame of the page is software work).
   * @param {(hz: number) => void} [onRate] the redraw rate, whenever it changed
   */
  start(onRate) {
    /** @type {number[]} the redraws' times in the last RATE_WINDOW_MS [ms] */
    const draws = [];
    let dueAt = 0;
    const loop = () => {
      requestAnimationFrame(loop);
      const t0 = performance.now();
      if (this.dirty && t0 >= dueAt) {
        this.flush();
        const cost = performance.now() - t0;
        draws.push(t0);
        // Due a little early: a period that ends just after a frame would otherwise wait for the next one.
        dueAt = t0 + Math.max(MIN_PERIOD_MS, cost / REDRAW_BUDGET) - FRAME_SLACK_MS;
      }
      while (draws.length && draws[0] < t0 - RATE_WINDOW_MS) draws.shift();
      // The rate shown is the one achieved: redraws in the last two seconds.
      const rate = draws.length / (RATE_WINDOW_MS / 1000);
      if (rate !== this.rate) {
        this.rate = rate;
        if (onRate) onRate(rate);
      }
    };
    requestAnimationFrame(loop);
  }

  /** Draw the nine subplots now (if anything changed). */
  flush() {
    if (!this.dirty) return;
    this.dirty = false;
    const t0 = performance.now();
    const ctx = this.ctx;
    const dpr = window.devicePixelRatio || 1;
    const width = this.canvas.clientWidth;
    if (width !== this.width) {
      this.width = width;
      this.canvas.width = Math.max(1, Math.round(width * dpr));
      this.canvas.height = Math.round(this.height * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = THEME.paper_bgcolor;
    ctx.fillRect(0, 0, width, this.height);
    const end = Number.isFinite(this.latest) ? this.latest : Date.now();
    const start = end - WINDOW_MS;
    ctx.font = FONT;
    SPECS.forEach((spec, k) => this.drawPlot(this.plots[spec.id].traces, this.box(k, width), start, end));
    this.view.rangeEnd = end;
    this.view.draws += 1;
    this.view.drawMs = performance.now() - t0;
  }

  /**
   * @param {Trace[]} traces
   * @param {Box} b
   * @param {number} x0 the window's start [UNIX ms]
   * @param {number} x1 its end
   */
  drawPlot(traces, b, x0, x1) {
    const ctx = this.ctx;
    ctx.fillStyle = THEME.plot_bgcolor;
    ctx.fillRect(b.x, b.y, b.w, b.h);
    const sx = (/** @type {number} */ x) => b.x + (x - x0) / (x1 - x0) * b.w;
    // The time grid: every 10 s on the clock.
    ctx.strokeStyle = THEME.gridcolor;
    ctx.lineWidth = 1;
    ctx.fillStyle = THEME.font.color;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.beginPath();
    for (let t = Math.ceil(x0 / X_TICK_MS) * X_TICK_MS; t <= x1; t += X_TICK_MS) {
      const px = Math.round(sx(t)) + 0.5;
      ctx.moveTo(px, b.y);
      ctx.lineTo(px, b.y + b.h);
      if (px > b.x + 20 && px < b.x + b.w - 20) ctx.fillText(clock(t), px, b.y + b.h + 3);
    }
    ctx.stroke();
    const axes = [traces.filter((t) => !t.y2), traces.filter((t) => t.y2)];
    axes.forEach((group, side) => {
      if (!group.length) return;
      const ext = extent(group, x0, x1);
      const { lo, hi, ticks } = niceTicks(ext ? ext.lo : 0, ext ? ext.hi : 1, Y_TICKS);
      const sy = (/** @type {number} */ y) => b.y + b.h - (y - lo) / (hi - lo) * b.h;
      ctx.textAlign = side ? "left" : "right";
      ctx.textBaseline = "middle";
      ctx.fillStyle = THEME.font.color;
      const step = ticks.length > 1 ? ticks[1] - ticks[0] : 1;
      if (!side) ctx.beginPath();
      for (const v of ticks) {
        const py = Math.round(sy(v)) + 0.5;
        if (!side) {
          ctx.moveTo(b.x, py);
          ctx.lineTo(b.x + b.w, py);
        }
        ctx.fillText(tickLabel(v, step), side ? b.x + b.w + 4 : b.x - 4, py);
      }
      if (!side) {
        ctx.strokeStyle = THEME.gridcolor;
        ctx.stroke();
      }
      for (const tr of group) this.drawTrace(tr, sx, sy, x0, x1);
    });
  }

  /**
   * One trace as a polyline, broken at its gaps (null samples).
   * @param {Trace} tr
   * @param {(x: number) => number} sx
   * @param {(y: number) => number} sy
   * @param {number} x0
   * @param {number} x1
   */
  drawTrace(tr, sx, sy, x0, x1) {
    const ctx = this.ctx;
    ctx.strokeStyle = tr.color;
    ctx.lineWidth = 1.5;
    ctx.setLineDash(tr.dash ? [2, 3] : []);
    ctx.beginPath();
    let pen = false;
    let newest = -Infinity;
    for (let i = 0; i < tr.x.length; i++) {
      const x = tr.x[i];
      const y = tr.y[i];
      if (y == null || x < x0 || x > x1) {
        pen = false;
        continue;
      }
      if (pen) ctx.lineTo(sx(x), sy(y));
      else ctx.moveTo(sx(x), sy(y));
      pen = true;
      newest = x;
    }
    ctx.stroke();
    ctx.setLineDash([]);
    this.view.drawnUntil[tr.uid] = newest;
  }

  clear() {
    for (const p of Object.values(this.plots)) {
      for (const tr of p.traces) {
        tr.x.length = 0;
        tr.y.length = 0;
      }
      p.lastX = -Infinity;
    }
    this.latest = -Infinity;
    this.dirty = true;
  }
}
