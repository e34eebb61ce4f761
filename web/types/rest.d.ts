// The answers of the REST routes the console reads that have no response model yet (gcs/server.py returns
// plain dicts there), written by hand from the code named beside each. Once a route declares a pydantic
// response model, its type moves to wire.d.ts (gcs/webtypes.py, RECEIVED) and leaves this file.

import type { CommandReply, Event, State, Status, Telemetry } from "./wire";

/** GET /api/whoami. */
export interface WhoAmI {
  role: "operator" | "viewer" | null;
  console: string;
}

/** GET /api/vehicles: one per vehicle (gcs/fleet.py VehicleView.summary, plus control and processes). */
export interface VehicleSummary {
  id: string;
  online: boolean;
  /** since the last message [s] */
  age: number;
  mode: string | null;
  armed: boolean | null;
  airframe: string | null;
  controller: string | null;
  trajectory: string | null;
  arming_failures: string[];
  latched: string[];
  bus_auth: boolean | null;
  bus_refused: number | null;
  battery_voltage: number | null;
  position_error: number | null;
  /** the console that holds control, or null */
  controlled_by: string | null;
  processes: unknown;
}

/** GET /api/vehicles/{vid}: the summary with the latest of each stream (null before the first). */
export interface VehicleDetail extends VehicleSummary {
  status: Status | null;
  state: State | null;
  telemetry: Telemetry | null;
  events: Event[];
  heartbeat: boolean;
}

/** GET /api/airframes. */
export interface Airframe {
  name: string;
  description: string;
  /** [kg] */
  mass: number;
  cells: number;
  /** [N] */
  max_thrust_per_motor: number;
}

/** GET /api/builtins: each built-in's first doc line and its parameters' defaults (gcs/mission.py). */
export type BuiltinCatalog = Record<string, { doc: string; params: Record<string, number | number[] | string> }>;

/** A failed check of a plan (flight/traj/feasibility.py Violation, with its message). */
export interface Violation {
  check: string;
  limit: number;
  worst: number;
  time: number;
  unit: string;
  message: string;
}

/** A plan's feasibility report (feasibility.Report.as_dict; non-finite numbers as null). */
export interface Report {
  feasible: boolean;
  duration?: number | null;
  peak_speed?: number | null;
  peak_accel_g?: number | null;
  peak_thrust_share?: number | null;
  peak_tilt_deg?: number | null;
  peak_body_rate?: number | null;
  min_altitude?: number | null;
  min_fence_margin?: number | null;
  violations: Violation[];
}

/** Evenly spaced samples of a plan (gcs/mission.py preview). */
export interface Preview {
  t: number[];
  position: [number, number, number][];
  speed: number[];
  accel_g: number[];
  yaw: number[] | null;
}

/** POST /api/plan (gcs/mission.py plan_response). */
export interface PlanResponse {
  name: string | null;
  duration: number;
  segments: number;
  yaw: string;
  airframe: string | null;
  report: Report;
  trajectory: Record<string, unknown>;
  preview: Preview;
}

/** POST /api/vehicles/{vid}/trajectory: the vehicle's reply with the plan. */
export interface UploadReply extends CommandReply {
  name: string | null;
  duration: number;
  report: Report;
  preview: Preview;
}

/** POST /api/vehicles/{vid}/control. */
export interface ControlReply {
  vehicle: string;
  controlled_by: string;
}

/** DELETE /api/vehicles/{vid}/control. */
export interface ReleaseReply {
  vehicle: string;
  released: boolean;
}

/** POST /api/vehicles/{vid}/source. */
export interface SourceReply {
  vehicle: string;
  airframe: string;
  simulated: boolean;
  fc: string | null;
  controller: string;
}

/** GET /api/logs: one per file. */
export interface LogEntry {
  name: string;
  /** [bytes] */
  size: number;
  /** UNIX time [s] */
  modified: number;
}

/** GET /api/logs/{name}/replay: a state sample (gcs/replay.py replay_json); t [s] from the first state. */
export interface ReplayState {
  t: number;
  p: [number, number, number];
  v: [number, number, number];
  q: [number, number, number, number];
  p_ref: [number, number, number];
  v_ref: [number, number, number];
  err: number;
  mode: string;
}

/** ... a telemetry sample. */
export interface ReplayTelemetry {
  t: number;
  thrust: [number, number, number, number];
  krpm: [number, number, number, number];
  voltage: number;
  current: number;
  power: number;
  energy: number | null;
  lift: number | null;
  indi: [number, number, number];
  aero: [number, number, number];
}

/** ... an event, at its time from the first state. */
export interface ReplayEvent {
  t: number;
  level: string;
  topic: string;
  text: string;
}

/** GET /api/logs/{name}/replay. */
export interface ReplayData {
  name: string;
  vehicle: string;
  airframe: string | null;
  controller: string | null;
  complete: boolean;
  /** UNIX time of the first state [s] */
  t0: number;
  duration: number;
  rate: number;
  state_samples: number;
  states: ReplayState[];
  telemetry: ReplayTelemetry[];
  modes: { t: number; mode: string }[];
  events: ReplayEvent[];
  trajectories: { t: number; name: string; duration: number; path: [number, number, number][] }[];
}

/** WS /api/replay: the session's clock (gcs/replay.py ReplaySession.message); log null before one is loaded. */
export interface ReplayClock {
  kind: "replay";
  session: number;
  ghost: string;
  log: string | null;
  vehicle?: string;
  t: number;
  duration: number;
  speed: number;
  playing: boolean;
  position: [number, number, number];
  q_wxyz?: [number, number, number, number];
  mode: string;
  /** the gcs's UNIX time of sending [ms] */
  sent_ms?: number;
  ack?: boolean;
}

/** WS /api/replay: a refused message. */
export interface ReplayError {
  kind: "error";
  status: number;
  field: string;
  detail: string;
}
