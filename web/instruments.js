// Flight instruments: attitude indicator with heading tape, altitude tape, vertical speed, wing lift share and
// motor thrust, drawn on one canvas from the newest sample; the numbers are DOM text (data-testid, data-value)
// so browser tests read them.
//
// Frames: world ENU (x east, y north, z up) [m], body FLU (x forward, y left, z up); q_wxyz rotates body
// vectors into the world. Cost: one requestAnimationFrame redraw per new sample (a few hundred canvas calls,
// no shadows, no DOM rebuilds), the DOM readouts at most READOUT_PERIOD_MS.

/**
 * The newest state the panel shows; a missing or non-finite number is shown as "–".
 * @typedef {{
 *   q_wxyz?: readonly number[] | null;
 *   position?: readonly number[] | null;
 *   velocity?: readonly number[] | null;
 *   wing_lift_share?: number | null;
 *   motor_thrust?: readonly number[] | null;
 *   thrust_max?: number | null;
 *   wing_borne?: number | null;
 * }} InstrumentSample
 *   q_wxyz (4) body FLU to world ENU; position, velocity (3) ENU [m], [m/s]; wing_lift_share 0..1 (null: not
 *   estimated); motor_thrust (4) [N]; thrust_max per motor [N]; wing_borne: the lift share from which the
 *   vehicle is wing-borne (the gcs's console limits; null: not known, no mark)
 * @typedef {{ roll: number; pitch: number; heading: number }} Attitude [deg]
 */

/** Thrust share of the maximum above which a bar turns amber / red. */
export const THRUST_AMBER = 0.8;
export const THRUST_RED = 0.95;
/** Vertical speed scale, +- [m/s]; the bar is clamped to it. */
export const VSPEED_RANGE = 3;
/** Fastest DOM readout refresh [ms] (10 Hz). */
export const READOUT_PERIOD_MS = 100;
/** Window of the draw-rate measurement [ms]. */
export const FPS_WINDOW_MS = 2000;
/** Panel size [CSS px]. */
export const PANEL_W = 560;
export const PANEL_H = 200;

const NONE = "–";
const RAD = 180 / Math.PI;

const C = {
  bg: "#0d1117",
  panel: "#161b22",
  text: "#c9d1d9",
  dim: "#8b949e",
  grid: "#21262d",
  frame: "#30363d",
  blue: "#58a6ff",
  orange: "#f0883e",
  green: "#3fb950",
  red: "#f85149",
  amber: "#d29922",
  sky: "#1f4e79",
  ground: "#6b4a2b",
  white: "#e6edf3",
};
const FONT_FAMILY = "ui-monospace, SFMono-Regular, Menlo, Consolas, monospace";
const FONT = `10px ${FONT_FAMILY}`;
const FONT_SMALL = `9px ${FONT_FAMILY}`;

/** @typedef {{ x: number; y: number; w: number; h: number }} Box [CSS px] */

// Layout [CSS px], origin top left of the panel.
/** @type {Box} */
const AI = { x: 4, y: 4, w: 170, h: 162 };
/** @type {Box} */
const HDG = { x: 4, y: 170, w: 170, h: 26 };
/** @type {Box} */
const ALT = { x: 182, y: 18, w: 58, h: 158 };
/** @type {Box} */
const VSI = { x: 248, y: 18, w: 58, h: 158 };
/** @type {Box} */
const LIFT = { x: 314, y: 18, w: 38, h: 158 };
/** Thrust bars: row k's bar is at (THR_BAR_X, THR_ROW_Y + k THR_ROW_DY), THR_BAR_W x THR_BAR_H. */
const THR_X = 360;
const THR_BAR_X = 374;
const THR_BAR_W = 82;
const THR_BAR_H = 18;
const THR_ROW_Y = 26;
const THR_ROW_DY = 40;
const THR_TEXT_X = 460;
// Redrawn each frame besides the instruments' faces: the thrust bars with their marks, the title's "max" text.
/** @type {Box} */
const THR_BARS = { x: THR_BAR_X - 1, y: THR_ROW_Y - 3, w: THR_BAR_W + 2, h: 3 * THR_ROW_DY + THR_BAR_H + 6 };
/** @type {Box} */
const THR_MAX = { x: 420, y: 2, w: PANEL_W - 422, h: 16 };
const TITLE_Y = 10;
const READOUT_Y = 181;

/** Attitude indicator scales: pitch [px/deg], roll arc radius [px]. */
const PITCH_PX_PER_DEG = 3;
/** Ladder marks drawn within this of the nose [deg]: they stay inside the roll arc. */
const PITCH_LADDER_DEG = 17;
const ROLL_ARC_R = 66;
const ROLL_TICKS_DEG = [10, 20, 30, 45, 60];
/** Heading tape scale [px/deg]. */
const HDG_PX_PER_DEG = 1.2;
/** Half the width of the heading readout's box at the tape's centre [px]. */
const HDG_BOX_HALF = 19;
/** Altitude tape scale [px/m]. */
const ALT_PX_PER_M = 16;

