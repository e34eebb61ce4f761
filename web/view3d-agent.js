// The console's agent inside the 3D view's frame: viser's page, into which the gcs's /viser proxy puts this script
// first, before viser's own (gcs/viser_proxy.py). The frame is another origin (the gcs's view port), which the
// browser draws in a renderer process of its own: the console cannot reach into it, so this script does what the
// console needs done there and tells it through postMessage:
// - it paces viser's animation frames (at most VIEW3D_MAX_FPS, and only while their script takes at most
//   VIEW3D_BUDGET of this thread): a monitoring view needs no more, and without a GPU each frame of software
//   WebGL costs the machine a core's worth that the vehicle's processes and the console's page need;
// - it counts the frames granted and posts the rate once a second;
// - it hides viser's "software WebGL rendering detected" notice (the console's title says it instead) and says
//   that it saw it.
(() => {
  /** The view draws at most this often [fps]. */
  const VIEW3D_MAX_FPS = 12;
  /** Share of this frame's thread its animation frames may take. */
  const VIEW3D_BUDGET = 0.4;
  const SOFTWARE_GL_TOAST = "Software WebGL rendering detected";
  /** The longest pause the budget imposes after one frame [ms]: the first frames compile shaders for seconds, and
   * their pause must not look like a view that cannot draw. */
  const MAX_PAUSE_MS = 500;
  /** How often the console hears from the frame [ms]. */
  const REPORT_MS = 1000;

  const nativeRaf = window.requestAnimationFrame.bind(window);
  /** @type {Map<number, FrameRequestCallback>} */
  const queue = new Map();
  let nextId = 1;
  let allowedAt = 0;
  let scheduled = false;
  let frames = 0;
  let software = false;

  /** One granted animation frame: every callback asked for since the last, in order, then the next grant. */
  const run = (/** @type {number} */ t) => {
    const batch = [...queue.values()];
    queue.clear();
    const t0 = performance.now();
    for (const cb of batch) {
      try {
        cb(t);
      } catch (err) {
        setTimeout(() => { throw err; });  // reported as viser's own error would be; the other callbacks run
      }
    }
    const cost = performance.now() - t0;
    frames += 1;
    allowedAt = t0 + Math.min(MAX_PAUSE_MS, Math.max(cost / VIEW3D_BUDGET, 1000 / VIEW3D_MAX_FPS));
    scheduled = false;
    if (queue.size) schedule();
  };
  const schedule = () => {
    if (scheduled) return;
    scheduled = true;
    const wait = allowedAt - performance.now();
    if (wait > 0) setTimeout(() => nativeRaf(run), wait);
    else nativeRaf(run);
  };
  window.requestAnimationFrame = (cb) => {
    const id = nextId++;
    queue.set(id, cb);
    schedule();
    return id;
  };
  window.cancelAnimationFrame = (id) => { queue.delete(id); };
  // A frame is granted whenever one can be drawn, whether or not viser asks: the rate says what the view can do.
  const tick = () => { window.requestAnimationFrame(tick); };
  window.requestAnimationFrame(tick);

  const sweep = () => {
    for (const el of /** @type {NodeListOf<HTMLElement>} */ (document.querySelectorAll('[role="alert"], .mantine-Notification-root'))) {
      if (el.style.display !== "none" && (el.textContent || "").includes(SOFTWARE_GL_TOAST)) {
        el.style.display = "none";
        software = true;
      }
    }
  };
  const watch = () => {
    new MutationObserver(sweep).observe(document.body, { childList: true, subtree: true });
    sweep();
  };
  if (document.body) watch();
  else document.addEventListener("DOMContentLoaded", watch);

  let since = performance.now();
  setInterval(() => {
    const now = performance.now();
    const span = now - since;
    const report = { xwing: "view3d", fps: frames * 1000 / span, software };
    frames = 0;
    since = now;
    // What it says is no secret (a frame rate): any page that embeds the view may hear it.
    if (window.parent !== window) window.parent.postMessage(report, "*");
  }, REPORT_MS);
})();
