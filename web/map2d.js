// The 2D map: the flight hall seen from above on a canvas, the stand-in for the 3D view (viser, WebGL) when
// WebGL renders too slowly (software rendering on a laptop without a GPU).
//
// World frame ENU [m]: x east is right on the map, y north is up; z is not drawn (the vehicles' labels show
// it). update() only stores; a requestAnimationFrame loop draws at most once a frame, only when something
// changed and the map is visible. Two stacked canvases keep a frame cheap under software rendering:
// - the scene (below): the background (fence, grid, paths, scale bar; cached off-screen, redrawn only when the
//   view box, the canvas size or that content changes) and the trails; the trails are redrawn whole (fading,
//   expiry) every TRAIL_REDRAW_MS, new trail points are appended at most every TRAIL_STEP_MS;
// - the overlay (above, transparent): cleared and redrawn every frame with the vehicles and the newest bit of
//   each trail (from its last point on the scene to the vehicle).
// The view box is fitted to the fence, the paths and the vehicles when the fence or a path changes or a vehicle
// leaves it, never frame to frame (no jitter).

/** CSS height of the map [px], that of the 3D view it replaces. */
export const HEIGHT_PX = 420;
/** Trail kept per vehicle [ms]. */
export const TRAIL_MS = 60_000;
/** Trail spacing: at most one point this often [ms]. */
export const TRAIL_STEP_MS = 100;
/** Trail points kept per vehicle (60 s at 10 Hz). */
export const TRAIL_MAX = 600;
/** Margin around the fitted content, a share of its span on each axis [-]. */
export const FIT_MARGIN = 0.1;
/** The margin's minimum [m] (a path of a few centimetres still gets room). */
const MIN_MARGIN_M = 0.5;
/** The view box's smallest span [m]. */
const MIN_SPAN_M = 4;
/** The view box is kept this far inside the canvas [px]: a vehicle inside the box is drawn whole. */
const PAD_PX = 24;
/** Window of the measured frame rate [ms]. */
export const FPS_WINDOW_MS = 2000;
/** data-vehicles and data-fps are written at most this often [ms]. */
export const DATASET_MS = 200;
/** The trails are redrawn whole (they fade and expire) this often [ms]; new points are appended in between. */
const TRAIL_REDRAW_MS = 1000;
/** A trail point closer than this to the last one drawn is skipped [CSS px]. */
const TRAIL_MIN_PX = 1.5;
/** Alpha steps of a trail's fading (one stroke each). */
const TRAIL_BANDS = 6;
/** A trail's newest and oldest alpha [-]. */
const TRAIL_ALPHA_NEW = 0.9;
const TRAIL_ALPHA_OLD = 0.12;
/** Closest spacing of drawn grid lines [px]. */
const MIN_GRID_PX = 6;
/** A box spanning at least this much gets 5 m major grid lines [m]. */
const MAJOR_GRID_SPAN_M = 15;
/** Closest spacing of the grid's coordinate labels [px]. */
const MIN_LABEL_PX = 48;
/** Most grid lines drawn per axis and step (a guard against an absurd box). */
const MAX_GRID_LINES = 500;
/** The scale bar's target length [px]. */
const SCALE_BAR_PX = 100;
/** The vehicle glyph [px]: arm length (centre to rotor), rotor radius, nose tick length. */
const ARM_PX = 11;
const ROTOR_PX = 3.5;
const NOSE_PX = 20;
/** Room a vehicle's label needs on the glyph's right [px]; nearer the right edge it goes left. */
const LABEL_ROOM_PX = 90;
/** Draw times kept for the frame rate (more than FPS_WINDOW_MS at 240 Hz). */
const DRAW_TIMES = 512;
const FONT = "11px system-ui, sans-serif";
const FONT_SMALL = "10px system-ui, sans-serif";

export const COLORS = {
  background: "#0d1117",
  text: "#c9d1d9",
  muted: "#8b949e",
  grid: "#21262d",
  gridMajor: "#30363d",
  axis: "#484f58",
  fence: "#f85149",
  path: "#58a6ff",
  trail: "#f0883e",
  selected: "#3fb950",
  vehicle: "#8fa6c4",
};

/**
 * @typedef {[number, number, number, number, number, number]} HallBounds [xmin, ymin, zmin, xmax, ymax, zmax] [m]
 * @typedef {{ x0: number; y0: number; x1: number; y1: number }} Rect world [m]
 * @typedef {{ s: number; cx: number; cy: number; ox: number; oy: number; w: number; h: number }} View
 *   screen = (ox + (x - cx) s, oy - (y - cy) s) in CSS px; s [px/m]; w, h the canvas [CSS px]
 * @typedef {{ xy: Float64Array; box: Rect | null }} Path xy interleaved [m], NaN pairs break the line
 */

