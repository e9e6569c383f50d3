// Admin dashboard: live sessions, demonstrators with sample counts and lag, policies and
// their learner internals, a session's plots, exports, and field evaluations of a policy.
// The server refuses these routes to non-admins (403); the page refuses to render too.

import { api, download, fetchText, loadAuth, ApiError } from "../net/api.ts";
import { lineChart, shareBar } from "../ui/chart.ts";
import { el } from "../ui/dom.ts";
import { leaderboardPanel } from "../leaderboard/leaderboard.ts";
import { mountReplay, replayTicks } from "./replay.ts";
import { mountWatch } from "./watch.ts";
import { parseCsv, summarise } from "./samples.ts";

interface SessionRow {
  id: string;
  task: string | null;
  demonstrator: string;
  learner_kind: string;
  state: string;
  user_id: number | null;
  start_policy_id: number | null;
  live: Record<string, unknown> | null;
}

interface DemonstratorRow {
  user_id: number;
  username: string;
  kind: string;
  sessions: number;
  samples: number;
  demonstrated: number;
  interventions: number;
  lag: { n: number; late: number; p50: number | null; p95: number | null };
  reliability: number | null;
  demonstration_reliability: { value: number; noise_var: number; task: string; samples: number } | null;
}

interface PolicyRow {
  id: number;
  name: string | null;
  kind: string;
  points_seen: number;
  session_id: string | null;
  size_bytes: number;
}

interface LocationRow {
  location: number;
  name: string;
  successes: number;
  trials: number;
}

interface EvaluationJob {
  id: number;
  policy_id: number;
  task: string;
  state: string;
  done: number;
  total: number;
  progress: number;
  error: string | null;
  result: { success_rate: number; successes: number; attempts: number; per_location: LocationRow[] } | null;
}

interface LearnerHistory {
  kind: string;
  every_seconds: number;
  entries: { tick: number; t: number; episode: number; points_seen: number; experts: number | null; memory_bytes: number | null }[];
}

/** GET /api/admin/sessions/{id}/live: a live session's whole watch view. */
interface LiveView {
  source: "process" | "snapshot";
  age_seconds: number;
  status: Record<string, unknown>;
  learner: Record<string, unknown>;
  history: LearnerHistory;
}

const EXPERTS_LABEL: Record<string, string> = {
  roger: "experts (best particle)",
  sogp: "basis vectors",
  lwpr: "receptive fields",
};

const COLOURS = { demonstrator: "#66bb6a", learner: "#4fc3f7", default: "#ffb74d" };

function table(id: string, head: string[], rows: (string | number | Node)[][]): HTMLTableElement {
  return el("table", { id, class: "data" },
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((c) => el("td", {}, c))))),
  );
}

// Consistency of a demonstrator's actions with the rest of the crowd's (server-side estimate
// from the logged demonstrations); the tooltip says what it was judged on.
function dataReliability(r: DemonstratorRow["demonstration_reliability"]): string | Node {
  if (r === null) return "—";
  return el("span", { class: "data-reliability", title: `${r.task}: σ² ${r.noise_var.toFixed(4)} over ${r.samples} frames` },
    `${Math.round(100 * r.value)}%`);
}

function fmt(v: unknown): string {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
  if (v === null || v === undefined) return "—";
  if (Array.isArray(v)) {
    const nums = v.filter((x): x is number => typeof x === "number");
    if (nums.length === v.length && v.length > 6) {
      const sum = nums.reduce((a, b) => a + b, 0);
      return `${v.length} values, sum ${fmt(sum)}, max ${fmt(Math.max(...nums))}`;
    }
    return v.map(fmt).join(", ");
  }
  if (typeof v === "object") return JSON.stringify(v).slice(0, 120);
  return String(v);
}

function button(label: string, attrs: Record<string, string>, onClick: () => void): HTMLButtonElement {
  const b = el("button", { type: "button", ...attrs }, label);
  b.addEventListener("click", onClick);
  return b;
}

