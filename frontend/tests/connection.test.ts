import { describe, expect, it } from "vitest";
import { connectionDisplay, type ConnectionFacts } from "../src/game/connection.ts";

const facts = (f: Partial<ConnectionFacts>): ConnectionFacts => ({
  state: "open", retryInMs: null, attempt: 0, lastError: null, lastDrop: null, online: true, storageHeld: false, ended: false, ...f,
});

describe("connectionDisplay", () => {
  it("says connected only while the socket is joined", () => {
    expect(connectionDisplay(facts({}))).toEqual({ state: "open", text: "connected", detail: "", badge: null });
    expect(connectionDisplay(facts({ state: "connecting" })).badge).toBeNull();
    expect(connectionDisplay(facts({ state: "connecting" })).text).toBe("connecting…");
  });

  it("says offline with the countdown and why while the link is down", () => {
    const d = connectionDisplay(facts({ state: "reconnecting", retryInMs: 2340, attempt: 2, lastDrop: "connection lost (code 1006)" }));
    expect(d).toEqual({
      state: "offline", text: "offline · reconnecting in 2.3 s (attempt 2)", detail: "connection lost (code 1006)", badge: "offline",
    });
    expect(connectionDisplay(facts({ state: "reconnecting", retryInMs: 15_400, attempt: 5 })).text).toBe("offline · reconnecting in 15 s (attempt 5)");
    expect(connectionDisplay(facts({ state: "reconnecting", retryInMs: -20, attempt: 1 })).text).toBe("offline · reconnecting in 0.0 s (attempt 1)");
    const now = connectionDisplay(facts({ state: "reconnecting", attempt: 3, online: false }));
    expect(now).toMatchObject({ state: "reconnecting", text: "offline (this device has no network) · reconnecting now (attempt 3)", badge: "offline" });
  });

  it("tells the held session, the end and the fatal errors apart", () => {
    expect(connectionDisplay(facts({ storageHeld: true }))).toMatchObject({ state: "storage", badge: "paused" });
    expect(connectionDisplay(facts({ ended: true }))).toMatchObject({ state: "ended", text: "session ended", badge: "ended" });
    expect(connectionDisplay(facts({ state: "failed", lastError: "session_ended" })).state).toBe("ended");
    expect(connectionDisplay(facts({ state: "failed", lastError: "unauthorized" })).text).toBe("failed: your login has expired, log in again");
    expect(connectionDisplay(facts({ state: "failed", lastError: "weird_code" })).text).toBe("failed: weird_code");
    expect(connectionDisplay(facts({ state: "closed" })).text).toBe("closed");
  });
});
