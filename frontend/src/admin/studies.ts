// The researcher's crowd studies (/api/studies; admins and researchers): #/studies lists
// them and creates one (a draft with its conditions; the form is ./study_form.ts),
// #/studies/<id> is a study's page — its link for Prolific and MTurk, open / pause /
// close, the same form to edit it, counts per condition and status,
// arrivals and completions over time, the participant table (filter, sort, paging) with
// exclude, end session and a read-only live view (with the trial's learner in a line:
// ./learner_summary.ts), the CSV downloads, the study's crowd policy (its versions'
// field-test rate against the demonstrated pairs: /api/crowd/study/<id>/curve) and the
// dataset (LeRobot, or every frame as one Parquet or CSV file) as a background export
// with its progress and a download. The page polls, so a participant
// appears while they take part. Platform ids are shown as text only.

import { api, download, loadAuth, ApiError } from "../net/api.ts";
import type { Frame } from "../net/protocol.ts";
import { drawCamera } from "../game/view.ts";
import { lineChart } from "../ui/chart.ts";
import { el } from "../ui/dom.ts";
import { learnerSummary, type LearnerInfo } from "./learner_summary.ts";
import { studyForm, type Study } from "./study_form.ts";

interface CurvePoint {
  number: number;
  status: string;
  current: boolean;
  success_rate: number | null;
  hcc_rate: number | null;
  learned_over_hcc: number | null;
  participants: number;
  pairs_total: number;
}

interface ExportJob {
  id: number;
  format: "lerobot" | "parquet" | "csv";
  state: string;
  done: number;
  total: number;
  progress: number;
  bytes: number | null;
  error: string | null;
}

interface Counts {
  state: string;
  conditions: { condition_id: number; name: string; target: number; holding: number; by_status: Record<string, number> }[];
  totals: Record<string, number>;
}

interface Row {
  id: number;
  platform: string;
  platform_pid: string | null;
  condition_id: number;
  condition: string;
  status: string;
  current_trial: number;
  trials_played: number;
  trials_counted: number;
  active_share: number | null;
  lag_p50: number | null;
  reliability: number | null;
  reliability_frames: number | null;
  flags: string[];
  session_id: string | null;
}

interface Page {
  total: number;
  limit: number;
  offset: number;
  items: Row[];
}

interface Live {
  session_id: string | null;
  state: string | null;
  time_left: number | null;
  trial_index: number | null;
  clients: number;
  frame: Frame | null;
  age_seconds?: number | null;
}

const STATUSES = ["arrived", "consented", "declined", "practising", "trial", "completed", "abandoned", "excluded"];
const POLL_MS = 2000;

function manager(): boolean {
  const a = loadAuth();
  return a !== null && (a.user.role === "admin" || a.user.role === "researcher");
}

function forbidden(root: HTMLElement): () => void {
  root.replaceChildren(el("section", { class: "card", id: "forbidden", role: "alert" },
    el("h2", {}, "Researchers only"), el("p", {}, "Studies are run by researchers (a role an admin grants) and admins.")));
  return () => undefined;
}

interface TrialLearners {
  count: number;
  bytes: number;
  in_use: number;
  keep_trial_learners: boolean;
}

function mb(bytes: number): string {
  return `${(bytes / 1e6).toFixed(bytes < 1e7 ? 1 : 0)} MB`;
}

/** "Trial learners kept: 12, 3.4 MB (1 in use)", and whether more are being kept. */
function learnersLine(t: TrialLearners): string {
  const held = t.in_use > 0 ? ` (${t.in_use} in use: a condition, crowd version or shootout holds it)` : "";
  return `Trial learners kept: ${t.count}, ${mb(t.bytes)}${held}`
    + (t.keep_trial_learners ? "" : " · the study keeps no more");
}

function pct(v: number | null): string {
  return v === null ? "—" : `${Math.round(100 * v)}%`;
}

/** The estimate and the frames it rests on: the better half of any crowd gets 100 %, and
 * from a few seconds of play that says little. */
function reliabilityCell(r: Row): HTMLElement {
  if (r.reliability === null) return el("td", { title: "not judged: too few demonstrated frames, or nobody to compare with" }, "—");
  const frames = r.reliability_frames ?? 0;
  return el("td", { class: "reliability", title: `against the other participants' demonstrations, from ${frames} frames (${(frames / 30).toFixed(0)} s); 100% is the better half of the crowd` },
    pct(r.reliability), el("small", { class: "muted" }, ` · ${frames} fr`));
}