/** A number array of at least ``n`` finite entries? @param {unknown} a @param {number} n */
function finite(a, n) {
  if (a == null || typeof a !== "object") return false;
  const arr = /** @type {ArrayLike<unknown>} */ (a);
  if (!(arr.length >= n)) return false;
  for (let i = 0; i < n; i++) {
    const v = arr[i];
    if (typeof v !== "number" || !Number.isFinite(v)) return false;
  }
  return true;
}

/** The largest of 1, 2, 5 x 10^k not above ``x`` (x > 0). @param {number} x */
function niceFloor(x) {
  const e = Math.pow(10, Math.floor(Math.log10(x)));
  const m = x / e;
  return (m >= 5 ? 5 : m >= 2 ? 2 : 1) * e;
}

/** The smallest of 1, 2, 5 x 10^k not below ``x`` (x > 0). @param {number} x */
function niceCeil(x) {
  const e = Math.pow(10, Math.floor(Math.log10(x)));
  const m = x / e;
  return (m <= 1 ? 1 : m <= 2 ? 2 : m <= 5 ? 5 : 10) * e;
}

/** A length for labels: "2 m", "0.5 m", "20 m". @param {number} m */
const metres = (m) => `${Number(m.toPrecision(3))} m`;

/** One vehicle: its newest state, its trail (a ring buffer) and where it was last drawn. */
class Track {
  constructor() {
    this.x = 0;
    this.y = 0;
    this.z = 0;
    /** heading [rad]: body x's horizontal projection from +x (east), counter-clockwise */
    this.yaw = 0;
    this.selected = false;
    this.tx = new Float64Array(TRAIL_MAX);
    this.ty = new Float64Array(TRAIL_MAX);
    /** the points' times [performance.now() ms] */
    this.tt = new Float64Array(TRAIL_MAX);
    this.head = 0;
    this.count = 0;
    /** points pushed ever: the kept ones are numbered total - count ... total - 1 */
    this.total = 0;
    this.lastT = -Infinity;
    /** the first point not yet on the scene, by number */
    this.sceneNext = 0;
    /** the last point on the scene [CSS px]; NaN: none */
    this.sceneX = NaN;
    this.sceneY = NaN;
    /** drawn: centre [CSS px] and position [m] of the last draw */
    this.drawn = false;
    this.sx = 0;
    this.sy = 0;
    this.wx = 0;
    this.wy = 0;
  }

  /** The ring index of point number ``n`` (total - count <= n < total). @param {number} n */
  index(n) {
    return (this.head + n - (this.total - this.count)) % TRAIL_MAX;
  }

  /** @param {number} t [ms] */
  push(t) {
    const i = (this.head + this.count) % TRAIL_MAX;
    this.tx[i] = this.x;
    this.ty[i] = this.y;
    this.tt[i] = t;
    if (this.count < TRAIL_MAX) this.count++;
    else this.head = (this.head + 1) % TRAIL_MAX;
    this.total++;
    this.lastT = t;
  }

  /** Forget the points older than TRAIL_MS. @param {number} now [ms] */
  expire(now) {
    while (this.count && this.tt[this.head] < now - TRAIL_MS) {
      this.head = (this.head + 1) % TRAIL_MAX;
      this.count--;
    }
  }

  clear() {
    this.head = 0;
    this.count = 0;
    this.lastT = -Infinity;
  }
}

