// A websocket session client that survives drops: jittered exponential back-off, a URL
// provider asked again on every attempt (fresh token), a bounded send queue flushed once
// the server welcomes us back, listeners kept on this object so they outlive sockets, and
// an optional watchdog that gives up on silent (half-open) sockets and hung attempts.

import {
  PROTOCOL_VERSION,
  TERMINAL_ERRORS,
  parseServerMessage,
  type ClientMessage,
  type ServerMessage,
} from "./protocol.ts";

/** The part of the browser WebSocket this client uses (tests pass a fake). */
export interface SocketLike {
  readonly readyState: number;
  send(data: string): void;
  close(code?: number, reason?: string): void;
  onopen: ((ev: unknown) => void) | null;
  onmessage: ((ev: { data: unknown }) => void) | null;
  onclose: ((ev: { code: number; reason: string }) => void) | null;
  onerror: ((ev: unknown) => void) | null;
}

export type SocketFactory = (url: string) => SocketLike;

export interface Timers {
  set(fn: () => void, ms: number): unknown;
  clear(handle: unknown): void;
}

export type ConnectionState = "connecting" | "open" | "reconnecting" | "closed" | "failed";

export interface Endpoint {
  url: string;
  token: string;
}

export interface ReconnectOptions {
  /** Asked before every attempt, so an expired token can be replaced. */
  endpoint: () => Endpoint | Promise<Endpoint>;
  sessionId: string;
  factory?: SocketFactory;
  minDelayMs?: number;
  maxDelayMs?: number;
  factor?: number;
  /** Share of each delay drawn at random (0: none, 1: full jitter). */
  jitter?: number;
  maxQueue?: number;
  random?: () => number;
  timers?: Timers;
  /** Milliseconds clock for the retry countdown and the watchdog (tests pass a fake). */
  now?: () => number;
  /** Give up on an attempt that has no welcome after this long (null: wait for the
   * browser, which can take minutes on a half-open connection). */
  connectTimeoutMs?: number | null;
  /** A joined socket on which nothing arrived for this long is treated as dropped (null:
   * never). The server sends 30 frames a second and answers pings, so silence means the
   * link is dead even when the browser has not noticed (no close event on a half-open
   * TCP connection). */
  staleAfterMs?: number | null;
  client?: string;
}

type Listener<T> = (value: T) => void;

const OPEN = 1;

/** Back-off before attempt ``attempt`` (0-based): capped exponential, reduced by jitter. */
export function backoffDelay(
  attempt: number,
  minDelayMs: number,
  maxDelayMs: number,
  factor: number,
  jitter: number,
  random: () => number,
): number {
  const base = Math.min(maxDelayMs, minDelayMs * Math.pow(factor, attempt));
  return base * (1 - jitter * random());
}

export class ReconnectingClient {
  state: ConnectionState = "closed";
  /** Reconnection attempts since the last welcome. */
  attempt = 0;
  /** Connections that reached a welcome (1 on the first join). */
  joins = 0;
  /** Messages dropped because the queue was full while disconnected. */
  dropped = 0;
  lastError: string | null = null;
  /** When the next attempt starts (``now()`` clock) while waiting out a back-off, else null. */
  retryAt: number | null = null;
  /** Why the last socket went away, in words (null while none has). */
  lastDrop: string | null = null;

  private socket: SocketLike | null = null;
  private joined = false;
  private queue: ClientMessage[] = [];
  private timer: unknown = null;
  private watchdog: unknown = null;
  private lastHeard = 0;
  private stopped = false;
  private readonly messageListeners = new Set<Listener<ServerMessage>>();
  private readonly stateListeners = new Set<Listener<ConnectionState>>();
  private readonly opts: Required<Omit<ReconnectOptions, "endpoint" | "sessionId">>;

  constructor(private readonly options: ReconnectOptions) {
    this.opts = {
      factory: options.factory ?? ((url) => new WebSocket(url) as unknown as SocketLike),
      minDelayMs: options.minDelayMs ?? 250,
      maxDelayMs: options.maxDelayMs ?? 8000,
      factor: options.factor ?? 2,
      jitter: options.jitter ?? 0.5,
      maxQueue: options.maxQueue ?? 32,
      random: options.random ?? Math.random,
      timers: options.timers ?? {
        set: (fn, ms) => setTimeout(fn, ms),
        clear: (h) => clearTimeout(h as ReturnType<typeof setTimeout>),
      },
      now: options.now ?? (() => Date.now()),
      connectTimeoutMs: options.connectTimeoutMs ?? null,
      staleAfterMs: options.staleAfterMs ?? null,
      client: options.client ?? "rgame-web",
    };
  }

  onMessage(fn: Listener<ServerMessage>): () => void {
    this.messageListeners.add(fn);
    return () => this.messageListeners.delete(fn);
  }

  onState(fn: Listener<ConnectionState>): () => void {
    this.stateListeners.add(fn);
    return () => this.stateListeners.delete(fn);
  }

  get queued(): number {
    return this.queue.length;
  }

  start(): void {
    this.stopped = false;
    void this.connect();
  }

  /** Send now when joined; otherwise queue it (oldest dropped beyond ``maxQueue``). */
  send(msg: ClientMessage): boolean {
    if (this.joined && this.socket !== null && this.socket.readyState === OPEN) {
      this.socket.send(JSON.stringify(msg));
      return true;
    }
    this.queue.push(msg);
    while (this.queue.length > this.opts.maxQueue) {
      this.queue.shift();
      this.dropped += 1;
    }
    return false;
  }