// --- #/studies ------------------------------------------------------------------------
export async function mountStudies(root: HTMLElement): Promise<() => void> {
  if (!manager()) return forbidden(root);
  const status = el("p", { role: "status", id: "studies-status" });
  const list = el("div", { id: "study-list", class: "scroll" });
  const refresh = async (): Promise<void> => {
    const studies = await api<Study[]>("/api/studies");
    list.replaceChildren(studies.length === 0 ? el("p", {}, "No studies yet.") : el("table", { class: "data" },
      el("thead", {}, el("tr", {}, ...["Study", "Link", "State", "Conditions"].map((h) => el("th", {}, h)))),
      el("tbody", {}, ...studies.map((s) => el("tr", { "data-study": String(s.id) },
        el("td", {}, el("a", { href: `#/studies/${s.id}` }, s.title)), el("td", {}, s.link), el("td", {}, s.state),
        el("td", {}, s.conditions.map((c) => c.name).join(", ")))))));
  };
  const form = await studyForm({
    submitLabel: "Create the study",
    submit: async (body) => {
      const made = await api<Study>("/api/studies", { method: "POST", body: JSON.stringify(body) });
      location.hash = `#/studies/${made.id}`;
    },
  });
  root.replaceChildren(el("section", { class: "dashboard", id: "studies" }, el("h2", {}, "Studies"), status, list, form));
  await refresh();
  return () => undefined;
}