/** @param {number} v @param {number} lo @param {number} hi */
const clamp = (v, lo, hi) => (v < lo ? lo : v > hi ? hi : v);
/** @param {unknown} v @returns {v is number} */
const finite = (v) => typeof v === "number" && Number.isFinite(v);
/** Element i of an array-like, NaN when absent or not a number. @param {readonly number[] | null | undefined} a @param {number} i */
const at = (a, i) => {
  const v = a && typeof a.length === "number" ? a[i] : NaN;
  return typeof v === "number" ? v : NaN;
};
/** @param {number} deg [deg] -> [0, 360) */
const wrap360 = (deg) => {
  const h = ((deg % 360) + 360) % 360;
  return h >= 360 ? 0 : h;
};

/**
 * Aviation attitude from a body FLU -> world ENU quaternion, ZYX (yaw-pitch-roll) decomposition.
 * roll > 0: right wing down; pitch > 0: nose up; heading: compass, 0 = north (+y), 90 = east (+x), clockwise.
 * Finite near +-90 deg pitch; NaN (never a throw) for a non-finite or zero quaternion.
 * @param {readonly number[] | null | undefined} q_wxyz (4), need not be normalised
 * @returns {Attitude} [deg]
 */
export function attitudeDeg(q_wxyz) {
  const w = at(q_wxyz, 0), x = at(q_wxyz, 1), y = at(q_wxyz, 2), z = at(q_wxyz, 3);
  const n2 = w * w + x * x + y * y + z * z;
  if (!Number.isFinite(n2) || n2 < 1e-12) return { roll: NaN, pitch: NaN, heading: NaN };
  const s = 2 / n2;
  // Rotation matrix entries R[row][col] (columns: body axes in world).
  const r11 = 1 - s * (y * y + z * z);
  const r21 = s * (x * y + w * z);
  const r31 = s * (x * z - w * y);
  const r32 = s * (y * z + w * x);
  const r33 = 1 - s * (x * x + y * y);
  const roll = Math.atan2(r32, r33) * RAD;
  // R = Rz(yaw) Ry(theta) Rx(roll) with theta = asin(-r31) about FLU y (left): nose down; pitch up = -theta.
  const pitch = Math.asin(clamp(r31, -1, 1)) * RAD;
  const yaw = Math.atan2(r21, r11) * RAD;
  return { roll, pitch, heading: wrap360(90 - yaw) };
}

/**
 * What one sample shows, derived once per sample.
 * @typedef {{ att: Attitude; alt: number; vz: number; lift: number | null; thrust: number[]; max: number | null;
 *   borne: number | null }} View
 */

/** @param {InstrumentSample} s @returns {View} */
function derive(s) {
  const lift = s.wing_lift_share;
  const max = s.thrust_max;
  return {
    att: attitudeDeg(s.q_wxyz),
    alt: at(s.position, 2),
    vz: at(s.velocity, 2),
    lift: lift == null ? null : typeof lift === "number" ? lift : NaN,
    thrust: [0, 1, 2, 3].map((i) => at(s.motor_thrust, i)),
    max: finite(max) && max > 0 ? max : null,
    borne: finite(s.wing_borne) && s.wing_borne > 0 && s.wing_borne <= 1 ? s.wing_borne : null,
  };
}

/** v with ``digits`` decimals, never "-0.0". @param {number} v @param {number} digits */
const fixed = (v, digits) => {
  const t = v.toFixed(digits);
  return /^-0(\.0*)?$/.test(t) ? t.slice(1) : t;
};
/** @param {number} deg */
const fmtAngle = (deg) => (finite(deg) ? `${fixed(deg, 1)}°` : NONE);
/** @param {number} deg */
const fmtHeading = (deg) => (finite(deg) ? `${String(Math.round(deg) % 360).padStart(3, "0")}°` : NONE);
/** @param {number} m */
const fmtAlt = (m) => (finite(m) ? `${fixed(m, 2)} m` : NONE);
/** @param {number} v */
const fmtVspeed = (v) => {
  if (!finite(v)) return NONE;
  const t = fixed(v, 2);
  return `${t.startsWith("-") ? "" : "+"}${t} m/s`;
};
/** @param {number | null} share */
const fmtLift = (share) => (share === null ? "n/a" : finite(share) ? `${Math.round(100 * share)} %` : NONE);
/** @param {number} t @param {number | null} max */
const fmtThrust = (t, max) => {
  if (!finite(t)) return NONE;
  return max === null ? `${fixed(t, 1)} N` : `${fixed(t, 1)} N · ${Math.round((100 * t) / max)} %`;
};
/** @param {number} share */
const thrustColor = (share) => (share > THRUST_RED ? C.red : share > THRUST_AMBER ? C.amber : C.blue);

