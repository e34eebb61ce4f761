// The number inputs' bounds, read from the gcs's OpenAPI (/openapi.json: the pydantic models' JSON Schema, the
// same the gcs validates with), so that index.html copies none of them. Until they arrive an input has no
// bounds; the gcs refuses an out-of-range value either way (422 naming the field and the limit).
import { get } from "./api.js";
import { input } from "./dom.js";

/**
 * The part of a JSON Schema read here.
 * @typedef {{ type?: string; minimum?: number; maximum?: number; exclusiveMinimum?: number;
 *   exclusiveMaximum?: number; anyOf?: JsonSchema[]; prefixItems?: JsonSchema[];
 *   properties?: Record<string, JsonSchema> }} JsonSchema
 */

/**
 * Each bounded input: its id, then the model (a schema of /openapi.json), the field and, for a tuple, the item.
 * @type {[string, string, string, number | null][]}
 */
export const BOUNDED_INPUTS = [
  ["thrust-margin", "LimitsModel", "thrust_margin", null],
  ["sim-wind-x", "SimControl", "wind", 0],
  ["sim-wind-y", "SimControl", "wind", 1],
  ["sim-wind-z", "SimControl", "wind", 2],
  ["sim-turbulence", "SimControl", "turbulence", null],
  ["sim-gust-duration", "SimControl", "gust", 0],
  ["sim-gust-x", "SimControl", "gust", 1],
  ["sim-gust-y", "SimControl", "gust", 2],
  ["sim-gust-z", "SimControl", "gust", 3],
  ["sim-motor-share", "SimControl", "motor_loss", 1],
  ["sim-drain", "SimControl", "battery_drain", null],
];

/**
 * The number schema of a field (through a nullable ``anyOf``) or of one item of a tuple field.
 * @param {JsonSchema} field
 * @param {number | null} item
 * @returns {JsonSchema}
 */
function numberSchema(field, item) {
  const s = field.anyOf ? field.anyOf.find((x) => x.type !== "null") || field : field;
  return item == null ? s : (s.prefixItems || [])[item] || {};
}

/**
 * Set each bounded input's min and max from the gcs's schemas.
 * @returns {Promise<number>} how many inputs got bounds
 */
export async function applyInputBounds() {
  /** @type {{ components: { schemas: Record<string, JsonSchema> } }} */
  const spec = await get("/openapi.json");
  let n = 0;
  for (const [id, model, field, item] of BOUNDED_INPUTS) {
    const props = spec.components.schemas[model]?.properties || {};
    if (!props[field]) throw new Error(`/openapi.json: no ${model}.${field} for #${id}`);
    const s = numberSchema(props[field], item);
    const lo = s.minimum ?? s.exclusiveMinimum;
    const hi = s.maximum ?? s.exclusiveMaximum;
    const el = input(id);
    if (lo != null) el.min = String(lo);
    if (hi != null) el.max = String(hi);
    el.dataset.bounds = "gcs";
    n++;
  }
  return n;
}