  /** Send a raw string on the current socket (diagnostics and tests only). */
  sendRaw(data: string): void {
    this.socket?.send(data);
  }

  /** Skip the rest of the back-off and try now (e.g. the browser says it is online again). */
  retryNow(): void {
    if (this.stopped || this.retryAt === null || this.timer === null) return;
    this.opts.timers.clear(this.timer);
    this.timer = null;
    void this.connect();
  }

  close(): void {
    this.stopped = true;
    if (this.timer !== null) this.opts.timers.clear(this.timer);
    this.timer = null;
    this.stopWatchdog();
    this.retryAt = null;
    const s = this.socket;
    this.socket = null;
    this.joined = false;
    if (s !== null) {
      s.onclose = null;
      s.close(1000, "client closed");
    }
    this.setState("closed");
  }

  private setState(state: ConnectionState): void {
    if (state === this.state) return;
    this.state = state;
    for (const fn of this.stateListeners) fn(state);
  }

  private async connect(): Promise<void> {
    if (this.stopped) return;
    this.retryAt = null;
    this.setState(this.joins === 0 ? "connecting" : "reconnecting");
    let endpoint: Endpoint;
    try {
      endpoint = await this.options.endpoint();
    } catch (err) {
      this.lastError = String(err);
      this.scheduleRetry();
      return;
    }
    if (this.stopped) return;
    const socket = this.opts.factory(endpoint.url);
    this.socket = socket;
    this.startWatchdog(socket);
    socket.onopen = () => {
      socket.send(
        JSON.stringify({
          type: "hello",
          version: PROTOCOL_VERSION,
          token: endpoint.token,
          session_id: this.options.sessionId,
          client: this.opts.client,
        }),
      );
    };
    socket.onmessage = (ev) => {
      if (typeof ev.data !== "string") return;
      this.lastHeard = this.opts.now();
      const msg = parseServerMessage(ev.data);
      if (msg === null) return;
      if (msg.type === "welcome") this.onWelcome();
      if (msg.type === "error" && msg.fatal) {
        this.lastError = msg.code;
        if (TERMINAL_ERRORS.has(msg.code)) this.stopped = true;
      }
      for (const fn of this.messageListeners) fn(msg);
    };
    socket.onerror = () => {
      // a close event always follows; retrying happens there
    };
    socket.onclose = (ev) => {
      if (this.socket !== socket) return;
      this.forgetSocket(ev.code === 1000 ? "closed by the server" : `connection lost (code ${ev.code})`);
      if (this.stopped) {
        this.setState(this.lastError !== null && TERMINAL_ERRORS.has(this.lastError) ? "failed" : "closed");
        return;
      }
      this.scheduleRetry();
    };
  }

  /** Forget the current socket (it closed or is abandoned). */
  private forgetSocket(why: string): void {
    this.stopWatchdog();
    this.socket = null;
    this.joined = false;
    this.lastDrop = why;
  }

  /** Abandon a socket that is silent (stale) or never got its welcome, and back off. */
  private abandon(socket: SocketLike, why: string): void {
    if (this.socket !== socket) return;
    this.forgetSocket(why);
    socket.onclose = null;
    socket.onmessage = null;
    try {
      socket.close(4000, why);
    } catch {
      // already closing
    }
    this.scheduleRetry();
  }

  /** One timer per socket: the connect timeout until the welcome, then the stale check. */
  private startWatchdog(socket: SocketLike): void {
    this.stopWatchdog();
    const o = this.opts;
    this.lastHeard = o.now();
    const startedAt = this.lastHeard;
    const period = Math.min(o.connectTimeoutMs ?? Infinity, o.staleAfterMs ?? Infinity) / 4;
    if (!Number.isFinite(period)) return;
    const check = (): void => {
      this.watchdog = null;
      if (this.socket !== socket) return;
      const now = o.now();
      if (!this.joined && o.connectTimeoutMs !== null && now - startedAt >= o.connectTimeoutMs) {
        this.abandon(socket, `no answer from the server in ${Math.round(o.connectTimeoutMs / 1000)} s`);
        return;
      }
      if (this.joined && o.staleAfterMs !== null && now - this.lastHeard >= o.staleAfterMs) {
        this.abandon(socket, `nothing from the server for ${Math.round((now - this.lastHeard) / 1000)} s`);
        return;
      }
      this.watchdog = o.timers.set(check, period);
    };
    this.watchdog = o.timers.set(check, period);
  }

  private stopWatchdog(): void {
    if (this.watchdog !== null) this.opts.timers.clear(this.watchdog);
    this.watchdog = null;
  }

  private onWelcome(): void {
    this.joined = true;
    this.joins += 1;
    this.attempt = 0;
    this.setState("open");
    const pending = this.queue;
    this.queue = [];
    for (const msg of pending) this.send(msg);
  }

  private scheduleRetry(): void {
    if (this.stopped) return;
    const o = this.opts;
    const delay = backoffDelay(this.attempt, o.minDelayMs, o.maxDelayMs, o.factor, o.jitter, o.random);
    this.attempt += 1;
    this.retryAt = o.now() + delay;
    // Listeners see the countdown: retryAt is set before the state changes.
    if (this.state === "reconnecting") for (const fn of this.stateListeners) fn(this.state);
    else this.setState("reconnecting");
    this.timer = o.timers.set(() => {
      this.timer = null;
      void this.connect();
    }, delay);
  }
}