const STYLE_ID = "inst-style";
const CSS = `
.inst-root { position: relative; width: ${PANEL_W}px; height: ${PANEL_H}px; flex: none; overflow: hidden;
  background: ${C.panel}; color: ${C.text}; font: ${FONT}; line-height: 12px; border-radius: 4px; }
.inst-canvas { position: absolute; left: 0; top: 0; width: ${PANEL_W}px; height: ${PANEL_H}px; display: block; }
.inst-ro { position: absolute; height: 12px; white-space: nowrap; pointer-events: none;
  font-variant-numeric: tabular-nums; }
.inst-box { background: rgba(13, 17, 23, 0.8); border: 1px solid ${C.frame}; border-radius: 2px; padding: 0 3px; }
.inst-key { color: ${C.dim}; }
`;

function addStyle() {
  if (document.getElementById(STYLE_ID)) return;
  const style = document.createElement("style");
  style.id = STYLE_ID;
  style.textContent = CSS;
  document.head.append(style);
}

/**
 * A readout element: text and data-value set only when they change.
 */
class Readout {
  /**
   * @param {HTMLElement} parent
   * @param {string} testid
   * @param {{ left?: number; right?: number; top: number; width?: number; align?: "left" | "center" | "right";
   *   key?: string; box?: boolean }} pos [CSS px] from the panel's left (or right) and top edges
   */
  constructor(parent, testid, pos) {
    const holder = document.createElement("div");
    holder.className = `inst-ro${pos.box ? " inst-box" : ""}`;
    if (pos.left !== undefined) holder.style.left = `${pos.left}px`;
    if (pos.right !== undefined) holder.style.right = `${pos.right}px`;
    holder.style.top = `${pos.top}px`;
    if (pos.width !== undefined) holder.style.width = `${pos.width}px`;
    holder.style.textAlign = pos.align || "center";
    holder.style.boxSizing = "border-box";
    this.el = document.createElement("span");
    this.el.dataset.testid = testid;
    this.el.textContent = NONE;
    if (pos.key) {
      const key = document.createElement("span");
      key.className = "inst-key";
      key.textContent = `${pos.key} `;
      holder.append(key);
    }
    holder.append(this.el);
    parent.append(holder);
    this.text = NONE;
    /** @type {string | null} */
    this.value = null;
  }

  /**
   * @param {string} text
   * @param {number | null} value raw number for data-value; null or non-finite removes it
   * @param {Record<string, number | null>} [extra] further data-* numbers (e.g. share)
   */
  set(text, value, extra) {
    if (text !== this.text) {
      this.el.textContent = text;
      this.text = text;
    }
    const v = value !== null && Number.isFinite(value) ? String(value) : null;
    if (v !== this.value) {
      if (v === null) delete this.el.dataset.value;
      else this.el.dataset.value = v;
      this.value = v;
    }
    if (extra) {
      for (const [k, x] of Object.entries(extra)) {
        if (x !== null && Number.isFinite(x)) this.el.dataset[k] = String(x);
        else delete this.el.dataset[k];
      }
    }
  }
}

export class Instruments {
  /**
   * The panel (PANEL_W x PANEL_H CSS px), appended to ``parent``; nothing is drawn until start().
   * @param {HTMLElement} parent
   */
  constructor(parent) {
    addStyle();
    /** @type {HTMLElement} */
    this.root = document.createElement("div");
    this.root.className = "inst-root";
    this.root.dataset.testid = "instruments";
    this.root.dataset.fps = "0";
    this.canvas = document.createElement("canvas");
    this.canvas.className = "inst-canvas";
    this.root.append(this.canvas);
    const ctx = this.canvas.getContext("2d", { alpha: false });
    if (!ctx) throw new Error("instruments: no 2D canvas context");
    this.ctx = ctx;
    /** The fixed markings (scales, symbols, titles, frames): drawn once per size, copied over each frame. */
    this.overlay = document.createElement("canvas");
    this.dpr = 0;
    /** @type {Record<"ai" | "hdg" | "alt" | "vsi" | "lift" | "bars" | "max", Box>} device pixels, set by resize() */
    this.regions = { ai: AI, hdg: HDG, alt: ALT, vsi: VSI, lift: LIFT, bars: THR_BARS, max: THR_MAX };

    const cx = AI.x + AI.w / 2;
    this.ro = {
      roll: new Readout(this.root, "att-roll", { left: AI.x + 3, top: AI.y + AI.h - 16, align: "left", key: "R",
        box: true }),
      pitch: new Readout(this.root, "att-pitch", { right: PANEL_W - AI.x - AI.w + 3, top: AI.y + AI.h - 16,
        align: "right", key: "P", box: true }),
      heading: new Readout(this.root, "att-heading", { left: cx - HDG_BOX_HALF, top: HDG.y + 11,
        width: 2 * HDG_BOX_HALF, box: true }),
      alt: new Readout(this.root, "inst-alt", { left: ALT.x - 4, top: READOUT_Y, width: ALT.w + 8 }),
      vspeed: new Readout(this.root, "inst-vspeed", { left: VSI.x - 4, top: READOUT_Y, width: VSI.w + 8 }),
      lift: new Readout(this.root, "inst-lift", { left: LIFT.x - 4, top: READOUT_Y, width: LIFT.w + 8 }),
      thrust: [0, 1, 2, 3].map((k) => new Readout(this.root, `inst-thrust-${k + 1}`, {
        left: THR_TEXT_X, top: THR_ROW_Y + k * THR_ROW_DY + THR_BAR_H / 2 - 6, width: PANEL_W - THR_TEXT_X - 2,
        align: "left" })),
    };

    /** @type {InstrumentSample | null} */
    this.sample = null;
    /** Sample counter: bumped by update() and clear(); the draw and the readouts remember the one they show. */
    this.seq = 0;
    this.drawnSeq = -1;
    this.shownSeq = -1;
    /** @type {View | null} */
    this.view = null;
    this.viewSeq = -1;
    this.readoutAt = -Infinity;
    this.fpsAt = -Infinity;
    /** @type {number[]} times of the draws in the last FPS_WINDOW_MS [ms] */
    this.draws = [];
    this.startedAt = performance.now();
    /** @type {number | null} */
    this.raf = null;
    /** Whether the panel is on screen (an IntersectionObserver keeps it; true without one). */
    this.visible = true;
    if (typeof IntersectionObserver !== "undefined") {
      new IntersectionObserver((entries) => {
        const e = entries[entries.length - 1];
        if (e) this.visible = e.isIntersecting;
      }).observe(this.root);
    }
    parent.append(this.root);
  }

