// One trial of a participant: a 3-2-1 start countdown over the view naming the trial
// ("Trial k of N", or "Practice (not counted)"), the same label in the bar above with the
// score, the server's clock and who is in control by colour, a banner over the view when
// a goal is scored or the time is up (over it, so nothing moves under a phone player's
// thumbs), a nudge when the participant has been idle, and the trial's outcome at the end. Input is the keyboard, a gamepad and, on a touch device, the play
// page's on-screen controls (src/input/touch_controls.ts); the participant never sees the
// learner, τ, the seed or the start location.

import { ActionBuilder, isActive, mergeControls } from "../input/control.ts";
import { GamepadInput, Button, browserGamepads } from "../input/gamepad.ts";
import { DEFAULT_BINDINGS, KeyboardInput, keyboardControl, listenForKeys } from "../input/keyboard.ts";
import { TouchInput } from "../input/touch.ts";
import { TouchControls } from "../input/touch_controls.ts";
import { wsUrl } from "../net/api.ts";
import type { Frame, ServerMessage, Source } from "../net/protocol.ts";
import { HoldSender } from "../net/hold_sender.ts";
import { ReconnectingClient } from "../net/reconnecting.ts";
import { drawCamera, drawRobot, motorsOf } from "../game/view.ts";
import { el } from "../ui/dom.ts";
import { StudyError, type Device, type StudyApi, type TrialView } from "./api.ts";
import { comeBack } from "./pages.ts";

const COUNTDOWN_S = 3;
const POLL_MS = 2000;
const BANNER_MS = 2500;
const TIME_UP_MS = 1500; // "Time is up" stays this long before the outcome

const IN_CONTROL: Record<Source, string> = { demonstrator: "You", learner: "Robot", default: "Nobody" };

export interface TrialOptions {
  practice: boolean;
  /** "Practice (not counted)" or "Trial 2 of 3". */
  label: string;
  goal: string | null;
  helperAvailable: boolean;
  /** "touch" shows the on-screen controls. */
  device: Device;
}

/** Things tests may look at (window.__rgameStudy). */
export interface TrialDebug {
  framesSeen: number;
  actionsSent: number;
  lastFrame: Frame | null;
  sessionId: string | null;
  touch: TouchInput;
  /** The banners shown, in order ("Goal!", "Time is up"). */
  banners: string[];
}

declare global {
  interface Window {
    __rgameStudy?: TrialDebug;
  }
}

function wait(ms: number): Promise<void> {
  return new Promise((r) => setTimeout(r, ms));
}

/** A message with a "Try again" button; resolves when it is pressed. */
function retryCard(root: HTMLElement, e: StudyError): Promise<void> {
  const again = el("button", { type: "button", class: "primary", id: "retry" }, "Try again");
  root.replaceChildren(el("section", { class: "card study" }, el("p", { role: "alert", id: "refusal" }, e.message),
    e.retryAfter !== null ? el("p", { id: "come-back" }, comeBack(e.retryAfter)) : null, again));
  again.focus();
  return new Promise((resolve) => again.addEventListener("click", () => resolve(), { once: true }));
}