// --- #/studies/<id> -------------------------------------------------------------------
export async function mountStudy(root: HTMLElement, id: number): Promise<() => void> {
  if (!manager()) return forbidden(root);
  const study = await api<Study>(`/api/studies/${id}`);
  const status = el("p", { role: "status", id: "study-status" });
  const report = (e: unknown): void => { status.textContent = e instanceof ApiError ? `${e.status}: ${e.message}` : String(e); };
  const state = el("output", { id: "study-state" }, study.state);
  const link = `${location.origin}/s/${study.slug}`;
  const counts = el("div", { id: "study-counts", class: "scroll" });
  const plot = el("canvas", { id: "study-timeline", width: "640", height: "160", "aria-label": "participants over time" });
  const crowdPlot = el("canvas", { id: "crowd-curve", width: "640", height: "160", "aria-label": "crowd policy versions" });
  const crowdInfo = el("p", { id: "crowd-info", class: "muted" }, "no crowd policy yet");
  const exportInfo = el("span", { id: "export-status" });
  const exportButton = el("button", { type: "button", id: "export-lerobot" }, "Export LeRobot dataset");
  // the same frames as one file (backend/studies/table_export.py)
  const exportParquet = el("button", { type: "button", id: "export-parquet" }, "Export Parquet");
  const exportCsv = el("button", { type: "button", id: "export-csv" }, "Export CSV");
  const exportButtons = [exportButton, exportParquet, exportCsv];
  // the learners the trials saved: what they weigh, and deleting them (armed by a first click)
  const learnersInfo = el("span", { id: "trial-learners" });
  const dropLabel = "Delete the trial learners";
  const dropLearners = el("button", { type: "button", id: "delete-trial-learners" }, dropLabel);
  let learners: TrialLearners | null = null;
  let disarm: ReturnType<typeof setTimeout> | undefined;
  const unarm = (): void => { delete dropLearners.dataset.armed; dropLearners.textContent = dropLabel; };
  const table = el("div", { id: "participants", class: "scroll" });
  const watch = el("div", { id: "participant-live" });
  const filterStatus = el("select", { id: "filter-status", "aria-label": "status" }, el("option", { value: "" }, "any status"),
    ...STATUSES.map((s) => el("option", { value: s }, s)));
  const filterCond = el("select", { id: "filter-condition", "aria-label": "condition" }, el("option", { value: "" }, "any condition"),
    ...study.conditions.map((c) => el("option", { value: String(c.id) }, c.name)));
  const search = el("input", { id: "filter-pid", placeholder: "platform id", "aria-label": "platform id contains" });
  const sort = el("select", { id: "sort", "aria-label": "sort by" },
    ...["id", "arrived_at", "last_seen_at", "status", "trials_counted", "platform_pid", "condition"].map((s) => el("option", { value: s }, s)));
  const order = el("select", { id: "order", "aria-label": "order" }, el("option", { value: "asc" }, "ascending"), el("option", { value: "desc" }, "descending"));
  const prev = el("button", { type: "button", id: "page-prev" }, "‹ previous");
  const next = el("button", { type: "button", id: "page-next" }, "next ›");
  const pageInfo = el("span", { id: "page-info" });
  const limit = 25;
  let offset = 0;
  let stopWatch: () => void = () => undefined;

  const stateButtons = ["open", "paused", "closed"].map((s) => {
    const b = el("button", { type: "button", id: `state-${s}` }, { open: "Open", paused: "Pause", closed: "Close" }[s] ?? s);
    b.addEventListener("click", () => setState(s));
    return b;
  });
  // Only the moves the server allows (backend/studies/lifecycle.py, STUDY_TRANSITIONS).
  const NEXT: Record<string, string[]> = { draft: ["open", "closed"], open: ["paused", "closed"], paused: ["open", "closed"], closed: [] };
  const showState = (s: string): void => {
    state.textContent = s;
    for (const b of stateButtons) b.disabled = !(NEXT[s] ?? []).includes(b.id.replace("state-", ""));
  };
  const setState = (s: string): void => {
    api<Study>(`/api/studies/${id}/state`, { method: "POST", body: JSON.stringify({ state: s }) }).then((st) => {
      showState(st.state);
    }, report);
  };

  const watchRow = (r: Row): void => {
    stopWatch();
    const cam = el("canvas", { id: "live-camera", width: "320", height: "240", "aria-label": "what the participant sees" });
    const info = el("p", { id: "live-info" }, "…");
    const learner = el("p", { id: "live-learner", class: "muted" }, "learner: …");
    watch.replaceChildren(el("div", { class: "card" }, el("h3", {}, `Participant ${r.id} (read-only)`), cam, info, learner));
    const ctx = cam.getContext("2d");
    let polls = 0;
    let session: string | null | undefined; // the live view's session last time
    const showLearner = (): void => {
      api<LearnerInfo>(`/api/studies/${id}/participants/${r.id}/learner`).then(
        (l) => { learner.textContent = `learner: ${learnerSummary(l)}`; },
        (e: unknown) => { learner.textContent = e instanceof ApiError && e.status === 409 ? "learner: none yet (no trial being played)" : `learner: ${String(e)}`; });
    };
    const t = setInterval(() => {
      // A live trial's learner every 2 s (an introspection costs its session more than a
      // frame); the saved one (a trial's end) once, when the trial is over.
      if (session !== null && polls++ % 8 === 0) showLearner();
      api<Live>(`/api/studies/${id}/participants/${r.id}/live`).then((l) => {
        if (l.session_id !== session) {
          if (l.session_id === null && session !== undefined) showLearner();
          polls = 0;
          session = l.session_id;
        }
        info.textContent = l.session_id === null ? "no trial being played"
          : `trial ${l.trial_index} · ${l.state} · ${l.time_left === null ? "—" : Math.ceil(l.time_left)} s left · ${l.clients} page(s)`
            + (l.age_seconds == null ? "" : ` · as of ${l.age_seconds.toFixed(1)} s ago`);
        if (l.frame !== null && ctx !== null) drawCamera(ctx, cam.width, cam.height, l.frame.perception);
      }, report);
    }, 250);
    stopWatch = () => clearInterval(t);
  };

  const action = (label: string, path: string, body?: unknown) => (r: Row): HTMLButtonElement => {
    const b = el("button", { type: "button", class: `act-${label.split(" ")[0].toLowerCase()}` }, label);
    b.addEventListener("click", () => {
      api<Row>(`/api/studies/${id}/participants/${r.id}/${path}`, { method: "POST", body: body === undefined ? undefined : JSON.stringify(body) })
        .then(() => refresh(), report);
    });
    return b;
  };
  const exclude = action("Exclude", "exclude", { reason: "excluded from the dashboard" });
  const endSession = action("End session", "end-session");

  const refresh = async (): Promise<void> => {
    const c = await api<Counts>(`/api/studies/${id}/counts`);
    showState(c.state);
    counts.replaceChildren(el("table", { class: "data", id: "counts-table" },
      el("thead", {}, el("tr", {}, el("th", {}, "Condition"), el("th", {}, "Holding / target"), ...STATUSES.map((s) => el("th", {}, s)))),
      el("tbody", {}, ...c.conditions.map((r) => el("tr", { "data-condition": r.name },
        el("td", {}, r.name), el("td", {}, `${r.holding} / ${r.target}`), ...STATUSES.map((s) => el("td", {}, String(r.by_status[s] ?? 0))))))));
    const tl = await api<{ t: string; arrived: number; completed: number }[]>(`/api/studies/${id}/timeline`);
    const t0 = tl.length > 0 ? Date.parse(tl[0].t) : 0;
    const xs = tl.map((p) => (Date.parse(p.t) - t0) / 60000);
    lineChart(plot, [
      { label: "arrived", colour: "#4fc3f7", xs, ys: tl.map((p) => p.arrived) },
      { label: "completed", colour: "#66bb6a", xs, ys: tl.map((p) => p.completed) },
    ]);
    const curve = await api<{ current_number: number | null; points: CurvePoint[] }>(`/api/crowd/study/${id}/curve`);
    const tested = curve.points.filter((p) => p.success_rate !== null);
    lineChart(crowdPlot, [
      { label: "field test", colour: "#ffb74d", xs: tested.map((p) => p.pairs_total), ys: tested.map((p) => p.success_rate ?? 0) },
      { label: "HCC", colour: "#90a4ae", xs: tested.map((p) => p.pairs_total), ys: tested.map((p) => p.hcc_rate ?? 0) },
    ], 1);
    const cur = curve.points.find((p) => p.current);
    crowdInfo.textContent = cur === undefined ? `no crowd policy yet (${curve.points.length} versions)`
      : `current: version ${cur.number} of ${curve.points.length} · field test ${pct(cur.success_rate)} · learned / HCC ${cur.learned_over_hcc ?? "—"} · ${cur.participants} participants · ${cur.pairs_total} pairs`;
    const jobs = await api<ExportJob[]>(`/api/studies/${id}/exports`);
    showExport(jobs[0]);
    showLearners(await api<TrialLearners>(`/api/studies/${id}/trial-learners`));
    const q = new URLSearchParams({ sort: sort.value, order: order.value, limit: String(limit), offset: String(offset) });
    if (filterStatus.value) q.set("status", filterStatus.value);
    if (filterCond.value) q.set("condition_id", filterCond.value);
    if (search.value) q.set("q", search.value);
    const page = await api<Page>(`/api/studies/${id}/participants?${q}`);
    pageInfo.textContent = `${page.total === 0 ? 0 : offset + 1}–${Math.min(offset + limit, page.total)} of ${page.total}`;
    prev.disabled = offset === 0;
    next.disabled = offset + limit >= page.total;
    table.replaceChildren(el("table", { class: "data", id: "participant-table" },
      el("thead", {}, el("tr", {}, ...["#", "Platform id", "Condition", "Status", "Trials done", "Counted", "Active", "Lag p50", "Reliability", "Flags", ""].map((h) => el("th", {}, h)))),
      el("tbody", {}, ...page.items.map((r) => {
        const w = el("button", { type: "button", class: "act-watch" }, "Watch");
        w.addEventListener("click", () => watchRow(r));
        return el("tr", { "data-participant": String(r.id) },
          el("td", {}, String(r.id)),
          el("td", { class: "pid" }, r.platform_pid ?? "—"), // text, never HTML
          el("td", {}, r.condition), el("td", { class: "status" }, r.status === "trial" ? `trial ${r.current_trial}` : r.status),
          el("td", {}, String(r.trials_played)), el("td", {}, String(r.trials_counted)), el("td", {}, pct(r.active_share)),
          el("td", {}, r.lag_p50 === null ? "—" : `${r.lag_p50} fr`), reliabilityCell(r), el("td", {}, r.flags.join(", ")),
          el("td", {}, r.session_id !== null ? w : null, r.session_id !== null ? endSession(r) : null, r.status !== "excluded" ? exclude(r) : null),
        );
      }))));
  };
  const showExport = (job: ExportJob | undefined): void => {
    for (const b of exportButtons) b.disabled = job?.state === "running";
    if (job === undefined) { exportInfo.replaceChildren(); return; }
    if (job.state === "running") { exportInfo.textContent = `exporting ${job.format}… ${Math.round(100 * job.progress)} % (${job.done} / ${job.total} frames)`; return; }
    if (job.state === "error") { exportInfo.textContent = `export failed: ${job.error ?? "?"}`; return; }
    const get = el("button", { type: "button", id: "export-download" }, `Download (${Math.round((job.bytes ?? 0) / 1e6)} MB)`);
    const file = { lerobot: "lerobot.zip", parquet: "frames.parquet", csv: "frames.csv" }[job.format];
    get.addEventListener("click", () => void download(`/api/studies/${id}/exports/${job.id}/download`, `${study.slug}-${file}`).catch(report));
    exportInfo.replaceChildren(`export ${job.id} (${job.format}) done `, get);
  };
  const showLearners = (t: TrialLearners): void => {
    learners = t;
    learnersInfo.textContent = learnersLine(t);
    if (dropLearners.dataset.armed === undefined) dropLearners.disabled = t.count - t.in_use === 0;
  };
  dropLearners.addEventListener("click", () => {
    const t = learners;
    if (t === null) return;
    clearTimeout(disarm); // a disarm left from an earlier arming must not cut this one short
    if (dropLearners.dataset.armed === undefined) {
      dropLearners.dataset.armed = "";
      dropLearners.textContent = `Delete ${t.count - t.in_use} learners (${mb(t.bytes)}): sure?`;
      disarm = setTimeout(unarm, 5000);
      return;
    }
    unarm();
    api<TrialLearners>(`/api/studies/${id}/trial-learners`, { method: "DELETE" }).then((gone) => {
      status.textContent = `deleted ${gone.count} trial learners (${mb(gone.bytes)})`;
      return refresh();
    }, report);
  });
  const startExport = (format: ExportJob["format"]) => (): void => {
    api<ExportJob>(`/api/studies/${id}/exports`, { method: "POST", body: JSON.stringify({ format, include_excluded: false }) })
      .then((job) => showExport(job), report);
  };
  exportButton.addEventListener("click", startExport("lerobot"));
  exportParquet.addEventListener("click", startExport("parquet"));
  exportCsv.addEventListener("click", startExport("csv"));
  const again = (): void => { offset = 0; void refresh().catch(report); };
  for (const c of [filterStatus, filterCond, sort, order]) c.addEventListener("change", again);
  search.addEventListener("input", again);
  prev.addEventListener("click", () => { offset = Math.max(0, offset - limit); void refresh().catch(report); });
  next.addEventListener("click", () => { offset += limit; void refresh().catch(report); });
  const csv = (what: string, label: string): HTMLButtonElement => {
    const b = el("button", { type: "button", id: `download-${what}` }, label);
    b.addEventListener("click", () => void download(`/api/studies/${id}/${what}.csv`, `${study.slug}-${what}.csv`).catch(report));
    return b;
  };
  const titleText = el("span", { id: "study-title-text" }, study.title);
  const linkText = el("code", { id: "study-link" }, link);
  const editBox = el("details", { id: "edit-study" }, el("summary", {}, "Edit the study"));
  const mountEdit = async (current: Study): Promise<void> => {
    const form = await studyForm({
      study: current,
      submitLabel: "Save changes",
      submit: async (body) => {
        const saved = await api<Study>(`/api/studies/${id}`, { method: "PATCH", body: JSON.stringify(body) });
        Object.assign(study, saved);
        titleText.textContent = saved.title;
        linkText.textContent = `${location.origin}/s/${saved.slug}`;
        filterCond.replaceChildren(el("option", { value: "" }, "any condition"),
          ...saved.conditions.map((c) => el("option", { value: String(c.id) }, c.name)));
      },
    });
    editBox.replaceChildren(editBox.firstChild as Node, form);
  };
  // Re-read on opening: the state may have changed (an open study's trial fields are fixed).
  editBox.addEventListener("toggle", () => {
    if (editBox.open) void api<Study>(`/api/studies/${id}`).then(mountEdit, report);
  });
  root.replaceChildren(el("section", { class: "dashboard", id: "study-page", "data-study": String(id) },
    el("h2", {}, titleText, " · ", state),
    el("p", {}, "Link: ", linkText),
    el("p", { class: "muted" }, "Prolific: ", el("code", {}, `${link}?PROLIFIC_PID={{%PROLIFIC_PID%}}&STUDY_ID={{%STUDY_ID%}}&SESSION_ID={{%SESSION_ID%}}`),
      " · MTurk: the link as an external question (workerId, assignmentId, hitId and turkSubmitTo are added)."),
    el("div", { class: "row" }, ...stateButtons, csv("participants", "Participants CSV"), csv("answers", "Answers CSV")),
    status,
    editBox,
    el("h3", {}, "Participants per condition"), counts,
    el("h3", {}, "Over time (minutes since the first arrival)"), plot,
    el("h3", {}, "Crowd policy (field-test rate against demonstrated pairs)"), crowdPlot, crowdInfo,
    el("div", { class: "row" }, ...exportButtons, exportInfo),
    el("div", { class: "row" }, learnersInfo, dropLearners),
    el("h3", {}, "Participants"),
    el("div", { class: "row" }, filterStatus, filterCond, search, sort, order, prev, pageInfo, next),
    table, watch,
  ));
  await refresh();
  const timer = setInterval(() => void refresh().catch(report), POLL_MS);
  return () => { clearInterval(timer); stopWatch(); };
}