  /**
   * Keep ``sample`` as the newest; drawn on the next animation frame. Cheap: call it at the stream's rate.
   * @param {InstrumentSample} sample
   */
  update(sample) {
    this.sample = sample;
    this.seq++;
  }

  /** Back to no data: blank instruments, readouts "–". */
  clear() {
    this.sample = null;
    this.seq++;
    this.writeReadouts();
    this.draw();
  }

  /** The redraw loop: a frame is drawn only when a sample came since the last and the panel is visible. */
  start() {
    if (this.raf !== null) return;
    this.startedAt = performance.now();
    /** @param {number} now [ms] */
    const loop = (now) => {
      this.raf = requestAnimationFrame(loop);
      try {
        this.tick(now);
      } catch (err) {
        console.error("instruments:", err);
      }
    };
    this.raf = requestAnimationFrame(loop);
  }

  /** Stop the loop (start() resumes it). */
  stop() {
    if (this.raf !== null) cancelAnimationFrame(this.raf);
    this.raf = null;
  }

  /** Draws per second over the last FPS_WINDOW_MS. */
  get fps() {
    const now = performance.now();
    while (this.draws.length && this.draws[0] < now - FPS_WINDOW_MS) this.draws.shift();
    // At least half the window: the first frames after start() would read as a spike.
    const span = clamp(now - this.startedAt, FPS_WINDOW_MS / 2, FPS_WINDOW_MS);
    return (1000 * this.draws.length) / span;
  }

  /** Draw and write the readouts now, whatever the loop's state (e.g. for a test or a screenshot). */
  flush() {
    this.draw();
    this.writeReadouts();
  }

  /** @param {number} now [ms] */
  tick(now) {
    if (!document.hidden && this.visible && this.seq !== this.drawnSeq) {
      this.draw();
      this.draws.push(now);
    }
    if (this.seq !== this.shownSeq && now - this.readoutAt >= READOUT_PERIOD_MS) {
      this.readoutAt = now;
      this.writeReadouts();
    }
    if (now - this.fpsAt >= 500) {
      this.fpsAt = now;
      this.root.dataset.fps = this.fps.toFixed(1);
    }
  }

  /** @returns {View | null} */
  current() {
    if (this.viewSeq !== this.seq) {
      this.viewSeq = this.seq;
      this.view = this.sample ? derive(this.sample) : null;
    }
    return this.view;
  }

  writeReadouts() {
    this.shownSeq = this.seq;
    const v = this.current();
    const r = this.ro;
    if (!v) {
      for (const ro of [r.roll, r.pitch, r.heading, r.alt, r.vspeed, r.lift]) ro.set(NONE, null);
      for (const ro of r.thrust) ro.set(NONE, null, { share: null });
      return;
    }
    r.roll.set(fmtAngle(v.att.roll), v.att.roll);
    r.pitch.set(fmtAngle(v.att.pitch), v.att.pitch);
    r.heading.set(fmtHeading(v.att.heading), v.att.heading);
    r.alt.set(fmtAlt(v.alt), v.alt);
    r.vspeed.set(fmtVspeed(v.vz), v.vz);
    r.lift.set(fmtLift(v.lift), v.lift);
    r.thrust.forEach((ro, i) => {
      const t = v.thrust[i];
      ro.set(fmtThrust(t, v.max), t, { share: v.max === null ? null : t / v.max });
    });
  }

