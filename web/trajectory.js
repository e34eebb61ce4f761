// The trajectory panel: a built-in with its parameters or a waypoint file, checked by the gcs (POST /api/plan),
// previewed, uploaded to the vehicle and started.
/* global Plotly */

import { ApiError } from "./api.js";
import { $, input, select } from "./dom.js";
import { PLOT_CONFIG, THEME } from "./plots.js";

/**
 * @typedef {import("./types/wire").PlanRequest} PlanRequest
 * @typedef {Record<string, import("./types/wire").Builtin>} BuiltinCatalog
 * @typedef {import("./types/wire").PlanResponse} PlanResponse
 * @typedef {import("./types/wire").Preview} Preview
 * @typedef {import("./types/wire").Report} Report
 * @typedef {import("./types/wire").UploadReply} UploadReply
 * @typedef {import("./types/wire").CommandReply} CommandReply
 * @typedef {{ post(path: string, body?: unknown): Promise<any>; vehicle(): string | null;
 *   position(): [number, number, number] | null; airframe(): string | null;
 *   report(text: string, level?: string): void; refused(what: string, err: Error): void;
 *   onPath?(points: readonly (readonly number[])[]): void }} TrajectoryContext ``onPath``: the planned path
 *   of each preview shown (the 2D map draws it)
 */

/** @type {Record<string, "yaml" | "json" | "csv">} */
const FORMATS = { yaml: "yaml", yml: "yaml", json: "json", csv: "csv" };
const YAW_MODES = ["follow", "fixed"];

export class TrajectoryPanel {
  /** @param {TrajectoryContext} ctx */
  constructor(ctx) {
    this.ctx = ctx;
    /** @type {BuiltinCatalog} */
    this.catalog = {};
    /** @type {{ name: string; text: string; format: "yaml" | "json" | "csv" } | null} */
    this.file = null;
    /** @type {PlanResponse | null} */
    this.lastPlan = null;
    /** @type {Record<string, unknown>} */
    this.xyLayout = {};
    /** @type {Record<string, unknown>} */
    this.speedLayout = {};
    $("builtin-select").addEventListener("change", () => {
      input("traj-source-builtin").checked = true;
      this.renderParams();
    });
    $("traj-file").addEventListener("change", () => this.readFile());
    $("btn-check").addEventListener("click", () => this.check());
    $("btn-upload").addEventListener("click", () => this.upload());
    $("btn-start").addEventListener("click", () => this.start());
    this.initPreview();
  }

  /** @param {BuiltinCatalog} catalog */
  setCatalog(catalog) {
    this.catalog = catalog;
    const sel = select("builtin-select");
    sel.replaceChildren(...Object.keys(catalog).map((name) => new Option(name, name)));
    if ("circle" in catalog) sel.value = "circle";
    this.renderParams();
  }

  renderParams() {
    const name = select("builtin-select").value;
    const entry = this.catalog[name];
    const box = $("builtin-params");
    box.replaceChildren();
    $("builtin-doc").textContent = entry ? entry.doc : "";
    if (!entry) return;
    for (const [key, def] of Object.entries(entry.params)) {
      const label = document.createElement("label");
      label.htmlFor = `param-${key}`;
      label.textContent = key;
      let input;
      if (key === "yaw" && typeof def === "string") {
        input = document.createElement("select");
        for (const m of YAW_MODES) input.add(new Option(m, m));
        input.value = def;
      } else {
        input = document.createElement("input");
        if (typeof def === "boolean") {
          input.type = "checkbox";  // a switch, e.g. cruise's wing_borne
          input.checked = def;
        } else if (typeof def === "number") {
          input.type = "number";
          input.step = "any";
          input.value = String(def);
        } else {
          input.type = "text";
          input.value = Array.isArray(def) ? def.join(", ") : String(def);
          if (Array.isArray(def)) input.title = `${def.length} numbers, comma separated`;
        }
      }
      input.id = `param-${key}`;
      input.dataset.testid = `param-${key}`;
      input.dataset.kind = Array.isArray(def) ? "list" : typeof def;
      input.dataset.length = Array.isArray(def) ? String(def.length) : "";
      box.append(label, input);
    }
  }

