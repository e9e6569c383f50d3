// The play page: one session over the reconnecting client, one requestAnimationFrame loop
// (read input → send the action for the newest frame → draw).

import { ActionBuilder, isActive, mergeControls } from "../input/control.ts";
import { TouchInput } from "../input/touch.ts";
import { TouchControls, prefersTouch } from "../input/touch_controls.ts";
import { GAMEPAD_HELP, GamepadInput, Button, browserGamepads } from "../input/gamepad.ts";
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
import { ApiError, api, loadAuth, wsUrl, type Auth } from "../net/api.ts";
import type { Frame, ServerMessage, Source, Welcome } from "../net/protocol.ts";
import { ReconnectingClient } from "../net/reconnecting.ts";
import { drawCamera, drawHistory, drawRobot, motorsOf } from "./view.ts";
import { el } from "../ui/dom.ts";
import { fetchLeaderboard, rankText } from "../leaderboard/leaderboard.ts";
import { connectionDisplay } from "./connection.ts";

const HISTORY = 150; // 5 s at 30 Hz
const PING_EVERY_MS = 1000;
// Frames arrive 30 times a second and pings are answered each second: this much silence
// means the link is dead even if the browser has not noticed (half-open connection).
const STALE_AFTER_MS = 4000;
const CONNECT_TIMEOUT_MS = 8000;
// End session asks for a second press within this long (a stray tap must not end it).
const CONFIRM_END_MS = 4000;
const TOUCH_PREF_KEY = "rgame.touch";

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
  /** The on-screen controls as a device (tests read its state). */
  touch: TouchInput;
}