  /**
   * Size the canvases for the device pixel ratio; on a change the overlay is redrawn and the whole panel painted
   * once (a frame then repaints only the instruments' regions: fewer pixels for a software renderer).
   */
  resize() {
    const dpr = window.devicePixelRatio || 1;
    if (dpr === this.dpr) return;
    this.dpr = dpr;
    const W = Math.round(PANEL_W * dpr), H = Math.round(PANEL_H * dpr);
    for (const c of [this.canvas, this.overlay]) {
      c.width = W;
      c.height = H;
    }
    const o = this.overlay.getContext("2d");
    if (o) {
      o.setTransform(dpr, 0, 0, dpr, 0, 0);
      drawOverlay(o);
    }
    /** @param {Box} b @returns {Box} the device pixels covering b */
    const dev = (b) => {
      const x = clamp(Math.floor(b.x * dpr), 0, W), y = clamp(Math.floor(b.y * dpr), 0, H);
      return { x, y, w: clamp(Math.ceil((b.x + b.w) * dpr), 0, W) - x, h: clamp(Math.ceil((b.y + b.h) * dpr), 0, H) - y };
    };
    this.regions = {
      ai: dev(AI), hdg: dev(HDG), alt: dev(ALT), vsi: dev(VSI), lift: dev(LIFT), bars: dev(THR_BARS),
      max: dev(THR_MAX),
    };
    const ctx = this.ctx;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = C.panel;
    ctx.fillRect(0, 0, PANEL_W, PANEL_H);
    ctx.fillStyle = C.bg;
    for (const b of [AI, HDG, ALT, VSI, LIFT]) ctx.fillRect(b.x, b.y, b.w, b.h);
    for (let k = 0; k < 4; k++) ctx.fillRect(THR_BAR_X, THR_ROW_Y + k * THR_ROW_DY, THR_BAR_W, THR_BAR_H);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(this.overlay, 0, 0);
  }

  /** One frame from the newest sample. */
  draw() {
    this.resize();
    this.drawnSeq = this.seq;
    const v = this.current();
    const ctx = this.ctx;
    const r = this.regions;
    const sky = v !== null && finite(v.att.roll) && finite(v.att.pitch);
    // Each region's face in device pixels (whole pixels: nothing of the last frame is left at its edges).
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    for (const [d, color] of /** @type {[Box, string][]} */ ([[r.ai, sky ? C.sky : C.bg], [r.hdg, C.bg],
      [r.alt, C.bg], [r.vsi, C.bg], [r.lift, C.bg], [r.bars, C.panel], [r.max, C.panel]])) {
      ctx.fillStyle = color;
      ctx.fillRect(d.x, d.y, d.w, d.h);
    }
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.fillStyle = C.bg;
    for (let k = 0; k < 4; k++) ctx.fillRect(THR_BAR_X, THR_ROW_Y + k * THR_ROW_DY, THR_BAR_W, THR_BAR_H);
    ctx.font = FONT;
    ctx.textBaseline = "middle";
    drawAttitude(ctx, v ? v.att : null);
    drawHeading(ctx, v ? v.att.heading : NaN);
    drawAltitude(ctx, v ? v.alt : NaN);
    drawVspeed(ctx, v ? v.vz : NaN);
    drawLift(ctx, v ? v.lift : NaN, v ? v.borne : null);
    drawThrust(ctx, v);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    for (const d of [r.ai, r.hdg, r.alt, r.vsi, r.lift, r.bars]) {
      if (d.w > 0 && d.h > 0) ctx.drawImage(this.overlay, d.x, d.y, d.w, d.h, d.x, d.y, d.w, d.h);
    }
  }
}

/**
 * The artificial horizon: rolled by -roll on screen (roll right turns the horizon counter-clockwise), shifted
 * down by a nose-up pitch, with the pitch ladder and the roll pointer (it turns with the horizon).
 * @param {CanvasRenderingContext2D} ctx @param {Attitude | null} att [deg]
 */
function drawAttitude(ctx, att) {
  const cx = AI.x + AI.w / 2, cy = AI.y + AI.h / 2;
  if (!att || !finite(att.roll) || !finite(att.pitch)) {
    ctx.fillStyle = C.dim;
    ctx.textAlign = "center";
    ctx.fillText("NO ATTITUDE", cx, cy + 24);
    return;
  }
  clipTo(ctx, AI);
  ctx.translate(cx, cy);
  ctx.rotate(-att.roll / RAD);
  // The roll pointer: in the rolled frame, before the pitch shift.
  ctx.save();
  ctx.translate(0, att.pitch * PITCH_PX_PER_DEG);
  const big = 2000;
  // The sky is the region's face (draw()).
  ctx.fillStyle = C.ground;
  ctx.fillRect(-big, 0, 2 * big, big);
  ctx.strokeStyle = C.white;
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.moveTo(-big, 0);
  ctx.lineTo(big, 0);
  ctx.stroke();
  // Pitch ladder: every 5 deg within PITCH_LADDER_DEG of the nose (inside the roll arc); 10 deg marks longer
  // and labelled.
  ctx.lineWidth = 1;
  ctx.font = FONT_SMALL;
  ctx.fillStyle = C.white;
  ctx.beginPath();
  const lo = Math.max(-90, Math.ceil((att.pitch - PITCH_LADDER_DEG) / 5) * 5);
  const hi = Math.min(90, Math.floor((att.pitch + PITCH_LADDER_DEG) / 5) * 5);
  for (let p = lo; p <= hi; p += 5) {
    if (p === 0) continue;
    const y = -p * PITCH_PX_PER_DEG;
    const half = p % 10 === 0 ? 18 : 8;
    ctx.moveTo(-half, y);
    ctx.lineTo(half, y);
  }
  ctx.stroke();
  for (let p = Math.ceil(lo / 10) * 10; p <= hi; p += 10) {
    if (p === 0) continue;
    const y = -p * PITCH_PX_PER_DEG;
    const label = String(Math.abs(p));
    ctx.textAlign = "right";
    ctx.fillText(label, -21, y);
    ctx.textAlign = "left";
    ctx.fillText(label, 21, y);
  }
  ctx.restore();
  // Roll pointer under the fixed arc's zero index.
  ctx.fillStyle = C.white;
  ctx.beginPath();
  ctx.moveTo(0, -ROLL_ARC_R + 1);
  ctx.lineTo(-5, -ROLL_ARC_R + 9);
  ctx.lineTo(5, -ROLL_ARC_R + 9);
  ctx.closePath();
  ctx.fill();
  ctx.restore();
}

