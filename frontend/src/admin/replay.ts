// Replay of a logged episode in the browser: the perception of every logged tick drawn as
// the player saw it, with who was in control, stepped by a slider or played at 30 Hz.

import { drawCamera, drawRobot, motorsOf } from "../game/view.ts";
import { el } from "../ui/dom.ts";

export interface ReplayTick {
  tick: number;
  episode: number;
  source: string;
  perception: number[];
  action: number[];
}

/** Logged ticks from the export's rows: perception / applied action columns in order. */
export function replayTicks(rows: readonly Record<string, string>[]): ReplayTick[] {
  if (rows.length === 0) return [];
  const cols = Object.keys(rows[0]);
  const pcols = cols.filter((c) => c.startsWith("perception."));
  const acols = cols.filter((c) => c.startsWith("action."));
  return rows.map((r) => ({
    tick: Number(r.tick),
    episode: Number(r.episode),
    source: r.source,
    perception: pcols.map((c) => Number(r[c])),
    action: acols.map((c) => Number(r[c])),
  }));
}

export function mountReplay(host: HTMLElement, ticks: readonly ReplayTick[]): () => void {
  const episodes = [...new Set(ticks.map((t) => t.episode))];
  const episodeSel = el("select", { id: "replay-episode", "aria-label": "episode" },
    ...episodes.map((e) => el("option", { value: String(e) }, `episode ${e + 1}`)));
  const camera = el("canvas", { id: "replay-camera", width: "320", height: "240", "aria-label": "replayed camera view" });
  const robot = el("canvas", { id: "replay-robot", width: "320", height: "130", "aria-label": "replayed pose" });
  const slider = el("input", { id: "replay-slider", type: "range", min: "0", value: "0", "aria-label": "tick" });
  const play = el("button", { id: "replay-play", type: "button" }, "Play");
  const label = el("output", { id: "replay-tick" });
  host.replaceChildren(el("h4", {}, "Replay"), el("div", { class: "row" }, episodeSel, play, slider, label), camera, robot);
  let current: ReplayTick[] = [];
  let timer: ReturnType<typeof setInterval> | null = null;
  const show = (): void => {
    const t = current[Number(slider.value)];
    if (t === undefined) return;
    const c = camera.getContext("2d");
    const r = robot.getContext("2d");
    if (c !== null) drawCamera(c, camera.width, camera.height, t.perception);
    if (r !== null) drawRobot(r, robot.width, robot.height, motorsOf(t.perception));
    label.textContent = `tick ${t.tick} · ${t.source}`;
  };
  const pick = (): void => {
    current = ticks.filter((t) => String(t.episode) === episodeSel.value);
    slider.max = String(Math.max(0, current.length - 1));
    slider.value = "0";
    show();
  };
  const stop = (): void => {
    if (timer !== null) clearInterval(timer);
    timer = null;
    play.textContent = "Play";
  };
  play.addEventListener("click", () => {
    if (timer !== null) return stop();
    play.textContent = "Pause";
    timer = setInterval(() => {
      const next = Number(slider.value) + 1;
      if (next >= current.length) return stop();
      slider.value = String(next);
      show();
    }, 1000 / 30);
  });
  slider.addEventListener("input", show);
  episodeSel.addEventListener("change", () => {
    stop();
    pick();
  });
  pick();
  return stop;
}