export async function mountDashboard(root: HTMLElement): Promise<() => void> {
  const auth = loadAuth();
  if (auth === null || auth.user.role !== "admin") {
    root.replaceChildren(el("section", { class: "card", id: "forbidden", role: "alert" },
      el("h2", {}, "Admins only"), el("p", {}, "The dashboard is for researchers with the admin role.")));
    return () => undefined;
  }
  const timers: ReturnType<typeof setInterval>[] = [];
  const status = el("p", { role: "status", id: "dash-status" });
  const report = (e: unknown): void => {
    status.textContent = e instanceof ApiError ? `${e.status}: ${e.message}` : String(e);
  };
  const stats = el("div", { id: "stats", class: "stats" });
  const sessions = el("div", { id: "sessions", class: "scroll" });
  const users = el("div", { id: "demonstrators", class: "scroll" });
  const policies = el("div", { id: "policies", class: "scroll" });
  const inspect = el("div", { id: "session-inspect" });
  const internals = el("div", { id: "policy-internals" });
  const replay = el("div", { id: "replay" });
  const watch = el("div", { id: "watch" });
  let stopWatch: () => void = () => undefined;
  const leaderboard = leaderboardPanel(report);

  // --- evaluation form -------------------------------------------------------------
  const evalPolicy = el("select", { id: "eval-policy", "aria-label": "policy to evaluate" });
  const evalTask = el("select", { id: "eval-task" }, el("option", { value: "" }, "task of its session"),
    el("option", { value: "score" }, "score"), el("option", { value: "goalie" }, "goalie"));
  const evalTrials = el("input", { id: "eval-trials", type: "number", min: "1", max: "5", value: "1" });
  const evalTicks = el("input", { id: "eval-ticks", type: "number", min: "1", max: "4500", value: "900" });
  const evalLocations = el("input", { id: "eval-locations", placeholder: "all (1–13), or e.g. 1,5,9" });
  const evalProgress = el("progress", { id: "eval-progress", max: "1", value: "0" });
  const evalState = el("output", { id: "eval-state" }, "idle");
  const evalResult = el("div", { id: "eval-result", class: "scroll" });
  const evalStart = button("Start evaluation", { id: "eval-start", class: "primary" }, () => void startEvaluation());
  const evaluation = el("form", { class: "card wide", id: "evaluation", "aria-label": "field evaluation" },
    el("h3", {}, "Field evaluation"),
    el("label", { for: "eval-policy" }, "Policy"), evalPolicy,
    el("label", { for: "eval-task" }, "Task"), evalTask,
    el("label", { for: "eval-trials" }, "Trials per location"), evalTrials,
    el("label", { for: "eval-ticks" }, "Max ticks per trial"), evalTicks,
    el("label", { for: "eval-locations" }, "Locations"), evalLocations,
    el("div", { class: "row" }, evalStart, evalProgress, evalState),
    evalResult,
  );
  evaluation.addEventListener("submit", (e) => e.preventDefault());

  root.replaceChildren(
    el("section", { class: "dashboard" },
      el("h2", {}, "Dashboard"), stats, status,
      el("h3", {}, "Sessions"), sessions, inspect, replay,
      el("h3", {}, "Demonstrators"), users,
      leaderboard.node,
      el("h3", {}, "Policies"), policies, internals, watch,
      evaluation,
    ),
  );

  async function startEvaluation(): Promise<void> {
    const locs = evalLocations.value.trim();
    const body: Record<string, unknown> = {
      policy_id: Number(evalPolicy.value),
      trials_per_location: Number(evalTrials.value),
      max_ticks: Number(evalTicks.value),
    };
    if (evalTask.value !== "") body.task = evalTask.value;
    if (locs !== "") body.locations = locs.split(/[\s,]+/).filter((s) => s !== "").map(Number);
    try {
      evalStart.setAttribute("disabled", "");
      const job = await api<EvaluationJob>("/api/admin/evaluations", { method: "POST", body: JSON.stringify(body) });
      showJob(job);
      const poll = setInterval(() => {
        void api<EvaluationJob>(`/api/admin/evaluations/${job.id}`).then((j) => {
          showJob(j);
          if (j.state !== "running") {
            clearInterval(poll);
            evalStart.removeAttribute("disabled");
          }
        }, report);
      }, 400);
      timers.push(poll);
    } catch (e) {
      evalStart.removeAttribute("disabled");
      report(e);
    }
  }

  function showJob(j: EvaluationJob): void {
    evalProgress.value = j.progress;
    evalState.textContent = `${j.state}: ${j.done}/${j.total}${j.error !== null ? ` — ${j.error}` : ""}`;
    evalState.dataset.state = j.state;
    if (j.result !== null) {
      const r = j.result;
      evalResult.replaceChildren(
        el("p", {}, `Policy ${j.policy_id}, ${j.task}: ${r.successes}/${r.attempts} (${Math.round(100 * r.success_rate)}%)`),
        table("eval-table", ["location", "name", "successes"],
          r.per_location.map((l) => [l.location, l.name, `${l.successes}/${l.trials}`])),
      );
    }
  }

  let inspected: string | null = null;
  const showSession = async (sid: string): Promise<void> => {
    inspected = sid;
    const conf = el("canvas", { id: "plot-confidence", width: "480", height: "140", "aria-label": "learner confidence over time" });
    const share = el("canvas", { id: "plot-share", width: "480", height: "28", "aria-label": "share of control by source" });
    const exp = el("canvas", { id: "plot-experts", width: "480", height: "140", "aria-label": "experts and points over time" });
    const live = el("div", { id: "session-learner" });
    inspect.replaceChildren(el("h4", {}, `Session ${sid}`),
      el("div", { class: "row" },
        button("CSV", { "data-export": "csv" }, () => void download(`/api/sessions/${sid}/samples.csv`, `${sid}.csv`).catch(report)),
        button("Parquet", { "data-export": "parquet" }, () => void download(`/api/sessions/${sid}/samples.parquet`, `${sid}.parquet`).catch(report)),
        button("LeRobot", { "data-export": "lerobot" }, () => void download(`/api/sessions/${sid}/lerobot.zip`, `${sid}-lerobot.zip`).catch(report)),
        button("Replay", { id: "replay-open" }, () => void openReplay(sid))),
      el("p", {}, "Learner confidence over time"), conf,
      el("p", {}, "Share of control"), share,
      el("p", {}, "Experts / basis vectors over time (recorded by the server once a second)"), exp, live);
    try {
      const s = summarise(parseCsv(await fetchText(`/api/sessions/${sid}/samples.csv`)));
      lineChart(conf, [{ label: "learner confidence", colour: COLOURS.learner, xs: s.ticks, ys: s.learnerConfidence }], 1);
      shareBar(share, (["demonstrator", "learner", "default"] as const).map((k) => ({ label: k, colour: COLOURS[k], value: s.share[k] ?? 0 })));
    } catch (e) {
      report(e);
    }
    try {
      // One request, answered by the dashboard's own process (from the snapshot the
      // session's shard publishes, when sessions run elsewhere).
      const view = await api<LiveView>(`/api/admin/sessions/${sid}/live`);
      const li = view.learner, hist = view.history;
      const rows = hist.entries.filter((e) => e.experts !== null);
      lineChart(exp, [
        { label: EXPERTS_LABEL[hist.kind] ?? "model size", colour: "#ce93d8", xs: rows.map((e) => e.t), ys: rows.map((e) => e.experts as number) },
      ]);
      live.replaceChildren(table("session-learner-table", ["figure", "value"], Object.entries(li).map(([k, v]) => [k, fmt(v)])));
    } catch (e) {
      live.replaceChildren(el("p", {}, `learner: ${e instanceof ApiError ? e.message : String(e)}`));
    }
  };

  let stopReplay: () => void = () => undefined;
  const openReplay = async (sid: string): Promise<void> => {
    stopReplay();
    inspected = null; // keep the panel still while replaying
    try {
      const ticks = replayTicks(parseCsv(await fetchText(`/api/sessions/${sid}/samples.csv`)));
      stopReplay = mountReplay(replay, ticks);
    } catch (e) {
      report(e);
    }
  };

  const showPolicy = async (id: number): Promise<void> => {
    try {
      const p = await api<Record<string, unknown>>(`/api/policies/${id}`);
      const inside = (p.internals ?? {}) as Record<string, unknown>;
      internals.replaceChildren(el("h4", {}, `Policy ${id} internals`),
        table("internals-table", ["figure", "value"], Object.entries(inside).map(([k, v]) => [k, fmt(v)])));
    } catch (e) {
      report(e);
    }
  };

  const refresh = async (): Promise<void> => {
    void leaderboard.refresh();
    try {
      const [st, ss, ds, ps] = await Promise.all([
        api<Record<string, unknown>>("/api/admin/stats"),
        api<SessionRow[]>("/api/admin/sessions?limit=50"),
        api<DemonstratorRow[]>("/api/admin/demonstrators?limit=50"),
        api<PolicyRow[]>("/api/policies"),
      ]);
      stats.replaceChildren(...Object.entries(st).map(([k, v]) => el("span", { class: "stat" }, el("b", {}, fmt(v)), ` ${k.replace(/_/g, " ")}`)));
      // which saved policy (a crowd version's: "crowd aibo/ugs v3") each session started from
      const policyName = new Map(ps.map((p) => [p.id, p.name ?? `policy ${p.id}`]));
      const startedFrom = (id: number | null) => (id === null ? "—" : policyName.get(id) ?? `policy ${id}`);
      sessions.replaceChildren(table("sessions-table", ["id", "user", "task", "demonstrator", "learner", "started from", "state", "tick", "clients", "actions", "late", ""],
        ss.map((s) => [
          s.id.slice(0, 12), fmt(s.user_id), fmt(s.task), s.demonstrator, s.learner_kind, startedFrom(s.start_policy_id), s.state,
          fmt(s.live?.tick), fmt(s.live?.clients), fmt(s.live?.actions_received), fmt(s.live?.late_actions),
          button("inspect", { "data-session": s.id }, () => void showSession(s.id)),
        ])));
      users.replaceChildren(table("demonstrators-table", ["user", "kind", "sessions", "samples", "demonstrated", "interventions", "lag p50", "lag p95", "reliability (on time)", "reliability (data)"],
        ds.map((d) => [d.username, d.kind, d.sessions, d.samples, d.demonstrated, d.interventions, fmt(d.lag.p50), fmt(d.lag.p95),
          d.reliability === null ? "—" : `${Math.round(100 * d.reliability)}%`,
          dataReliability(d.demonstration_reliability)])));
      policies.replaceChildren(table("policies-table", ["id", "name", "kind", "points seen", "session", "size", ""],
        ps.map((p) => [p.id, fmt(p.name), p.kind, p.points_seen, fmt(p.session_id?.slice(0, 12)), `${Math.round(p.size_bytes / 1024)} kB`,
          el("span", { class: "row" },
            button("internals", { "data-policy": String(p.id) }, () => void showPolicy(p.id)),
            ...(p.session_id === null ? [] : [button("session plots", { "data-policy-session": String(p.id) }, () => void showSession(p.session_id as string))]),
            button("watch", { "data-watch": String(p.id) }, () => {
              stopWatch();
              stopWatch = mountWatch(watch, p.id, report);
            }))])));
      const chosen = evalPolicy.value;
      evalPolicy.replaceChildren(...ps.map((p) => el("option", { value: String(p.id) }, `${p.id} · ${p.name ?? p.kind} (${p.points_seen} points)`)));
      if (ps.some((p) => String(p.id) === chosen)) evalPolicy.value = chosen;
      if (ps.length === 0) evalStart.setAttribute("disabled", "");
      else if (evalState.dataset.state !== "running") evalStart.removeAttribute("disabled");
      status.textContent = `updated ${new Date().toLocaleTimeString()}`;
    } catch (e) {
      report(e);
    }
  };
  await refresh();
  timers.push(setInterval(() => void refresh(), 4000));
  timers.push(setInterval(() => {
    if (inspected !== null) void showSession(inspected);
  }, 4000));
  return () => {
    stopReplay();
    stopWatch();
    timers.forEach((t) => clearInterval(t));
  };
}