/** Save the context and clip drawing to ``box`` (restore() ends it). @param {CanvasRenderingContext2D} ctx @param {Box} box */
function clipTo(ctx, box) {
  ctx.save();
  ctx.beginPath();
  ctx.rect(box.x, box.y, box.w, box.h);
  ctx.clip();
}

/** Compass tape, the heading at its centre. @param {CanvasRenderingContext2D} ctx @param {number} heading [deg] */
function drawHeading(ctx, heading) {
  if (!finite(heading)) return;
  const cx = HDG.x + HDG.w / 2;
  const half = HDG.w / 2 / HDG_PX_PER_DEG + 10;
  clipTo(ctx, HDG);
  ctx.strokeStyle = C.text;
  ctx.fillStyle = C.text;
  ctx.lineWidth = 1;
  ctx.font = FONT;
  ctx.textAlign = "center";
  ctx.beginPath();
  const first = Math.ceil((heading - half) / 10) * 10;
  for (let d = first; d <= heading + half; d += 10) {
    const x = Math.round(cx + (d - heading) * HDG_PX_PER_DEG) + 0.5;
    const len = d % 30 === 0 ? 7 : 4;
    ctx.moveTo(x, HDG.y);
    ctx.lineTo(x, HDG.y + len);
  }
  ctx.stroke();
  for (let d = Math.ceil((heading - half) / 30) * 30; d <= heading + half; d += 30) {
    const x = cx + (d - heading) * HDG_PX_PER_DEG;
    // Not cut by the tape's ends, not under the heading readout's box.
    if (x < HDG.x + 9 || x > HDG.x + HDG.w - 9 || Math.abs(x - cx) < HDG_BOX_HALF + 9) continue;
    const w = wrap360(d);
    const label = w === 0 ? "N" : w === 90 ? "E" : w === 180 ? "S" : w === 270 ? "W" : String(w);
    ctx.fillStyle = w % 90 === 0 ? C.orange : C.text;
    ctx.fillText(label, x, HDG.y + 17);
  }
  ctx.restore();
}

/** Altitude tape, z at its centre, the ground below z = 0 shaded. @param {CanvasRenderingContext2D} ctx @param {number} z [m] */
function drawAltitude(ctx, z) {
  if (!finite(z)) return;
  const cy = ALT.y + ALT.h / 2;
  const half = ALT.h / 2 / ALT_PX_PER_M + 0.5;
  clipTo(ctx, ALT);
  const yGround = cy + z * ALT_PX_PER_M;
  if (yGround < ALT.y + ALT.h) {
    ctx.fillStyle = C.ground;
    ctx.globalAlpha = 0.5;
    ctx.fillRect(ALT.x, Math.max(ALT.y, yGround), ALT.w, ALT.y + ALT.h - Math.max(ALT.y, yGround));
    ctx.globalAlpha = 1;
  }
  ctx.strokeStyle = C.text;
  ctx.fillStyle = C.text;
  ctx.lineWidth = 1;
  ctx.beginPath();
  // Integer steps, a bounded count: a huge z (where m + 0.5 == m) cannot loop for ever.
  const first = Math.ceil((z - half) * 2);
  for (let i = 0; i <= 4 * half; i++) {
    const m = (first + i) / 2;
    if (m > z + half) break;
    const y = Math.round(cy - (m - z) * ALT_PX_PER_M) + 0.5;
    const len = (first + i) % 2 === 0 ? 8 : 4;
    ctx.moveTo(ALT.x, y);
    ctx.lineTo(ALT.x + len, y);
  }
  ctx.stroke();
  ctx.font = FONT;
  ctx.textAlign = "left";
  const firstLabel = Math.ceil(z - half);
  for (let i = 0; i <= 2 * half; i++) {
    const m = firstLabel + i;
    if (m > z + half) break;
    ctx.fillText(String(m), ALT.x + 12, cy - (m - z) * ALT_PX_PER_M);
  }
  ctx.restore();
}