export class Map2D {
  /**
   * Appends ``root`` to ``parent``: two stacked canvases (``scene`` below, ``canvas`` on top) filling its width,
   * HEIGHT_PX high; ``root`` (position: relative) carries data-testid="map2d", data-fps and data-vehicles.
   * Drawing starts with start(); hide the map with ``root.hidden``.
   * @param {HTMLElement} parent
   */
  constructor(parent) {
    this.root = document.createElement("div");
    this.root.className = "map2d";
    this.root.dataset.testid = "map2d";
    this.root.dataset.fps = "0";
    this.root.dataset.vehicles = "{}";
    this.root.style.position = "relative";
    /** the scene: background and trails */
    this.scene = document.createElement("canvas");
    this.scene.style.display = "block";
    this.scene.style.width = "100%";
    this.scene.style.height = `${HEIGHT_PX}px`;
    this.scene.style.borderRadius = "4px";
    /** the overlay, on top of the scene at the same place and size: vehicles (the canvas vehicleScreen measures in) */
    this.canvas = document.createElement("canvas");
    this.canvas.style.position = "absolute";
    this.canvas.style.left = "0";
    this.canvas.style.top = "0";
    this.canvas.style.width = "100%";
    this.canvas.style.height = "100%";
    this.root.append(this.scene, this.canvas);
    parent.append(this.root);
    const sceneCtx = this.scene.getContext("2d", { alpha: false });
    const ctx = this.canvas.getContext("2d");
    /** the background, off-screen: fill, grid, fence, paths, scale bar */
    this.bg = document.createElement("canvas");
    const bgCtx = this.bg.getContext("2d", { alpha: false });
    if (!ctx || !sceneCtx || !bgCtx) throw new Error("map2d: no 2D canvas context");
    this.ctx = ctx;
    this.sceneCtx = sceneCtx;
    this.bgCtx = bgCtx;
    /** canvas size [CSS px], from the ResizeObserver */
    this.cssW = this.scene.clientWidth;
    this.cssH = this.scene.clientHeight || HEIGHT_PX;
    this.dpr = window.devicePixelRatio || 1;
    /** @type {ResizeObserver | null} */
    this.observer = null;
    if (typeof ResizeObserver === "function") {
      this.observer = new ResizeObserver((entries) => {
        const r = entries[entries.length - 1].contentRect;
        if (r.width !== this.cssW || r.height !== this.cssH) {
          this.cssW = r.width;
          this.cssH = r.height;
          this.dirty = true;
        }
      });
      this.observer.observe(this.scene);
    }
    /** @type {Map<string, Track>} */
    this.vehicles = new Map();
    /** @type {Map<string, Path>} */
    this.paths = new Map();
    /** @type {HallBounds | null} */
    this.hall = null;
    /** @type {Rect} the view box [m]: fitted content and margin, kept PAD_PX inside the canvas */
    this.box = { x0: -5, y0: -5, x1: 5, y1: 5 };
    /** @type {View} the mapping of the last draw */
    this.view = { s: 1, cx: 0, cy: 0, ox: 0, oy: 0, w: 0, h: 0 };
    /** the view box is to be fitted again */
    this.fitDirty = true;
    /** the background is to be redrawn (then the scene) */
    this.bgDirty = true;
    /** the scene is to be redrawn whole (a trail cleared, a vehicle removed) */
    this.sceneDirty = true;
    /** something to draw */
    this.dirty = true;
    this.wasVisible = false;
    this.lastDraw = -Infinity;
    this.lastScene = -Infinity;
    this.lastAppend = -Infinity;
    this.lastDataset = -Infinity;
    this.datasetStale = false;
    this.drawTimes = new Float64Array(DRAW_TIMES);
    this.drawHead = 0;
    this.draws = 0;
    this.startedAt = performance.now();
    /** the duration of the last draw [ms] */
    this.drawMs = 0;
    /** @type {number | null} */
    this.raf = null;
  }

  /**
   * The vehicle's geofence, drawn as a dashed red rectangle (its x-y part); null: none. Refits the view.
   * @param {readonly number[] | null | undefined} bounds [xmin, ymin, zmin, xmax, ymax, zmax] [m]
   */
  setHall(bounds) {
    /** @type {HallBounds | null} */
    let hall = null;
    if (finite(bounds, 6) && bounds) {
      const b = bounds;
      hall = [Math.min(b[0], b[3]), Math.min(b[1], b[4]), Math.min(b[2], b[5]),
        Math.max(b[0], b[3]), Math.max(b[1], b[4]), Math.max(b[2], b[5])];
    }
    const old = this.hall;
    if (old === hall || (old && hall && old.every((v, i) => v === hall[i]))) return;
    this.hall = hall;
    this.fitDirty = this.bgDirty = this.dirty = true;
  }

  /**
   * The planned path of vehicle ``vid``, drawn as a blue polyline; null clears it. Refits the view.
   * @param {string} vid
   * @param {readonly (readonly number[])[] | null | undefined} points [x, y, z] [m]; non-finite ones break the line
   */
  setPath(vid, points) {
    if (!Array.isArray(points) || !points.length) {
      if (this.paths.delete(vid)) this.fitDirty = this.bgDirty = this.dirty = true;
      return;
    }
    const xy = new Float64Array(points.length * 2);
    /** @type {Rect | null} */
    let box = null;
    points.forEach((p, i) => {
      if (finite(p, 2)) {
        const x = p[0];
        const y = p[1];
        xy[2 * i] = x;
        xy[2 * i + 1] = y;
        if (!box) box = { x0: x, y0: y, x1: x, y1: y };
        else {
          box.x0 = Math.min(box.x0, x);
          box.y0 = Math.min(box.y0, y);
          box.x1 = Math.max(box.x1, x);
          box.y1 = Math.max(box.y1, y);
        }
      } else {
        xy[2 * i] = NaN;
        xy[2 * i + 1] = NaN;
      }
    });
    const old = this.paths.get(vid);
    if (old && old.xy.length === xy.length && old.xy.every((v, i) => Object.is(v, xy[i]))) return;
    this.paths.set(vid, { xy, box });
    this.fitDirty = this.bgDirty = this.dirty = true;
  }

