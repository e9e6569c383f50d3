// The shootout challenge (backend/api/routes/shootouts.py, docs/crowd.md): a person
// against a crowd robot that plays the role it learned — the crowd goalie keeps goal while
// you shoot, or the crowd scorer shoots while you keep goal. The challenge panel lists the
// robots you may challenge (the home page, the leaderboard, a study's thanks page); the
// player joins the shootout's session like any play session (keyboard, gamepad, touch),
// shows the shot and the score, and the result at the end. Both take the bearer token
// they play with (the app's login, or a participant's study token).

import { ActionBuilder, isActive, mergeControls } from "../input/control.ts";
import { GamepadInput, browserGamepads } from "../input/gamepad.ts";
import { DEFAULT_BINDINGS, KeyboardInput, keyboardControl, listenForKeys } from "../input/keyboard.ts";
import { TouchInput } from "../input/touch.ts";
import { TouchControls, prefersTouch } from "../input/touch_controls.ts";
import { api, wsUrl, type Auth } from "../net/api.ts";
import type { Frame, ServerMessage } from "../net/protocol.ts";
import { HoldSender } from "../net/hold_sender.ts";
import { ReconnectingClient } from "../net/reconnecting.ts";
import { drawCamera } from "../game/view.ts";
import { el } from "../ui/dom.ts";

export type Role = "scorer" | "goalie";

export interface Opponent {
  scope: string;
  robot: string;
  version_number: number;
  task: string;
  robot_role: Role;
  human_role: Role;
  field_test_rate: number | null;
}

export interface ShotOut {
  location: number;
  goal: boolean;
  seconds: number;
}

export interface ShootoutOut {
  id: number;
  scope: string;
  robot: string;
  version_number: number;
  human_role: Role;
  robot_role: Role;
  locations: number[];
  shot_seconds: number;
  state: "playing" | "finished" | "abandoned";
  played: number;
  human_points: number;
  robot_points: number;
  winner: "human" | "robot" | "draw" | null;
  shots: ShotOut[];
  session_id: string | null;
  websocket: string | null;
}

/** "Shoot past the crowd goalie" or "Keep goal against the crowd scorer". */
export function challengeLabel(o: Opponent): string {
  return o.human_role === "scorer" ? `Shoot past the ${o.robot}` : `Keep goal against the ${o.robot}`;
}

/** "You 2 – 1 Robot". */
export function scoreText(s: Pick<ShootoutOut, "human_points" | "robot_points">): string {
  return `You ${s.human_points} – ${s.robot_points} Robot`;
}

/** "Shot 3 of 5" while playing (the next shot), "5 shots" once over. */
export function shotText(s: Pick<ShootoutOut, "played" | "locations" | "state">): string {
  const n = s.locations.length;
  if (s.state !== "playing") return `${s.played} of ${n} shots played`;
  return `Shot ${Math.min(s.played + 1, n)} of ${n}`;
}

/** The outcome in a sentence. */
export function resultText(s: ShootoutOut): string {
  const score = `${s.human_points} – ${s.robot_points}`;
  if (s.state === "abandoned") return `The shootout was left after ${s.played} shots (${score}).`;
  if (s.winner === "human") return `You won ${score} against the ${s.robot}!`;
  if (s.winner === "robot") return `The ${s.robot} won ${score}.`;
  return `A draw, ${score}, against the ${s.robot}.`;
}

/** The challengeable robots as buttons; ``onStart`` gets the new shootout. Empty (and
 * hidden) when there is none. */
export function challengePanel(auth: Auth, onStart: (s: ShootoutOut) => void): { node: HTMLElement; load: () => Promise<void> } {
  const list = el("div", { class: "row" });
  const status = el("p", { id: "challenge-status", role: "status" });
  const node = el("section", { id: "challenge", class: "card", "aria-label": "challenge the crowd robot", hidden: "" },
    el("h2", {}, "Challenge the crowd robot"),
    el("p", { class: "hint" }, "A few shots: the robot everybody taught plays the part it learned, you play the other."),
    list, status);
  const load = async (): Promise<void> => {
    const opponents = await api<Opponent[]>("/api/shootouts/opponents", {}, auth);
    node.hidden = opponents.length === 0;
    list.replaceChildren(...opponents.map((o) => {
      const b = el("button", { type: "button", class: "challenge", "data-scope": o.scope, id: `challenge-${o.scope.replace("/", "-")}` }, challengeLabel(o));
      b.addEventListener("click", () => {
        for (const x of list.querySelectorAll("button")) x.setAttribute("disabled", "");
        status.textContent = "starting…";
        api<ShootoutOut>("/api/shootouts", { method: "POST", body: JSON.stringify({ scope: o.scope }) }, auth).then(onStart, (e: unknown) => {
          status.textContent = `Could not start the shootout: ${e instanceof Error ? e.message : String(e)}`;
          for (const x of list.querySelectorAll("button")) x.removeAttribute("disabled");
        });
      });
      return b;
    }));
  };
  return { node, load };
}

/** Things tests may look at (window.__rgameShootout). */
export interface ShootoutDebug {
  framesSeen: number;
  actionsSent: number;
  shotsOver: number;
  lastFrame: Frame | null;
}

