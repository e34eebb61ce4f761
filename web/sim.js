// The simulator panel: wind, turbulence, a 1-cos gust and faults, each sent alone as a SimControl body
// (flight/schemas.py) to POST /api/vehicles/{id}/sim.
import { $, input, select } from "./dom.js";

/** @typedef {import("./types/wire").SimControl} SimControl */

/** @param {string} id */
function num(id) {
  const el = input(id);
  const v = Number(el.value);
  if (el.value.trim() === "" || !Number.isFinite(v)) throw new Error(`${el.getAttribute("aria-label") || id}: not a number`);
  return v;
}

/**
 * @param {string} prefix
 * @returns {[number, number, number]}
 */
const vec = (prefix) => [num(`${prefix}-x`), num(`${prefix}-y`), num(`${prefix}-z`)];

/**
 * @typedef {(body: SimControl | null, what: string, error?: string | null, quiet?: boolean) => Promise<boolean>} SimSend
 * @param {{ send: SimSend }} ctx
 */
export function initSimPanel(ctx) {
  /**
   * @param {string} id
   * @param {string} what
   * @param {() => SimControl} body
   */
  const bind = (id, what, body) => $(id).addEventListener("click", () => {
    let b;
    try {
      b = body();
    } catch (err) {
      ctx.send(null, what, err.message);
      return;
    }
    ctx.send(b, what);
  });
  bind("btn-sim-wind", "wind", () => ({ wind: vec("sim-wind") }));
  bind("btn-sim-turbulence", "turbulence", () => ({ turbulence: num("sim-turbulence") }));
  bind("btn-sim-gust", "gust", () => ({ gust: [num("sim-gust-duration"), ...vec("sim-gust")] }));
  bind("btn-sim-motor", "motor loss", () => ({ motor_loss: [Number(select("sim-motor").value), num("sim-motor-share")] }));
  bind("btn-sim-drain", "battery drain", () => ({ battery_drain: num("sim-drain") }));
  for (const [id, field, what] of [["sim-mocap-lost", "mocap_lost", "mocap lost"], ["sim-link-lost", "link_lost", "link lost"]]) {
    const box = input(id);
    box.addEventListener("change", async () => {
      const on = box.checked;
      // The box shows what the simulator has, not what was asked: a refusal puts it back.
      if (!(await ctx.send({ [field]: on }, `${what} ${on ? "on" : "off"}`))) box.checked = !on;
    });
  }
  $("btn-sim-clear").addEventListener("click", async () => {
    /** @type {SimControl} */
    const body = { wind: [0, 0, 0], turbulence: 0, mocap_lost: false, link_lost: false, battery_drain: 0 };
    if (await ctx.send(body, "clear all")) {
      input("sim-mocap-lost").checked = false;
      input("sim-link-lost").checked = false;
      // Motor loss is per motor in SimControl: one request each, after the rest went through together.
      for (let m = 1; m <= 4; m++) await ctx.send({ motor_loss: [m, 0] }, `motor ${m} restored`, null, true);
    }
  });
}
