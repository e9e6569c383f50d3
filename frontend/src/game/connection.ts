// What the play page says about its link to the server, from the reconnecting client's
// state: a pure function of the facts, so the wording is tested without a browser.

import type { ConnectionState } from "../net/reconnecting.ts";

/** Everything the connection line depends on, sampled when it is drawn. */
export interface ConnectionFacts {
  state: ConnectionState;
  /** Milliseconds until the next attempt while waiting out a back-off, else null. */
  retryInMs: number | null;
  /** Attempts since the link was last up (the client's counter). */
  attempt: number;
  /** The fatal error code that stopped the client, if any. */
  lastError: string | null;
  /** Why the last socket went away, in words. */
  lastDrop: string | null;
  /** ``navigator.onLine``: false when the device itself has no network. */
  online: boolean;
  /** The server holds the session because its database refuses writes. */
  storageHeld: boolean;
  /** The session was ended (by this page's button or elsewhere). */
  ended: boolean;
}

/** ``data-state`` values the stylesheet and the browser tests use. */
export type ConnectionDisplayState = "connecting" | "open" | "offline" | "reconnecting" | "storage" | "ended" | "failed" | "closed";

export interface ConnectionDisplay {
  state: ConnectionDisplayState;
  text: string;
  /** Longer explanation (a tooltip): why the link went down. */
  detail: string;
  /** One word for the game's heads-up line, which stays on screen on a phone (the full
   * line is in the side panel, below the controls there); null while all is well. */
  badge: string | null;
}

const BADGE: Record<ConnectionDisplayState, string | null> = {
  connecting: null,
  open: null,
  offline: "offline",
  reconnecting: "offline",
  storage: "paused",
  ended: "ended",
  failed: "failed",
  closed: "offline",
};

const FAILED_TEXT: Record<string, string> = {
  unauthorized: "failed: your login has expired, log in again",
  forbidden: "failed: this session belongs to someone else",
  session_not_found: "failed: this session no longer exists",
  session_ended: "session ended",
  unsupported_version: "failed: this page is out of date, reload it",
};

function seconds(ms: number): string {
  const s = Math.max(0, ms) / 1000;
  return s < 10 ? `${s.toFixed(1)} s` : `${Math.round(s)} s`;
}

export function connectionDisplay(f: ConnectionFacts): ConnectionDisplay {
  const d = connectionLine(f);
  const detail = d.state === "offline" || d.state === "reconnecting" ? (f.lastDrop ?? "") : "";
  return { ...d, detail, badge: BADGE[d.state] };
}

function connectionLine(f: ConnectionFacts): Omit<ConnectionDisplay, "detail" | "badge"> {
  if (f.ended || (f.state === "failed" && f.lastError === "session_ended")) {
    return { state: "ended", text: "session ended" };
  }
  switch (f.state) {
    case "connecting":
      return { state: "connecting", text: "connecting…" };
    case "open":
      return f.storageHeld
        ? { state: "storage", text: "paused: the server cannot save right now, resuming by itself" }
        : { state: "open", text: "connected" };
    case "reconnecting": {
      const why = f.online ? "" : " (this device has no network)";
      // the client counts an attempt when it schedules it, so this is the one waited for
      const tries = f.attempt > 0 ? ` (attempt ${f.attempt})` : "";
      if (f.retryInMs !== null) {
        return { state: "offline", text: `offline${why} · reconnecting in ${seconds(f.retryInMs)}${tries}` };
      }
      return { state: "reconnecting", text: `offline${why} · reconnecting now${tries}` };
    }
    case "failed":
      return {
        state: "failed",
        text: FAILED_TEXT[f.lastError ?? ""] ?? `failed: ${f.lastError ?? f.lastDrop ?? "closed"}`,
      };
    case "closed":
      return { state: "closed", text: "closed" };
  }
}
