// Live plots: a rolling window of the selected vehicle's stream, redrawn a few times a second.
//
// All live plots are subplots of one plotly figure: one redraw of a 3x3 figure costs a fraction of nine
// separate redraws (each figure pays its own layout, legend and DOM bookkeeping), which matters at 5 Hz on
// an operator's laptop next to the 3D view.
/* global Plotly */

export const WINDOW_MS = 30_000;
/** Fastest redraw period [ms] (5 Hz). */
export const MIN_PERIOD_MS = 200;
/** Share of the page's main thread the redraws may take; a slow machine gets fewer redraws, not a frozen page. */
export const REDRAW_BUDGET = 0.3;
/** Plotted sample spacing per plot [ms]: 10 Hz keeps ~300 points a trace. */
export const SAMPLE_MS = 100;
/** Distance flown before energy per metre is shown [m]: below it the ratio is dominated by hover energy. */
export const EPM_MIN_DISTANCE = 1.0;

const COLORS = ["#58a6ff", "#f0883e", "#3fb950", "#d2a8ff"];
const COLUMNS = 3;
const ROW_PX = 190;
const GAP_X = 0.045;
const GAP_TOP = 34; // px above each subplot for its title and legend
const GAP_BOTTOM = 24; // px below for the time ticks

export const THEME = {
  paper_bgcolor: "#161b22",
  plot_bgcolor: "#0d1117",
  font: { color: "#c9d1d9", size: 10 },
  gridcolor: "#21262d",
  zerolinecolor: "#30363d",
};

export const PLOT_CONFIG = { displayModeBar: false, responsive: true };

/**
 * @typedef {"poserr" | "altitude" | "speed" | "thrust" | "battery" | "power" | "epm" | "lift" | "indi"} PlotId
 * @typedef {{ name: string; dash?: string; y2?: boolean }} TraceSpec
 * @typedef {{ id: PlotId; title: string; traces: TraceSpec[];
 *   cell?: { x0: number; x1: number; topPx: number }; y2?: string }} PlotSpec
 * @typedef {{ type: "scatter"; mode: "lines"; name: string; uid: string; x: number[]; y: (number | null)[];
 *   xaxis: string; yaxis: string; line: Record<string, unknown>; hoverinfo: string }} Trace
 * @typedef {Record<string, any>} Layout a plotly layout (its axes are keyed xaxis, xaxis2, ...)
 */

/** @type {PlotSpec[]} */
export const SPECS = [
  { id: "poserr", title: "position error [m]", traces: [{ name: "|p - p_ref|" }] },
  { id: "altitude", title: "altitude [m]", traces: [{ name: "z" }, { name: "z ref", dash: "dot" }] },
  { id: "speed", title: "speed [m/s]", traces: [{ name: "|v|" }, { name: "|v ref|", dash: "dot" }] },
  { id: "thrust", title: "motor thrust [N]", traces: [{ name: "1" }, { name: "2" }, { name: "3" }, { name: "4" }] },
  { id: "battery", title: "battery [V | A]", traces: [{ name: "V" }, { name: "A", y2: true }] },
  { id: "power", title: "electrical power [W]", traces: [{ name: "P" }, { name: "trim at this speed", dash: "dot" }] },
  { id: "epm", title: `energy per metre since arming [J/m] (from ${EPM_MIN_DISTANCE} m flown)`, traces: [{ name: "J/m" }] },
  { id: "lift", title: "wing lift share [%] (none: not estimated)", traces: [{ name: "lift" }] },
  { id: "indi", title: "INDI residual |r| [N m]", traces: [{ name: "|r|" }] },
];

/** @param {"x" | "y"} letter @param {number} n */
const axisName = (letter, n) => (n === 1 ? `${letter}axis` : `${letter}axis${n}`);
/** @param {"x" | "y"} letter @param {number} n */
const axisRef = (letter, n) => (n === 1 ? letter : `${letter}${n}`);
const MARGIN = { l: 44, r: 36, t: 4, b: 4 };

/**
 * The figure's layout; each spec gets ``cell`` (its place, for the HTML title above it).
 * @param {number} height [px]
 * @returns {Layout}
 */