/** Vertical speed bar from 0, clamped to +-VSPEED_RANGE (amber when clamped). @param {CanvasRenderingContext2D} ctx @param {number} vz [m/s] */
function drawVspeed(ctx, vz) {
  if (!finite(vz)) return;
  const cy = VSI.y + VSI.h / 2;
  const k = (VSI.h / 2 - 6) / VSPEED_RANGE;
  const v = clamp(vz, -VSPEED_RANGE, VSPEED_RANGE);
  const y = cy - v * k;
  ctx.fillStyle = Math.abs(vz) > VSPEED_RANGE ? C.amber : vz >= 0 ? C.green : C.orange;
  ctx.fillRect(VSI.x + 30, Math.min(cy, y), 14, Math.abs(y - cy));
  ctx.fillStyle = C.white;
  ctx.fillRect(VSI.x + 27, y - 1, 20, 2);
}

/**
 * Lift share bar 0..100 % (green from the wing-borne share, marked in amber); no bar when not estimated (the
 * readout says n/a).
 * @param {CanvasRenderingContext2D} ctx @param {number | null} share 0..1 @param {number | null} borne 0..1
 */
function drawLift(ctx, share, borne) {
  const x = LIFT.x + 22, bottom = LIFT.y + LIFT.h - 6, span = LIFT.h - 12;
  if (borne !== null) {
    const y = Math.round(bottom - borne * span) + 0.5;
    ctx.strokeStyle = C.amber;
    ctx.fillStyle = C.amber;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.moveTo(x - 3, y);
    ctx.lineTo(x + 15, y);
    ctx.stroke();
    ctx.lineWidth = 1;
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.fillText(String(Math.round(100 * borne)), x - 4, y);
  }
  if (share === null || !finite(share)) return;
  const h = clamp(share, 0, 1) * span;
  ctx.fillStyle = borne !== null && share >= borne ? C.green : C.blue;
  ctx.fillRect(x, bottom - h, 12, h);
}

/** Four thrust bars as shares of thrust_max, or of the largest thrust (dimmed) without one. @param {CanvasRenderingContext2D} ctx @param {View | null} v */
function drawThrust(ctx, v) {
  if (!v) return;
  if (v.max !== null) {
    ctx.fillStyle = C.dim;
    ctx.textAlign = "right";
    ctx.fillText(`max ${v.max.toFixed(1)} N`, PANEL_W - 4, TITLE_Y);
  }
  let scale = v.max;
  if (scale === null) {
    scale = 0;
    for (const t of v.thrust) if (finite(t) && t > scale) scale = t;
    if (scale <= 0) return;
    ctx.globalAlpha = 0.5;
  }
  for (let k = 0; k < 4; k++) {
    const t = v.thrust[k];
    if (!finite(t)) continue;
    const share = t / scale;
    ctx.fillStyle = v.max === null ? C.blue : thrustColor(share);
    ctx.fillRect(THR_BAR_X, THR_ROW_Y + k * THR_ROW_DY, clamp(share, 0, 1) * THR_BAR_W, THR_BAR_H);
  }
  ctx.globalAlpha = 1;
}

