// The play page: one session over the reconnecting client, one requestAnimationFrame loop
// (read input → send the action for the newest frame → draw).

import { ActionBuilder, isActive, mergeControls } from "../input/control.ts";
import { GAMEPAD_HELP, GamepadInput, Button, type GamepadProvider } from "../input/gamepad.ts";
import {
  KEY_ACTIONS,
  KeyboardInput,
  keyboardControl,
  loadBindings,
  rebind,
  saveBindings,
  type Bindings,
  type KeyAction,
} from "../input/keyboard.ts";
import { api, loadAuth, wsUrl, type Auth } from "../net/api.ts";
import type { Frame, ServerMessage, Source, Welcome } from "../net/protocol.ts";
import { ReconnectingClient } from "../net/reconnecting.ts";
import { drawCamera, drawHistory, drawRobot, motorsOf } from "./view.ts";
import { el } from "../ui/dom.ts";
import { fetchLeaderboard, rankText } from "../leaderboard/leaderboard.ts";

const HISTORY = 150; // 5 s at 30 Hz
const PING_EVERY_MS = 1000;

const SOURCE_LABEL: Record<Source, string> = {
  demonstrator: "You",
  learner: "Learner",
  default: "Default (still)",
};

interface SessionOut {
  id: string;
  task: string | null;
  demonstrator: string;
  learner_kind: string;
  state: string;
  tau: number;
}

export interface PlayHandle {
  stop(): void;
}

/** Things tests and the console may look at (window.__rgame). */
export interface PlayDebug {
  client: ReconnectingClient;
  actionsSent: number;
  framesSeen: number;
  lastFrame: Frame | null;
  welcomes: number;
}

declare global {
  interface Window {
    __rgame?: PlayDebug;
  }
}

function keyLabel(code: string): string {
  return code.replace(/^(Key|Digit)/, "").replace(/^Arrow/, "Arrow ").replace(/^Shift(Left|Right)/, "Shift");
}

