// Wire protocol version 1 (docs/protocol.md; models in backend/protocol.py).

export const PROTOCOL_VERSION = 1;

export type Source = "demonstrator" | "learner" | "default";
export type ControlMode = "hold" | "release";

export interface DimInfo {
  name: string;
  low: number;
  high: number;
  kind: "continuous" | "discrete";
  unit: string;
  doc: string;
}

export interface SessionInfo {
  session_id: string;
  platform: string;
  task: string | null;
  learner_kind: string;
  tau: number | null; // null in a crowd study's trial
  tick_hz: number;
  learn_from_default: boolean;
  demonstrator: string;
}

export interface Welcome {
  type: "welcome";
  version: number;
  session: SessionInfo;
  spaces: { perception: DimInfo[]; actuation: DimInfo[] };
  frame: number;
}

export interface Frame {
  type: "frame";
  frame: number;
  t: number;
  perception: number[];
  source: Source;
  confidence: number;
  learner_confidence: number;
  demonstration_requested: boolean;
  intervention: boolean;
  episode: number | null;
  events: string[];
  score: number;
  /** Seconds left in the trial on the server's clock (absent from older servers). */
  time_left?: number | null;
}

export interface Ack {
  type: "ack";
  seq: number;
  tick: number;
}

export interface Pong {
  type: "pong";
  t: number;
  server_time: number;
  seq: number | null;
}

export interface ErrorMessage {
  type: "error";
  code: string;
  message: string;
  seq: number | null;
  fatal: boolean;
}

export type ServerMessage = Welcome | Frame | Ack | Pong | ErrorMessage;

export interface ActionMessage {
  type: "action";
  frame: number;
  action: number[] | null;
  mode: ControlMode;
  hgc: boolean | null;
  seq: number;
}

export type ClientMessage =
  | { type: "hello"; version: number; token: string; session_id: string | null; client: string }
  | ActionMessage
  | { type: "ping"; t: number; seq: number }
  | { type: "episode_start"; start: number | null; seed: number | null; seq: number }
  | { type: "episode_end"; success: boolean | null; reason: string | null; seq: number };

/** Fatal errors after which reconnecting cannot help (the token or the session is bad). */
export const TERMINAL_ERRORS: ReadonlySet<string> = new Set([
  "unauthorized",
  "forbidden",
  "session_not_found",
  "session_ended",
  "unsupported_version",
]);

export function parseServerMessage(raw: string): ServerMessage | null {
  let msg: unknown;
  try {
    msg = JSON.parse(raw);
  } catch {
    return null;
  }
  if (typeof msg !== "object" || msg === null) return null;
  const type = (msg as { type?: unknown }).type;
  if (type === "welcome" || type === "frame" || type === "ack" || type === "pong" || type === "error") {
    return msg as ServerMessage;
  }
  return null;
}
