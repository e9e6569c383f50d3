import { describe, expect, it } from "vitest";
import { ReconnectingClient, backoffDelay, type SocketLike, type Timers } from "../src/net/reconnecting.ts";

class FakeSocket implements SocketLike {
  readyState = 0;
  sent: string[] = [];
  onopen: ((ev: unknown) => void) | null = null;
  onmessage: ((ev: { data: unknown }) => void) | null = null;
  onclose: ((ev: { code: number; reason: string }) => void) | null = null;
  onerror: ((ev: unknown) => void) | null = null;
  constructor(readonly url: string) {}
  send(data: string): void {
    if (this.readyState !== 1) throw new Error("not open");
    this.sent.push(data);
  }
  close(code = 1000, reason = ""): void {
    this.readyState = 3;
    this.onclose?.({ code, reason });
  }
  open(): void {
    this.readyState = 1;
    this.onopen?.({});
  }
  receive(msg: object): void {
    this.onmessage?.({ data: JSON.stringify(msg) });
  }
}

class ManualTimers implements Timers {
  pending: { fn: () => void; ms: number }[] = [];
  set(fn: () => void, ms: number): unknown {
    const t = { fn, ms };
    this.pending.push(t);
    return t;
  }
  clear(h: unknown): void {
    this.pending = this.pending.filter((t) => t !== h);
  }
  runAll(): void {
    const p = this.pending;
    this.pending = [];
    for (const t of p) t.fn();
  }
}

const WELCOME = {
  type: "welcome",
  version: 1,
  session: { session_id: "s1", platform: "aibo", task: "ugs", learner_kind: "sogp", tau: 0.1, tick_hz: 30, learn_from_default: false, demonstrator: "human" },
  spaces: { perception: [], actuation: [] },
  frame: 0,
};

const flush = (): Promise<void> => new Promise((r) => setTimeout(r, 0));

function setup(maxQueue = 3) {
  const sockets: FakeSocket[] = [];
  const timers = new ManualTimers();
  let tokens = 0;
  const client = new ReconnectingClient({
    sessionId: "s1",
    endpoint: () => ({ url: `ws://x/ws/sessions/s1`, token: `tok-${++tokens}` }),
    factory: (url) => {
      const s = new FakeSocket(url);
      sockets.push(s);
      return s;
    },
    timers,
    random: () => 0.5,
    minDelayMs: 100,
    maxDelayMs: 1000,
    jitter: 0.5,
    maxQueue,
  });
  return { client, sockets, timers };
}

describe("backoff", () => {
  it("grows exponentially up to the cap and jitter only shortens it", () => {
    const d = [0, 1, 2, 3, 10].map((a) => backoffDelay(a, 100, 1000, 2, 0.5, () => 0));
    expect(d).toEqual([100, 200, 400, 800, 1000]);
    expect(backoffDelay(2, 100, 1000, 2, 0.5, () => 1)).toBe(200);
    expect(backoffDelay(2, 100, 1000, 2, 1, () => 0.25)).toBe(300);
  });
});