  /**
   * The built-in's parameters from the form; a malformed field throws with its name.
   * @returns {NonNullable<PlanRequest["params"]>}
   */
  params() {
    /** @type {NonNullable<PlanRequest["params"]>} */
    const out = {};
    /** @type {NodeListOf<HTMLInputElement | HTMLSelectElement>} */
    const fields = $("builtin-params").querySelectorAll("input, select");
    for (const input of fields) {
      const key = input.id.slice("param-".length);
      const kind = input.dataset.kind;
      if (kind === "number") {
        const v = Number(input.value);
        if (input.value.trim() === "" || !Number.isFinite(v)) throw new Error(`${key}: not a number`);
        out[key] = v;
      } else if (kind === "boolean") {
        out[key] = /** @type {HTMLInputElement} */ (input).checked;
      } else if (kind === "list") {
        const v = input.value.split(/[,\s]+/).filter(Boolean).map(Number);
        const n = Number(input.dataset.length);
        if (v.length !== n || !v.every(Number.isFinite)) throw new Error(`${key}: expected ${n} numbers`);
        out[key] = v;
      } else {
        out[key] = input.value;
      }
    }
    return out;
  }

  async readFile() {
    const f = (input("traj-file").files || [])[0];
    this.file = null;
    if (!f) return;
    const ext = (f.name.split(".").pop() || "").toLowerCase();
    const format = FORMATS[ext];
    if (!format) {
      $("traj-file-info").textContent = `${f.name}: expected .yaml, .yml, .json or .csv`;
      return;
    }
    this.file = { name: f.name, text: await f.text(), format };
    input("traj-source-file").checked = true;
    $("traj-file-info").textContent = `${f.name}: ${format}, ${this.file.text.length} characters`;
  }

  /**
   * The POST body of /api/plan and of the upload; throws with a readable message on bad form input.
   * @returns {PlanRequest}
   */
  request() {
    const margin = Number(input("thrust-margin").value);
    if (input("thrust-margin").value.trim() === "" || !Number.isFinite(margin)) throw new Error("thrust margin: not a number");
    /** @type {PlanRequest} */
    const body = { limits: { thrust_margin: margin } };
    if (input("traj-source-file").checked) {
      if (!this.file) throw new Error("pick a waypoint file first");
      body.text = this.file.text;
      body.format = this.file.format;
    } else {
      body.builtin = select("builtin-select").value;
      body.params = this.params();
    }
    const airframe = this.ctx.airframe();
    // The vehicle's own airframe, by the name it reports (the gcs refuses one it does not know).
    if (airframe) body.airframe = /** @type {PlanRequest["airframe"]} */ (airframe);
    if (input("start-here").checked) {
      const p = this.ctx.position();
      if (!p) throw new Error("start where the vehicle is: no position from the vehicle yet");
      body.start_at = p;
    }
    return body;
  }

  /**
   * The request body, or null after reporting why it cannot be built.
   * @returns {PlanRequest | null}
   */
  body() {
    try {
      return this.request();
    } catch (err) {
      this.ctx.report(err.message, "error");
      return null;
    }
  }

  async check() {
    const body = this.body();
    if (!body) return;
    try {
      /** @type {PlanResponse} */
      const plan = await this.ctx.post("/api/plan", body);
      this.lastPlan = plan;
      this.showReport(plan.report, plan);
      this.showPreview(plan.preview);
      const r = plan.report;
      this.ctx.report(`check ${plan.name}: ${r.feasible ? "feasible" : `infeasible (${r.violations.length} violation`
        + `${r.violations.length === 1 ? "" : "s"})`}, ${plan.duration.toFixed(1)} s`, r.feasible ? "ok" : "error");
    } catch (err) {
      this.showReport(null);
      this.ctx.refused("check", err);
    }
  }

  async upload() {
    const vid = this.ctx.vehicle();
    const body = this.body();
    if (!body) return;
    try {
      /** @type {UploadReply} */
      const up = await this.ctx.post(`/api/vehicles/${vid}/trajectory`, body);
      this.showReport(up.report, up);
      this.showPreview(up.preview);
      this.ctx.report(`uploaded ${up.name} to ${vid} (${up.duration.toFixed(1)} s): ${up.reason || "accepted"}`, "ok");
    } catch (err) {
      if (err instanceof ApiError && err.detail && err.detail.report) this.showReport(err.detail.report);
      this.ctx.refused("upload", err);
    }
  }

  async start() {
    const vid = this.ctx.vehicle();
    try {
      /** @type {CommandReply} */
      const r = await this.ctx.post(`/api/vehicles/${vid}/start`);
      this.ctx.report(`start: ${r.reason || "accepted"} (mode ${r.mode})`, "ok");
    } catch (err) {
      this.ctx.refused("start", err);
    }
  }

