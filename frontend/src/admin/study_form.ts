// The researcher's study form, for a new study (#/studies) and for editing one (its page,
// #/studies/<id>): the texts, the expected minutes, the platform and task (by title, from
// GET /api/tasks), trials and their length, the extra trials, the practice trial and its
// length, the start locations (a fixed list or seeded random draws), the end questionnaire
// (Likert items and one free-text box), participants per condition, the open/close window
// (in the researcher's local time), the entry parameters to record (with Prolific's and
// MTurk's names one click away), the completion rule and the abandon timeout, the
// completion codes and redirect, and the conditions. The server validates (the schemas in
// backend/api/study_schemas.py): a 422's messages are shown next to the field each names,
// a 409 on the slug next to the slug. Once a study has opened, what shapes a trial is fixed
// (the server's DRAFT_ONLY): those fields are shown disabled and not sent.

import { api, ApiError } from "../net/api.ts";
import { el } from "../ui/dom.ts";

export interface Condition {
  id?: number;
  name: string;
  learner_kind: string;
  learner_params?: Record<string, unknown>;
  tau: number;
  hgc_offered: boolean;
  start_policy?: string;
  start_policy_id?: number | null;
}

export interface LikertItem {
  prompt: string;
  points: number;
  low: string;
  high: string;
}

export interface Questionnaire {
  likert: LikertItem[];
  free_text: string | null;
}

export interface Locations {
  scheme: "fixed" | "random";
  indices: number[];
  seed: number;
}

export interface Study {
  id: number;
  slug: string;
  link: string;
  state: string;
  title: string;
  description: string;
  expected_minutes: number;
  platform: string;
  task: string | null;
  trials_per_participant: number;
  trial_seconds: number;
  extra_trials: number;
  locations: Locations;
  practice: boolean;
  practice_seconds: number;
  consent_md: string;
  instructions_md: string;
  questionnaire: Questionnaire | null;
  target_per_condition: number;
  opens_at: string | null;
  closes_at: string | null;
  entry_params: string[];
  min_active_share: number;
  abandon_after_seconds: number;
  keep_trial_learners: boolean;
  completion_codes: { completed: string; declined: string | null };
  completion_redirect: string | null;
  conditions: Condition[];
}

interface TaskInfo {
  name: string;
  title: string;
  start_locations: { index: number; name: string }[];
}

/** Fields only a draft's edit may change (backend/api/routes/studies.py DRAFT_ONLY). */
export const DRAFT_ONLY = [
  "slug", "platform", "task", "trials_per_participant", "trial_seconds", "locations",
  "practice", "practice_seconds", "questionnaire", "conditions",
];

/** The learner kinds as built in, if GET /api/learners cannot be read. */
const FALLBACK_KINDS = ["sogp", "roger", "roger_temporal", "lwpr"];

/** A condition's learner settings as typed: blank is the learner's defaults; otherwise a
 * JSON object, whose names and bounds the server checks (and names in its 422). */
export function parseLearnerParams(text: string): { params: Record<string, unknown> } | { error: string } {
  if (text.trim() === "") return { params: {} };
  let v: unknown;
  try {
    v = JSON.parse(text);
  } catch {
    return { error: 'learner settings: not JSON (e.g. {"w": 0.3})' };
  }
  if (v === null || typeof v !== "object" || Array.isArray(v)) return { error: 'learner settings: a JSON object, e.g. {"w": 0.3}' };
  return { params: v as Record<string, unknown> };
}

const FALLBACK_TASKS: TaskInfo[] = [
  { name: "ugs", title: "Unimap goal scorer", start_locations: [] },
  { name: "mgs", title: "Multimap goal scorer", start_locations: [] },
  { name: "goalie", title: "Goalie", start_locations: [] },
];

/** "4, 7 1" → [4, 7, 1]. What is not a whole number is kept as NaN, which JSON sends as
 * null, so the server names the entry ("locations.indices.1: Input should be a valid
 * integer") rather than the form guessing. */
