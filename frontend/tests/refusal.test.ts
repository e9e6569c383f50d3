import { afterEach, describe, expect, it, vi } from "vitest";
import { ApiError, api, describeDetail, parseRetryAfter } from "../src/net/api.ts";
import { retryText, sessionRefusal } from "../src/net/refusal.ts";

const NOW = Date.UTC(2026, 0, 1, 12, 0, 0);

describe("parseRetryAfter", () => {
  it("reads delta-seconds and HTTP dates", () => {
    expect(parseRetryAfter(null)).toBeNull();
    expect(parseRetryAfter("30")).toBe(30);
    expect(parseRetryAfter(" 5 ")).toBe(5);
    expect(parseRetryAfter(new Date(NOW + 90_000).toUTCString(), NOW)).toBe(90);
    expect(parseRetryAfter(new Date(NOW - 90_000).toUTCString(), NOW)).toBe(0);
    expect(parseRetryAfter("soon")).toBeNull();
    expect(parseRetryAfter("-3")).toBeNull();
  });
});

describe("describeDetail", () => {
  it("tells a 422 list as field: message, and never dumps JSON", () => {
    expect(describeDetail("too many sessions")).toBe("too many sessions");
    expect(describeDetail([{ loc: ["body", "learner_params", "w"], msg: "must be finite", type: "x" }])).toBe(
      "learner_params.w: must be finite",
    );
    expect(describeDetail([{ msg: "a" }, { loc: ["query"], msg: "b" }])).toBe("a; b");
    expect(describeDetail({ weird: true })).toBe("the server refused the request");
    expect(describeDetail([])).toBe("the server refused the request");
  });
});

describe("api() errors", () => {
  afterEach(() => vi.unstubAllGlobals());

  const refuse = (status: number, body: unknown, headers: Record<string, string> = {}): void => {
    vi.stubGlobal("fetch", async () => new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json", ...headers } }));
  };

  it("carries the capacity refusal's code and wait (the body's retry_after first)", async () => {
    refuse(429, { detail: "You already have a live session.", code: "session_limit", retry_after: 12 }, { "Retry-After": "99" });
    const e = await api("/api/sessions", { method: "POST", body: "{}" }, null).catch((x: unknown) => x);
    expect(e).toBeInstanceOf(ApiError);
    expect(e).toMatchObject({ status: 429, message: "You already have a live session.", code: "session_limit", retryAfterS: 12 });
  });

  it("falls back to the Retry-After header, and to the status when the body is not JSON", async () => {
    refuse(503, { detail: "The server is full.", code: "server_full" }, { "Retry-After": "40" });
    const e = await api("/x", {}, null).catch((x: unknown) => x);
    expect(e).toMatchObject({ status: 503, code: "server_full", retryAfterS: 40 });
    vi.stubGlobal("fetch", async () => new Response("<html>bad gateway</html>", { status: 502 }));
    const g = await api("/x", {}, null).catch((x: unknown) => x);
    expect(g).toMatchObject({ status: 502, message: "HTTP 502", code: null, retryAfterS: null });
  });
});

describe("sessionRefusal", () => {
  it("says the server's sentence and when to come back", () => {
    const r = sessionRefusal(new ApiError(429, "you already have 1 live session (the limit for a guest)", "session_limit", 30), NOW);
    expect(r).toEqual({ text: "You already have 1 live session (the limit for a guest).", kind: "session_limit", retryAtMs: NOW + 30_000 });
    const f = sessionRefusal(new ApiError(503, "The server is full right now.", "server_full", null), NOW);
    expect(f).toEqual({ text: "The server is full right now.", kind: "server_full", retryAtMs: null });
    expect(sessionRefusal(new ApiError(503, "", null, 5), NOW)).toMatchObject({ kind: "server_full", text: "The server refused." });
    expect(sessionRefusal(new ApiError(429, "slow down", null, 5), NOW).kind).toBe("session_limit");
  });

  it("words validation, network and other failures without a raw status dump", () => {
    expect(sessionRefusal(new ApiError(422, "learner_params.w: must be finite"), NOW).text).toBe(
      "This session cannot start: learner_params.w: must be finite.",
    );
    expect(sessionRefusal(new TypeError("Failed to fetch"), NOW)).toMatchObject({ kind: "network", retryAtMs: null });
    expect(sessionRefusal(new ApiError(500, "internal error"), NOW).text).toBe("Could not start the session: Internal error.");
  });
});

describe("retryText", () => {
  it("counts down in seconds, in minutes with a clock time beyond 90 s", () => {
    expect(retryText(null, NOW)).toBe("");
    expect(retryText(NOW + 25_000, NOW)).toBe("You can try again in 25 s.");
    expect(retryText(NOW + 400, NOW)).toBe("You can try again in 1 s.");
    expect(retryText(NOW, NOW)).toBe("You can try again now.");
    expect(retryText(NOW + 300_000, NOW)).toMatch(/^You can try again in 5 min \(at \d\d:\d\d\)\.$/);
  });
});
