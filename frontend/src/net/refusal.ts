// A refused "start a session" in words for the player: the server's sentence and, for
// the capacity refusals (429 session_limit, 503 server_full), when to come back. Never a
// raw status or a JSON dump.

import { ApiError } from "./api.ts";

export interface Refusal {
  /** What happened, in the server's words where it gave some. */
  text: string;
  /** ``session_limit``, ``server_full``, ``invalid`` (422), ``network`` or the status. */
  kind: string;
  /** When trying again makes sense (``Date.now()`` clock), null if the server said nothing. */
  retryAtMs: number | null;
}

export function sessionRefusal(e: unknown, nowMs: number): Refusal {
  if (!(e instanceof ApiError)) {
    return { text: "The server could not be reached: check your connection and try again.", kind: "network", retryAtMs: null };
  }
  const retryAtMs = e.retryAfterS === null ? null : nowMs + e.retryAfterS * 1000;
  if (e.status === 429 || e.status === 503) {
    const kind = e.code ?? (e.status === 429 ? "session_limit" : "server_full");
    return { text: sentence(e.message), kind, retryAtMs };
  }
  if (e.status === 422) {
    return { text: `This session cannot start: ${e.message.trim().replace(/[.]$/, "")}.`, kind: "invalid", retryAtMs: null };
  }
  return { text: `Could not start the session: ${sentence(e.message)}`, kind: String(e.status), retryAtMs };
}

function sentence(s: string): string {
  const t = s.trim();
  if (t.length === 0) return "The server refused.";
  const first = t[0].toUpperCase() + t.slice(1);
  return /[.!?]$/.test(first) ? first : `${first}.`;
}

/** "You can try again in 25 s." counting down to "You can try again now." */
export function retryText(retryAtMs: number | null, nowMs: number): string {
  if (retryAtMs === null) return "";
  const s = Math.ceil((retryAtMs - nowMs) / 1000);
  if (s <= 0) return "You can try again now.";
  if (s < 90) return `You can try again in ${s} s.`;
  const at = new Date(retryAtMs);
  const hhmm = `${String(at.getHours()).padStart(2, "0")}:${String(at.getMinutes()).padStart(2, "0")}`;
  return `You can try again in ${Math.round(s / 60)} min (at ${hhmm}).`;
}