  /**
   * The newest state of vehicle ``vid`` (stored only: cheap at 100 Hz). A trail point at most every
   * TRAIL_STEP_MS. A non-finite position is ignored; a non-finite or degenerate attitude keeps the last heading.
   * @param {string} vid
   * @param {readonly number[] | null | undefined} position [x, y, z] ENU [m]
   * @param {readonly number[] | null | undefined} q_wxyz body FLU to world ENU
   * @param {boolean} [selected] drawn green, others grey-blue
   */
  update(vid, position, q_wxyz, selected) {
    if (typeof vid !== "string" || !finite(position, 3) || !position) return;
    let v = this.vehicles.get(vid);
    if (!v) {
      v = new Track();
      this.vehicles.set(vid, v);
    }
    v.x = position[0];
    v.y = position[1];
    v.z = position[2];
    v.selected = !!selected;
    if (finite(q_wxyz, 4) && q_wxyz) {
      const [w, x, y, z] = q_wxyz;
      // Body x in world, times |q|^2 (scale-free for a quaternion not quite unit).
      const fx = w * w + x * x - y * y - z * z;
      const fy = 2 * (x * y + w * z);
      if (Math.hypot(fx, fy) > 1e-6 * (w * w + x * x + y * y + z * z)) v.yaw = Math.atan2(fy, fx);
    }
    const now = performance.now();
    if (now - v.lastT >= TRAIL_STEP_MS || now < v.lastT) v.push(now);
    const b = this.box;
    if (v.x < b.x0 || v.x > b.x1 || v.y < b.y0 || v.y > b.y1) this.fitDirty = true;
    this.dirty = true;
  }

  /** Forget vehicle ``vid``: its state, trail and path. @param {string} vid */
  remove(vid) {
    if (this.vehicles.delete(vid)) this.sceneDirty = this.dirty = true;
    if (this.paths.delete(vid)) this.fitDirty = this.bgDirty = this.dirty = true;
  }

  /** Forget vehicle ``vid``'s trail. @param {string} vid */
  clearTrail(vid) {
    const v = this.vehicles.get(vid);
    if (v) {
      v.clear();
      this.sceneDirty = this.dirty = true;
    }
  }

  /** Draw on every animation frame that has news while the map is visible. */
  start() {
    if (this.raf !== null) return;
    this.startedAt = performance.now();
    this.draws = 0;
    /** @param {number} t */
    const tick = (t) => {
      this.raf = requestAnimationFrame(tick);
      this.frame(t);
    };
    this.raf = requestAnimationFrame(tick);
  }

  stop() {
    if (this.raf !== null) cancelAnimationFrame(this.raf);
    this.raf = null;
  }

  /** Draws per second over the last FPS_WINDOW_MS (frames drawn, not frames offered). */
  get fps() {
    const now = performance.now();
    const n = Math.min(this.draws, DRAW_TIMES);
    let count = 0;
    for (let k = 1; k <= n; k++) {
      if (this.drawTimes[(this.drawHead - k + DRAW_TIMES) % DRAW_TIMES] <= now - FPS_WINDOW_MS) break;
      count++;
    }
    const span = Math.max(250, Math.min(FPS_WINDOW_MS, now - this.startedAt));
    return (count * 1000) / span;
  }

  /**
   * Vehicle ``vid``'s centre as last drawn, in CSS px from the canvas's top-left corner; null: not drawn yet.
   * @param {string} vid
   * @returns {{ x: number; y: number } | null}
   */
  vehicleScreen(vid) {
    const v = this.vehicles.get(vid);
    return v && v.drawn ? { x: v.sx, y: v.sy } : null;
  }

  /**
   * The world point [m] under canvas point (px, py) [CSS px], by the last draw's mapping.
   * @param {number} px
   * @param {number} py
   * @returns {{ x: number; y: number }}
   */
  toWorld(px, py) {
    const m = this.view;
    return { x: m.cx + (px - m.ox) / m.s, y: m.cy - (py - m.oy) / m.s };
  }

  /** Shown: not hidden, not display:none (itself or an ancestor), the tab in front. */
  visible() {
    if (document.hidden || this.root.hidden || !this.root.isConnected) return false;
    return this.root.getClientRects().length > 0;
  }

