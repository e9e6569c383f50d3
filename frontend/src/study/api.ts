// The participant's REST client (/api/participate/<slug>, backend/api/routes/participate.py):
// the types of its answers, the study token kept per study in localStorage (a closed tab
// resumes), and refusals as errors that carry the server's sentence and when to retry.

export type Device = "gamepad" | "keyboard" | "touch";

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

export interface PublicStudy {
  slug: string;
  title: string;
  description: string;
  expected_minutes: number;
  platform: string;
  /** The task's human title (never its code). */
  task_title: string | null;
  goal: string | null;
  accepting: boolean;
  trials: number;
  trial_seconds: number;
  practice: boolean;
  practice_seconds: number;
  consent_md: string;
  instructions_md: string;
  questionnaire: Questionnaire | null;
}

export interface TrialView {
  index: number;
  practice: boolean;
  seconds: number;
  session_id: string | null;
  websocket: string | null;
  live: boolean;
  time_left: number | null;
  nudge: boolean;
  started_at: string | null;
  ended_at: string | null;
  active_share: number | null;
  counted: boolean | null;
  inactive: boolean;
  score: number | null;
  success: boolean | null;
}

export interface CompletionView {
  code: string;
  redirect_url: string | null;
  /** An MTurk worker's HIT submit form (the server gives only MTurk's own hosts). */
  mturk_submit: { action: string; assignment_id: string } | null;
}

export type NextStep = "consent" | "practice" | "trial" | "questionnaire" | "complete" | "done" | "declined" | "ended";

export interface AssignmentView {
  study: PublicStudy;
  status: string;
  next_step: NextStep;
  detail: string;
  trial_k: number;
  trials_needed: number;
  trials_counted: number;
  trials_left: number;
  helper_available: boolean;
  questionnaire_needed: boolean;
  questionnaire_done: boolean;
  current: TrialView | null;
  trials: TrialView[];
  completion: CompletionView | null;
}

export interface EntryOut {
  preview: boolean;
  resumed: boolean;
  token: string | null;
  study: PublicStudy;
  assignment: AssignmentView | null;
}

export interface ConsentOut {
  assignment: AssignmentView;
  completion: CompletionView | null;
}

/** A refused step: the server's sentence, its reason and, when known, seconds to wait. */
export class StudyError extends Error {
  constructor(
    readonly status: number,
    message: string,
    readonly reason: string | null = null,
    readonly retryAfter: number | null = null,
  ) {
    super(message);
  }
}

/** Who the link is for (its Prolific or MTurk id), "" for an anonymous link: a browser
 * keeps a token per study and person, so a shared or lab browser never hands the last
 * person's place to the next one. */
export function linkIdentity(params: Record<string, string>): string {
  return (params.PROLIFIC_PID ?? params.workerId ?? "").slice(0, 128);
}

const tokenKey = (slug: string, who: string): string =>
  who === "" ? `rgame.study.${slug}` : `rgame.study.${slug}.${encodeURIComponent(who)}`;

export function loadToken(slug: string, who = ""): string | null {
  try {
    return localStorage.getItem(tokenKey(slug, who));
  } catch {
    return null;
  }
}

export function saveToken(slug: string, token: string, who = ""): void {
  try {
    localStorage.setItem(tokenKey(slug, who), token);
  } catch {
    // private mode: the platform id still resumes the participant
  }
}

function sentence(detail: unknown, fallback: string): string {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    const msgs = detail.map((d) => (d as { msg?: unknown })?.msg).filter((m) => typeof m === "string");
    if (msgs.length > 0) return `The link looks damaged (${msgs.join("; ")}). Please open the link you were given again.`;
  }
  return fallback;
}

/** The participant's API for one study. */
export class StudyApi {
  constructor(
    readonly slug: string,
    readonly who = "",
    private token: string | null = loadToken(slug, who),
  ) {}

  get hasToken(): boolean {
    return this.token !== null;
  }

  get bearer(): string | null {
    return this.token;
  }

  private async call<T>(method: string, path: string, body?: unknown): Promise<T> {
    const headers: Record<string, string> = {};
    if (this.token !== null) headers.Authorization = `Bearer ${this.token}`;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let r: Response;
    try {
      r = await fetch(`/api/participate/${encodeURIComponent(this.slug)}${path}`, {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
      });
    } catch {
      throw new StudyError(0, "The connection to the study failed. Please check your internet connection and try again.");
    }
    if (!r.ok) {
      let data: { detail?: unknown; reason?: string; retry_after?: number | null } = {};
      try {
        data = (await r.json()) as typeof data;
      } catch {
        // not JSON
      }
      const retry = data.retry_after ?? (Number(r.headers.get("Retry-After")) || null);
      throw new StudyError(r.status, sentence(data.detail, `Something went wrong (${r.status}). Please try again.`), data.reason ?? null, retry);
    }
    return (await r.json()) as T;
  }

  info(): Promise<PublicStudy> {
    return this.call("GET", "");
  }

  async enter(params: Record<string, string>, device: Device): Promise<EntryOut> {
    const out = await this.call<EntryOut>("POST", "", { params, device });
    if (out.token !== null) {
      this.token = out.token;
      saveToken(this.slug, out.token, this.who);
    }
    return out;
  }

  me(): Promise<AssignmentView> {
    return this.call("GET", "/me");
  }

  heartbeat(device: Device): Promise<AssignmentView> {
    return this.call("POST", "/heartbeat", { device });
  }

  consent(accept: boolean): Promise<ConsentOut> {
    return this.call("POST", "/consent", { accept });
  }

  start(practice: boolean): Promise<TrialView> {
    return this.call("POST", practice ? "/practice" : "/trials");
  }

  trial(index: number): Promise<TrialView> {
    return this.call("GET", `/trials/${index}`);
  }

  endTrial(index: number): Promise<TrialView> {
    return this.call("POST", `/trials/${index}/end`);
  }

  answer(likert: number[], freeText: string | null): Promise<AssignmentView> {
    return this.call("POST", "/questionnaire", { likert, free_text: freeText });
  }

  complete(): Promise<CompletionView> {
    return this.call("POST", "/complete");
  }
}