function buildLayout(height) {
  const rows = Math.ceil(SPECS.length / COLUMNS);
  /** @type {Layout} */
  const layout = {
    height,
    margin: MARGIN,
    paper_bgcolor: THEME.paper_bgcolor,
    plot_bgcolor: THEME.plot_bgcolor,
    font: THEME.font,
    // Titles and legends are HTML above the figure: plotly measures every text element on every redraw.
    showlegend: false,
    uirevision: "live",
    datarevision: 0,
  };
  const inner = height - MARGIN.t - MARGIN.b;
  SPECS.forEach((spec, k) => {
    const r = Math.floor(k / COLUMNS);
    const c = k % COLUMNS;
    const x0 = c / COLUMNS + (c ? GAP_X / 2 : 0);
    const x1 = (c + 1) / COLUMNS - (c < COLUMNS - 1 ? GAP_X / 2 : 0);
    const top = 1 - (r * inner / rows + GAP_TOP) / inner;
    const bottom = 1 - ((r + 1) * inner / rows - GAP_BOTTOM) / inner;
    const n = k + 1;
    // Every x axis follows the first: one range update moves all nine windows.
    layout[axisName("x", n)] = {
      domain: [x0, x1], anchor: axisRef("y", n), type: "date", tickformat: "%H:%M:%S", gridcolor: THEME.gridcolor,
      zeroline: false, nticks: 4, ...(k ? { matches: "x" } : {}),
    };
    layout[axisName("y", n)] = { domain: [bottom, top], anchor: axisRef("x", n), gridcolor: THEME.gridcolor,
      zerolinecolor: THEME.zerolinecolor, nticks: 5 };
    spec.cell = { x0, x1, topPx: MARGIN.t + r * inner / rows };
    if (spec.traces.some((t) => t.y2)) {
      spec.y2 = axisRef("y", SPECS.length + 1);
      layout[axisName("y", SPECS.length + 1)] = { overlaying: axisRef("y", n), side: "right", anchor: axisRef("x", n),
        showgrid: false, nticks: 5 };
    }
  });
  return layout;
}

/** @param {PlotSpec} spec (with its cell: buildLayout ran) */
function header(spec) {
  const h = document.createElement("div");
  h.className = "plot-head";
  h.dataset.testid = `plot-${spec.id}`;
  const { x0, x1, topPx } = spec.cell || { x0: 0, x1: 1, topPx: 0 };
  const plotWidth = `(100% - ${MARGIN.l + MARGIN.r}px)`;
  h.style.left = `calc(${MARGIN.l}px + ${x0} * ${plotWidth})`;
  h.style.width = `calc(${x1 - x0} * ${plotWidth})`;
  h.style.top = `${topPx}px`;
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

export class LivePlots {
  /**
   * One figure in ``parent``; traces carry uid ``<plot id>-<trace index>`` (e.g. ``poserr-0``).
   * @param {HTMLElement} parent
   */
  constructor(parent) {
    const rows = Math.ceil(SPECS.length / COLUMNS);
    this.layout = buildLayout(rows * ROW_PX);
    this.div = document.createElement("div");
    this.div.id = "live-figure";
    parent.append(this.div, ...SPECS.map(header));
    /** @type {Trace[]} */
    this.data = [];
    this.plots = /** @type {Record<PlotId, { traces: Trace[]; lastX: number }>} */ ({});
    /** @type {number | undefined} smoothed redraw period [ms] */
    this.period = undefined;
    SPECS.forEach((spec, k) => {
      const n = k + 1;
      /** @type {Trace[]} */
      const traces = spec.traces.map((t, i) => ({
        type: "scatter", mode: "lines", name: t.name, uid: `${spec.id}-${i}`, x: [], y: [],
        xaxis: axisRef("x", n), yaxis: t.y2 && spec.y2 ? spec.y2 : axisRef("y", n),
        line: { width: 1.5, color: COLORS[i % COLORS.length], dash: t.dash || "solid" },
        hoverinfo: "x+y+name",
      }));
      this.data.push(...traces);
      this.plots[spec.id] = { traces, lastX: -Infinity };
    });
    this.latest = -Infinity;
    this.dirty = true;
    Plotly.newPlot(this.div, this.data, this.layout, PLOT_CONFIG);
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
   * Redraw whenever there is news, every MIN_PERIOD_MS or slower if a redraw costs more than the budget.
   * @param {(hz: number) => void} [onRate] the redraw rate, after each redraw
   */
  start(onRate) {
    const loop = () => {
      let cost = 0;
      if (!document.hidden) {
        const t0 = performance.now();
        this.flush();
        cost = performance.now() - t0;
      }
      const period = Math.max(MIN_PERIOD_MS, cost / REDRAW_BUDGET);
      // Smoothed, so one slow frame does not make the shown rate jump.
      this.period = this.period ? 0.8 * this.period + 0.2 * period : period;
      if (onRate) onRate(1000 / this.period);
      setTimeout(loop, Math.max(0, period - cost));
    };
    loop();
  }

  flush() {
    if (!this.dirty) return;
    this.dirty = false;
    const latest = Number.isFinite(this.latest) ? this.latest : Date.now();
    this.layout.xaxis.range = [latest - WINDOW_MS, latest];
    this.layout.datarevision += 1;
    Plotly.react(this.div, this.data, this.layout, PLOT_CONFIG);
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