  /** One animation frame: draw if there is news, refresh the data attributes. @param {number} t [ms] */
  frame(t) {
    const shown = this.visible();
    if (shown && !this.wasVisible) this.dirty = true;
    this.wasVisible = shown;
    if (shown) {
      if (!this.observer) {
        this.cssW = this.scene.clientWidth;
        this.cssH = this.scene.clientHeight;
      }
      const dpr = window.devicePixelRatio || 1;
      if (dpr !== this.dpr) {
        this.dpr = dpr;
        this.dirty = true;
      }
      if (!this.dirty && t - this.lastScene >= TRAIL_REDRAW_MS) {
        for (const v of this.vehicles.values()) if (v.count) this.dirty = true;
      }
      if (this.dirty && this.cssW > 0 && this.cssH > 0) this.draw();
    }
    if (this.datasetStale && t - this.lastDataset >= DATASET_MS) {
      this.lastDataset = t;
      this.datasetStale = false;
      /** @type {Record<string, [number, number]>} */
      const drawn = {};
      for (const [vid, v] of this.vehicles) {
        if (v.drawn) drawn[vid] = [Number(v.wx.toFixed(3)), Number(v.wy.toFixed(3))];
      }
      this.root.dataset.vehicles = JSON.stringify(drawn);
      this.root.dataset.fps = this.fps.toFixed(1);
    }
  }

