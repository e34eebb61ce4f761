// What the console reads that has no pydantic model: the /api/replay WebSocket's messages (gcs/api/logs.py,
// gcs/replay.py ReplaySession.message), written by hand. Every REST answer and the one error body are generated
// into wire.d.ts from their response models (gcs/api/models.py, gcs/api/errors.py; `python -m gcs.webtypes`).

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