/** Start (or resume) the next trial, play it, and return its outcome. */
export async function playTrial(root: HTMLElement, api: StudyApi, opts: TrialOptions): Promise<TrialView> {
  let view: TrialView;
  for (;;) {
    try {
      view = await api.start(opts.practice);
      break;
    } catch (e) {
      if (!(e instanceof StudyError) || e.status === 409) throw e;
      await retryCard(root, e);
    }
  }
  const index = view.index;

  // --- layout ------------------------------------------------------------------------
  const camera = el("canvas", { id: "camera", width: "640", height: "480", "aria-label": "the robot's camera view" });
  const robot = el("canvas", { id: "robot", width: "320", height: "130", "aria-label": "the robot's head and tail" });
  const score = el("output", { id: "score" }, "0");
  const timeLeft = el("output", { id: "time-left" }, `${Math.ceil(view.seconds)}s`);
  const control = el("output", { id: "control-source", "data-source": "default", "aria-live": "polite" }, IN_CONTROL.default);
  const banner = el("div", { id: "trial-banner", class: "banner event", role: "status", hidden: "" });
  const nudge = el("div", { id: "nudge", class: "banner", role: "alert", hidden: "" },
    "Are you still there? Move the robot to keep teaching it, or this trial will not count.");
  const countNumber = el("span", { id: "countdown-number" }, "");
  const countdown = el("div", { id: "countdown", class: "countdown", "aria-live": "assertive" },
    el("span", { id: "countdown-label" }, opts.label), countNumber);
  const helper = el("button", { id: "helper", type: "button", "aria-pressed": "false" }, "Helper: off");
  const touch = new TouchInput();
  const touchUi = new TouchControls(touch);
  const onTouch = opts.device === "touch";
  touchUi.setVisible(onTouch);
  // The play page's layout classes place the stick and the buttons under the thumbs.
  root.replaceChildren(
    el("section", { class: onTouch ? "study-trial play touch" : "study-trial", "data-trial": String(index) },
      opts.goal ? el("p", { class: "goal" }, opts.goal) : null,
      el("div", { class: "stage" },
        el("div", { class: "hud", "aria-label": "trial" },
          el("strong", { id: "trial-label" }, opts.label),
          el("span", {}, "Score ", score),
          el("span", {}, "Time left ", timeLeft),
          el("span", { class: "in-control" }, "In control ", control),
        ),
        el("div", { class: "view" }, camera, countdown, banner, nudge),
        touchUi.stick,
        touchUi.pad,
        robot,
      ),
      opts.helperAvailable
        ? el("p", { class: "helper-row" }, helper, onTouch ? " plays the task for you while on" : " (H) a helper that plays the task for you while it is on")
        : null,
    ),
  );
  window.scrollTo(0, 0); // the page before may have been scrolled: start every trial alike
  const debug: TrialDebug = { framesSeen: 0, actionsSent: 0, lastFrame: null, sessionId: view.session_id, touch, banners: [] };
  window.__rgameStudy = debug;

  // --- countdown (the trial's clock starts when the page joins) -------------------------
  if (view.time_left === null || view.time_left >= view.seconds - 0.1) {
    for (let s = COUNTDOWN_S; s > 0; s--) {
      countNumber.textContent = String(s);
      await wait(1000);
    }
  }
  countNumber.textContent = "Go!";
  setTimeout(() => { countdown.hidden = true; }, 700);

  // --- play --------------------------------------------------------------------------
  const token = api.bearer;
  const ws = view.websocket;
  if (token === null || ws === null) throw new StudyError(409, "This trial cannot be played any more.");
  const client = new ReconnectingClient({ sessionId: view.session_id ?? "", endpoint: () => ({ url: wsUrl(ws), token }), client: "rgame-study" });
  let builder: ActionBuilder | null = null;
  let latest: Frame | null = null;
  let seq = 0;
  const hold = new HoldSender((m) => client.send(m), () => ++seq);
  let helperOn = false;
  let over = false;
  let bannerTimer: ReturnType<typeof setTimeout> | undefined;
  const show = (text: string, kind: string): void => {
    banner.textContent = text;
    banner.dataset.kind = kind;
    banner.hidden = false;
    debug.banners.push(text);
    clearTimeout(bannerTimer);
    if (kind !== "time_up") bannerTimer = setTimeout(() => { banner.hidden = true; }, BANNER_MS);
  };
  let finish: () => void = () => undefined;
  const finished = new Promise<void>((r) => { finish = r; });
  client.onMessage((m: ServerMessage) => {
    if (m.type === "welcome") {
      builder = new ActionBuilder(m.spaces.actuation);
      hold.restart();
    } else if (m.type === "frame" && !over) {
      latest = m;
      debug.lastFrame = m;
      debug.framesSeen += 1;
      if (m.events.includes("goal")) show(opts.practice ? "Goal! (practice)" : "Goal!", "goal");
      if (m.events.includes("time_up")) {
        over = true;
        // the bar says it too: no time left, nobody in control (the page stops drawing)
        timeLeft.textContent = "0s";
        control.textContent = IN_CONTROL.default;
        control.dataset.source = "default";
        show("Time is up", "time_up");
        finish();
      }
    } else if (m.type === "error" && m.fatal) {
      over = true;
      finish();
    }
  });
  client.start();

  const keyboard = new KeyboardInput();
  const gamepad = new GamepadInput(browserGamepads());
  const stopKeys = listenForKeys(keyboard);
  const setHelper = (on: boolean): void => {
    if (!opts.helperAvailable) return;
    helperOn = on;
    helper.setAttribute("aria-pressed", String(on));
    helper.textContent = `Helper: ${on ? "on" : "off"}`;
    client.send({ type: "action", frame: Math.max(0, latest?.frame ?? 0), action: null, mode: hold.active ? "hold" : "release", hgc: on, seq: ++seq });
  };
  helper.addEventListener("click", () => setHelper(!helperOn));

  const cctx = camera.getContext("2d");
  const rctx = robot.getContext("2d");
  let last = performance.now();
  let raf = 0;
  const loop = (now: number): void => {
    const dt = (now - last) / 1000;
    last = now;
    const pad = gamepad.poll();
    for (const code of keyboard.takeEdges()) if (code === DEFAULT_BINDINGS.hgc) setHelper(!helperOn);
    if (pad.pressedNow.includes(Button.Y)) setHelper(!helperOn);
    const c = mergeControls(mergeControls(keyboardControl(keyboard.pressed, DEFAULT_BINDINGS), pad.control), touch.control());
    if (onTouch) touchUi.render();
    const nowActive = isActive(c) && !over;
    const f = latest;
    if (hold.step(f, builder, client.state === "open", c, dt, nowActive)) debug.actionsSent += 1;
    if (f !== null && !over) {
      control.textContent = IN_CONTROL[f.source];
      control.dataset.source = f.source;
      score.textContent = String(f.score);
      timeLeft.textContent = f.time_left == null ? "—" : `${Math.ceil(f.time_left)}s`;
      if (cctx !== null) drawCamera(cctx, camera.width, camera.height, f.perception);
      if (rctx !== null) drawRobot(rctx, robot.width, robot.height, motorsOf(f.perception));
    }
    raf = requestAnimationFrame(loop);
  };
  raf = requestAnimationFrame(loop);

  // The server's view: the idle nudge, and a trial it ended itself (idle, the researcher).
  const poller = setInterval(() => {
    void api.trial(index).then((t) => {
      nudge.hidden = !t.nudge;
      if (t.ended_at !== null) {
        over = true;
        finish();
      }
    }, () => undefined);
  }, POLL_MS);

  await finished;
  clearInterval(poller);
  cancelAnimationFrame(raf);
  stopKeys();
  client.close();
  nudge.hidden = true;
  touch.clear(); // the controls stay in place (nothing moves under the banner) but inert
  const outcome = await api.endTrial(index);
  await wait(TIME_UP_MS); // let "Time is up" be read
  touchUi.setVisible(false);
  return outcome;
}

/** The outcome of a trial in a sentence, and a button to go on; resolves on the button. */
export function trialResult(root: HTMLElement, t: TrialView, label: string): Promise<void> {
  const share = t.active_share === null ? null : Math.round(t.active_share * 100);
  const lines: string[] = [];
  if (t.score !== null) lines.push(`Goals: ${t.score}.`);
  if (t.practice) lines.push("That was the practice: now you know the controls.");
  else if (t.counted) lines.push("Thank you: this trial counts.");
  else if (t.inactive) lines.push("This trial ended because there was no input for a while, so it does not count.");
  else lines.push(`This trial does not count: you moved the robot for ${share ?? 0}% of it. Please keep playing the whole time.`);
  const next = el("button", { type: "button", class: "primary", id: "continue" }, "Continue");
  root.replaceChildren(
    el("section", { class: "card study", id: "trial-result", "data-counted": String(t.counted) },
      el("h2", {}, t.practice ? "Practice done" : `${label}: done`),
      ...lines.map((l) => el("p", {}, l)),
      next,
    ),
  );
  next.focus();
  return new Promise((resolve) => next.addEventListener("click", () => resolve(), { once: true }));
}