describe("ReconnectingClient", () => {
  it("says hello first with a fresh token on every connection and resumes after a drop", async () => {
    const { client, sockets, timers } = setup();
    const got: string[] = [];
    const states: string[] = [];
    client.onMessage((m) => got.push(m.type));
    client.onState((s) => states.push(s));
    client.start();
    await flush();
    sockets[0].open();
    expect(JSON.parse(sockets[0].sent[0])).toMatchObject({ type: "hello", version: 1, token: "tok-1", session_id: "s1" });
    sockets[0].receive(WELCOME);
    expect(client.state).toBe("open");
    sockets[0].close(1006); // the server dropped us
    expect(client.state).toBe("reconnecting");
    expect(timers.pending.map((t) => t.ms)).toEqual([75]); // 100 × (1 − 0.5 × 0.5)
    timers.runAll();
    await flush();
    sockets[1].open();
    expect(JSON.parse(sockets[1].sent[0]).token).toBe("tok-2");
    sockets[1].receive(WELCOME);
    sockets[1].receive({ type: "ack", seq: 1, tick: 5 });
    // the listeners attached once saw both connections' messages
    expect(got).toEqual(["welcome", "welcome", "ack"]);
    expect(client.joins).toBe(2);
    expect(client.attempt).toBe(0);
    expect(states).toEqual(["connecting", "open", "reconnecting", "open"]);
  });

  it("backs off further while the server stays away", async () => {
    const { client, sockets, timers } = setup();
    client.start();
    await flush();
    const delays: number[] = [];
    for (let i = 0; i < 5; i++) {
      sockets[i].close(1006);
      delays.push(timers.pending[0].ms);
      timers.runAll();
      await flush();
    }
    expect(delays).toEqual([75, 150, 300, 600, 750]);
  });

  it("queues while disconnected, drops the oldest beyond the bound, flushes after welcome", async () => {
    const { client, sockets } = setup(3);
    client.start();
    await flush();
    for (let i = 1; i <= 5; i++) client.send({ type: "ping", t: i, seq: i });
    expect(client.queued).toBe(3);
    expect(client.dropped).toBe(2);
    sockets[0].open();
    expect(sockets[0].sent).toHaveLength(1); // only the hello before the welcome
    sockets[0].receive(WELCOME);
    expect(sockets[0].sent.slice(1).map((s) => JSON.parse(s).seq)).toEqual([3, 4, 5]);
    expect(client.queued).toBe(0);
    expect(client.send({ type: "ping", t: 6, seq: 6 })).toBe(true);
  });

  it("stops for good on a terminal error and on close()", async () => {
    const { client, sockets, timers } = setup();
    client.start();
    await flush();
    sockets[0].open();
    sockets[0].receive({ type: "error", code: "session_ended", message: "ended", seq: null, fatal: true });
    sockets[0].close(1008);
    expect(client.state).toBe("failed");
    expect(timers.pending).toHaveLength(0);

    const b = setup();
    b.client.start();
    await flush();
    b.sockets[0].open();
    b.sockets[0].receive({ type: "error", code: "rate_limited", message: "flood", seq: null, fatal: true });
    b.sockets[0].close(1008);
    expect(b.client.state).toBe("reconnecting"); // a flood kick is not terminal
    b.client.close();
    expect(b.client.state).toBe("closed");
    expect(b.timers.pending).toHaveLength(0);
  });
});

describe("ReconnectingClient watchdog", () => {
  function watched() {
    const sockets: FakeSocket[] = [];
    const timers = new ManualTimers();
    let now = 1000;
    const client = new ReconnectingClient({
      sessionId: "s1",
      endpoint: () => ({ url: "ws://x/ws/sessions/s1", token: "t" }),
      factory: (url) => {
        const s = new FakeSocket(url);
        sockets.push(s);
        return s;
      },
      timers,
      random: () => 0.5,
      minDelayMs: 100,
      maxDelayMs: 1000,
      jitter: 0,
      now: () => now,
      staleAfterMs: 4000,
      connectTimeoutMs: 8000,
    });
    // advance the fake clock and fire whatever timers are due by then (the watchdog period is 1 s)
    const advance = (ms: number): void => {
      now += ms;
      timers.runAll();
    };
    return { client, sockets, timers, advance, clock: () => now };
  }

  it("drops a joined socket that has gone silent (half-open) and says when it retries", async () => {
    const { client, sockets, advance, clock } = watched();
    client.start();
    await flush();
    sockets[0].open();
    sockets[0].receive(WELCOME);
    advance(1000);
    advance(1000);
    sockets[0].receive({ type: "pong", t: 0, server_time: 0 }); // heard from: the count restarts
    advance(1000);
    advance(1000);
    advance(1000);
    expect(client.state).toBe("open");
    advance(1000); // 4 s of silence
    expect(client.state).toBe("reconnecting");
    expect(sockets[0].readyState).toBe(3); // closed by us
    expect(client.lastDrop).toBe("nothing from the server for 4 s");
    expect(client.retryAt).toBe(clock() + 100);
  });

  it("gives up on an attempt that never gets its welcome, and retryNow skips the back-off", async () => {
    const { client, sockets, timers, advance } = watched();
    client.start();
    await flush();
    sockets[0].open(); // the hello goes out; nothing comes back
    for (let i = 0; i < 3; i++) advance(2000);
    expect(client.state).toBe("connecting");
    advance(2000);
    expect(client.state).toBe("reconnecting");
    expect(client.lastDrop).toBe("no answer from the server in 8 s");
    expect(timers.pending.map((t) => t.ms)).toEqual([100]);
    client.retryNow();
    await flush();
    expect(sockets).toHaveLength(2);
    expect(client.retryAt).toBeNull();
    sockets[1].open();
    sockets[1].receive(WELCOME);
    expect(client.state).toBe("open");
    client.close();
    expect(timers.pending).toHaveLength(0); // no watchdog left behind
  });
});