export async function mountPlay(root: HTMLElement, sessionId: string): Promise<PlayHandle> {
  const auth = loadAuth();
  if (auth === null) {
    location.hash = "#/";
    return { stop: () => undefined };
  }
  const info = await api<SessionOut>(`/api/sessions/${encodeURIComponent(sessionId)}`);
  let bindings: Bindings = loadBindings(localStorage, auth.user.username);

  // --- layout ------------------------------------------------------------------------
  const camera = el("canvas", { id: "camera", width: "640", height: "480", "aria-label": "robot camera view" });
  const robot = el("canvas", { id: "robot", width: "320", height: "130", "aria-label": "robot head and tail pose" });
  const history = el("canvas", { id: "confidence-history", width: "320", height: "60", "aria-label": "learner confidence, last 5 seconds" });
  const control = el("output", { id: "control-source", "data-source": "default", "aria-live": "polite" }, "—");
  const gauge = el("meter", { id: "confidence", min: "0", max: "1", low: String(info.tau), optimum: "1", value: "0" });
  const gaugeText = el("span", { id: "confidence-text" }, "0.00");
  const demo = el("div", { id: "demo-request", class: "banner", role: "alert", hidden: "" }, "Demonstration requested — the learner is not confident: take control");
  const conn = el("output", { id: "conn-state", "data-state": "connecting" }, "connecting");
  const lag = el("output", { id: "lag" }, "—");
  const score = el("output", { id: "score" }, "0");
  const timeLeft = el("output", { id: "time-left" }, "—");
  const trial = el("output", { id: "trial" }, "—");
  const firstStart = localStorage.getItem(`rgame.start.${sessionId}`);
  const startLoc = el("output", { id: "start-location" }, firstStart === null ? "random" : `location ${Number(firstStart) + 1}`);
  const mode = el("output", { id: "mode", "data-mode": "release" }, "watching");
  // The user's place on the score leaderboard, reloaded when a trial ends.
  const scoring = info.task === "ugs" || info.task === "mgs";
  const rank = el("output", { id: "my-rank" }, "—");
  let rankedEpisode: number | null = null;
  const loadRank = (): void => {
    void fetchLeaderboard(1).then((b) => { rank.textContent = rankText(b); }, () => { rank.textContent = "—"; });
  };
  const pad = el("output", { id: "gamepad-state" }, "no gamepad");
  const hgc = el("button", { id: "hgc", type: "button", "aria-pressed": "false" }, "Hand-coded controller: off");
  if (info.demonstrator !== "hgc") hgc.setAttribute("disabled", "");
  const newTrial = el("button", { id: "new-trial", type: "button" }, "New trial");
  const startSel = el("select", { id: "trial-start", "aria-label": "start location of the next trial" });
  startSel.append(el("option", { value: "" }, "random start"));
  for (let i = 0; i < 13; i++) startSel.append(el("option", { value: String(i) }, `location ${i + 1}`));
  if (firstStart !== null) startSel.value = firstStart;
  const bindingsTable = el("table", { id: "bindings", class: "bindings" });

  root.replaceChildren(
    el("section", { class: "play" },
      el("div", { class: "stage" },
        el("div", { class: "hud", "aria-label": "game context" },
          el("span", {}, "Score ", score),
          el("span", {}, "Time left ", timeLeft),
          el("span", {}, "Trial ", trial),
          el("span", {}, "Start ", startLoc),
        ),
        demo,
        camera,
        robot,
      ),
      el("aside", { class: "panel", "aria-label": "secondary feedback" },
        el("h2", {}, `Task: ${info.task ?? "—"} · learner: ${info.learner_kind}`),
        el("p", { class: "big" }, "In control: ", control),
        el("p", {}, "Your input: ", mode),
        el("p", {}, el("label", { for: "confidence" }, "Learner confidence "), gauge, " ", gaugeText, ` (τ = ${info.tau})`),
        history,
        el("p", {}, "Connection: ", conn, " · lag ", lag),
        el("p", {}, "Gamepad: ", pad),
        scoring ? el("p", {}, "Leaderboard rank: ", rank) : null,
        el("div", { class: "row" }, hgc, startSel, newTrial),
        el("details", { open: "" }, el("summary", {}, "Controls (click a key to remap)"), bindingsTable,
          el("table", { class: "bindings" }, ...GAMEPAD_HELP.map(([k, v]) => el("tr", {}, el("th", {}, k), el("td", {}, v))))),
      ),
    ),
  );

  let remapping: KeyAction | null = null;
  const renderBindings = (): void => {
    bindingsTable.replaceChildren(
      ...(Object.keys(KEY_ACTIONS) as KeyAction[]).map((a) => {
        const b = el("button", { type: "button", class: "key", "data-action": a, "aria-label": `${KEY_ACTIONS[a]}: ${bindings[a]}, press to remap` },
          remapping === a ? "press a key…" : keyLabel(bindings[a]));
        b.addEventListener("click", () => {
          remapping = a;
          renderBindings();
        });
        return el("tr", {}, el("th", {}, KEY_ACTIONS[a]), el("td", {}, b));
      }),
    );
  };
  renderBindings();

  // --- connection ----------------------------------------------------------------------
  const client = new ReconnectingClient({
    sessionId,
    endpoint: () => {
      const a: Auth | null = loadAuth();
      if (a === null) throw new Error("logged out");
      return { url: wsUrl(`/ws/sessions/${encodeURIComponent(sessionId)}`), token: a.token };
    },
  });
  const debug: PlayDebug = { client, actionsSent: 0, framesSeen: 0, lastFrame: null, welcomes: 0 };
  window.__rgame = debug;

  let welcome: Welcome | null = null;
  let builder: ActionBuilder | null = null;
  let latest: Frame | null = null;
  let seq = 0;
  let lastSentFrame = -1;
  let active = false;
  let hgcOn = false;
  let rttMs: number | null = null;
  let reactionFrames: number | null = null;
  const sentAt = new Map<number, number>();
  const confHistory: number[] = [];

  const nextSeq = (): number => ++seq;

  client.onState((s) => {
    conn.textContent = s === "open" ? "connected" : s === "failed" ? `failed: ${client.lastError ?? "closed"}` : s;
    conn.dataset.state = s;
  });
  client.onMessage((m: ServerMessage) => {
    switch (m.type) {
      case "welcome":
        welcome = m;
        debug.welcomes += 1;
        builder = new ActionBuilder(m.spaces.actuation);
        lastSentFrame = -1;
        break;
      case "frame":
        if (m.events.includes("storage_resumed") && conn.dataset.state === "storage") {
          conn.textContent = "connected";
          conn.dataset.state = "open";
        }
        latest = m;
        debug.lastFrame = m;
        debug.framesSeen += 1;
        confHistory.push(m.learner_confidence);
        if (confHistory.length > HISTORY) confHistory.shift();
        break;
      case "ack": {
        const frame = sentAt.get(m.seq);
        if (frame !== undefined) {
          reactionFrames = m.tick - frame;
          sentAt.delete(m.seq);
        }
        break;
      }
      case "pong":
        rttMs = performance.now() - m.t;
        break;
      case "error":
        if (m.fatal) conn.textContent = `error: ${m.code}`;
        else if (m.code === "storage_unavailable") {
          // The server holds the session until its database takes writes again; it resumes
          // by itself (the first frame after carries a "storage_resumed" event).
          conn.textContent = "paused: the server cannot save right now, resuming by itself";
          conn.dataset.state = "storage";
        }
        break;
    }
  });
  client.start();
  const pinger = setInterval(() => {
    if (client.state === "open") client.send({ type: "ping", t: performance.now(), seq: nextSeq() });
  }, PING_EVERY_MS);

  // --- input -------------------------------------------------------------------------
  const keyboard = new KeyboardInput();
  const provider: GamepadProvider | null =
    typeof navigator.getGamepads === "function" ? { getGamepads: () => navigator.getGamepads() } : null;
  const gamepad = new GamepadInput(provider);
  const boundCodes = (): Set<string> => new Set(Object.values(bindings));
  const onKeyDown = (e: KeyboardEvent): void => {
    if (remapping !== null) {
      e.preventDefault();
      if (e.code !== "Escape") {
        bindings = rebind(bindings, remapping, e.code);
        saveBindings(localStorage, auth.user.username, bindings);
      }
      remapping = null;
      renderBindings();
      return;
    }
    const target = e.target as HTMLElement | null;
    if (target !== null && (target.tagName === "SELECT" || target.tagName === "INPUT")) return;
    if (!boundCodes().has(e.code)) return;
    // Space / arrows would scroll or press the focused button otherwise.
    e.preventDefault();
    keyboard.keyDown(e.code, e.repeat);
  };
  const onKeyUp = (e: KeyboardEvent): void => keyboard.keyUp(e.code);
  const onBlur = (): void => keyboard.clear();
  window.addEventListener("keydown", onKeyDown);
  window.addEventListener("keyup", onKeyUp);
  window.addEventListener("blur", onBlur);
  const onPad = (): void => undefined; // hot-plug: the next poll sees the new pad list
  window.addEventListener("gamepadconnected", onPad);
  window.addEventListener("gamepaddisconnected", onPad);

  const setHgc = (on: boolean): void => {
    if (info.demonstrator !== "hgc") return;
    hgcOn = on;
    hgc.setAttribute("aria-pressed", String(on));
    hgc.textContent = `Hand-coded controller: ${on ? "on" : "off"}`;
    client.send({ type: "action", frame: Math.max(0, latest?.frame ?? 0), action: null, mode: active ? "hold" : "release", hgc: on, seq: nextSeq() });
  };
  const startTrial = (): void => {
    const v = startSel.value;
    startLoc.textContent = v === "" ? "random" : `location ${Number(v) + 1}`;
    client.send({ type: "episode_start", start: v === "" ? null : Number(v), seed: null, seq: nextSeq() });
  };
  hgc.addEventListener("click", () => setHgc(!hgcOn));
  newTrial.addEventListener("click", startTrial);

  // --- the frame loop ----------------------------------------------------------------
  const cctx = camera.getContext("2d");
  const rctx = robot.getContext("2d");
  const hctx = history.getContext("2d");
  let last = performance.now();
  let raf = 0;
  const tick = (now: number): void => {
    const dt = (now - last) / 1000;
    last = now;
    const padReading = gamepad.poll();
    pad.textContent = padReading.pad ?? "no gamepad";
    for (const code of keyboard.takeEdges()) {
      if (code === bindings.hgc) setHgc(!hgcOn);
      if (code === bindings.newTrial) startTrial();
    }
    if (padReading.pressedNow.includes(Button.Y)) setHgc(!hgcOn);
    if (padReading.pressedNow.includes(Button.Start)) startTrial();
    const c = mergeControls(keyboardControl(keyboard.pressed, bindings), padReading.control);
    const nowActive = isActive(c);
    const f = latest;
    if (f !== null && builder !== null && welcome !== null && client.state === "open") {
      if (nowActive && f.frame > lastSentFrame) {
        const action = builder.build(c, dt, f.perception);
        const s = nextSeq();
        sentAt.set(s, f.frame);
        if (sentAt.size > 64) sentAt.delete(sentAt.keys().next().value as number);
        client.send({ type: "action", frame: f.frame, action, mode: "hold", hgc: null, seq: s });
        debug.actionsSent += 1;
        lastSentFrame = f.frame;
      } else if (!nowActive && active) {
        builder.release();
        client.send({ type: "action", frame: f.frame, action: null, mode: "release", hgc: null, seq: nextSeq() });
      }
    }
    if (nowActive !== active) {
      active = nowActive;
      mode.textContent = active ? "demonstrating" : "watching";
      mode.dataset.mode = active ? "hold" : "release";
    }
    if (f !== null) {
      control.textContent = SOURCE_LABEL[f.source];
      control.dataset.source = f.source;
      gauge.value = f.learner_confidence;
      gaugeText.textContent = f.learner_confidence.toFixed(2);
      demo.hidden = !f.demonstration_requested;
      score.textContent = String(f.score);
      trial.textContent = f.episode === null ? "—" : String(f.episode + 1);
      if (scoring && f.episode !== rankedEpisode) {
        rankedEpisode = f.episode;
        loadRank();
      }
      // The server keeps the trial clock and ends the trial when it runs out.
      timeLeft.textContent = f.time_left == null ? "—" : `${Math.ceil(f.time_left)}s`;
      if (cctx !== null) drawCamera(cctx, camera.width, camera.height, f.perception);
      if (rctx !== null) drawRobot(rctx, robot.width, robot.height, motorsOf(f.perception));
    }
    if (hctx !== null) drawHistory(hctx, history.width, history.height, confHistory, info.tau);
    lag.textContent = `${rttMs === null ? "—" : `${Math.round(rttMs)} ms`} rtt · ${reactionFrames === null ? "—" : reactionFrames} frames`;
    raf = requestAnimationFrame(tick);
  };
  raf = requestAnimationFrame(tick);

  return {
    stop(): void {
      cancelAnimationFrame(raf);
      clearInterval(pinger);
      client.close();
      window.removeEventListener("keydown", onKeyDown);
      window.removeEventListener("keyup", onKeyUp);
      window.removeEventListener("blur", onBlur);
      window.removeEventListener("gamepadconnected", onPad);
      window.removeEventListener("gamepaddisconnected", onPad);
    },
  };
}
