// The simulator panel: wind, turbulence, a 1-cos gust and faults, each sent alone as a SimControl body
// (flight/schemas.py) to POST /api/vehicles/{id}/sim.

const $ = (id) => document.getElementById(id);

function num(id) {
  const el = $(id);
  const v = Number(el.value);
  if (el.value.trim() === "" || !Number.isFinite(v)) throw new Error(`${el.getAttribute("aria-label") || id}: not a number`);
  return v;
}

const vec = (prefix) => [num(`${prefix}-x`), num(`${prefix}-y`), num(`${prefix}-z`)];

/** ctx: {send(body, what) -> Promise<boolean>} */
export function initSimPanel(ctx) {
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
  bind("btn-sim-motor", "motor loss", () => ({ motor_loss: [Number($("sim-motor").value), num("sim-motor-share")] }));
  bind("btn-sim-drain", "battery drain", () => ({ battery_drain: num("sim-drain") }));
  for (const [id, field, what] of [["sim-mocap-lost", "mocap_lost", "mocap lost"], ["sim-link-lost", "link_lost", "link lost"]]) {
    $(id).addEventListener("change", async (e) => {
      const on = e.target.checked;
      // The box shows what the simulator has, not what was asked: a refusal puts it back.
      if (!(await ctx.send({ [field]: on }, `${what} ${on ? "on" : "off"}`))) e.target.checked = !on;
    });
  }
  $("btn-sim-clear").addEventListener("click", async () => {
    const body = { wind: [0, 0, 0], turbulence: 0, mocap_lost: false, link_lost: false, battery_drain: 0 };
    if (await ctx.send(body, "clear all")) {
      $("sim-mocap-lost").checked = false;
      $("sim-link-lost").checked = false;
      // Motor loss is per motor in SimControl: one request each, after the rest went through together.
      for (let m = 1; m <= 4; m++) await ctx.send({ motor_loss: [m, 0] }, `motor ${m} restored`, null, true);
    }
  });
}
