// REST client: bearer token kept in localStorage so a guest can rejoin their sessions.

export interface User {
  id: number;
  username: string;
  role: string;
  [k: string]: unknown;
}

export interface Auth {
  token: string;
  user: User;
}

const AUTH_KEY = "rgame.auth";

/** A refused request: the status, the server's ``detail`` in words, and (capacity and rate
 * refusals: 429 / 503) the machine-readable ``code`` and how long to wait. */
export class ApiError extends Error {
  constructor(
    readonly status: number,
    message: string,
    readonly code: string | null = null,
    /** Seconds to wait before trying again (body ``retry_after`` or ``Retry-After``). */
    readonly retryAfterS: number | null = null,
    /** The body's ``detail`` as sent (a 422's list of ``{loc, msg, type}``: a form shows
     * each message next to the field it names). */
    readonly detail: unknown = undefined,
  ) {
    super(message);
  }
}

/** ``Retry-After``: delta-seconds or an HTTP date; null when absent or unreadable. */
export function parseRetryAfter(value: string | null, nowMs: number = Date.now()): number | null {
  if (value === null) return null;
  const v = value.trim();
  if (/^\d+$/.test(v)) return Number(v);
  // an HTTP date names its day and month ("Wed, 21 Oct 2026 07:28:00 GMT"); Date.parse
  // alone would read "-3" as a year
  if (!/[A-Za-z]{3}/.test(v)) return null;
  const at = Date.parse(v);
  return Number.isNaN(at) ? null : Math.max(0, Math.ceil((at - nowMs) / 1000));
}

export function loadAuth(): Auth | null {
  try {
    const raw = localStorage.getItem(AUTH_KEY);
    return raw === null ? null : (JSON.parse(raw) as Auth);
  } catch {
    return null;
  }
}

export function saveAuth(a: Auth | null): void {
  if (a === null) localStorage.removeItem(AUTH_KEY);
  else localStorage.setItem(AUTH_KEY, JSON.stringify(a));
}

interface DetailItem {
  loc?: unknown;
  msg: string;
}

/** An error body's ``detail`` in words: a string, or (every 422) a list of
 * ``{loc, msg, type}``, each told as "field: message" (the leading "body" dropped). */
export function describeDetail(detail: unknown): string {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail) && detail.length > 0 && detail.every((d) => typeof (d as { msg?: unknown })?.msg === "string")) {
    return (detail as DetailItem[])
      .map((d) => {
        const loc = Array.isArray(d.loc) ? d.loc.filter((p, i) => !(i === 0 && (p === "body" || p === "query" || p === "path"))) : [];
        return loc.length > 0 ? `${loc.join(".")}: ${d.msg}` : d.msg;
      })
      .join("; ");
  }
  return "the server refused the request";
}

export async function api<T>(path: string, init: RequestInit = {}, auth: Auth | null = loadAuth()): Promise<T> {
  const headers = new Headers(init.headers);
  if (auth !== null) headers.set("Authorization", `Bearer ${auth.token}`);
  if (init.body !== undefined && !headers.has("Content-Type")) headers.set("Content-Type", "application/json");
  const r = await fetch(path, { ...init, headers });
  if (!r.ok) {
    let detail = r.statusText || `HTTP ${r.status}`;
    let code: string | null = null;
    let retryAfter = parseRetryAfter(r.headers.get("Retry-After"));
    let raw: unknown = undefined;
    try {
      const body = (await r.json()) as { detail?: unknown; code?: unknown; retry_after?: unknown };
      raw = body.detail;
      if (body.detail !== undefined) detail = describeDetail(body.detail);
      if (typeof body.code === "string") code = body.code;
      if (typeof body.retry_after === "number" && Number.isFinite(body.retry_after) && body.retry_after >= 0) {
        retryAfter = body.retry_after;
      }
    } catch {
      // not JSON
    }
    throw new ApiError(r.status, detail, code, retryAfter, raw);
  }
  return (await r.json()) as T;
}

interface TokenOut {
  access_token: string;
  user: User;
}

export async function loginGuest(): Promise<Auth> {
  const t = await api<TokenOut>("/api/auth/guest", { method: "POST" }, null);
  const a = { token: t.access_token, user: t.user };
  saveAuth(a);
  return a;
}

/** Log out on the server too: it revokes every token of the user (all devices), so a copy
 * of this one left behind (another tab, a shared machine) stops working. A network error
 * does not keep the user logged in: the local copy is forgotten either way. */
export async function logout(auth: Auth): Promise<void> {
  try {
    await fetch("/api/auth/logout", { method: "POST", headers: { Authorization: `Bearer ${auth.token}` } });
  } catch {
    // offline: forgetting the token locally is all that can be done
  }
  saveAuth(null);
}

export async function login(username: string, password: string, register = false): Promise<Auth> {
  const t = await api<TokenOut>(
    register ? "/api/auth/register" : "/api/auth/login",
    { method: "POST", body: JSON.stringify({ username, password }) },
    null,
  );
  const a = { token: t.access_token, user: t.user };
  saveAuth(a);
  return a;
}

export function wsUrl(path: string): string {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${location.host}${path}`;
}

/** Download an authorised file (bearer header, so a plain link would not do). */
export async function download(path: string, filename: string): Promise<void> {
  const auth = loadAuth();
  const r = await fetch(path, { headers: auth === null ? {} : { Authorization: `Bearer ${auth.token}` } });
  if (!r.ok) throw new ApiError(r.status, r.statusText);
  const url = URL.createObjectURL(await r.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

export async function fetchText(path: string): Promise<string> {
  const auth = loadAuth();
  const r = await fetch(path, { headers: auth === null ? {} : { Authorization: `Bearer ${auth.token}` } });
  if (!r.ok) throw new ApiError(r.status, r.statusText);
  return r.text();
}