  /** Draw now (the loop calls this; the canvas must have a size). */
  draw() {
    const t0 = performance.now();
    this.dirty = false;
    const dpr = this.dpr;
    const bw = Math.max(1, Math.round(this.cssW * dpr));
    const bh = Math.max(1, Math.round(this.cssH * dpr));
    if (this.canvas.width !== bw || this.canvas.height !== bh || this.scene.width !== bw || this.scene.height !== bh) {
      this.canvas.width = this.scene.width = this.bg.width = bw;
      this.canvas.height = this.scene.height = this.bg.height = bh;
      this.bgDirty = true;
    }
    if (this.fitDirty) this.fit();
    const box = this.box;
    const w = this.cssW;
    const h = this.cssH;
    const s = Math.max(1e-9, Math.min((w - 2 * PAD_PX) / (box.x1 - box.x0), (h - 2 * PAD_PX) / (box.y1 - box.y0)));
    const m = this.view;
    const cx = (box.x0 + box.x1) / 2;
    const cy = (box.y0 + box.y1) / 2;
    if (m.s !== s || m.cx !== cx || m.cy !== cy || m.w !== w || m.h !== h) {
      m.s = s;
      m.cx = cx;
      m.cy = cy;
      m.ox = w / 2;
      m.oy = h / 2;
      m.w = w;
      m.h = h;
      this.bgDirty = true;
    }
    if (this.bgDirty) this.drawBackground();
    if (this.sceneDirty || t0 - this.lastScene >= TRAIL_REDRAW_MS) this.drawScene(t0);
    else if (t0 - this.lastAppend >= TRAIL_STEP_MS) this.appendTrails(t0);
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, bw, bh);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    // The newest bit of each trail: from its last point on the scene to the vehicle.
    ctx.strokeStyle = COLORS.trail;
    ctx.lineWidth = 1.5;
    ctx.globalAlpha = TRAIL_ALPHA_NEW;
    ctx.beginPath();
    for (const v of this.vehicles.values()) {
      if (!v.count) continue;
      let pen = false;
      if (Number.isFinite(v.sceneX)) {
        ctx.moveTo(v.sceneX, v.sceneY);
        pen = true;
      }
      for (let n = Math.max(v.sceneNext, v.total - v.count); n < v.total; n++) {
        const i = v.index(n);
        const px = m.ox + (v.tx[i] - m.cx) * m.s;
        const py = m.oy - (v.ty[i] - m.cy) * m.s;
        if (pen) ctx.lineTo(px, py);
        else ctx.moveTo(px, py);
        pen = true;
      }
      ctx.lineTo(m.ox + (v.x - m.cx) * m.s, m.oy - (v.y - m.cy) * m.s);
    }
    ctx.stroke();
    ctx.globalAlpha = 1;
    // The selected vehicle last, on top.
    for (const [vid, v] of this.vehicles) if (!v.selected) this.drawVehicle(vid, v);
    for (const [vid, v] of this.vehicles) if (v.selected) this.drawVehicle(vid, v);
    this.drawTimes[this.drawHead] = t0;
    this.drawHead = (this.drawHead + 1) % DRAW_TIMES;
    this.draws++;
    this.lastDraw = t0;
    this.datasetStale = true;
    this.drawMs = performance.now() - t0;
  }

  /** The scene whole: the background and every trail, fading with age, oldest first. @param {number} now [ms] */
  drawScene(now) {
    this.sceneDirty = false;
    this.lastScene = this.lastAppend = now;
    const ctx = this.sceneCtx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.globalAlpha = 1;
    ctx.drawImage(this.bg, 0, 0);
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.strokeStyle = COLORS.trail;
    ctx.lineWidth = 1.5;
    const m = this.view;
    for (const v of this.vehicles.values()) {
      v.expire(now);
      v.sceneNext = v.total;
      v.sceneX = v.sceneY = NaN;
      if (!v.count) continue;
      // One stroke per alpha band; a band ends on the next one's first point (no gap).
      let band = -1;
      let lx = NaN;
      let ly = NaN;
      for (let k = 0; k < v.count; k++) {
        const i = (v.head + k) % TRAIL_MAX;
        const px = m.ox + (v.tx[i] - m.cx) * m.s;
        const py = m.oy - (v.ty[i] - m.cy) * m.s;
        const b = Math.min(TRAIL_BANDS - 1, Math.max(0, Math.floor(((now - v.tt[i]) * TRAIL_BANDS) / TRAIL_MS)));
        if (b !== band) {
          if (band >= 0) {
            ctx.lineTo(px, py);
            ctx.stroke();
          }
          band = b;
          ctx.globalAlpha = TRAIL_ALPHA_NEW - ((TRAIL_ALPHA_NEW - TRAIL_ALPHA_OLD) * b) / (TRAIL_BANDS - 1);
          ctx.beginPath();
          ctx.moveTo(px, py);
        } else if (Math.abs(px - lx) + Math.abs(py - ly) >= TRAIL_MIN_PX || k === v.count - 1) ctx.lineTo(px, py);
        else continue;
        lx = px;
        ly = py;
      }
      ctx.stroke();
      v.sceneX = lx;
      v.sceneY = ly;
    }
    ctx.globalAlpha = 1;
  }

  /** The trail points pushed since the scene was drawn, onto it (at the newest alpha). @param {number} now [ms] */
  appendTrails(now) {
    this.lastAppend = now;
    const ctx = this.sceneCtx;
    const m = this.view;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.strokeStyle = COLORS.trail;
    ctx.lineWidth = 1.5;
    ctx.globalAlpha = TRAIL_ALPHA_NEW;
    let any = false;
    ctx.beginPath();
    for (const v of this.vehicles.values()) {
      const first = Math.max(v.sceneNext, v.total - v.count);
      if (first >= v.total) continue;
      let lx = v.sceneX;
      let ly = v.sceneY;
      if (Number.isFinite(lx)) ctx.moveTo(lx, ly);
      for (let n = first; n < v.total; n++) {
        const i = v.index(n);
        const px = m.ox + (v.tx[i] - m.cx) * m.s;
        const py = m.oy - (v.ty[i] - m.cy) * m.s;
        if (!Number.isFinite(lx)) ctx.moveTo(px, py);
        else if (Math.abs(px - lx) + Math.abs(py - ly) >= TRAIL_MIN_PX) ctx.lineTo(px, py);
        else continue;
        any = true;
        lx = px;
        ly = py;
      }
      v.sceneNext = v.total;
      v.sceneX = lx;
      v.sceneY = ly;
    }
    if (any) ctx.stroke();
    ctx.globalAlpha = 1;
  }

  /** The view box: the fence, the paths and the vehicles, with FIT_MARGIN on each axis. */
  fit() {
    this.fitDirty = false;
    let x0 = Infinity;
    let y0 = Infinity;
    let x1 = -Infinity;
    let y1 = -Infinity;
    /** @param {number} xa @param {number} ya @param {number} xb @param {number} yb */
    const add = (xa, ya, xb, yb) => {
      x0 = Math.min(x0, xa);
      y0 = Math.min(y0, ya);
      x1 = Math.max(x1, xb);
      y1 = Math.max(y1, yb);
    };
    if (this.hall) add(this.hall[0], this.hall[1], this.hall[3], this.hall[4]);
    for (const p of this.paths.values()) if (p.box) add(p.box.x0, p.box.y0, p.box.x1, p.box.y1);
    for (const v of this.vehicles.values()) add(v.x, v.y, v.x, v.y);
    if (!(x1 >= x0)) {
      x0 = y0 = -MIN_SPAN_M / 2;
      x1 = y1 = MIN_SPAN_M / 2;
    }
    const mx = Math.max(MIN_MARGIN_M, FIT_MARGIN * (x1 - x0));
    const my = Math.max(MIN_MARGIN_M, FIT_MARGIN * (y1 - y0));
    /** @type {Rect} */
    const b = { x0: x0 - mx, y0: y0 - my, x1: x1 + mx, y1: y1 + my };
    for (const [lo, hi] of /** @type {const} */ ([["x0", "x1"], ["y0", "y1"]])) {
      const span = b[hi] - b[lo];
      if (span < MIN_SPAN_M) {
        const c = (b[lo] + b[hi]) / 2;
        b[lo] = c - MIN_SPAN_M / 2;
        b[hi] = c + MIN_SPAN_M / 2;
      }
    }
    const old = this.box;
    if (old.x0 !== b.x0 || old.y0 !== b.y0 || old.x1 !== b.x1 || old.y1 !== b.y1) {
      this.box = b;
      this.bgDirty = true;
    }
  }

  /** The background layer: fill, grid and its labels, fence, paths, scale bar, north arrow. */
  drawBackground() {
    this.bgDirty = false;
    this.sceneDirty = true;
    const ctx = this.bgCtx;
    const m = this.view;
    const { s, w, h } = m;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.globalAlpha = 1;
    ctx.setLineDash([]);
    ctx.fillStyle = COLORS.background;
    ctx.fillRect(0, 0, w, h);
    const sx = (/** @type {number} */ x) => m.ox + (x - m.cx) * s;
    const sy = (/** @type {number} */ y) => m.oy - (y - m.cy) * s;
    // The world seen: the whole canvas.
    const wx0 = m.cx - m.ox / s;
    const wx1 = m.cx + (w - m.ox) / s;
    const wy0 = m.cy - (h - m.oy) / s;
    const wy1 = m.cy + m.oy / s;
    const box = this.box;
    const large = Math.max(box.x1 - box.x0, box.y1 - box.y0) >= MAJOR_GRID_SPAN_M;
    /** Grid lines every ``step`` [m] (only those not on a multiple of ``skip``, if given). */
    const lines = (/** @type {number} */ step, /** @type {number} */ skip, /** @type {string} */ color) => {
      if (step * s < MIN_GRID_PX) return;
      const i0 = Math.ceil(wx0 / step);
      const i1 = Math.floor(wx1 / step);
      const j0 = Math.ceil(wy0 / step);
      const j1 = Math.floor(wy1 / step);
      if (i1 - i0 > MAX_GRID_LINES || j1 - j0 > MAX_GRID_LINES) return;
      ctx.beginPath();
      for (let i = i0; i <= i1; i++) {
        if (skip && Math.abs(Math.round((i * step) / skip) * skip - i * step) < 1e-9) continue;
        const px = Math.round(sx(i * step)) + 0.5;
        ctx.moveTo(px, 0);
        ctx.lineTo(px, h);
      }
      for (let j = j0; j <= j1; j++) {
        if (skip && Math.abs(Math.round((j * step) / skip) * skip - j * step) < 1e-9) continue;
        const py = Math.round(sy(j * step)) + 0.5;
        ctx.moveTo(0, py);
        ctx.lineTo(w, py);
      }
      ctx.strokeStyle = color;
      ctx.lineWidth = 1;
      ctx.stroke();
    };
    // Minor lines every metre; major ones every 5 m (or coarser) when the box is large or metres are too dense.
    const major = large || s < MIN_GRID_PX ? Math.max(5, niceCeil(MIN_GRID_PX / s)) : 0;
    lines(1, major, COLORS.grid);
    if (major) lines(major, 0, COLORS.gridMajor);
    // The world axes through the origin.
    ctx.beginPath();
    if (wx0 <= 0 && wx1 >= 0) {
      const px = Math.round(sx(0)) + 0.5;
      ctx.moveTo(px, 0);
      ctx.lineTo(px, h);
    }
    if (wy0 <= 0 && wy1 >= 0) {
      const py = Math.round(sy(0)) + 0.5;
      ctx.moveTo(0, py);
      ctx.lineTo(w, py);
    }
    ctx.strokeStyle = COLORS.axis;
    ctx.stroke();
    // Coordinate labels: x along the bottom edge, y along the left one.
    const labelStep = niceCeil(MIN_LABEL_PX / s);
    ctx.font = FONT_SMALL;
    ctx.fillStyle = COLORS.muted;
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    const li0 = Math.ceil(wx0 / labelStep);
    const li1 = Math.floor(wx1 / labelStep);
    if (li1 - li0 <= MAX_GRID_LINES) {
      for (let i = li0; i <= li1; i++) {
        const px = sx(i * labelStep);
        if (px > 40 && px < w - 20) ctx.fillText(`${Number((i * labelStep).toPrecision(6))}`, px, h - 3);
      }
    }
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    const lj0 = Math.ceil(wy0 / labelStep);
    const lj1 = Math.floor(wy1 / labelStep);
    if (lj1 - lj0 <= MAX_GRID_LINES) {
      for (let j = lj0; j <= lj1; j++) {
        const py = sy(j * labelStep);
        if (py > 14 && py < h - 20) ctx.fillText(`${Number((j * labelStep).toPrecision(6))}`, 3, py);
      }
    }
    // The fence.
    const hall = this.hall;
    if (hall) {
      const fx0 = sx(hall[0]);
      const fy0 = sy(hall[4]);
      ctx.setLineDash([6, 4]);
      ctx.strokeStyle = COLORS.fence;
      ctx.lineWidth = 1.5;
      ctx.strokeRect(fx0, fy0, (hall[3] - hall[0]) * s, (hall[4] - hall[1]) * s);
      ctx.setLineDash([]);
      ctx.font = FONT_SMALL;
      ctx.fillStyle = COLORS.fence;
      ctx.textAlign = "left";
      ctx.textBaseline = "bottom";
      ctx.fillText(`fence, z ${hall[2]} to ${hall[5]} m`, fx0 + 2, fy0 - 3);
    }
    // The planned paths.
    ctx.strokeStyle = COLORS.path;
    ctx.fillStyle = COLORS.path;
    ctx.lineWidth = 1.5;
    for (const p of this.paths.values()) {
      const xy = p.xy;
      ctx.beginPath();
      let pen = false;
      let first = true;
      for (let i = 0; i < xy.length; i += 2) {
        const x = xy[i];
        if (Number.isNaN(x)) {
          pen = false;
          continue;
        }
        const px = sx(x);
        const py = sy(xy[i + 1]);
        if (pen) ctx.lineTo(px, py);
        else ctx.moveTo(px, py);
        pen = true;
        if (first) {
          first = false;
          ctx.fillRect(px - 2.5, py - 2.5, 5, 5); // the start
        }
      }
      ctx.stroke();
    }
    // The scale bar, bottom right.
    const len = niceFloor(SCALE_BAR_PX / s);
    const barPx = len * s;
    const bx1 = w - 14;
    const bx0 = bx1 - barPx;
    const by = h - 18;
    ctx.beginPath();
    ctx.moveTo(bx0, by - 4);
    ctx.lineTo(bx0, by);
    ctx.lineTo(bx1, by);
    ctx.lineTo(bx1, by - 4);
    ctx.strokeStyle = COLORS.text;
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.font = FONT;
    ctx.fillStyle = COLORS.text;
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(metres(len), (bx0 + bx1) / 2, by - 3);
    // North is up.
    const nx = w - 20;
    ctx.beginPath();
    ctx.moveTo(nx, 30);
    ctx.lineTo(nx, 12);
    ctx.moveTo(nx - 4, 17);
    ctx.lineTo(nx, 12);
    ctx.lineTo(nx + 4, 17);
    ctx.stroke();
    ctx.textBaseline = "top";
    ctx.fillText("N", nx, 32);
  }

  /**
   * On the overlay: the X (arms at +-45 deg from body x, a rotor circle at each end), the nose tick along body x,
   * the label (id and altitude); notes where it was drawn.
   * @param {string} vid
   * @param {Track} v
   */
  drawVehicle(vid, v) {
    const ctx = this.ctx;
    const m = this.view;
    const x = m.ox + (v.x - m.cx) * m.s;
    const y = m.oy - (v.y - m.cy) * m.s;
    // Screen y points down: body x at world heading yaw is (cos, -sin) on screen, body y (left) is (-sin, -cos).
    const c = Math.cos(v.yaw);
    const sn = Math.sin(v.yaw);
    const fx = c;
    const fy = -sn;
    const lx = -sn;
    const ly = -c;
    const k = ARM_PX * Math.SQRT1_2;
    const ax = (fx + lx) * k; // front-left arm
    const ay = (fy + ly) * k;
    const bx = (fx - lx) * k; // front-right arm
    const by = (fy - ly) * k;
    const color = v.selected ? COLORS.selected : COLORS.vehicle;
    ctx.strokeStyle = color;
    ctx.lineCap = "round";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x - ax, y - ay);
    ctx.lineTo(x + ax, y + ay);
    ctx.moveTo(x - bx, y - by);
    ctx.lineTo(x + bx, y + by);
    ctx.stroke();
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    for (let r = 0; r < 4; r++) {
      const sign = r & 1 ? -1 : 1;
      const dx = (r < 2 ? ax : bx) * sign;
      const dy = (r < 2 ? ay : by) * sign;
      ctx.moveTo(x + dx + ROTOR_PX, y + dy);
      ctx.arc(x + dx, y + dy, ROTOR_PX, 0, 2 * Math.PI);
    }
    ctx.stroke();
    ctx.lineWidth = 2.5;
    ctx.beginPath();
    ctx.moveTo(x + fx * 4, y + fy * 4);
    ctx.lineTo(x + fx * NOSE_PX, y + fy * NOSE_PX);
    ctx.stroke();
    ctx.lineCap = "butt";
    ctx.font = FONT;
    ctx.fillStyle = color;
    // Right of the glyph, or left of it near the right edge.
    const right = x < m.w - LABEL_ROOM_PX;
    ctx.textAlign = right ? "left" : "right";
    ctx.textBaseline = "bottom";
    ctx.fillText(`${vid} ${v.z.toFixed(1)} m`, right ? x + ARM_PX + 6 : x - ARM_PX - 6, y - ARM_PX + 2);
    v.drawn = true;
    v.sx = x;
    v.sy = y;
    v.wx = v.x;
    v.wy = v.y;
  }
}
