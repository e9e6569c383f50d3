// The participant's page at /s/<slug>?PROLIFIC_PID=… (or MTurk's parameters, or none):
// it follows the server's next step — landing, consent, instructions, the practice and
// the trials, the questionnaire, thanks with the completion code (and the shootout against
// the study's crowd robot, src/study/challenge.ts) — and resumes where the
// participant left off when they come back (the study token in localStorage, kept per
// study and platform id, or the same platform id). A heartbeat every half minute keeps the assignment from timing out.

import "../style.css";
import { el } from "../ui/dom.ts";
import { StudyApi, StudyError, linkIdentity, type AssignmentView, type Device, type PublicStudy } from "./api.ts";
import { detectDevice } from "./device.ts";
import { offerChallenge } from "./challenge.ts";
import { consent, ended, instructions, landing, questionnaire, refused, thanks } from "./pages.ts";
import { playTrial, trialResult } from "./trial.ts";

const HEARTBEAT_MS = 30_000;

const root = document.getElementById("app") as HTMLElement;
const slug = decodeURIComponent(location.pathname.replace(/^\/s\//, "").split("/")[0] ?? "");
const params: Record<string, string> = {};
new URLSearchParams(location.search).forEach((v, k) => { params[k] = v; });
const device: Device = detectDevice();
const api = new StudyApi(slug, linkIdentity(params));
let instructed = false;

function fatal(e: unknown): void {
  const text = e instanceof StudyError ? e.message : "Something went wrong. Please reload the page.";
  root.replaceChildren(el("section", { class: "card study", id: "error" }, el("p", { role: "alert" }, text)));
}

async function enter(): Promise<AssignmentView | null> {
  for (;;) {
    try {
      const out = await api.enter(params, device);
      if (out.preview) {
        await landing(root, out.study, device, true);
        return null;
      }
      return out.assignment;
    } catch (e) {
      if (!(e instanceof StudyError) || e.status === 422) throw e; // a damaged link
      if (e.status === 404) {
        ended(root, "not-found", "Study not found", e.message);
        return null;
      }
      await refused(root, e.message, e.retryAfter); // closed, paused, full, busy
    }
  }
}

function trialLabel(a: AssignmentView, practice: boolean): string {
  return practice ? "Practice (not counted)" : `Trial ${Math.min(a.trials_counted + 1, a.trials_needed)} of ${a.trials_needed}`;
}

async function follow(first: AssignmentView): Promise<void> {
  let a = first;
  for (;;) {
    const s = a.study;
    switch (a.next_step) {
      case "consent": {
        const yes = await consent(root, s);
        const out = await api.consent(yes);
        if (!yes) {
          ended(root, "declined", "Thank you", out.assignment.detail, out.completion);
          return;
        }
        a = out.assignment;
        break;
      }
      case "practice":
      case "trial": {
        const practice = a.next_step === "practice";
        // Coming back to a trial that is still being played (a reload, a closed tab): back
        // into it at once, not via the instructions while its clock runs.
        if (!instructed && a.current?.live !== true) await instructions(root, s, device, practice, a.helper_available);
        instructed = true;
        const label = trialLabel(a, practice);
        const t = await playTrial(root, api, { practice, label, goal: s.goal, helperAvailable: a.helper_available, device });
        await trialResult(root, t, label);
        a = await api.me();
        break;
      }
      case "questionnaire": {
        const ans = await questionnaire(root, s.questionnaire ?? { likert: [], free_text: null });
        a = await api.answer(ans.likert, ans.freeText);
        break;
      }
      case "complete": {
        try {
          thanks(root, await api.complete());
          offerChallenge(root, api.bearer);
          return;
        } catch (e) {
          if (!(e instanceof StudyError) || e.status !== 409) throw e;
          ended(root, "no-code", "Thank you for playing", e.message);
          return;
        }
      }
      case "done":
        if (a.completion !== null) thanks(root, a.completion);
        else ended(root, "done", "Thank you", a.detail);
        offerChallenge(root, api.bearer);
        return;
      case "declined": // a reload: the server keeps the decline and its code
        ended(root, "declined", "Thank you", a.detail, a.completion);
        return;
      case "ended":
        ended(root, "ended", "This study has ended for you", a.detail);
        return;
    }
  }
}

async function main(): Promise<void> {
  if (!/^[a-z0-9][a-z0-9-]{1,62}$/.test(slug)) {
    ended(root, "not-found", "Study not found", "There is no study at this address. Please check the link you were given.");
    return;
  }
  let study: PublicStudy;
  try {
    study = await api.info();
  } catch (e) {
    if (e instanceof StudyError && e.status === 404) ended(root, "not-found", "Study not found", e.message);
    else fatal(e);
    return;
  }
  document.title = `${study.title} — RGame`;
  // A study that takes nobody now (closed, paused, not yet open) says so at once, not
  // after the visitor has read the landing page and pressed Start.
  if (!api.hasToken && study.accepting) await landing(root, study, device, "assignmentId" in params && params.assignmentId === "ASSIGNMENT_ID_NOT_AVAILABLE");
  const a = await enter();
  if (a === null) return;
  setInterval(() => void api.heartbeat(device).catch(() => undefined), HEARTBEAT_MS);
  await follow(a);
}

main().catch(fatal);