declare global {
  interface Window {
    __rgameShootout?: ShootoutDebug;
  }
}

/** Play shootout ``start`` in ``root`` until it is over; resolves with the final score
 * (the result card is left on screen, ``extra`` below it). */
export async function playShootout(root: HTMLElement, start: ShootoutOut, auth: Auth, extra: HTMLElement | null = null): Promise<ShootoutOut> {
  let so = start;
  const get = (): Promise<ShootoutOut> => api<ShootoutOut>(`/api/shootouts/${so.id}`, {}, auth);
  const camera = el("canvas", { id: "camera", width: "640", height: "480", "aria-label": "your robot's camera view" });
  const score = el("output", { id: "shootout-score" }, scoreText(so));
  const shot = el("output", { id: "shootout-shot" }, shotText(so));
  const timeLeft = el("output", { id: "time-left" }, `${Math.ceil(so.shot_seconds)}s`);
  const banner = el("div", { id: "shot-banner", class: "banner event", role: "status", hidden: "" });
  const role = so.human_role === "scorer"
    ? `You shoot: score past the ${so.robot}, which keeps goal.`
    : `You keep goal: stop the ${so.robot}'s shots.`;
  const touch = new TouchInput();
  const touchUi = new TouchControls(touch);
  const onTouch = prefersTouch();
  touchUi.setVisible(onTouch);
  root.replaceChildren(
    // the study trial's layout (a phone's thumbs included): the same view and controls
    el("section", { class: onTouch ? "shootout study-trial play touch" : "shootout study-trial", id: "shootout", "data-shootout": String(so.id) },
      el("p", { class: "goal", id: "shootout-role" }, role),
      el("div", { class: "stage" },
        el("div", { class: "hud", "aria-label": "shootout" },
          el("strong", {}, shot), el("span", {}, score), el("span", {}, "Time ", timeLeft)),
        el("div", { class: "view" }, camera, banner), // the banner over the view, as in a trial
        touchUi.stick,
        touchUi.pad,
      ),
    ),
  );
  const debug: ShootoutDebug = { framesSeen: 0, actionsSent: 0, shotsOver: 0, lastFrame: null };
  window.__rgameShootout = debug;
  const ws = so.websocket;
  if (ws === null) throw new Error("this shootout cannot be played any more");
  const client = new ReconnectingClient({ sessionId: so.session_id ?? "", endpoint: () => ({ url: wsUrl(ws), token: auth.token }), client: "rgame-shootout" });
  let builder: ActionBuilder | null = null;
  let latest: Frame | null = null;
  let seq = 0;
  const hold = new HoldSender((m) => client.send(m), () => ++seq);
  let over = false;
  let bannerTimer: ReturnType<typeof setTimeout> | undefined;
  const refresh = (): void => {
    void get().then((s) => {
      so = s;
      score.textContent = scoreText(s);
      shot.textContent = shotText(s);
    }, () => undefined);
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
      if (m.events.includes("shot_over")) {
        debug.shotsOver += 1;
        const goal = m.events.includes("goal") || m.score > 0;
        banner.textContent = goal ? "Goal!" : "Saved!";
        banner.hidden = false;
        clearTimeout(bannerTimer);
        bannerTimer = setTimeout(() => { banner.hidden = true; }, 2000);
        refresh();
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
  const cctx = camera.getContext("2d");
  let last = performance.now();
  let raf = 0;
  const loop = (now: number): void => {
    const dt = (now - last) / 1000;
    last = now;
    const c = mergeControls(mergeControls(keyboardControl(keyboard.pressed, DEFAULT_BINDINGS), gamepad.poll().control), touch.control());
    if (onTouch) touchUi.render();
    const nowActive = isActive(c) && !over;
    const f = latest;
    if (hold.step(f, builder, client.state === "open", c, dt, nowActive)) debug.actionsSent += 1;
    if (f !== null) {
      timeLeft.textContent = f.time_left == null ? "—" : `${Math.ceil(f.time_left)}s`;
      if (cctx !== null) drawCamera(cctx, camera.width, camera.height, f.perception);
    }
    raf = requestAnimationFrame(loop);
  };
  raf = requestAnimationFrame(loop);

  await finished;
  cancelAnimationFrame(raf);
  stopKeys();
  touchUi.setVisible(false);
  client.close();
  // the result is stored as the session ends: ask until it is (a few tries)
  for (let i = 0; i < 20; i++) {
    try {
      so = await get();
      if (so.state !== "playing") break;
    } catch {
      // try again
    }
    await new Promise((r) => setTimeout(r, 250));
  }
  root.replaceChildren(
    el("section", { class: "card", id: "shootout-result", "data-winner": so.winner ?? "" },
      el("h2", {}, so.winner === "human" ? "You won!" : so.winner === "robot" ? "The robot won" : so.state === "abandoned" ? "Shootout left" : "A draw"),
      el("p", { id: "shootout-result-text" }, resultText(so)),
      el("ol", { id: "shootout-shots" }, ...so.shots.map((s, i) =>
        el("li", { "data-goal": String(s.goal) }, `Shot ${i + 1}: ${s.goal ? "goal" : "saved"} (${s.seconds.toFixed(1)} s)`))),
      extra,
    ),
  );
  return so;
}