interface PolicyOut {
  id: number;
  name: string | null;
  points_seen: number;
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
  // the set-up page may have been scrolled to its Start button: the game starts at the top
  // (on a phone in landscape the HUD and the stick's top were otherwise off screen)
  window.scrollTo(0, 0);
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
  const startLoc = el("output", { id: "start-location" }, firstStart === null ? "random" : `location ${firstStart}`);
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
  for (let i = 1; i <= 13; i++) startSel.append(el("option", { value: String(i) }, `location ${i}`));
  if (firstStart !== null) startSel.value = firstStart;
  const bindingsTable = el("table", { id: "bindings", class: "bindings" });
  const savePolicy = el("button", { id: "save-policy", type: "button" }, "Save policy");
  const endSession = el("button", { id: "end-session", type: "button", class: "danger" }, "End session");
  const sessionStatus = el("p", { id: "session-status", role: "status" });
  const linkBadge = el("span", { id: "link-state", class: "link-state", hidden: "" });
  const touch = new TouchInput();
  const touchUi = new TouchControls(touch);
  const savedPref = localStorage.getItem(TOUCH_PREF_KEY);
  let touchOn = savedPref === null ? prefersTouch() : savedPref === "on";
  const touchToggle = el("button", { id: "touch-toggle", type: "button", "aria-pressed": String(touchOn) }, "On-screen controls");
  const keysHelp = el("details", touchOn ? {} : { open: "" }, el("summary", {}, "Keyboard and gamepad (click a key to remap)"), bindingsTable,
    el("table", { class: "bindings" }, ...GAMEPAD_HELP.map(([k, v]) => el("tr", {}, el("th", {}, k), el("td", {}, v)))));
  const section = el("section", { class: "play" },
    el("div", { class: "stage" },
      el("div", { class: "hud", "aria-label": "game context" },
        el("span", { class: "in-control" }, "In control ", control),
        linkBadge,
        el("span", {}, "Score ", score),
        el("span", {}, "Time ", timeLeft),
        el("span", {}, "Trial ", trial),
        el("span", {}, "Start ", startLoc),
      ),
      demo,
      el("div", { class: "view" }, camera),
      touchUi.stick,
      touchUi.pad,
      robot,
    ),
    el("aside", { class: "panel", "aria-label": "secondary feedback" },
      el("h2", {}, `Task: ${info.task ?? "—"} · learner: ${info.learner_kind}`),
      el("p", {}, "Your input: ", mode),
      el("p", {}, el("label", { for: "confidence" }, "Learner confidence "), gauge, " ", gaugeText, ` (τ = ${info.tau})`),
      history,
      el("p", {}, "Connection: ", conn, " · lag ", lag),
      el("p", {}, "Gamepad: ", pad),
      scoring ? el("p", {}, "Leaderboard rank: ", rank) : null,
      el("div", { class: "row" }, hgc, startSel, newTrial),
      el("div", { class: "row" }, savePolicy, endSession, touchToggle),
      sessionStatus,
      keysHelp,
    ),
  );
  root.replaceChildren(section);
  const showTouch = (on: boolean): void => {
    touchOn = on;
    touchUi.setVisible(on);
    section.classList.toggle("touch", on);
    touchToggle.setAttribute("aria-pressed", String(on));
  };
  showTouch(touchOn);
  touchToggle.addEventListener("click", () => {
    showTouch(!touchOn);
    localStorage.setItem(TOUCH_PREF_KEY, touchOn ? "on" : "off");
  });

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
    staleAfterMs: STALE_AFTER_MS,
    connectTimeoutMs: CONNECT_TIMEOUT_MS,
  });
  const debug: PlayDebug = { client, actionsSent: 0, framesSeen: 0, lastFrame: null, welcomes: 0, touch };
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

  let storageHeld = false;
  let ended = false;

  const nextSeq = (): number => ++seq;

  const renderConn = (): void => {
    const d = connectionDisplay({
      state: client.state,
      retryInMs: client.retryAt === null ? null : client.retryAt - Date.now(),
      attempt: client.attempt,
      lastError: client.lastError,
      lastDrop: client.lastDrop,
      online: navigator.onLine !== false,
      storageHeld,
      ended,
    });
    if (conn.textContent !== d.text) conn.textContent = d.text;
    if (conn.dataset.state !== d.state) conn.dataset.state = d.state;
    if (conn.title !== d.detail) conn.title = d.detail;
    linkBadge.hidden = d.badge === null;
    if (d.badge !== null && linkBadge.textContent !== d.badge) linkBadge.textContent = d.badge;
    if (d.state === "ended" && !ended) markEnded("The session has ended.");
  };
  client.onState(renderConn);
  client.onMessage((m: ServerMessage) => {
    switch (m.type) {
      case "welcome":
        welcome = m;
        debug.welcomes += 1;
        builder = new ActionBuilder(m.spaces.actuation);
        lastSentFrame = -1;
        storageHeld = false;
        break;
      case "frame":
        if (m.events.includes("storage_resumed")) storageHeld = false;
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
        // The server holds the session until its database takes writes again; it resumes
        // by itself (the first frame after carries a "storage_resumed" event).
        if (!m.fatal && m.code === "storage_unavailable") storageHeld = true;
        break;
    }
    if (m.type !== "frame") renderConn();
  });
  client.start();
  const pinger = setInterval(() => {
    if (client.state === "open") client.send({ type: "ping", t: performance.now(), seq: nextSeq() });
  }, PING_EVERY_MS);

  // --- input -------------------------------------------------------------------------
  const keyboard = new KeyboardInput();
  const gamepad = new GamepadInput(browserGamepads());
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
  const onBlur = (): void => {
    keyboard.clear();
    touch.clear();
  };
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
    startLoc.textContent = v === "" ? "random" : `location ${v}`;
    client.send({ type: "episode_start", start: v === "" ? null : Number(v), seed: null, seq: nextSeq() });
  };
  hgc.addEventListener("click", () => setHgc(!hgcOn));
  newTrial.addEventListener("click", startTrial);

  // --- session buttons ----------------------------------------------------------------
  const say = (text: string, kind: "ok" | "error" = "ok"): void => {
    sessionStatus.textContent = text;
    sessionStatus.dataset.kind = kind;
  };
  const failure = (e: unknown): string => (e instanceof ApiError ? e.message : "the server could not be reached");
  function markEnded(text: string): void {
    ended = true;
    client.close();
    touchUi.setVisible(false);
    for (const b of [savePolicy, endSession, newTrial, hgc]) b.setAttribute("disabled", "");
    sessionStatus.replaceChildren(text, " ", el("a", { href: "#/", id: "new-session" }, "Start a new session"));
    sessionStatus.dataset.kind = "ok";
    renderConn();
  }
  savePolicy.addEventListener("click", () => {
    savePolicy.setAttribute("disabled", "");
    say("saving the learner…");
    const name = `${info.learner_kind} · ${auth.user.username} · ${new Date().toISOString().slice(0, 16).replace("T", " ")}`;
    void api<PolicyOut>("/api/policies", { method: "POST", body: JSON.stringify({ session_id: sessionId, name }) }).then(
      (p) => say(`Saved as policy ${p.id} (${p.points_seen} points seen): the dashboard can watch and evaluate it.`),
      (e: unknown) => say(`Could not save the policy: ${failure(e)}`, "error"),
    ).finally(() => {
      if (!ended) savePolicy.removeAttribute("disabled");
    });
  });
  let confirmTimer: ReturnType<typeof setTimeout> | null = null;
  const disarm = (): void => {
    if (confirmTimer !== null) clearTimeout(confirmTimer);
    confirmTimer = null;
    endSession.textContent = "End session";
    delete endSession.dataset.armed;
  };
  endSession.addEventListener("click", () => {
    if (endSession.dataset.armed === undefined) {
      endSession.dataset.armed = "";
      endSession.textContent = "Press again to end";
      confirmTimer = setTimeout(disarm, CONFIRM_END_MS);
      return;
    }
    disarm();
    endSession.setAttribute("disabled", "");
    say("ending the session…");
    void api<SessionOut>(`/api/sessions/${encodeURIComponent(sessionId)}/end`, { method: "POST" }).then(
      () => markEnded("Session ended: your demonstrations are saved."),
      (e: unknown) => {
        say(`Could not end the session: ${failure(e)}`, "error");
        endSession.removeAttribute("disabled");
      },
    );
  });
  const onOnline = (): void => {
    client.retryNow();
    renderConn();
  };
  const onOffline = (): void => renderConn();
  window.addEventListener("online", onOnline);
  window.addEventListener("offline", onOffline);
  const onHidden = (): void => {
    if (document.hidden) {
      keyboard.clear();
      touch.clear();
    }
  };
  document.addEventListener("visibilitychange", onHidden);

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
    const c = mergeControls(mergeControls(keyboardControl(keyboard.pressed, bindings), padReading.control), touch.control());
    if (touchOn) touchUi.render();
    renderConn(); // the back-off countdown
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
      window.removeEventListener("online", onOnline);
      window.removeEventListener("offline", onOffline);
      document.removeEventListener("visibilitychange", onHidden);
      disarm();
    },
  };
}