/** The fixed markings, drawn once into the overlay canvas. @param {CanvasRenderingContext2D} o */
function drawOverlay(o) {
  o.clearRect(0, 0, PANEL_W, PANEL_H);
  o.lineWidth = 1;
  o.font = FONT;
  o.textBaseline = "middle";

  // Frames.
  o.strokeStyle = C.frame;
  for (const b of [AI, HDG, ALT, VSI, LIFT]) o.strokeRect(b.x + 0.5, b.y + 0.5, b.w - 1, b.h - 1);
  for (let k = 0; k < 4; k++) o.strokeRect(THR_BAR_X + 0.5, THR_ROW_Y + k * THR_ROW_DY + 0.5, THR_BAR_W - 1, THR_BAR_H - 1);

  // Titles.
  o.fillStyle = C.dim;
  o.textAlign = "center";
  o.fillText("ALT m", ALT.x + ALT.w / 2, TITLE_Y);
  o.fillText("V/S m/s", VSI.x + VSI.w / 2, TITLE_Y);
  o.fillText("LIFT", LIFT.x + LIFT.w / 2, TITLE_Y);
  o.textAlign = "left";
  o.fillText("THRUST", THR_X, TITLE_Y);

  // Roll arc with its ticks and the zero index.
  const cx = AI.x + AI.w / 2, cy = AI.y + AI.h / 2;
  o.strokeStyle = C.white;
  o.fillStyle = C.white;
  o.beginPath();
  o.arc(cx, cy, ROLL_ARC_R, (-90 - 60) / RAD, (-90 + 60) / RAD);
  for (const d of ROLL_TICKS_DEG) {
    for (const s of [-1, 1]) {
      const a = (-90 + s * d) / RAD;
      const len = d === 30 || d === 60 ? 9 : 5;
      o.moveTo(cx + ROLL_ARC_R * Math.cos(a), cy + ROLL_ARC_R * Math.sin(a));
      o.lineTo(cx + (ROLL_ARC_R + len) * Math.cos(a), cy + (ROLL_ARC_R + len) * Math.sin(a));
    }
  }
  o.stroke();
  o.beginPath();
  o.moveTo(cx, cy - ROLL_ARC_R - 1);
  o.lineTo(cx - 5, cy - ROLL_ARC_R - 9);
  o.lineTo(cx + 5, cy - ROLL_ARC_R - 9);
  o.closePath();
  o.fill();

  // Aircraft symbol: two wing bars and a centre dot, dark edged.
  for (const [color, width] of /** @type {[string, number][]} */ ([[C.bg, 5], [C.orange, 3]])) {
    o.strokeStyle = color;
    o.lineWidth = width;
    o.beginPath();
    o.moveTo(cx - 44, cy);
    o.lineTo(cx - 14, cy);
    o.lineTo(cx - 14, cy + 7);
    o.moveTo(cx + 44, cy);
    o.lineTo(cx + 14, cy);
    o.lineTo(cx + 14, cy + 7);
    o.stroke();
    o.fillStyle = color;
    o.fillRect(cx - width / 2 - 1, cy - width / 2 - 1, width + 2, width + 2);
  }
  o.lineWidth = 1;

  // Heading tape's index.
  const hx = HDG.x + HDG.w / 2;
  o.fillStyle = C.orange;
  o.beginPath();
  o.moveTo(hx, HDG.y + 8);
  o.lineTo(hx - 5, HDG.y);
  o.lineTo(hx + 5, HDG.y);
  o.closePath();
  o.fill();

  // Altitude tape's index.
  const ay = ALT.y + ALT.h / 2;
  o.strokeStyle = C.orange;
  o.lineWidth = 2;
  o.beginPath();
  o.moveTo(ALT.x + 1, ay);
  o.lineTo(ALT.x + ALT.w - 1, ay);
  o.stroke();
  o.beginPath();
  o.moveTo(ALT.x + ALT.w - 1, ay - 5);
  o.lineTo(ALT.x + ALT.w - 8, ay);
  o.lineTo(ALT.x + ALT.w - 1, ay + 5);
  o.closePath();
  o.fillStyle = C.orange;
  o.fill();
  o.lineWidth = 1;

  // Vertical speed scale: a tick and a label per m/s.
  const vy = VSI.y + VSI.h / 2, vk = (VSI.h / 2 - 6) / VSPEED_RANGE;
  o.strokeStyle = C.text;
  o.fillStyle = C.text;
  o.textAlign = "right";
  o.beginPath();
  for (let s = -VSPEED_RANGE; s <= VSPEED_RANGE; s++) {
    const y = Math.round(vy - s * vk) + 0.5;
    o.moveTo(VSI.x + 22, y);
    o.lineTo(VSI.x + (s === 0 ? 50 : 27), y);
    o.fillText(s > 0 ? `+${s}` : String(s), VSI.x + 20, y);
  }
  o.stroke();

  // Lift share scale: 0, 50, 100 % (the wing-borne mark is drawn with the bar: it comes with the limits).
  const lx = LIFT.x + 22, lb = LIFT.y + LIFT.h - 6, ls = LIFT.h - 12;
  o.beginPath();
  for (const p of [0, 50, 100]) {
    const y = Math.round(lb - (p / 100) * ls) + 0.5;
    o.moveTo(lx - 3, y);
    o.lineTo(lx, y);
    o.fillText(String(p), lx - 4, y);
  }
  o.stroke();

  // Thrust rows: motor numbers and the amber / red marks.
  o.fillStyle = C.dim;
  o.textAlign = "left";
  for (let k = 0; k < 4; k++) o.fillText(String(k + 1), THR_X, THR_ROW_Y + k * THR_ROW_DY + THR_BAR_H / 2);
  const lastBottom = THR_ROW_Y + 3 * THR_ROW_DY + THR_BAR_H;
  for (const [share, color] of /** @type {[number, string][]} */ ([[THRUST_AMBER, C.amber], [THRUST_RED, C.red]])) {
    const x = Math.round(THR_BAR_X + share * THR_BAR_W) + 0.5;
    o.strokeStyle = color;
    o.beginPath();
    for (let k = 0; k < 4; k++) {
      o.moveTo(x, THR_ROW_Y + k * THR_ROW_DY - 2);
      o.lineTo(x, THR_ROW_Y + k * THR_ROW_DY + THR_BAR_H + 2);
    }
    o.stroke();
  }
  o.fillStyle = C.dim;
  o.font = FONT_SMALL;
  o.textAlign = "left";
  o.fillText("0", THR_BAR_X, lastBottom + 8);
  o.textAlign = "right";
  o.fillText("100 %", THR_BAR_X + THR_BAR_W, lastBottom + 8);
}