export function parseIndices(text: string): number[] {
  return text.split(/[\s,;]+/).filter((t) => t.length > 0).map((t) => (/^\d+$/.test(t) ? Number(t) : Number.NaN));
}

/** The URL parameters each crowd platform puts in the study link (backend/studies/entry.py). */
export const ENTRY_PRESETS: Readonly<Record<"prolific" | "mturk", readonly string[]>> = {
  prolific: ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"],
  mturk: ["workerId", "assignmentId", "hitId", "turkSubmitTo"],
};

/** "PROLIFIC_PID, STUDY_ID SESSION_ID" → the names, each once, in order. A name the server
 * would refuse is kept, so its 422 names it next to the field. */
export function parseParams(text: string): string[] {
  return [...new Set(text.split(/[\s,;]+/).filter((t) => t.length > 0))];
}

/** The field's text with a preset's names added after the ones already there (a custom
 * name the researcher typed stays). */
export function withPreset(text: string, preset: readonly string[]): string {
  return parseParams(`${text} ${preset.join(" ")}`).join(", ");
}

const pad = (n: number): string => String(n).padStart(2, "0");

/** An instant (the API's ISO string) as a datetime-local input's value in this browser's
 * time zone, to the minute; "" for none. */
export function toLocalInput(iso: string | null | undefined): string {
  if (!iso) return "";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return "";
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}T${pad(d.getHours())}:${pad(d.getMinutes())}`;
}

/** A datetime-local value (a wall-clock time in this browser's zone) as an aware ISO
 * timestamp; null for an empty input. What no Date can read is sent as typed, so the
 * server's 422 names the field. */
export function fromLocalInput(value: string): string | null {
  const v = value.trim();
  if (v === "") return null;
  const d = new Date(v); // a date-time without an offset is local time (ECMA-262)
  return Number.isNaN(d.getTime()) ? v : d.toISOString();
}

/** Seconds as the timeout's input shows them: minutes, to the hundredth. */
export function toMinutes(seconds: number): string {
  return String(Math.round((seconds / 60) * 100) / 100);
}

/** The inputs of the window, the extra trials, the entry parameters and the completion
 * rule's overrides, as typed. */
export interface CrowdInputs {
  opensAt: string;
  closesAt: string;
  extraTrials: string;
  entryParams: string;
  minActiveShare: string;
  abandonMinutes: string;
}

/** Those fields of the body. An empty bound of the window is null (none; an edit clears
 * it). The completion rule and the timeout are sent only when filled in (an edit's null
 * would be a 422: they cannot be empty); blank: the server's default for a new study,
 * unchanged for an edit. The timeout is typed in minutes and sent in seconds. What an edit
 * left as it showed it (a bound to the minute, the timeout to a hundredth of a minute) is
 * sent as saved, so saving another field never rounds these. */
export function crowdFields(v: CrowdInputs, was?: Pick<Study, "opens_at" | "closes_at" | "abandon_after_seconds">): Record<string, unknown> {
  const bound = (typed: string, saved: string | null | undefined): string | null =>
    was !== undefined && saved && typed === toLocalInput(saved) ? saved : fromLocalInput(typed);
  const minutes = v.abandonMinutes.trim();
  const out: Record<string, unknown> = {
    opens_at: bound(v.opensAt, was?.opens_at),
    closes_at: bound(v.closesAt, was?.closes_at),
    entry_params: parseParams(v.entryParams),
  };
  if (v.extraTrials.trim() !== "") out.extra_trials = Number(v.extraTrials);
  if (v.minActiveShare.trim() !== "") out.min_active_share = Number(v.minActiveShare);
  if (was !== undefined && minutes === toMinutes(was.abandon_after_seconds)) out.abandon_after_seconds = was.abandon_after_seconds;
  else if (minutes !== "") out.abandon_after_seconds = Math.round(Number(minutes) * 60 * 1000) / 1000;
  return out;
}

/** The server bounds the timeout in seconds; the form asks for minutes: "greater than or
 * equal to 60" → "greater than or equal to 1 minute". */
export function inMinutes(msg: string): string {
  return msg.replace(/(than(?: or equal to)?) (\d+(?:\.\d+)?)$/, (_, rel: string, n: string) => {
    const m = Number(n) / 60;
    return `${rel} ${Number.isInteger(m) ? m : m.toFixed(2)} minute${m === 1 ? "" : "s"}`;
  });
}

/** pydantic's "Value error, " prefix is noise next to a field. */
export function cleanMessage(msg: string): string {
  return msg.replace(/^(Value|Assertion) error, /, "");
}

/** Which of the form's fields (``known``, dotted paths such as ``locations`` or
 * ``questionnaire.likert.0``) a 422's ``loc`` belongs to: the longest prefix of its path
 * after "body" that the form knows; null when none does. */
export function errorKey(loc: readonly unknown[], known: ReadonlySet<string>): string | null {
  const path = loc.filter((p, i) => !(i === 0 && p === "body")).map(String);
  for (let n = path.length; n > 0; n--) {
    const key = path.slice(0, n).join(".");
    if (known.has(key)) return key;
  }
  return null;
}

/** A 422's ``detail`` (a list of ``{loc, msg}``) split into the messages of each known
 * field and the rest (told as "field: message"). */
export function fieldErrors(detail: unknown, known: ReadonlySet<string>): { byKey: Map<string, string[]>; rest: string[] } {
  const byKey = new Map<string, string[]>();
  const rest: string[] = [];
  if (!Array.isArray(detail)) return { byKey, rest: typeof detail === "string" ? [detail] : rest };
  for (const d of detail as { loc?: unknown; msg?: unknown }[]) {
    const msg = typeof d?.msg === "string" ? cleanMessage(d.msg) : "invalid";
    const loc = Array.isArray(d?.loc) ? d.loc : [];
    const key = errorKey(loc, known);
    if (key === null) {
      const where = loc.filter((p, i) => !(i === 0 && p === "body")).join(".");
      rest.push(where ? `${where}: ${msg}` : msg);
    } else {
      byKey.set(key, [...(byKey.get(key) ?? []), msg]);
    }
  }
  return { byKey, rest };
}

const GROUPS = ["locations", "questionnaire", "conditions"];

const domId = (key: string): string => `err-${key.replace(/[^A-Za-z0-9]+/g, "-")}`;

export interface StudyFormOptions {
  /** The study to edit; none: a new one. */
  study?: Study;
  submitLabel: string;
  /** Send the body (POST or PATCH); its ApiError is shown on the form. */
  submit: (body: Record<string, unknown>) => Promise<void>;
}

/** The form (create or edit); its submit validates on the server and shows the answer. */
export async function studyForm(opts: StudyFormOptions): Promise<HTMLFormElement> {
  const s = opts.study;
  const draft = s === undefined || s.state === "draft";
  let tasks = FALLBACK_TASKS;
  try {
    tasks = await api<TaskInfo[]>("/api/tasks");
  } catch {
    // the codes' titles as built in: the form still works
  }
  let learnerKinds = FALLBACK_KINDS;
  try {
    learnerKinds = await api<string[]>("/api/learners");
  } catch {
    // as built in
  }
  const errors = new Map<string, HTMLElement>();
  const status = el("p", { role: "status", class: "form-status" });
  const errorSpan = (key: string): HTMLElement => {
    const span = el("span", { class: "field-error", id: domId(key), "aria-live": "polite" });
    errors.set(key, span);
    return span;
  };
  // An input is described by its own message and by its group's (the start locations, the
  // questionnaire, the conditions), so a message on the group marks every input in it.
  const describe = (input: HTMLElement, key: string): void => {
    const group = key.split(".")[0];
    input.setAttribute("aria-describedby", group === key || !GROUPS.includes(group) ? domId(key) : `${domId(key)} ${domId(group)}`);
  };
  const field = (key: string, label: string, input: HTMLElement, hint?: string): HTMLElement => {
    describe(input, key);
    if (!draft && DRAFT_ONLY.includes(key.split(".")[0])) input.setAttribute("disabled", "");
    return el("label", { "data-field": key }, label, hint ? el("span", { class: "muted" }, ` ${hint}`) : null, input, errorSpan(key));
  };
  const check = (key: string, label: string, input: HTMLInputElement): HTMLElement => {
    input.setAttribute("aria-describedby", domId(key));
    if (!draft && DRAFT_ONLY.includes(key)) input.setAttribute("disabled", "");
    return el("label", { "data-field": key, class: "check" }, input, ` ${label}`, errorSpan(key));
  };
  const num = (id: string, value: number, min: string, max: string, step = "1"): HTMLInputElement =>
    el("input", { id, type: "number", min, max, step, value: String(value) });

  const title = el("input", { id: "study-title", maxlength: "200", value: s?.title ?? "" });
  const slug = el("input", { id: "study-slug", placeholder: "my-study", value: s?.slug ?? "" });
  const description = el("textarea", { id: "study-description", rows: "3" }, s?.description ?? "");
  const minutes = num("study-expected-minutes", s?.expected_minutes ?? 10, "1", "240");
  const platform = el("select", { id: "study-platform" },
    el("option", { value: "aibo" }, "Robot dog soccer"), el("option", { value: "virtual" }, "Virtual test platform"));
  platform.value = s?.platform ?? "aibo";
  const task = el("select", { id: "study-task" }, ...tasks.map((t) => el("option", { value: t.name }, t.title)));
  task.value = s?.task ?? tasks[0]?.name ?? "ugs";
  const trials = num("study-trials", s?.trials_per_participant ?? 3, "1", "50");
  const seconds = num("study-seconds", s?.trial_seconds ?? 60, "1", "1800", "any");
  const practice = el("input", { id: "study-practice", type: "checkbox" });
  practice.checked = s?.practice ?? true;
  const practiceSeconds = num("study-practice-seconds", s?.practice_seconds ?? 30, "1", "600", "any");
  const consent = el("textarea", { id: "study-consent", rows: "3" },
    s?.consent_md ?? "I agree to take part in this study. My play is recorded anonymously.");
  const instructions = el("textarea", { id: "study-instructions", rows: "2" }, s?.instructions_md ?? "");
  const target = num("study-target", s?.target_per_condition ?? 10, "1", "10000");
  const code = el("input", { id: "study-code", value: s?.completion_codes.completed ?? "" });
  const declinedCode = el("input", { id: "study-declined-code", value: s?.completion_codes.declined ?? "", placeholder: "none" });
  const extraTrials = num("study-extra-trials", s?.extra_trials ?? 1, "0", "10");
  const keepLearners = el("input", { id: "study-keep-learners", type: "checkbox" });
  keepLearners.checked = s?.keep_trial_learners ?? true;

  // -- the window, the entry parameters, the completion rule ------------------------------
  const zone = Intl.DateTimeFormat().resolvedOptions().timeZone || "your time zone";
  const opensAt = el("input", { id: "study-opens-at", type: "datetime-local", value: toLocalInput(s?.opens_at) });
  const closesAt = el("input", { id: "study-closes-at", type: "datetime-local", value: toLocalInput(s?.closes_at) });
  const entryParams = el("input", { id: "study-entry-params", placeholder: "e.g. PROLIFIC_PID STUDY_ID SESSION_ID", value: (s?.entry_params ?? []).join(", ") });
  const preset = (id: string, label: string, names: readonly string[]): HTMLButtonElement => {
    const b = el("button", { type: "button", id, title: names.join(", ") }, label);
    b.addEventListener("click", () => {
      entryParams.value = withPreset(entryParams.value, names);
      entryParams.focus();
    });
    return b;
  };
  const entryBox = el("fieldset", { id: "study-entry", class: "group" }, el("legend", {}, "Link parameters to record"),
    field("entry_params", "Parameter names", entryParams, "(comma or space separated)"),
    el("div", { class: "row" }, el("span", { class: "muted" }, "add the names of"),
      preset("preset-prolific", "Prolific", ENTRY_PRESETS.prolific), preset("preset-mturk", "MTurk", ENTRY_PRESETS.mturk)));
  const share = el("input", { id: "study-min-active-share", type: "number", min: "0", max: "1", step: "0.05",
    value: s === undefined ? "" : String(s.min_active_share), placeholder: "server default" });
  const abandon = el("input", { id: "study-abandon-minutes", type: "number", min: "1", max: String(7 * 24 * 60), step: "any",
    value: s === undefined ? "" : toMinutes(s.abandon_after_seconds), placeholder: "server default" });
  const rulesBox = el("fieldset", { id: "study-rules", class: "group" }, el("legend", {}, "Window and completion rule"),
    field("opens_at", "Opens at", opensAt, `(${zone}; blank: from when it is opened)`),
    field("closes_at", "Closes at", closesAt, `(${zone}; blank: until it is closed)`),
    field("min_active_share", "Share of a trial's ticks with input for it to count", share, "(0–1; blank: the server's default)"),
    field("abandon_after_seconds", "Minutes without a sign of life before a participant's slot is freed", abandon, "(blank: the server's default)"));
  const redirect = el("input", { id: "study-redirect", value: s === undefined ? "https://app.prolific.com/submissions/complete?cc={code}" : s.completion_redirect ?? "" });

  // -- start locations ------------------------------------------------------------------
  const loc = s?.locations ?? { scheme: "random", indices: [], seed: 0 };
  const scheme = el("select", { id: "study-loc-scheme" },
    el("option", { value: "random" }, "seeded random draws (each participant and trial)"),
    el("option", { value: "fixed" }, "a fixed list (trial k takes the k-th, in turn)"));
  scheme.value = loc.scheme;
  const n = tasks[0]?.start_locations.length || 13;
  const indices = el("input", { id: "study-loc-indices", placeholder: "e.g. 4, 7, 1", value: loc.indices.join(", ") });
  const seed = num("study-loc-seed", loc.seed, "0", String(2 ** 53));
  const indicesRow = field("locations.indices", "Locations in order", indices, `(numbers 1–${n}, comma-separated)`);
  const seedRow = field("locations.seed", "Seed of the draws", seed);
  const showScheme = (): void => {
    indicesRow.hidden = scheme.value !== "fixed";
    seedRow.hidden = scheme.value !== "random";
  };
  scheme.addEventListener("change", showScheme);
  showScheme();
  const locationsBox = el("fieldset", { id: "study-locations", class: "group" }, el("legend", {}, "Start locations"),
    field("locations.scheme", "Scheme", scheme), indicesRow, seedRow, errorSpan("locations"));

  // -- questionnaire ----------------------------------------------------------------------
  const items = el("div", { id: "likert-items" });
  const freeText = el("input", { id: "study-free-text", maxlength: "500", value: s?.questionnaire?.free_text ?? "", placeholder: "none" });
  const addItem = (it: LikertItem): void => {
    const i = items.children.length;
    const prompt = el("input", { class: "q-prompt", "aria-label": `item ${i + 1}: statement`, maxlength: "500", value: it.prompt });
    const points = el("input", { class: "q-points", type: "number", min: "2", max: "11", value: String(it.points), "aria-label": `item ${i + 1}: points` });
    const low = el("input", { class: "q-low", value: it.low, "aria-label": `item ${i + 1}: low end` });
    const high = el("input", { class: "q-high", value: it.high, "aria-label": `item ${i + 1}: high end` });
    const remove = el("button", { type: "button", class: "q-remove" }, "Remove");
    const key = `questionnaire.likert.${i}`;
    for (const input of [prompt, points, low, high]) {
      describe(input, key);
      if (!draft) input.setAttribute("disabled", "");
    }
    if (!draft) remove.setAttribute("disabled", "");
    const row = el("div", { class: "likert-item", "data-item": String(i) },
      el("div", { class: "row" }, el("span", { class: "muted" }, `${i + 1}.`), prompt, remove),
      el("div", { class: "row" }, el("span", { class: "muted" }, "points"), points, el("span", { class: "muted" }, "from"), low, el("span", { class: "muted" }, "to"), high),
      errorSpan(key));
    remove.addEventListener("click", () => {
      const kept = readItems().filter((_, j) => j !== i);
      items.replaceChildren();
      for (const k of [...errors.keys()]) if (k.startsWith("questionnaire.likert.")) errors.delete(k);
      kept.forEach(addItem);
    });
    items.append(row);
  };
  const readItems = (): LikertItem[] => [...items.children].map((row) => ({
    prompt: (row.querySelector(".q-prompt") as HTMLInputElement).value,
    points: Number((row.querySelector(".q-points") as HTMLInputElement).value),
    low: (row.querySelector(".q-low") as HTMLInputElement).value,
    high: (row.querySelector(".q-high") as HTMLInputElement).value,
  }));
  (s?.questionnaire?.likert ?? []).forEach(addItem);
  const more = el("button", { type: "button", id: "add-likert" }, "Add a Likert item");
  if (!draft) more.setAttribute("disabled", "");
  more.addEventListener("click", () => {
    addItem({ prompt: "", points: 5, low: "Strongly disagree", high: "Strongly agree" });
    (items.lastElementChild?.querySelector(".q-prompt") as HTMLInputElement | null)?.focus();
  });
  const questionnaireBox = el("fieldset", { id: "study-questionnaire", class: "group" },
    el("legend", {}, "End questionnaire (none if empty)"),
    errorSpan("questionnaire"), items, el("div", { class: "row" }, more),
    field("questionnaire.free_text", "Free-text question", freeText, "(blank: no text box)"));

  // -- conditions --------------------------------------------------------------------------
  const condRows = el("tbody", { id: "conditions" });
  const kept = new Map<HTMLElement, Condition>(); // an edit keeps what the form does not show
  const addCondition = (c: Condition): void => {
    const i = condRows.children.length;
    const offered = learnerKinds.includes(c.learner_kind) ? learnerKinds : [...learnerKinds, c.learner_kind];
    const learner = el("select", { class: "cond-learner", "aria-label": "learner" }, ...offered.map((k) => el("option", { value: k }, k)));
    learner.value = c.learner_kind;
    const params = el("input", {
      class: "cond-params", "aria-label": "learner settings (JSON)", placeholder: "defaults",
      value: c.learner_params && Object.keys(c.learner_params).length > 0 ? JSON.stringify(c.learner_params) : "",
    });
    const hgc = el("input", { class: "cond-hgc", type: "checkbox", "aria-label": "helper offered" });
    hgc.checked = c.hgc_offered;
    // What the learner starts from: nothing, the study's crowd policy, or a saved policy (by id).
    const start = el("select", { class: "cond-start", "aria-label": "learner starts from" },
      el("option", { value: "fresh" }, "fresh"), el("option", { value: "crowd" }, "the crowd policy"),
      el("option", { value: "policy" }, "a saved policy"));
    start.value = c.start_policy ?? "fresh";
    const policyId = el("input", { class: "cond-policy-id", type: "number", min: "1", step: "1", placeholder: "policy id",
      "aria-label": "saved policy id", value: c.start_policy_id == null ? "" : String(c.start_policy_id) });
    const showPolicyId = (): void => { policyId.hidden = start.value !== "policy"; };
    start.addEventListener("change", showPolicyId);
    showPolicyId();
    const inputs = [
      el("input", { class: "cond-name", value: c.name, "aria-label": "condition name" }),
      learner,
      params,
      el("input", { class: "cond-tau", type: "number", min: "0", max: "1", step: "0.05", value: String(c.tau), "aria-label": "tau" }),
      hgc,
      start,
      policyId,
    ];
    const key = `conditions.${i}`;
    for (const input of inputs) {
      describe(input, key);
      if (!draft) input.setAttribute("disabled", "");
    }
    const cells = [...inputs.slice(0, 5).map((x) => el("td", {}, x)), el("td", {}, start, " ", policyId)];
    const tr = el("tr", { "data-condition": String(i) }, ...cells, el("td", {}, errorSpan(key)));
    kept.set(tr, c);
    condRows.append(tr);
  };
  // Two arms alike: a researcher sets what differs (differing defaults would confound it).
  (s?.conditions ?? [{ name: "A", learner_kind: "sogp", tau: 0.1, hgc_offered: false }, { name: "B", learner_kind: "sogp", tau: 0.1, hgc_offered: false }]).forEach(addCondition);
  const moreCond = el("button", { type: "button", id: "add-condition" }, "Add a condition");
  if (!draft) moreCond.setAttribute("disabled", "");
  moreCond.addEventListener("click", () => addCondition({ name: String.fromCharCode(65 + condRows.children.length), learner_kind: "sogp", tau: 0.1, hgc_offered: false }));

  const showTask = (): void => {
    task.disabled = !draft || platform.value !== "aibo";
  };
  platform.addEventListener("change", showTask);
  showTask();

  // Settings that are not JSON are named next to their condition before anything is sent.
  const localErrors = new Map<string, string[]>();
  const body = (): Record<string, unknown> => {
    localErrors.clear();
    const likert = readItems();
    const free = freeText.value.trim();
    const conditions = [...condRows.children].map((tr, i) => {
      const was = kept.get(tr as HTMLElement);
      const parsed = parseLearnerParams((tr.querySelector(".cond-params") as HTMLInputElement).value);
      if ("error" in parsed) localErrors.set(`conditions.${i}`, [parsed.error]);
      const c: Condition = {
        name: (tr.querySelector(".cond-name") as HTMLInputElement).value,
        learner_kind: (tr.querySelector(".cond-learner") as HTMLSelectElement).value,
        tau: Number((tr.querySelector(".cond-tau") as HTMLInputElement).value),
        hgc_offered: (tr.querySelector(".cond-hgc") as HTMLInputElement).checked,
      };
      if ("params" in parsed) c.learner_params = parsed.params;
      const start = (tr.querySelector(".cond-start") as HTMLSelectElement).value;
      const id = (tr.querySelector(".cond-policy-id") as HTMLInputElement).value.trim();
      if (start !== "fresh" || was?.start_policy !== undefined) {
        c.start_policy = start;
        c.start_policy_id = start === "policy" && id !== "" ? Number(id) : null;
      }
      return c;
    });
    const all: Record<string, unknown> = {
      title: title.value, slug: slug.value, description: description.value,
      expected_minutes: Number(minutes.value), platform: platform.value,
      task: platform.value === "aibo" ? task.value : null,
      trials_per_participant: Number(trials.value), trial_seconds: Number(seconds.value),
      practice: practice.checked, practice_seconds: Number(practiceSeconds.value),
      locations: scheme.value === "fixed"
        ? { scheme: "fixed", indices: parseIndices(indices.value), seed: loc.seed }
        : { scheme: "random", indices: [], seed: Number(seed.value) },
      consent_md: consent.value, instructions_md: instructions.value,
      questionnaire: likert.length === 0 && free === "" ? null : { likert, free_text: free === "" ? null : free },
      target_per_condition: Number(target.value),
      keep_trial_learners: keepLearners.checked,
      completion_codes: { completed: code.value, declined: declinedCode.value.trim() === "" ? null : declinedCode.value.trim() },
      completion_redirect: redirect.value.trim() === "" ? null : redirect.value.trim(),
      conditions,
      ...crowdFields({
        opensAt: opensAt.value, closesAt: closesAt.value, extraTrials: extraTrials.value,
        entryParams: entryParams.value, minActiveShare: share.value, abandonMinutes: abandon.value,
      }, s),
    };
    if (!draft) for (const k of DRAFT_ONLY) delete all[k];
    return all;
  };

  const clear = (): void => {
    for (const span of errors.values()) span.textContent = "";
    for (const x of form.querySelectorAll("[aria-invalid]")) x.removeAttribute("aria-invalid");
    status.textContent = "";
  };
  const show = (e: unknown): void => {
    if (!(e instanceof ApiError)) {
      status.textContent = String(e);
      return;
    }
    const detail = e.detail;
    const { byKey, rest } = e.status === 409 && /slug/.test(e.message)
      ? { byKey: new Map([["slug", [e.message]]]), rest: [] as string[] }
      : fieldErrors(detail ?? e.message, new Set(errors.keys()));
    mark(byKey, rest, `${e.status}: ${e.message}`);
  };
  const mark = (byKey: Map<string, string[]>, rest: string[], fallback: string): void => {
    let first: HTMLElement | null = null;
    for (const [key, msgs] of byKey) {
      const span = errors.get(key);
      if (span === undefined) continue;
      span.textContent = (key === "abandon_after_seconds" ? msgs.map(inMinutes) : msgs).join("; ");
      for (const x of form.querySelectorAll(`[aria-describedby~="${domId(key)}"]`)) {
        x.setAttribute("aria-invalid", "true");
        first ??= x as HTMLElement;
      }
    }
    status.textContent = rest.length > 0 ? rest.join("; ")
      : byKey.size > 0 ? "Please correct the fields marked below." : fallback;
    first?.focus();
  };

  const save = el("button", { type: "submit", class: "primary", id: s === undefined ? "create-study" : "save-study" }, opts.submitLabel);
  const form = el("form", { id: s === undefined ? "new-study" : "study-edit-form", class: "card wide study-form", novalidate: "" },
    el("h2", {}, s === undefined ? "New study" : "Edit the study"),
    draft ? null : el("p", { class: "muted" }, "The study has opened: what shapes a trial (link, task, trials, locations, practice, questionnaire, conditions) is fixed."),
    status,
    field("title", "Title", title), field("slug", "Link name (/s/…)", slug), field("description", "Description shown to participants (Markdown)", description),
    field("expected_minutes", "Expected minutes (told to participants)", minutes),
    field("platform", "Platform", platform), field("task", "Task", task),
    field("trials_per_participant", "Trials per participant", trials), field("trial_seconds", "Seconds per trial", seconds),
    field("extra_trials", "Extra trials allowed", extraTrials, "(to make up for trials that did not count)"),
    check("practice", "a practice trial first (never counted, never learned from)", practice),
    field("practice_seconds", "Seconds of the practice trial", practiceSeconds),
    locationsBox,
    field("consent_md", "Consent text (Markdown)", consent), field("instructions_md", "Instructions (Markdown)", instructions),
    questionnaireBox,
    field("target_per_condition", "Participants per condition", target),
    check("keep_trial_learners", "keep each trial's learner (saved as a policy at the trial's end: the study page shows it, an admin can field-test it; up to tens of MB each)", keepLearners),
    rulesBox, entryBox,
    field("completion_codes.completed", "Completion code", code),
    field("completion_codes.declined", "Code for a declined consent", declinedCode, "(blank: none)"),
    field("completion_redirect", "Completion redirect ({code})", redirect),
    el("div", { class: "scroll" }, el("table", { class: "data" }, el("thead", {}, el("tr", {}, ...["Condition", "Learner", "Learner settings (JSON)", "τ", "Helper", "Starts from", ""].map((h) => el("th", {}, h)))), condRows)),
    errorSpan("conditions"),
    el("div", { class: "row" }, moreCond, save),
  );
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    clear();
    const sent = body();
    if (localErrors.size > 0) {
      mark(localErrors, [], "");
      return;
    }
    save.disabled = true;
    opts.submit(sent).then(() => { status.textContent = "Saved."; }, show).finally(() => { save.disabled = false; });
  });
  return form;
}
