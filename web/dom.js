// The page's elements by id, typed: each look-up throws, naming the id, when the page has no such element or
// it is of another kind (a renamed id in index.html fails here, at once, not as a null later).

/**
 * @template {HTMLElement} T
 * @param {string} id
 * @param {{ new (): T; name: string }} kind
 * @returns {T}
 */
function byId(id, kind) {
  const el = document.getElementById(id);
  if (!(el instanceof kind)) throw new Error(`index.html: #${id} is ${el ? el.tagName.toLowerCase() : "missing"}, not ${kind.name}`);
  return el;
}

/** @param {string} id */
export const $ = (id) => byId(id, HTMLElement);
/** @param {string} id */
export const input = (id) => byId(id, HTMLInputElement);
/** @param {string} id */
export const select = (id) => byId(id, HTMLSelectElement);
/** @param {string} id */
export const button = (id) => byId(id, HTMLButtonElement);
/** @param {string} id */
export const iframe = (id) => byId(id, HTMLIFrameElement);
