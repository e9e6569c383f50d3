// Watch a saved policy play: what it perceives (the player's view) next to the true-world
// debug render, stepped on the server a few ticks per request.

import { drawCamera, drawRobot, motorsOf } from "../game/view.ts";
import { api } from "../net/api.ts";
import { el } from "../ui/dom.ts";

interface WatchView {
  id: number;
  policy_id: number;
  task: string;
  location: number;
  tick: number;
  perception: number[];
  action: number[];
  confidence: number;
  goals: number;
  world_png: string;
}

const TICKS_PER_STEP = 3; // 10 requests a second keep real time at 30 Hz

export function mountWatch(host: HTMLElement, policyId: number, report: (e: unknown) => void): () => void {
  const location = el("select", { id: "watch-location", "aria-label": "start location" });
  for (let i = 1; i <= 13; i++) location.append(el("option", { value: String(i) }, `location ${i}`));
  const camera = el("canvas", { id: "watch-camera", width: "320", height: "240", "aria-label": "policy perception" });
  const robot = el("canvas", { id: "watch-robot", width: "320", height: "130", "aria-label": "policy pose" });
  const world = el("img", { id: "watch-world", alt: "true world (debug render, admins only)" });
  const info = el("output", { id: "watch-info" }, "not started");
  const play = el("button", { id: "watch-play", type: "button", class: "primary" }, "Start");
  host.replaceChildren(
    el("h4", {}, `Watch policy ${policyId}`),
    el("div", { class: "row" }, location, play, info),
    el("div", { class: "side-by-side" },
      el("figure", {}, camera, robot, el("figcaption", {}, "what the policy perceives")),
      el("figure", {}, world, el("figcaption", {}, "true world (debug)"))),
  );
  let view: WatchView | null = null;
  let timer: ReturnType<typeof setTimeout> | null = null;
  let running = false;
  const show = (v: WatchView): void => {
    view = v;
    const c = camera.getContext("2d");
    const r = robot.getContext("2d");
    if (c !== null) drawCamera(c, camera.width, camera.height, v.perception);
    if (r !== null) drawRobot(r, robot.width, robot.height, motorsOf(v.perception));
    world.src = v.world_png;
    info.textContent = `tick ${v.tick} · confidence ${v.confidence.toFixed(2)} · goals ${v.goals}`;
    info.dataset.tick = String(v.tick);
  };
  const loop = async (): Promise<void> => {
    if (!running || view === null) return;
    try {
      show(await api<WatchView>(`/api/admin/watch/${view.id}/step`, { method: "POST", body: JSON.stringify({ ticks: TICKS_PER_STEP }) }));
      timer = setTimeout(() => void loop(), 100);
    } catch (e) {
      running = false;
      play.textContent = "Start";
      report(e);
    }
  };
  const stop = (): void => {
    running = false;
    if (timer !== null) clearTimeout(timer);
    timer = null;
    play.textContent = view === null ? "Start" : "Resume";
  };
  play.addEventListener("click", () => {
    if (running) return stop();
    void (async () => {
      try {
        if (view === null) {
          show(await api<WatchView>("/api/admin/watch", { method: "POST", body: JSON.stringify({ policy_id: policyId, location: Number(location.value) }) }));
        }
        running = true;
        play.textContent = "Pause";
        void loop();
      } catch (e) {
        report(e);
      }
    })();
  });
  location.addEventListener("change", () => {
    stop();
    view = null;
    play.textContent = "Start";
  });
  return stop;
}