  /**
   * @param {Report | null} report
   * @param {{ name: string | null; airframe?: string | null }} [plan] the plan (an upload's reply names no airframe)
   */
  showReport(report, plan) {
    const box = $("plan-report");
    box.replaceChildren();
    if (!report) return;
    const badge = document.createElement("span");
    badge.className = `badge ${report.feasible ? "ok" : "bad"}`;
    badge.id = "plan-feasible";
    badge.dataset.testid = "plan-feasible";
    badge.textContent = report.feasible ? "feasible" : "infeasible";
    box.append(badge);
    if (plan && plan.name) box.append(` ${plan.name} on ${plan.airframe || "the vehicle's airframe"}`);
    /** @type {[string, number | null | undefined, string, number][]} */
    const all = [
      ["duration", report.duration, "s", 2],
      ["peak speed", report.peak_speed, "m/s", 2],
      ["peak acceleration", report.peak_accel_g, "g", 2],
      ["peak thrust per motor", report.peak_thrust_share != null ? 100 * report.peak_thrust_share : null, "% of max", 1],
      ["peak tilt", report.peak_tilt_deg, "deg", 1],
      ["peak body rate", report.peak_body_rate, "rad/s", 2],
      ["lowest altitude", report.min_altitude, "m", 2],
      ["geofence margin", report.min_fence_margin, "m", 2],
    ];
    const rows = all.filter((r) => r[1] !== undefined);
    if (rows.length) {
      const table = document.createElement("table");
      for (const [k, v, unit, digits] of rows) {
        const tr = table.insertRow();
        tr.insertCell().textContent = k;
        tr.insertCell().textContent = v == null ? "–" : `${Number(v).toFixed(digits)} ${unit}`;
      }
      box.append(table);
    }
    if (report.violations && report.violations.length) {
      const ul = document.createElement("ul");
      ul.id = "plan-violations";
      ul.dataset.testid = "plan-violations";
      for (const v of report.violations) {
        const li = document.createElement("li");
        li.textContent = v.message || `${v.check}: worst ${v.worst} (limit ${v.limit})`;
        ul.append(li);
      }
      box.append(ul);
    }
  }

  initPreview() {
    const common = {
      paper_bgcolor: THEME.paper_bgcolor, plot_bgcolor: THEME.plot_bgcolor, font: THEME.font,
      margin: { l: 44, r: 40, t: 24, b: 30 }, showlegend: false,
    };
    const axis = { gridcolor: THEME.gridcolor, zerolinecolor: THEME.zerolinecolor };
    this.xyLayout = {
      ...common, margin: { l: 44, r: 12, t: 24, b: 30 },
      title: { text: "planned path x-y [m]", font: { size: 12 }, x: 0.01, xanchor: "left" },
      xaxis: { ...axis, title: { text: "x" } }, yaxis: { ...axis, title: { text: "y" }, scaleanchor: "x" },
    };
    this.speedLayout = {
      ...common,
      title: { text: "planned speed [m/s] | acceleration [g]", font: { size: 12 }, x: 0.01, xanchor: "left" },
      xaxis: { ...axis, title: { text: "t [s]" } }, yaxis: { ...axis, rangemode: "tozero" },
      yaxis2: { overlaying: "y", side: "right", showgrid: false, rangemode: "tozero" },
    };
    Plotly.newPlot("preview-xy", [], this.xyLayout, PLOT_CONFIG);
    Plotly.newPlot("preview-speed", [], this.speedLayout, PLOT_CONFIG);
  }

  /** @param {Preview | undefined} preview */
  showPreview(preview) {
    if (!preview) return;
    if (this.ctx.onPath) this.ctx.onPath(preview.position);
    const xs = preview.position.map((p) => p[0]);
    const ys = preview.position.map((p) => p[1]);
    /** @type {Record<string, unknown>[]} */
    const traces = [
      { type: "scatter", mode: "lines", x: xs, y: ys, name: "path", line: { color: "#58a6ff", width: 2 } },
      { type: "scatter", mode: "markers", x: [xs[0]], y: [ys[0]], name: "start", marker: { color: "#3fb950", size: 9 } },
    ];
    const p = this.ctx.position();
    if (p) {
      traces.push({ type: "scatter", mode: "markers", x: [p[0]], y: [p[1]], name: "vehicle now",
        marker: { color: "#f0883e", size: 9, symbol: "x" } });
    }
    Plotly.react("preview-xy", traces, this.xyLayout, PLOT_CONFIG);
    Plotly.react("preview-speed", [
      { type: "scatter", mode: "lines", x: preview.t, y: preview.speed, name: "speed", line: { color: "#58a6ff" } },
      { type: "scatter", mode: "lines", x: preview.t, y: preview.accel_g, name: "accel", yaxis: "y2",
        line: { color: "#f0883e", dash: "dot" } },
    ], this.speedLayout, PLOT_CONFIG);
  }
}
