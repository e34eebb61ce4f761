// Press-and-hold confirmation: a deliberate 1 s hold (pointer or Space/Enter) instead of a click that a
// stray tap or a double-click on the wrong button could send.

export const HOLD_MS = 1000;

/**
 * Make ``button`` fire ``onConfirm`` only after it has been held for ``ms``; a shorter press calls
 * ``onTooShort``. The progress fill is CSS (.holding grows .fill over --hold-ms).
 * @param {HTMLButtonElement} button
 * @param {() => void} onConfirm
 * @param {((heldMs: number) => void) | null} onTooShort
 * @param {number} [ms]
 */
export function holdToConfirm(button, onConfirm, onTooShort, ms = HOLD_MS) {
  button.style.setProperty("--hold-ms", `${ms}ms`);
  /** @type {number | null} */
  let timer = null;
  let started = 0;

  /** @param {number} at when the press began (an event's timeStamp) [ms] */
  const start = (at) => {
    if (button.disabled || timer !== null) return;
    started = at;
    button.classList.add("holding");
    timer = setTimeout(() => {
      timer = null;
      button.classList.remove("holding");
      onConfirm();
    }, ms);
  };
  /** @param {number} at when the press ended (an event's timeStamp, same clock as performance.now()) [ms] */
  const release = (at) => {
    if (timer === null) return;
    clearTimeout(timer);
    timer = null;
    button.classList.remove("holding");
    // Judge by the measured hold, not by which of timer and release a busy main thread runs first.
    const held = at - started;
    if (held >= ms) onConfirm();
    else if (onTooShort) onTooShort(held);
  };
  const cancel = () => {
    if (timer === null) return;
    clearTimeout(timer);
    timer = null;
    button.classList.remove("holding");
  };

  button.addEventListener("pointerdown", (e) => {
    if (e.button !== 0) return;
    // Keep receiving pointerup even if the finger slides a little off the button.
    button.setPointerCapture?.(e.pointerId);
    start(e.timeStamp);
  });
  button.addEventListener("pointerup", (e) => release(e.timeStamp));
  button.addEventListener("pointercancel", cancel);
  button.addEventListener("lostpointercapture", cancel);
  button.addEventListener("keydown", (e) => {
    if ((e.key === " " || e.key === "Enter") && !e.repeat) {
      e.preventDefault();
      start(e.timeStamp);
    }
  });
  button.addEventListener("keyup", (e) => {
    if (e.key === " " || e.key === "Enter") release(e.timeStamp);
  });
  button.addEventListener("blur", cancel);
  // A click (the end of any press) never sends on its own.
  button.addEventListener("click", (e) => e.preventDefault());
}
